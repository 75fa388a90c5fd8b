"""The extended model travels: diagnosed on one record, it predicts fresh records of the rig better.

Issue 24's synthetic case, as a family: a rig with a planted Coulomb
friction (magnitude, joint, drive frequency and noise seed drawn per case
from a seeded generator) gives a training record and two fresh records
(other noise seeds, other drive frequencies).  The training record is
diagnosed (``bayespend diagnose``), the plain model and the model with what
the diagnosis named are sampled (``bayespend sample``, short chains), and
then:

- the diagnosis's final model predicts every fresh record better than the
  plain model, by more than the rms estimate's own spread;
- ``bayespend compare`` ranks the extended model first, by ELPD and by the
  held-out rms.

Slow (about two minutes a case on two cores): run with ``-m slow``.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from cli_runner import run_bayespend as cli

pytestmark = pytest.mark.slow

NOISE_DEG = 0.1
TIMES = np.arange(1001) * 0.01  # 10 s at 100 Hz
N_CASES = 3
SEED = 20261225


def cases():
    rng = np.random.default_rng(SEED)
    for k in range(N_CASES):
        joint = int(rng.choice([2, 3]))
        # 0.006-0.015 N m: friction the diagnosis names on 10 s (test_discrepancy's range).
        magnitude = float(rng.uniform(0.006, 0.015))
        train, *fresh = rng.choice([0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.8], size=3, replace=False)
        yield pytest.param(k, joint, magnitude, float(train), [float(f) for f in fresh],
                           id=f"case{k}-joint{joint}-{magnitude:.4f}Nm")


def rig_record(path, freq, seed, joint, magnitude):
    friction = [0.0, 0.0, 0.0]
    friction[joint - 1] = magnitude
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.SquareWave(2.0, freq, 0.163), TIMES,
                                 noise_sd=np.deg2rad(NOISE_DEG), seed=seed,
                                 extensions={"coulomb_friction": friction})
    bp.write_record(path, record)
    return path.name


def run(folder, *argv, codes=(0,)):
    quiet = ["--quiet"] if argv[0] in ("diagnose", "sample") else []
    done = cli(*argv, *quiet, cwd=folder)
    assert done.returncode in codes, (argv, done.stderr)
    return done


@pytest.mark.parametrize("k, joint, magnitude, train_freq, fresh_freqs", list(cases()))
def test_the_diagnosed_model_predicts_fresh_records_better_and_compare_ranks_it_first(
        tmp_path, k, joint, magnitude, train_freq, fresh_freqs):
    train = rig_record(tmp_path / "train.csv", train_freq, 100 * k, joint, magnitude)
    fresh = [rig_record(tmp_path / f"fresh{i}.csv", f, 100 * k + 1 + i, joint, magnitude)
             for i, f in enumerate(fresh_freqs)]
    run(tmp_path, "diagnose", train, "--out", "diag")
    model = bp.load_model(tmp_path / "diag")
    assert model.source == "diagnose"
    named = f"coulomb_friction[{joint}]"
    assert named in model.free_extensions, model.free_extensions
    chain = ["--walkers", "32", "--steps", "300", "--seed", "1"]
    # The plain model may be poor (4) or hold a damping on a bound to mimic the friction (5).
    run(tmp_path, "sample", train, "--out", "plain", *chain, codes=(0, 4, 5, 6))
    run(tmp_path, "sample", train, "--out", "ext", "--free", "diag", *chain, codes=(0, 6))
    ext_run = json.loads((tmp_path / "ext" / "run.json").read_text())
    assert ext_run["settings"]["free"] == list(model.free_extensions)
    run(tmp_path, "predict", "diag", *fresh, "--initial-state", "estimate", "--out", "pred_ext")
    run(tmp_path, "predict", "plain", *fresh, "--initial-state", "estimate", "--out", "pred_plain")
    ext = json.loads((tmp_path / "pred_ext" / "prediction.json").read_text())["records"]
    plain = json.loads((tmp_path / "pred_plain" / "prediction.json").read_text())["records"]
    n = TIMES.size
    for e, p in zip(ext, plain):
        # The rms of n white samples has a relative sd of 1 / sqrt(2 n) (2 % here): the
        # extended model within 20 % of the noise, the plain one worse by 5 of those sds.
        assert max(e["rms_deg"]) < 1.2 * NOISE_DEG, e
        margin = 5 * NOISE_DEG / np.sqrt(2 * n)
        assert np.sqrt(np.mean(np.square(p["rms_deg"]))) > \
            np.sqrt(np.mean(np.square(e["rms_deg"]))) + margin, (e, p)
    run(tmp_path, "compare", "plain", "ext", "--records", *fresh, "--out", "cmp")
    out = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    models = {m["label"]: m for m in out["models"]}
    assert out["ranking"] == ["ext", "plain"]  # both sampled: by ELPD
    assert models["ext"]["loo"]["elpd_loo"] > models["plain"]["loo"]["elpd_loo"]
    assert models["ext"]["heldout_rms_deg"] < models["plain"]["heldout_rms_deg"]
