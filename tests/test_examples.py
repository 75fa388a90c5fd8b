"""The examples and the notebook tutorials run, and find what they say they find.

Each script in ``examples/`` runs as a user would run it (as ``__main__``, small
settings, output into a temporary folder); each notebook in
``examples/notebooks/`` is executed with nbclient with its fast switch
(``BAYESPEND_NOTEBOOK_FAST=1``); every notebook must be stored without outputs.
The default-settings runs take minutes each and are marked ``slow``.

Every test here is marked ``example``: the numbers the examples print come
from library calls the other tests hold.
"""

import contextlib
import io
import json
import runpy
import sys
import warnings
from unittest import mock
from pathlib import Path

import numpy as np
import pytest

import bayespend as bp
from bayespend.sampling.sample import DEFAULT_TARGET_ESS

pytestmark = pytest.mark.example

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
NOTEBOOKS = sorted((EXAMPLES / "notebooks").glob("*.ipynb"))
FAST_SWITCH = "BAYESPEND_NOTEBOOK_FAST"
REFERENCE = bp.params_to_dict(bp.PAPER_PARAMS)
#: Entries of mu that the stand-in's plain-model fit gets to within 1 %: all
#: but the damping.  The planted Coulomb friction in joint 2 is absorbed by
#: the viscous damping, mostly c2 (several times its true value), less c1, c3.
STRUCTURAL = ["B1", "B2", "B3", "N12", "N13", "N23", "M1", "M2", "M3"]


def run_example(script, tmp_path, *args):
    """Run ``examples/<script> --out tmp_path/out ARGS``; its output folder and stdout.

    In this process, as ``python examples/<script> ...`` run in ``tmp_path``
    would run it (``runpy`` with ``__name__ == "__main__"``): a subprocess
    would add seconds of start-up to each.  The examples draw with
    matplotlib's ``Figure``, not pyplot, so nothing is left behind but the
    terms a diagnosis registers, which the caller's fixture removes.
    """
    out = tmp_path / "out"
    stdout, stderr = io.StringIO(), io.StringIO()
    argv = [str(EXAMPLES / script), "--out", str(out), *map(str, args)]
    with contextlib.chdir(tmp_path), contextlib.redirect_stdout(stdout), \
            contextlib.redirect_stderr(stderr), warnings.catch_warnings(), \
            mock.patch.object(sys, "argv", argv):
        try:
            runpy.run_path(argv[0], run_name="__main__")
        except SystemExit as exc:
            assert exc.code in (None, 0), \
                f"{script} exited {exc.code}:\n{stderr.getvalue()[-4000:]}"
    return out, stdout.getvalue()


def assert_files(folder, names):
    for name in names:
        path = folder / name
        assert path.is_file() and path.stat().st_size > 0, f"{path} missing or empty"


def check_fit_one_record(out, stdout, *, steps, tolerance):
    assert_files(out, ["fit.json", "chain.h5", "posterior.nc", "summary.json", "result.json",
                       "corner.png", "predictive.png", "residuals.png"])
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] and result["n_steps"] == steps
    params = result["parameters"]
    for name in STRUCTURAL:
        rel = params[name]["optimum"] / REFERENCE[name] - 1
        assert abs(rel) < tolerance, (name, rel)
    assert abs(params["c1"]["optimum"] / REFERENCE["c1"] - 1) < 0.05
    # The missing friction shows up as damping: c2 far above the value the record was made with.
    assert params["c2"]["optimum"] > 2 * REFERENCE["c2"] and params["c2"]["z"] > 10
    # The noise sd (0.1 deg) comes back.
    assert abs(np.rad2deg(result["sigma"]) - 0.1) < 0.02
    for name, row in params.items():
        assert row["laplace_sd"] > 0 and 0.5 < row["emcee_sd"] / row["laplace_sd"] < 2.0, name
    from bayespend.sampling.posterior import load

    idata = load(out / "posterior.nc")
    assert sorted(idata.posterior.data_vars) == sorted(params)
    assert "Laplace sd" in stdout and "noise floor" in stdout


def test_fit_one_record(tmp_path):
    out, stdout = run_example("fit_one_record.py", tmp_path, "--duration", 20, "--steps", 30)
    check_fit_one_record(out, stdout, steps=30, tolerance=0.01)


