"""The checked start (bayespend.inference.start_search): simulated, refined where it fails (issue 22)."""

import dataclasses
import json

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.app.posterior_settings import PosteriorSettings, posterior_from_settings
from bayespend.inference.fit import fit
from bayespend.inference.start import start_from_data
from bayespend.inference.start_search import search_start

NOISE = np.deg2rad(0.2)
DT = 0.01


def _record(duration, freq=0.6, seed=1):
    times = np.arange(round(duration / DT) + 1) * DT
    return bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(freq), times, noise_sd=NOISE,
                               seed=seed)


@pytest.fixture(scope="module")
def readme_record(tmp_path_factory):
    """The README's example: 100 s of the reference rig at 0.6 Hz, 0.2 deg, seed 1."""
    path = tmp_path_factory.mktemp("readme") / "run.csv"
    bp.write_record(path, _record(100.0))
    return path


@pytest.fixture(scope="module")
def truth_optimum():
    """F of a fit of 20 s at 0.6 Hz started at the truth: the optimum every start must reach."""
    record = _record(20.0, seed=3)
    lp = bp.LogPosterior(bp.Experiment(record, reference_drive(0.6)), start=bp.PAPER_PARAMS)
    return record, fit(lp)


def test_the_readmes_record_with_no_start_reaches_its_noise(readme_record):
    # Before the check, the equation-error start put every entry of links 2
    # and 3 at 0.02 of the truth, the priors about it excluded the truth, and
    # the fit ended 72 noise floors above the record, said "converged to a
    # poor fit".  5 %: sigma-hat of 30 000 residuals at the right optimum
    # has a sampling error of 0.4 %.
    settings = PosteriorSettings(data=(str(readme_record),), forcing="square", q=2.0,
                                 freq=(0.6,), phase=0.163)
    lp = posterior_from_settings(settings)
    search = lp.start_estimate.search
    assert search["chosen"] != "equation error"
    raw, = [c for c in search["candidates"] if c["name"] == "equation error"]
    assert raw["record_excess"] > 5  # the regression's start alone does not track the record
    result = fit(lp)
    assert abs(np.degrees(result.sigma[0]) / 0.2 - 1) < 0.05
    truth = np.asarray(bp.PAPER_PARAMS)
    inertial = slice(0, 9)  # B, N, M: the entries the record pins to well under 1 %
    assert np.all(np.abs(result.mu[inertial] / truth[inertial] - 1) < 0.01)
    # And the prior about the start holds the optimum, off its bounds.
    for name in lp.mu_names:
        low, high = lp.priors[name].bounds()
        assert low * 1.5 < result.values[name] < high / 1.5, name
    # The page of the fit says how its start was found, the chosen one marked.
    from bayespend.report.html import Table
    from bayespend.report.run_sections import fit_section

    table, = [b for b in fit_section(lp, result).blocks
              if isinstance(b, Table) and b.caption.startswith("How the start")]
    assert [row[0] for row in table.rows if row[-1] == "yes"] == [search["chosen"]]


def _off_by(entry, factor, record):
    """The regression's estimate with one entry of mu moved by ``factor``."""
    estimate = start_from_data(record, reference_drive(0.6))
    mu = np.array(bp.PAPER_PARAMS, dtype=float)
    mu[entry] *= factor
    return dataclasses.replace(estimate, mu=mu)


def _reaches(search, optimum):
    """Whether the search's choice is the truth-start optimum (F within 1e-3, relative)."""
    chosen, = [c for c in search.candidates if c["name"] == search.chosen]
    return chosen["record_F"] <= optimum.F * (1 + 1e-3)


#: (entry, factor) pairs drawn once with seed 22: a few for the fast tier.
FAST_CASES = [(10, 0.01), (4, 10.0), (7, 100.0)]


