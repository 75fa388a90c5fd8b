"""Calibration at scale: seeded tasks on Dask, stored and resumed; SBC and power statistics.

The calibrations run here are tiny (2 s records, 40-step chains): they check
that seeds, not workers, decide the numbers and that an interrupted study
resumes, not that the posterior is calibrated -- that takes 100 datasets
(``benchmarks/bench_calibrate.py``, whose numbers the README quotes).
"""

import json
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest

from bayespend.app import cli
from bayespend.analysis.dask_tasks import TaskStore, map_tasks, task_seed
from bayespend.analysis.diagnosis_power import PowerResult, calibrate_diagnosis, magnitude_grid
from bayespend.analysis.sbc import SBCResult, calibrate_posterior

#: A calibration small enough for the fast tier: about 2 s a dataset on one core.
TINY = dict(duration=2.0, max_steps=40, target_ess=50.0, n_draws=9)


@pytest.fixture(scope="module")
def clusters():
    """A LocalCluster of 1 and one of 2 single-threaded worker processes."""
    distributed = pytest.importorskip("distributed")
    import logging

    made = [distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                     dashboard_address=None, silence_logs=logging.ERROR)
            for n in (1, 2)]
    yield {1: made[0], 2: made[1]}
    for cluster in made:
        cluster.close()


def _square(payload):
    return {"value": payload["x"] ** 2, "pid": os.getpid()}


def test_task_seeds_depend_on_the_base_and_the_key_only():
    assert task_seed(0, "sbc-1") == task_seed(0, "sbc-1")
    assert len({task_seed(0, "sbc-1"), task_seed(1, "sbc-1"), task_seed(0, "sbc-2")}) == 3
    with pytest.raises(ValueError, match="non-negative integer"):
        task_seed(-1, "a")


def test_map_tasks_runs_on_two_processes_and_stores_every_result(clusters, tmp_path):
    tasks = {f"t{i}": {"x": i} for i in range(8)}
    done = map_tasks(_square, tasks, scheduler=clusters[2], store=tmp_path, progress=False)
    assert [r["value"] for r in done.results.values()] == [i * i for i in range(8)]
    assert len({r["pid"] for r in done.results.values()}) == 2  # both workers took tasks
    assert sorted(done.ran) == sorted(tasks) and done.reused == []
    again = map_tasks(_square, tasks, scheduler=clusters[2], store=tmp_path, progress=False)
    assert again.ran == [] and sorted(again.reused) == sorted(tasks)
    assert again.results == done.results


def test_a_store_refuses_a_task_stored_with_other_inputs(tmp_path):
    store = TaskStore(tmp_path)
    store.save("a[1]/x", {"x": 1}, {"y": 2}, seconds=0.1)
    assert store.load("a[1]/x", {"x": 1}) == (True, {"y": 2})
    assert store.load("other", {"x": 1}) == (False, None)
    with pytest.raises(ValueError, match="other inputs"):
        store.load("a[1]/x", {"x": 3})
    # Keys that sanitise alike stay apart.
    assert store.path("a[1]") != store.path("a_1_")


def test_seeds_not_workers_decide_the_numbers(clusters):
    one = calibrate_posterior(n_datasets=3, seed=5, scheduler=clusters[1], progress=False, **TINY)
    two = calibrate_posterior(n_datasets=3, seed=5, scheduler=clusters[2], progress=False, **TINY)
    assert one.failures == [] and one.n_datasets == 3
    np.testing.assert_array_equal(one.ranks, two.ranks)
    np.testing.assert_array_equal(one.cdf, two.cdf)
    assert one.names[-1] == "sigma" and len(one.names) == 13


