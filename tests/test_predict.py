"""``bayespend predict``: a run's model on records it was not fitted on.

A fit of one synthetic record of the rig predicts fresh records of it
(another noise seed, another drive frequency) down to their noise; a
sampled run's band holds about as much of them as it says; bad input is
refused in one line before anything is written.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference.prediction import predict
from bayespend.inference.saved_model import load_model
from cli_runner import run_bayespend as cli
from reference import reference_drive

# What the commands write and refuse; their numbers are predict's and fit's, held to a
# rounding-free standard elsewhere (tests/test_saved_model.py).
pytestmark = pytest.mark.files

NOISE_DEG = 0.2
TIMES = np.arange(401) * 0.01


def rig_record(path, freq, seed, *, forcing=None, mu=bp.PAPER_PARAMS):
    """4 s at 100 Hz of the rig, its forcing line written (as synthetic_record writes it)."""
    forcing = reference_drive(freq) if forcing is None else forcing
    record = bp.synthetic_record(mu, forcing, TIMES, noise_sd=np.deg2rad(NOISE_DEG), seed=seed)
    bp.write_record(path, record)
    return path


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A fit run on one record at 0.6 Hz, and a sample run (short chain) of the same record."""
    folder = tmp_path_factory.mktemp("predict")
    rig_record(folder / "train.csv", 0.6, seed=0)
    done = cli("fit", "train.csv", "--out", "fit", "--quiet", cwd=folder)
    assert done.returncode == 0, done.stderr
    done = cli("sample", "train.csv", "--out", "sample", "--walkers", "28", "--steps", "300",
               "--seed", "1", "--quiet", cwd=folder)
    assert done.returncode in (0, 6), done.stderr  # 6: short of its ESS target, a band all the same
    return folder


def test_a_fit_predicts_fresh_records_of_the_rig_down_to_their_noise(fitted):
    # Another seed, and another drive frequency: what the model must carry over is mu.
    for k, freq in enumerate((0.6, 0.8, 0.45)):
        rig_record(fitted / f"new{k}.csv", freq, seed=10 + k)
    done = cli("predict", "fit", "new0.csv", "new1.csv", "new2.csv", "--out", "pred",
               "--initial-state", "estimate", cwd=fitted)
    assert done.returncode == 0, done.stderr
    out = json.loads((fitted / "pred" / "prediction.json").read_text())
    assert [r["name"] for r in out["records"]] == ["new0", "new1", "new2"]
    for r in out["records"]:
        # The fit's error on 4 s adds to the noise; 1.5x the noise sd would be a model
        # that does not carry over (a wrong mu of the same F on the training record).
        assert all(0.8 * NOISE_DEG < x < 1.5 * NOISE_DEG for x in r["rms_deg"]), r
        assert r["fitted_on"] is False and r["coverage"] is None  # a fit: no posterior band
    assert out["model"]["source"] == "fit"
    names = {p.name for p in (fitted / "pred").iterdir()}
    assert {"prediction.json", "report.html", "run.json", "prediction_new1.png"} <= names


def test_the_run_a_model_came_from_is_told_from_a_wrong_model_by_prediction(fitted):
    # A rig of another mu (c1 doubled, B2 up 20 %) is predicted worse than the noise:
    # prediction tells models apart, it does not always pass.
    other = np.array(bp.PAPER_PARAMS, dtype=float)
    other[1] *= 1.2
    other[9] *= 2.0
    path = rig_record(fitted / "other_rig.csv", 0.6, seed=20, mu=other)
    p = predict(load_model(fitted / "fit"), bp.read_record(path), initial_state="estimate")
    assert np.rad2deg(p.rms).max() > 3 * NOISE_DEG


def test_a_sampled_runs_band_holds_new_measurements_as_it_says(fitted):
    path = rig_record(fitted / "fresh.csv", 0.8, seed=30)
    p = predict(load_model(fitted / "sample"), bp.read_record(path), initial_state="estimate",
                seed=0)
    assert p.n_draws >= 300 and p.band.shape == (2, TIMES.size, 3)
    # 94 % nominal, from 300+ draws of a short chain: a band without the noise would
    # hold well under half, one of a wrong model near none.
    assert np.all((p.coverage > 0.85) & (p.coverage <= 1.0)), p.coverage
    assert np.allclose(np.rad2deg(p.rms), NOISE_DEG, rtol=0.5)


def test_the_record_a_model_was_fitted_on_is_marked(fitted):
    done = cli("predict", "fit", "train.csv", "--out", "again", cwd=fitted)
    assert done.returncode == 0, done.stderr
    out = json.loads((fitted / "again" / "prediction.json").read_text())
    assert out["records"][0]["fitted_on"] is True
    assert "fitted on" in (fitted / "again" / "report.html").read_text()


@pytest.mark.parametrize("case, words", [
    ("not_a_run", "holds no model"),
    ("two_links", "a record of 2 links; the model"),
    ("sine", "driven by a sine on joint 1; the model was fitted on square on joint 1"),
    ("silent", "says no forcing"),
])
def test_bad_input_is_refused_in_one_line_and_nothing_is_written(fitted, case, words):
    run, record = "fit", "rec.csv"
    if case == "not_a_run":
        (fitted / "empty").mkdir(exist_ok=True)
        run = "empty"
        rig_record(fitted / record, 0.6, seed=40)
    elif case == "two_links":
        # B1 B2 N12 M1 M2 c1 c2 of a double pendulum
        two = bp.synthetic_record([0.5, 0.3, 0.2, 10.0, 5.0, 0.1, 0.01],
                                  bp.SquareWave(0.5, 0.6, 0.0), TIMES, seed=1)
        bp.write_record(fitted / record, two)
    elif case == "sine":
        rig_record(fitted / record, 0.6, seed=41, forcing=bp.SineWave(2.0, 0.6, 0.163))
    else:
        rig_record(fitted / record, 0.6, seed=42)
        text = (fitted / record).read_text().splitlines()
        (fitted / record).write_text("\n".join(l for l in text if "forcing" not in l) + "\n")
    done = cli("predict", run, record, "--out", f"refused_{case}", cwd=fitted)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert words in lines[0], lines[0]
    assert not (fitted / f"refused_{case}").exists()