@pytest.mark.parametrize("entry, factor", FAST_CASES)
def test_a_start_far_off_in_one_entry_reaches_the_optimum_of_the_truth(entry, factor,
                                                                        truth_optimum):
    record, optimum = truth_optimum
    search = search_start(bp.Experiment(record, reference_drive(0.6)),
                          estimate=_off_by(entry, factor, record))
    assert _reaches(search, optimum), (bp.PARAM_NAMES[entry], factor, search.to_dict())


#: Cases of the 48 that the search misses today (2026-12-24): B3 off by 10.
#: There its windowed fit stays 23 floors above windows of 0.25 s with
#: several entries off together (c3 22x, N23 3x), a local minimum that no
#: one-entry move of the scan (SCAN_FACTORS) leaves.  Before the scan, 5
#: missed (B3 off by 0.01, 0.1 and 10, M3 off by 10 and 100); the issue's
#: target is none.  The floor keeps what works.
KNOWN_MISSES = 1


@pytest.mark.slow
def test_every_entry_off_by_10_or_100_either_way_reaches_the_optimum(truth_optimum):
    # The "a start 10x or 100x off in any parameter": the 48 cases
    # (12 entries, four factors), counted.
    record, optimum = truth_optimum
    missed = []
    for entry in range(12):
        for factor in (0.01, 0.1, 10.0, 100.0):
            search = search_start(bp.Experiment(record, reference_drive(0.6)),
                                  estimate=_off_by(entry, factor, record))
            if not _reaches(search, optimum):
                missed.append((bp.PARAM_NAMES[entry], factor))
    assert len(missed) <= KNOWN_MISSES, missed


def test_the_search_is_reported_and_serialised(truth_optimum):
    record, _ = truth_optimum
    search = search_start(bp.Experiment(record, reference_drive(0.6)))
    names = [c["name"] for c in search.candidates]
    assert names == ["equation error", "windowed fit", "whole-record fit"]
    assert search.chosen in names and search.window == 1.0 and search.spread >= 1
    line = search.estimate.search_summary()
    assert line.startswith(f"start: {search.chosen}") and "1-s windows" in line
    back = json.loads(json.dumps(search.estimate.to_dict()))
    assert back["search"]["candidates"][0]["name"] == "equation error"
    # The estimate given to a posterior is the chosen candidate's mu.
    lp = bp.LogPosterior(bp.Experiment(record, reference_drive(0.6)), start=search.estimate)
    assert lp.start_estimate is search.estimate
    chosen, = [c for c in search.candidates if c["name"] == search.chosen]
    assert np.allclose([lp.defaults[p] for p in lp.mu_names],
                       [chosen["mu"][p] for p in lp.mu_names], rtol=1e-12)


def test_a_record_too_short_for_windows_keeps_the_regressions_start(truth_optimum):
    long_record, _ = truth_optimum
    estimate = start_from_data(long_record, reference_drive(0.6))
    times = np.arange(60) * 0.01  # 0.6 s: 15 samples a window, fewer than the 20 it needs
    record = bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.6), times, noise_sd=NOISE,
                                 seed=2)
    search = search_start(bp.Experiment(record, reference_drive(0.6)), estimate=estimate)
    assert search.window is None and search.candidates == []
    assert np.array_equal(search.mu, estimate.mu)
    assert "too short" in search.estimate.search_summary()


def test_a_user_prior_bounds_the_search(truth_optimum):
    from bayespend.model.priors import LogUniform

    record, _ = truth_optimum
    narrow = LogUniform(0.2, 0.25)  # B1 is 0.27: the search may not leave the user's bounds
    search = search_start(bp.Experiment(record, reference_drive(0.6)), priors={"B1": narrow})
    for c in search.candidates[1:]:
        assert 0.2 <= c["mu"]["B1"] <= 0.25, c