@pytest.mark.slow  # about 30 s unloaded: two cluster start-ups and six datasets
def test_an_interrupted_calibration_resumes_without_repeating_finished_tasks(tmp_path):
    out = tmp_path / "sbc"
    command = [sys.executable, "-m", "bayespend", "calibrate", "posterior", "--datasets", "6",
               "--duration", str(TINY["duration"]), "--max-steps", str(TINY["max_steps"]),
               "--draws", str(TINY["n_draws"]), "--ess", "50", "--workers", "1", "--seed", "3",
               "--quiet", "--out", str(out)]
    # Its own session, so that the kill takes the cluster's worker processes too.
    process = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
    tasks = out / "tasks"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and process.poll() is None:
            if tasks.is_dir() and len(list(tasks.glob("*.json"))) >= 2:
                break
            time.sleep(0.2)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()
    stored = {p.name: p.stat().st_mtime_ns for p in tasks.glob("*.json")}
    assert 2 <= len(stored) < 6, "the run was not interrupted midway"
    assert not (out / "sbc.json").exists()
    argv = command[3:]
    assert cli.main(argv) == 0
    after = {p.name: p.stat().st_mtime_ns for p in tasks.glob("*.json")}
    assert len(after) == 6
    assert {name: after[name] for name in stored} == stored  # finished tasks were not rerun
    settings = json.loads((out / "sbc.json").read_text())["settings"]
    assert settings["reused"] == len(stored) and settings["ran"] == 6 - len(stored)


def _uniform_sbc(n_datasets, seed=0, n_draws=99):
    rng = np.random.default_rng(seed)
    ranks = rng.integers(0, n_draws + 1, size=(n_datasets, 13))
    cdf = (ranks + rng.uniform(size=ranks.shape)) / (n_draws + 1)
    return SBCResult(names=[f"p{k}" for k in range(13)], ranks=ranks, cdf=cdf, n_draws=n_draws,
                     settings={})


def test_uniform_ranks_fill_the_band_and_cover_at_their_level(tmp_path):
    sbc = _uniform_sbc(2000)
    counts, edges = sbc.histograms(10)
    assert counts.sum(axis=1).tolist() == [2000] * 13 and edges[-1] == 100
    assert all(sbc.within_band(10).values())
    # 2000 datasets: a coverage is within 0.02 of its level at about 3 sd.
    for prob in (0.5, 0.9):
        assert all(abs(v - prob) < 0.025 for v in sbc.coverage(prob).values())
    assert min(v["p_value"] for v in sbc.chi2(10).values()) > 1e-4
    sbc.save(tmp_path / "sbc.json")
    back = SBCResult.load(tmp_path / "sbc.json")
    np.testing.assert_array_equal(back.ranks, sbc.ranks)
    assert back.summary() == sbc.summary()


def test_a_dataset_whose_fit_once_underflowed_a_log_normal_parameter_is_ranked():
    # One of the 3 in 100 SBC datasets of the narrow prior whose fit failed:
    # on its first 1-s stretch Levenberg-Marquardt ran log c2, which that
    # stretch does not pin, off until exp underflowed ("c2 = 0.0 is outside
    # its prior").  The search is now boxed at 40 prior sds (SEARCH_SDS).
    # The sampling settings are TINY's: they do not change the data drawn.
    from bayespend.analysis.calibration_records import DEFAULT_DRIVE
    from bayespend.analysis.sbc import narrow_priors, sbc_task
    from bayespend.sampling.sample import ShortChainWarning

    priors = narrow_priors()
    payload = {"priors": {name: prior.to_dict() for name, prior in priors.items()},
               "forcing": dict(DEFAULT_DRIVE), "duration": 10.0, "dt": 0.01,
               "target_ess": TINY["target_ess"], "max_steps": TINY["max_steps"],
               "n_draws": TINY["n_draws"], "seed": 18299860460059406454}
    with warnings.catch_warnings():
        # TINY's chain is short by design: the fit is what is tested here.
        warnings.simplefilter("ignore", ShortChainWarning)
        result = sbc_task(payload)
    assert "error" not in result, result["error"]
    assert set(result["rank"]) == set(priors) and 0 <= result["rank"]["c2"] <= TINY["n_draws"]


def test_a_dataset_whose_fit_once_ended_in_a_wrong_basin_fits_its_noise():
    # One of the 6 in 100 narrow-prior datasets whose fit, by the code of
    # commit 2e46fff, ended in a wrong basin with sigma 2.09 times the truth;
    # their chains could not leave it, and sigma's 90 % interval covered 81 %.
    # At the optimum the noise estimate is the truth's within its sampling
    # error (1/sqrt(2 x 3000 residuals) = 1.3 %; 5 % is 4 sd).
    from bayespend.analysis.calibration_records import DEFAULT_DRIVE
    from bayespend.analysis.sbc import SBC_TASK_VERSION, narrow_priors, sbc_task
    from bayespend.sampling.sample import ShortChainWarning

    priors = narrow_priors()
    payload = {"priors": {name: prior.to_dict() for name, prior in priors.items()},
               "forcing": dict(DEFAULT_DRIVE), "duration": 10.0, "dt": 0.01,
               "target_ess": TINY["target_ess"], "max_steps": TINY["max_steps"],
               "n_draws": TINY["n_draws"], "seed": 18120179633618958507,
               "version": SBC_TASK_VERSION}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        result = sbc_task(payload)
    assert "error" not in result, result["error"]
    assert result["fit_sigma_deg"] == pytest.approx(np.rad2deg(result["truth"]["sigma"]), rel=0.05)