def test_fit_one_record_takes_a_path(tmp_path):
    # A record of the user's own, with no drive in its metadata: the flags give it.
    times = np.arange(501) * 0.01
    drive = bp.SquareWave(q=2.0, freq=0.5, phase=0.163)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.deg2rad(0.1), seed=4)
    record = bp.Record(times=record.times, angles=record.angles)  # no metadata
    bp.write_record(tmp_path / "mine.csv", record)
    out, _ = run_example("fit_one_record.py", tmp_path, tmp_path / "mine.csv",
                         "--freq", 0.5, "--steps", 10)
    result = json.loads((out / "result.json").read_text())
    assert result["drive"] == drive.to_dict()
    assert all(row["reference"] is None for row in result["parameters"].values())
    for name in STRUCTURAL:
        assert abs(result["parameters"][name]["optimum"] / REFERENCE[name] - 1) < 0.02, name


def test_joint_fit(tmp_path):
    out, stdout = run_example("joint_fit.py", tmp_path, "--duration", 20)
    assert_files(out, ["joint_fit.json", "single_fit.json", "comparison.json", "sd_comparison.png"])
    comparison = json.loads((out / "comparison.json").read_text())
    assert comparison["names"] == ["0.4Hz", "0.6Hz", "0.8Hz"] and comparison["single"] == "0.6Hz"
    rows = comparison["parameters"]
    for name in STRUCTURAL:
        assert abs(rows[name]["joint"] / REFERENCE[name] - 1) < 0.01, name
    ratios = np.array([rows[name]["ratio"] for name in bp.PARAM_NAMES])
    # Three records narrow every entry of mu, most by more than 1/sqrt(3) would suggest.
    assert np.all(ratios < 1.0), ratios
    assert np.median(ratios) < 0.8
    joint = bp.FitResult.load(out / "joint_fit.json")
    assert joint.names == [*bp.PARAM_NAMES, "sigma"]
    assert "equally informative" in stdout


def test_real_free_swing(tmp_path):
    out, stdout = run_example("real_free_swing.py", tmp_path, "--duration", 2, "--draws", 2000,
                              "--second-start", 10)
    assert_files(out, ["fit.json", "identifiability.json", "identifiability.md", "result.json",
                       "fit.png", "residuals.png"])
    result = json.loads((out / "result.json").read_text())
    assert result["fixed"] == {"M1": 1.0} and result["mu"]["M1"] == 1.0
    assert result["n_samples"] == 201  # 2 s at 100 Hz
    # The scale degeneracy, shown by simulation: mu and 3 mu give the same swing.
    assert result["scale_gap_deg"] < 1e-8
    # With M1 fixed the analysis finds no scale degeneracy.
    assert result["scale_degenerate"] is False
    # A rigid rig gives l1 twice; the fit (which does not impose it) nearly does.
    l1a, l1b = result["l1_from_N12_M2"], result["l1_from_N13_M3"]
    assert 0.05 < l1a < 0.5 and abs(l1a / l1b - 1) < 0.05
    # The plain model leaves far more than the encoder noise.
    excess = np.array(result["residual_rms"]) / np.array(result["noise_floor"])
    assert np.all(excess > 10)
    assert result["second_stretch"]["start"] == pytest.approx(10.0)
    ident = json.loads((out / "identifiability.json").read_text())
    assert set(ident["parameters"]) == {n for n in bp.PARAM_NAMES if n != "M1"} | {"sigma"}
    assert "free swing with mu and with 3 mu" in stdout


# -- notebooks ------------------------------------------------------------------------------------

def test_there_are_notebooks():
    names = [path.name for path in NOTEBOOKS]
    for expected in ("01_reference_identification.ipynb", "02_identifiability.ipynb",
                     "04_real_triple_pendulum.ipynb"):
        assert expected in names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_stored_without_outputs(path):
    notebook = json.loads(path.read_text())
    for k, cell in enumerate(notebook["cells"]):
        if cell["cell_type"] == "code":
            assert cell.get("outputs") == [], f"{path.name}: cell {k} has outputs"
            assert cell.get("execution_count") is None, f"{path.name}: cell {k} has an execution count"


