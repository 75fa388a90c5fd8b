"""Speed of ``predict`` and ``compare`` (issue 24: a 10-s record in at most 10 s, three folders in 1 min).

The rig: the triple pendulum with :data:`bayespend.PAPER_PARAMS` and a
Coulomb friction of 0.01 N m in joint 2, driven by the square torque of the
reference experiment.  Three run folders are made with the command line
from one 10-s record at 0.6 Hz (100 Hz, 0.1 deg noise): a plain fit, a fit
with ``coulomb_friction[2]`` free, and a sample run with it free (a short
chain, 400 draws kept in ``model.json``).  Measured, in one process, median
of ``--repeats``:

- :func:`bayespend.predict` of a fresh 10-s record at 0.8 Hz with the sample
  run's model (the optimum and the 94 % band of 400 draws);
- the baseline a competent user would write for the same numbers:
  :func:`bayespend.simulate` at the optimum and :func:`bayespend.simulate_batch`
  of the 400 draws from the record's first state, plus the noise and the
  quantiles in numpy;
- ``bayespend compare`` of the three folders on two fresh 10-s records (the
  start of each record estimated), through the command line's own entry point.

Printed: seconds, the ratio predict / baseline (the price of the checks, the
start read off the smoothed record and the page-ready result), and whether
the targets hold.  ``python benchmarks/bench_predict.py [--repeats N] [--json FILE]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.app.cli import main as bayespend_main
from bayespend.inference.experiment import state_from_record
from timing import machine, median_time

FRICTION = {"coulomb_friction": [0.0, 0.01, 0.0]}
TIMES = np.arange(1001) * 0.01
NOISE_SD = np.deg2rad(0.1)
PREDICT_TARGET, COMPARE_TARGET = 10.0, 60.0


def rig_record(path, freq, seed):
    forcing = bp.SquareWave(2.0, freq, 0.163)
    record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, TIMES, noise_sd=NOISE_SD, seed=seed,
                                 extensions=FRICTION)
    bp.write_record(path, record)
    return path


def run(*argv):
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = bayespend_main([str(a) for a in argv])
    if code not in (0, 4, 6):
        raise SystemExit(f"bayespend {' '.join(map(str, argv))} failed with exit code {code}")


def baseline(model, record, forcing, rng):
    """The optimum and the band by hand: simulate, simulate_batch, noise, quantiles."""
    y0 = state_from_record(record)
    mu = np.array([model.values[n] for n in bp.param_names(3)])
    extensions = {"coulomb_friction": [0.0, model.values["coulomb_friction[2]"], 0.0]}
    best = bp.simulate(mu, forcing, record.times, y0=y0, extensions=extensions).angles
    draws = dict(zip(model.names, model.draws.T))
    mus = np.stack([draws[n] for n in bp.param_names(3)], axis=-1)
    each = [{"coulomb_friction": [0.0, c, 0.0]} for c in draws["coulomb_friction[2]"]]
    batch = bp.simulate_batch(mus, forcing, record.times, y0=y0, extensions=each).angles
    batch = batch + draws["sigma"][:, None, None] * rng.standard_normal(batch.shape)
    band = np.quantile(batch, [0.03, 0.97], axis=0)
    return np.sqrt(np.mean((record.angles - best) ** 2, axis=0)), band


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        train = rig_record(folder / "train.csv", 0.6, seed=1)
        print("making the three run folders ...", file=sys.stderr, flush=True)
        run("fit", train, "--out", folder / "plain", "--quiet")
        run("fit", train, "--free", "coulomb_friction[2]", "--out", folder / "friction",
            "--quiet")
        run("sample", train, "--free", "coulomb_friction[2]", "--out", folder / "sampled",
            "--walkers", "32", "--steps", "300", "--seed", "1", "--quiet")
        fresh = [rig_record(folder / f"fresh{k}.csv", freq, seed=10 + k)
                 for k, freq in enumerate((0.8, 0.45))]
        model = bp.load_model(folder / "sampled")
        record = bp.read_record(fresh[0])
        forcing = bp.forcing_from_record(record)
        bp.predict(model, record)  # warm-up: compiled kernels, smoothing
        predict_s, prediction = median_time(lambda: bp.predict(model, record), args.repeats)
        rng = np.random.default_rng(0)
        baseline_s, (baseline_rms, _) = median_time(lambda: baseline(model, record, forcing, rng),
                                                    args.repeats)
        clock = time.perf_counter()
        run("compare", folder / "plain", folder / "friction", folder / "sampled", "--records",
            *fresh, "--out", folder / "cmp")
        compare_s = time.perf_counter() - clock
        ranking = json.loads((folder / "cmp" / "comparison.json").read_text())["ranking"]
    results = {
        "predict_seconds": predict_s, "baseline_seconds": baseline_s,
        "ratio_predict_over_baseline": predict_s / baseline_s,
        "predict_rms_deg": np.rad2deg(prediction.rms).tolist(),
        "baseline_rms_deg": np.rad2deg(baseline_rms).tolist(),
        "coverage": prediction.coverage.tolist(), "compare_seconds": compare_s,
        "compare_ranking": ranking, "machine": machine()}
    print(f"predict of a 10-s record, 400 draws: {predict_s:.2f} s (target <= {PREDICT_TARGET:g} s); "
          f"baseline by hand {baseline_s:.2f} s; ratio {predict_s / baseline_s:.2f}")
    print("  rms (deg) predict " + ", ".join(f"{v:.4f}" for v in results["predict_rms_deg"])
          + " | baseline " + ", ".join(f"{v:.4f}" for v in results["baseline_rms_deg"])
          + "; in the 94 % band " + ", ".join(f"{100 * c:.0f}%" for c in prediction.coverage))
    print(f"compare of three folders on two 10-s records: {compare_s:.1f} s "
          f"(target <= {COMPARE_TARGET:g} s); ranking {', '.join(ranking)}")
    ok = predict_s <= PREDICT_TARGET and compare_s <= COMPARE_TARGET
    print(f"{'PASS' if ok else 'FAIL'}  both within their targets")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