def test_the_band_holds_whole_uniform_histograms_at_99_percent():
    # Bonferroni over the bins: at least 99 % of uniform histograms lie wholly
    # inside.  5200 histograms of 100 datasets: 0.985 is 3.5 sd below 0.99.
    inside = [v for s in range(400) for v in _uniform_sbc(100, seed=s).within_band(10).values()]
    assert np.mean(inside) > 0.985


def test_piled_up_ranks_leave_the_band():
    sbc = _uniform_sbc(100)
    sbc.ranks[:, 0] = np.where(np.arange(100) % 2 == 0, 0, 99)  # an overconfident posterior
    sbc.cdf[:, 0] = np.where(np.arange(100) % 2 == 0, 0.001, 0.999)
    assert not sbc.within_band()["p0"]
    assert sbc.coverage(0.9)["p0"] == 0.0
    assert sbc.chi2()["p0"]["p_value"] < 1e-6


def test_power_curves_read_the_minimal_detectable_effect_off_in_log_magnitude(tmp_path):
    cells = [{"duration": 20.0, "noise_deg": 0.1, "parameter": "torque_bias[2]", "magnitude": m,
              "n": 10, "named_right": k, "named_equivalent": 0, "named_wrong": 0, "detected": k,
              "errors": 0, "power": k / 10, "exact_power": k / 10, "detection_rate": k / 10,
              "wrong_name_rate": 0.0}
             for m, k in ((0.001, 0), (0.002, 6), (0.004, 10))]
    power = PowerResult(cells=cells, clean=[], settings={})
    (curve,) = power.curves()
    # 0.8 lies 1/2 of the way from 0.6 to 1.0: the geometric midpoint of 0.002 and 0.004.
    assert curve["mde"] == pytest.approx(0.002 * np.sqrt(2))
    power.save(tmp_path / "power.json")
    assert PowerResult.load(tmp_path / "power.json").curves() == power.curves()
    assert "| torque_bias[2] | 0.00283 |" in power.mde_table()


def test_a_cause_the_record_cannot_tell_from_the_hidden_one_is_not_a_wrong_name():
    cell = (20.0, 0.1, "forcing_delay", 0.002)
    results = {"a": {"detected": True, "named": "forcing_delay",
                     "not_told_apart": ["forcing_phase"]},
               "b": {"detected": True, "named": "forcing_phase", "not_told_apart": ["forcing_delay"]},
               "c": {"detected": True, "named": "forcing_lag", "not_told_apart": []},
               "d": {"detected": False, "named": None, "not_told_apart": []},
               "e": {"error": "RuntimeError: no fit"},
               "f": {"detected": True, "named": "torque_bias[1]", "not_told_apart": []},
               # forcing_delay is no candidate on one drive frequency: its stand-in is named.
               "g": {"detected": True, "named": "forcing_phase", "not_told_apart": []}}
    cells_of = {k: cell for k in "abcdeg"} | {"f": (20.0, 0.1, None, 0.0)}
    power = PowerResult.from_results(results, cells_of, settings={})
    (tally,), (clean,) = power.cells, power.clean
    assert (tally["named_right"], tally["named_equivalent"], tally["named_wrong"]) == (1, 2, 1)
    assert tally["n"] == 5 and tally["errors"] == 1
    assert tally["power"] == 0.6 and tally["exact_power"] == 0.2 and tally["wrong_name_rate"] == 0.2
    assert clean["wrong_names"] == 1 and clean["false_alarms"] == 1


def test_a_curve_that_starts_above_the_power_level_is_an_upper_bound():
    cells = [{"duration": 20.0, "noise_deg": 0.1, "parameter": "forcing_lag", "magnitude": m,
              "n": 4, "named_right": 4, "named_equivalent": 0, "named_wrong": 0, "detected": 4,
              "errors": 0, "power": 1.0, "exact_power": 1.0, "detection_rate": 1.0,
              "wrong_name_rate": 0.0} for m in (0.001, 0.01)]
    assert "| forcing_lag | ≤ 0.001 |" in PowerResult(cells=cells, clean=[], settings={}).mde_table()