def execute_notebook(path, monkeypatch, *, fast, timeout):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv(FAST_SWITCH, "1" if fast else "0")  # the kernel inherits the environment
    notebook = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(notebook, timeout=timeout, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError, with the cell and traceback, if a cell fails
    for k, cell in enumerate(notebook.cells):
        if cell.cell_type == "code":
            errors = [o for o in cell.outputs if o.output_type == "error"]
            assert not errors, f"{path.name}: cell {k}: {errors[0].ename}: {errors[0].evalue}"
    return notebook


# The first tutorial in the fast tier; the others there too would be 26 s of CI's
# ten minutes, and the slow tier runs all four, at their default settings as well.
@pytest.mark.parametrize("path", [NOTEBOOKS[0]] + [pytest.param(p, marks=pytest.mark.slow)
                                                   for p in NOTEBOOKS[1:]],
                         ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_fast(path, monkeypatch):
    before = sorted(p.name for p in path.parent.iterdir())
    execute_notebook(path, monkeypatch, fast=True, timeout=300)
    # Notebooks write their chains and files elsewhere, not next to themselves.
    assert sorted(p.name for p in path.parent.iterdir()) == before


# -- default settings (minutes each) ------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs_with_default_settings(path, monkeypatch):
    # A cell's time limit (nbclient): with default settings a cell runs for minutes.
    execute_notebook(path, monkeypatch, fast=False, timeout=3600)


@pytest.mark.slow
def test_fit_one_record_default_settings(tmp_path):
    out, stdout = run_example("fit_one_record.py", tmp_path)
    check_fit_one_record(out, stdout, steps=500, tolerance=0.005)
    summary = json.loads((out / "summary.json").read_text())
    # The walkers mixed: every bulk ESS (ArviZ's rank-normalised ESS, the 52
    # walkers as chains) reaches the target a sample run stops at, and the walkers
    # agree with each other (split R-hat); walkers that had not mixed fail both.
    # (It replaces "500 steps > 50 tau", tau the chain's own estimate, which is
    # unreliable for chains shorter than about 50 tau: it held by luck.)  R-hat's
    # limit is 1.05, not Vehtari et al.'s 1.01: noise alone puts it near
    # 1 + 1 / (2 n), n about 45 effective draws per half walker (1.007-1.010 seen).
    for name, row in summary.items():
        assert row["ess_bulk"] is not None and row["ess_bulk"] >= DEFAULT_TARGET_ESS, name
        assert row["r_hat"] is not None and row["r_hat"] < 1.05, name
    # Mixed walkers measure the posterior sd to 1 / sqrt(2 ESS), 2.2 % at most, so
    # the Laplace sd agrees within 10 % (4.5 of those; 2.2 % seen) unless the
    # curvature at the optimum is wrong.  The walkers start from the Laplace
    # covariance: this tells only once they have mixed, as checked above.
    for name, row in json.loads((out / "result.json").read_text())["parameters"].items():
        assert abs(row["emcee_sd"] / row["laplace_sd"] - 1) < 0.1, name


@pytest.mark.slow
def test_joint_fit_default_settings(tmp_path):
    out, _ = run_example("joint_fit.py", tmp_path, "--steps", 100)
    rows = json.loads((out / "comparison.json").read_text())["parameters"]
    for name in STRUCTURAL:
        assert abs(rows[name]["joint"] / REFERENCE[name] - 1) < 0.005, name
        assert 0.7 < rows[name]["sd_emcee"] / rows[name]["sd_joint"] < 1.4, name


def test_diagnose_record(tmp_path, no_new_torque_terms):
    out, stdout = run_example("diagnose_record.py", tmp_path, "--duration", 20)
    assert_files(out, ["diagnosis.json", "diagnosis.md", "causes.png"])
    named = json.loads((out / "diagnosis.json").read_text())["named_cause"]
    # The stand-in's planted friction (data/README.md).
    assert (named["effect"], named["where"]) == ("coulomb_friction", "joint 2")
    assert "Named cause: coulomb_friction at joint 2" in stdout


def test_reference_study(tmp_path):
    out, stdout = run_example("reference_study.py", tmp_path, "--quick")
    assert_files(out, ["response_0.4Hz.png", "response_0.6Hz.png", "response_0.8Hz.png",
                       "bifurcation.png", "lyapunov_convergence.png"])
    sweep = json.loads((out / "sweep.json").read_text())
    chaotic = [p["freq"] for p in sweep if p["lyapunov"] > 0 and not p["periodic"]]
    # The model's chaotic band is 0.650-0.680 Hz (tests/test_chaos.py); the
    # quick sweep steps 0.02 Hz and must land in it.
    assert chaotic and all(0.64 <= f <= 0.72 for f in chaotic), chaotic
    for freq in ("0.40", "0.60", "0.80"):
        assert f"{freq} Hz:   1 distinct" in stdout