@pytest.mark.slow
def test_the_readmes_sample_with_no_start_reaches_its_ess_and_holds_the_truth(readme_record,
                                                                              tmp_path):
    # The README's `bayespend sample run.csv ... --seed 1`, defaults, no start.
    # Before the checked start its walkers climbed from a wrong basin for
    # 7 700 steps (tau 420-590).  The bar: ESS 1000, the truth inside
    # the 94 % HDI for at least 11 of the 12 entries of mu (on this seed, as
    # the README runs it; one interval in twelve may miss by chance).
    from cli_runner import run_bayespend

    done = run_bayespend("sample", readme_record, "--forcing", "square", "--q", 2, "--freq",
                         0.6, "--phase", 0.163, "--seed", 1, "--quiet", "--out", "post",
                         cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    summary = json.loads((tmp_path / "post" / "summary.json").read_text())
    assert all(summary[name]["ess_bulk"] >= 1000 for name in bp.PARAM_NAMES)
    inside = [summary[name]["hdi_3%"] <= truth <= summary[name]["hdi_97%"]
              for name, truth in zip(bp.PARAM_NAMES, bp.PAPER_PARAMS)]
    assert sum(inside) >= 11, dict(zip(bp.PARAM_NAMES, inside))


def test_a_given_start_that_follows_the_records_is_kept_and_one_that_is_no_pendulum_is_searched_from(
        truth_optimum, tmp_path):
    # Issue 22: a --start 10x too small in B1 is no pendulum (B1 B2 < N12^2):
    # the fit from it failed at once, with advice about --window.  Now it is
    # searched from, as a start from the data is; a start that follows the
    # records is the fit's start as given.
    record, optimum = truth_optimum
    path = tmp_path / "record.csv"
    bp.write_record(path, record)
    good = PosteriorSettings(data=(str(path),), start=bp.params_to_dict(bp.PAPER_PARAMS * 1.01))
    lp = posterior_from_settings(good)
    assert lp.start_estimate is None
    assert good.fit_start(lp) == pytest.approx(bp.params_to_dict(bp.PAPER_PARAMS * 1.01))
    mu = np.array(bp.PAPER_PARAMS, dtype=float)
    mu[0] *= 0.1
    assert not bp.mass_matrix_definite(mu[None, :])[0]
    bad = PosteriorSettings(data=(str(path),), start=bp.params_to_dict(mu))
    notes = []
    lp = posterior_from_settings(bad, note=notes.append)
    assert lp.start_estimate.search["candidates"][0]["name"].startswith("given start")
    assert bad.fit_start(lp) is None  # the fit starts from the search's choice
    assert notes and notes[0].startswith("--start does not follow the records")
    assert fit(lp).F <= optimum.F * (1 + 1e-3)


@pytest.mark.slow
def test_every_given_start_off_by_10_or_100_in_one_entry_ends_at_the_truths_optimum(
        truth_optimum, tmp_path):
    # The "a start 10x or 100x off in any parameter", given as --start:
    # checked, searched from where it fails, fitted, default bounds widened,
    # as the command does.  On this record B3 off by 10 misses, the search's
    # own known miss (KNOWN_MISSES); on the record of
    # benchmarks/bench_wrong_start.py (seed 1) all 48 reach it (2026-12-24).
    from bayespend.inference.prior_bounds import widen_default_bounds

    record, optimum = truth_optimum
    path = tmp_path / "record.csv"
    bp.write_record(path, record)
    missed = []
    for entry in range(12):
        for factor in (0.01, 0.1, 10.0, 100.0):
            mu = np.array(bp.PAPER_PARAMS, dtype=float)
            mu[entry] *= factor
            settings = PosteriorSettings(data=(str(path),), start=bp.params_to_dict(mu))
            lp = posterior_from_settings(settings)
            widening = widen_default_bounds(lp, fit(lp, settings.fit_start(lp)))
            if not widening.result.F <= optimum.F * (1 + 1e-3):
                missed.append((bp.PARAM_NAMES[entry], factor))
    assert len(missed) <= KNOWN_MISSES, missed