def test_compare_ranks_the_rigs_own_model_above_a_wrong_one_and_says_why(fitted):
    # The wrong model: the same record fitted with c1 held at twice the rig's value.
    wrong_c1 = 2 * bp.PAPER_PARAMS[9]
    done = cli("fit", "train.csv", "--out", "wrong", "--fix", f"c1={wrong_c1}", "--quiet",
               cwd=fitted)
    assert done.returncode == 4, done.stderr  # a poor fit (and bounds), as it should be
    for k, freq in enumerate((0.5, 0.7)):
        rig_record(fitted / f"cmp{k}.csv", freq, seed=50 + k)
    done = cli("compare", "wrong", "fit", "sample", "--records", "cmp0.csv", "cmp1.csv",
               "train.csv", "--out", "cmp", cwd=fitted)
    assert done.returncode == 0, done.stderr
    out = json.loads((fitted / "cmp" / "comparison.json").read_text())
    by_label = {m["label"]: m for m in out["models"]}
    # Not every model has draws: ranked by held-out rms (the records none was fitted on).
    assert out["ranking"][-1] == "wrong"
    assert by_label["wrong"]["heldout_rms_deg"] > 2 * by_label["fit"]["heldout_rms_deg"]
    assert by_label["wrong"]["bic"] > by_label["fit"]["bic"]
    assert by_label["sample"]["loo"]["elpd_loo"] is not None and by_label["fit"]["loo"] is None
    assert [r["fitted_on"] for r in by_label["fit"]["records"]] == [False, False, True]
    assert "c1" not in out["shared"] and "B1" in out["shared"]  # c1 is held in one model
    assert (fitted / "cmp" / "comparison.png").is_file()


def test_compare_refuses_one_folder_and_a_folder_without_a_model(fitted):
    for args, words in ((["fit"], "at least two run folders"),
                        (["fit", "empty_run"], "holds no model")):
        (fitted / "empty_run").mkdir(exist_ok=True)
        done = cli("compare", *args, "--out", "cmp_refused", cwd=fitted)
        assert done.returncode == 2 and words in done.stderr, done.stderr
        assert len(done.stderr.strip().splitlines()) == 1
        assert not (fitted / "cmp_refused").exists()


def test_free_takes_the_named_terms_of_a_diagnosis_folder(fitted, tmp_path):
    from bayespend.app.cli_flags import parse_free
    from bayespend.app.exit_codes import CLIError
    from bayespend.inference.saved_model import SavedModel

    record = bp.read_record(fitted / "train.csv")
    lp = bp.LogPosterior([bp.Experiment(record, bp.forcing_from_record(record), name="r")],
                         free_extensions=["coulomb_friction[2]", "forcing_lag"])
    theta = lp.to_theta()
    result = bp.FitResult(mu=lp.mu(theta), values=lp.to_natural(theta), theta=theta, F=1.0,
                          sigma=np.ones(3), covariance=np.eye(lp.n_dim), names=list(lp.names),
                          log_scale=lp.log_scale, n_evaluations=1, converged=True, message="")
    SavedModel.from_posterior(lp, result, source="diagnose").save(tmp_path)
    assert parse_free(str(tmp_path)) == ("coulomb_friction[2]", "forcing_lag")
    assert parse_free("coulomb_friction[2],forcing_lag") == ("coulomb_friction[2]", "forcing_lag")
    with pytest.raises(CLIError, match="frees no extension"):
        parse_free(str(fitted / "fit"))


def test_sample_model_samples_a_saved_model_on_new_records_from_its_optimum(fitted):
    rig_record(fitted / "later.csv", 0.8, seed=60)
    done = cli("sample", "later.csv", "--model", "fit", "--walkers", "28", "--steps", "20",
               "--seed", "2", "--quiet", "--out", "resampled", cwd=fitted)
    assert done.returncode in (0, 6), done.stderr
    settings = json.loads((fitted / "resampled" / "run.json").read_text())["settings"]
    model = load_model(fitted / "fit")
    assert settings["start"] == {n: model.values[n] for n in bp.param_names(3)}
    assert settings["noise"] == model.noise and settings["free"] == []
    again = load_model(fitted / "resampled")
    assert again.source == "sample" and again.names == model.names
    done = cli("sample", "later.csv", "--model", "fit", "--free", "forcing_lag", "--out", "no",
               cwd=fitted)
    assert done.returncode == 2 and "gives the model: drop --free" in done.stderr, done.stderr
    assert not (fitted / "no").exists()


def test_the_prediction_and_comparison_pages_are_readable_and_self_contained(fitted):
    from test_report_page import assert_readable, assert_self_contained, parse_page

    rig_record(fitted / "page.csv", 0.7, seed=70)
    for argv in (["predict", "sample", "page.csv", "--out", "page_pred"],
                 ["compare", "fit", "sample", "--out", "page_cmp"]):  # the fitted-on records
        done = cli(*argv, cwd=fitted)
        assert done.returncode == 0, done.stderr
        page = parse_page(fitted / argv[argv.index("--out") + 1] / "report.html")
        assert_readable(page)
        assert_self_contained(page)