def test_magnitude_grids():
    assert magnitude_grid("coulomb_friction[2]") == pytest.approx(np.geomspace(0.0035, 0.028, 4),
                                                                  rel=1e-3)
    # Five times the samples at twice the noise: the signal-to-noise of a given
    # magnitude falls by 2 / sqrt(5).
    assert magnitude_grid("coulomb_friction[2]", duration=100.0, noise_deg=0.2) == pytest.approx(
        np.geomspace(0.0035, 0.028, 4) * 2 / np.sqrt(5), rel=1e-3)
    assert magnitude_grid("joint_stiffness[1]")[0] == 0.2  # its own grid: gravity absorbs it
    # A grid the user gives is theirs: not scaled.
    assert magnitude_grid("torque_bias[2]", {"torque_bias": [0.001]}, duration=100.0) == [0.001]
    assert magnitude_grid("joint_stiffness[1]", {"joint_stiffness": [0.1, 0.2]}) == [0.1, 0.2]
    with pytest.raises(ValueError, match="positive"):
        magnitude_grid("torque_bias[1]", {"torque_bias": [-1.0]})


@pytest.mark.slow  # two diagnoses, each compiling the kernels in its worker
def test_a_diagnosis_study_on_clean_records(clusters, tmp_path):
    power = calibrate_diagnosis(effects=["torque_bias"], placements=[], durations=[5.0],
                                n_datasets=1, n_clean=2, candidates=["torque_bias"],
                                scheduler=clusters[2], out=tmp_path, progress=False)
    (clean,) = power.clean
    assert clean["n"] == 2 and clean["errors"] == 0 and power.cells == []
    assert clean["false_alarm_rate"] in (0.0, 0.5, 1.0)


def test_calibrate_refuses_bad_magnitudes_on_one_line(tmp_path, capsys):
    code = cli.main(["calibrate", "diagnosis", "--magnitudes", "torque_bias=1:2",
                     "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "expected NAME=LOW:HIGH:COUNT" in err and len(err.splitlines()) == 1


def test_the_figures(tmp_path):
    from bayespend.report.calibration_plots import plot_power_curves, plot_rank_histograms

    fig = plot_rank_histograms(_uniform_sbc(100))
    assert len(fig.axes) == 13
    assert plot_rank_histograms(_uniform_sbc(100, seed=1), fig=fig) is fig
    cells = [{"duration": 20.0, "noise_deg": 0.1, "parameter": p, "magnitude": m, "n": 4,
              "named_right": k, "named_equivalent": 0, "named_wrong": 0, "detected": k,
              "errors": 0, "power": k / 4, "exact_power": k / 4, "detection_rate": k / 4,
              "wrong_name_rate": 0.0}
             for p in ("torque_bias[1]", "forcing_lag") for m, k in ((0.001, 1), (0.01, 4))]
    fig = plot_power_curves(PowerResult(cells=cells, clean=[], settings={}))
    assert len(fig.axes) == 2
    fig.savefig(tmp_path / "power.png")
    longer = [{**c, "duration": 100.0} for c in cells]
    fig = plot_power_curves(PowerResult(cells=cells + longer, clean=[], settings={}),
                            across_conditions=True)
    # Per effect, one power curve per record length.
    assert len(fig.axes) == 2
    assert [sum(line.get_marker() == "o" for line in ax.lines) for ax in fig.axes] == [2, 2]
    assert [t.get_text().split(" (")[0] for t in fig.axes[0].get_legend().get_texts()] == [
        "20 s, 0.1 deg", "100 s, 0.1 deg"]


def test_sweep_runs_its_frequencies_on_a_scheduler(clusters, tmp_path):
    flags = ["sweep", "--freq-min", "0.4", "--freq-max", "0.5", "--n", "2", "--t-transient",
             "5", "--periods", "3", "--quiet"]
    assert cli.main(flags + ["--out", str(tmp_path / "here")]) == 0
    assert cli.main(flags + ["--out", str(tmp_path / "there"),
                             "--scheduler", clusters[2].scheduler_address]) == 0
    here, there = (json.loads((tmp_path / d / "sweep.json").read_text()) for d in ("here", "there"))
    assert here == there
