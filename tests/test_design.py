"""Experiment design: the expected posterior sd after one more run (bayespend.analysis.design).

The criterion is the current precision plus the candidate's Fisher
information.  It is held here to what it must equal: the joint Laplace
covariance of the run's records with the planned one (start states
marginalised by the full matrix, not by the design's Schur complement), and
1/sqrt(2) of the current sd for a repeat of the run's own experiment.  The
realised sd of simulated joint fits, over generated base runs, is the slow
test at the end (and benchmarks/bench_design.py).
"""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.analysis.candidate_runs import Candidate, parse_space
from bayespend.analysis.design import CHAOTIC_GROWTH, Design, design, planned_record, score_candidate
from bayespend.inference.laplace import laplace_covariance
from cli_runner import run_bayespend as cli

#: A double pendulum of the reference rig's first two links (realisable).
DOUBLE = np.array(bp.PAPER_PARAMS)[[0, 1, 3, 6, 7, 9, 10]]
NOISE = np.deg2rad(0.1)


def fitted_run(mu, forcing, *, duration, rate, y0=None, seed=1):
    """A fit of one synthetic record from the truth: its model and its experiment."""
    times = np.arange(int(round(duration * rate)) + 1) / rate
    record = bp.synthetic_record(mu, forcing, times, y0=y0, noise_sd=NOISE, seed=seed)
    experiment = bp.Experiment(record, forcing, name="base")
    lp = bp.LogPosterior([experiment], start=mu)
    result = bp.fit(lp, start=mu)
    return bp.SavedModel.from_posterior(lp, result), experiment


@pytest.fixture(scope="module")
def driven():
    """30 s of the double pendulum under a 0.5 Hz square drive, at 50 Hz (a second to fit)."""
    return fitted_run(DOUBLE, bp.SquareWave(1.0, 0.5), duration=30.0, rate=50.0)


# -- the candidate space ---------------------------------------------------------------

def test_a_space_is_values_ranges_and_counted_ranges():
    axes = parse_space("freq=0.2:1.2, q=0.5:3:6,phase=0")
    assert list(axes) == ["freq", "q", "phase"]
    assert axes["freq"].size == 10 and axes["freq"][[0, -1]].tolist() == [0.2, 1.2]
    assert np.allclose(axes["q"], np.linspace(0.5, 3, 6))
    assert axes["phase"].tolist() == [0.0]
    assert parse_space("freq=0.2:1.2", points=4)["freq"].size == 4
    # Three ranges: about 100 candidates in all, not 1000.
    assert [a.size for a in parse_space("freq=0.2:1,q=1:2,phase=0:6").values()] == [5, 5, 5]


@pytest.mark.parametrize("text, words", [
    ("", "empty"), ("freq", "not name=value"), ("freq=a:b", "not numbers"),
    ("freq=1:0.5", "ends below"), ("freq=0.2:1:2.5", "whole number"),
    ("freq=0.2:1,freq=2", "given twice"), ("freq=1:2:3:4", "low:high:k"),
    ("freq=nan", "low:high:k")])
def test_a_space_that_is_not_one_is_refused_saying_why(text, words):
    with pytest.raises(ValueError, match=words):
        parse_space(text)


def test_a_candidate_that_cannot_be_run_is_refused():
    with pytest.raises(ValueError, match="positive"):
        Candidate(bp.SquareWave(1.0, 0.5), -1.0, 100.0)
    with pytest.raises(ValueError, match="fewer than 10 samples"):
        Candidate(bp.SquareWave(1.0, 0.5), 0.05, 100.0)
    with pytest.raises(TypeError, match="Forcing"):
        Candidate({"type": "square"}, 10.0, 100.0)


# -- the criterion ---------------------------------------------------------------------

def test_repeating_the_run_is_expected_to_shrink_every_sd_by_root_two(driven):
    # The same experiment once more doubles the data's information; the priors'
    # curvature (factor-10 widths) is below 1e-4 of it, so the ratio is 1/sqrt(2)
    # to 1e-3.  A noise sd counted once too often, or a start state left in,
    # moves it by far more.
    model, _ = driven
    names = list(model.structural_names)
    result = design(model, targets=names, space="freq=0.5,q=1")
    assert result.repeat is not None
    ratios = np.array([result.repeat.expected_sd[n] / result.current_sd[n] for n in names])
    assert np.allclose(ratios, 1 / np.sqrt(2), atol=1e-3), dict(zip(names, ratios))


@pytest.mark.parametrize("candidate", [
    Candidate(bp.SquareWave(1.6, 0.3), 20.0, 50.0),
    Candidate(bp.SineWave(0.8, 0.9, 0.5), 15.0, 40.0),
    # A free swing: its start is estimated, a nuisance the design removes by a
    # Schur complement and the joint Laplace matrix by its full inverse.
    Candidate(bp.NoForcing(), 15.0, 50.0, tuple(np.deg2rad([25.0, -10.0, 0.0, 0.0]))),
], ids=["square", "sine", "free swing"])
def test_the_expected_sd_is_that_of_the_joint_laplace_covariance(driven, candidate):
    model, base = driven
    names = list(model.structural_names)
    score = score_candidate(model, candidate, targets=names, noise_sd=[NOISE, NOISE], seed=3)
    record = planned_record(model, candidate, noise_sd=NOISE, seed=3)
    start = "rest" if candidate.start is None else "estimate"
    new = bp.Experiment(record, candidate.forcing, initial_state=start, name="new")
    # The base record at the run's own noise estimate, as its covariance was computed.
    sigma = model.values["sigma"]
    joint = model.log_posterior([base, new], noise_sd=[sigma, sigma])
    states = {}
    if candidate.start is not None:
        states = dict(zip(joint.state_names, candidate.start))
    theta = model.theta(joint, values={**model.values, **states})
    sd = np.sqrt(np.diag(laplace_covariance(joint, theta)))
    for n in names:
        i = joint.names.index(n)
        natural = sd[i] * (model.values[n] if joint.priors[n].log_scale else 1.0)
        # The planned noise (0.1 deg) and the run's estimate differ by the
        # estimate's error, about 1/sqrt(2 * 3000) = 1.3 %: the base record's
        # share of the information moves by 2.6 % at most.
        assert score.expected_sd[n] == pytest.approx(natural, rel=0.03), n


def test_a_chaotic_candidate_is_flagged_scored_in_windows_and_ranked_last(driven):
    model, _ = driven
    calm = Candidate(bp.NoForcing(), 10.0, 100.0, tuple(np.deg2rad([10.0, 5.0, 0.0, 0.0])))
    wild = Candidate(bp.NoForcing(), 10.0, 100.0, tuple(np.deg2rad([150.0, -120.0, 0.0, 0.0])))
    result = design(model, candidates=[wild, calm], targets=["c1"])
    first, last = result.scores
    assert first.candidate == calm and not first.chaotic and first.window is None
    assert last.candidate == wild and last.chaotic
    assert last.lyapunov > 0.5  # a released double pendulum's exponent is of order 1/s
    assert 0.5 <= last.window < wild.duration
    assert np.log(10.0) == CHAOTIC_GROWTH


def test_planned_records_are_seeded_and_carry_the_planned_noise(driven):
    model, _ = driven
    candidate = Candidate(bp.SquareWave(1.0, 0.7), 20.0, 50.0)
    one = planned_record(model, candidate, noise_sd=NOISE, seed=4)
    assert np.array_equal(one.angles, planned_record(model, candidate, noise_sd=NOISE,
                                                     seed=4).angles)
    clean = planned_record(model, candidate, noise_sd=1e-12, seed=4)
    noise = one.angles - clean.angles
    # 1001 samples per channel: the sample sd is within 10 % of NOISE (about 4.5 sigma).
    assert np.allclose(noise.std(axis=0), NOISE, rtol=0.1)
    truth = planned_record(model, candidate, values={"c1": 2 * model.values["c1"]},
                           noise_sd=1e-12, seed=4)
    assert not np.allclose(truth.angles, clean.angles, atol=1e-6)


# -- the study ---------------------------------------------------------------------------

def test_a_free_swing_s_own_release_is_read_at_the_start_of_the_stretch_it_was_fitted_on(tmp_path):
    from bayespend.analysis.candidate_runs import base_experiment, default_starts

    times = np.arange(1501) / 100.0
    record = bp.synthetic_record(DOUBLE, bp.NoForcing(), times, noise_sd=NOISE, seed=2,
                                 y0=np.deg2rad([30.0, 20.0, 0.0, 0.0]))
    bp.write_record(tmp_path / "swing.csv", record)
    stretch = bp.read_record(tmp_path / "swing.csv").select(5.0, 15.0)
    lp = bp.LogPosterior([bp.Experiment(stretch, bp.NoForcing())], start=DOUBLE,
                         fixed={"B1": DOUBLE[0]})
    model = bp.SavedModel.from_posterior(lp, bp.fit(lp, start=dict(zip(bp.param_names(2)[1:],
                                                                        DOUBLE[1:]))))
    base = base_experiment(model)
    assert base["duration"] == pytest.approx(10.0) and base["rate"] == pytest.approx(100.0)
    # The state at 5 s (not the file's first, 30 and 20 deg), read off the
    # smoothed record: within a few noise sd of the measured angles there.
    assert np.allclose(base["start"][:2], record.angles[500], atol=5 * NOISE)
    starts = default_starts(base, 2)
    assert len(starts) == 8 + 2 and np.allclose(starts[3][:2], base["start"][:2])  # factor 1



def test_the_default_targets_are_the_least_determined_and_unknown_ones_are_refused(driven):
    model, _ = driven
    result = design(model, space="freq=0.4:0.6:2,q=1")
    assert result.targets_reason.startswith("the three least determined")
    rel = result.current_rel_sd
    assert len(rel) == 3 and min(rel.values()) > 0
    with pytest.raises(ValueError, match="unknown target.*sigma"):
        design(model, targets=["sigma"], space="freq=0.5,q=1")
    with pytest.raises(ValueError, match="does not take"):
        design(model, space="freq=0.5,omega=2")
    with pytest.raises(ValueError, match="noise_sd must be positive"):
        design(model, space="freq=0.5,q=1", noise_sd=0.0)


def test_a_design_saves_and_loads_whole(driven, tmp_path):
    model, _ = driven
    result = design(model, space="freq=0.3:0.9:3,q=1:2:2", targets=["c2", "M2"], seed=5)
    assert len(result.scores) == 6
    assert [s.criterion for s in result.scores] == sorted(s.criterion for s in result.scores)
    path = result.save(tmp_path / "design.json")
    again = Design.load(path)
    assert again.to_dict() == result.to_dict()
    data = json.loads(path.read_text())
    assert list(data)[:5] == ["targets", "targets_reason", "current_sd", "current_rel_sd",
                              "current_from"]
    assert data["recommended"]["forcing"] == result.recommended.candidate.forcing.to_dict()
    assert set(data["recommended"]["expected_sd"]) == {"c2", "M2"}


def test_the_ranking_is_the_same_on_any_number_of_workers(driven):
    distributed = pytest.importorskip("distributed")
    import logging

    model, _ = driven
    kwargs = dict(space="freq=0.3:0.9:3,q=1:2:4", targets=["c2"], seed=9)
    here = design(model, **kwargs)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        there = design(model, scheduler=cluster.scheduler_address, **kwargs)
    assert [s.candidate.to_dict() for s in there.scores] == [s.candidate.to_dict() for s in here.scores]
    assert np.allclose([s.criterion for s in there.scores],
                       [s.criterion for s in here.scores], rtol=1e-10, atol=0)


# -- the command ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def run_folder(driven, tmp_path_factory):
    folder = tmp_path_factory.mktemp("design")
    (folder / "fit").mkdir()
    driven[0].save(folder / "fit" / "model.json")
    return folder


@pytest.mark.files
def test_the_command_writes_the_ranking_the_figure_and_a_readable_page(run_folder):
    from test_report_page import assert_readable, assert_self_contained, parse_page

    done = cli("design", "fit", "--out", "des", "--target", "c2,c1",
               "--space", "freq=0.3:0.9:3,q=0.5:2:3", "--seed", "2", cwd=run_folder)
    assert done.returncode == 0, done.stderr
    assert "recommended:" in done.stdout and "own experiment again" in done.stdout
    out = run_folder / "des"
    data = json.loads((out / "design.json").read_text())
    assert data["targets"] == ["c2", "c1"] and len(data["candidates"]) == 9
    assert data["recommended"]["label"] == data["candidates"][0]["label"]
    assert (out / "design.png").stat().st_size > 10_000
    assert json.loads((out / "run.json").read_text())["kind"] == "design"
    page = parse_page(out / "report.html")
    assert_readable(page)
    assert_self_contained(page)


@pytest.mark.parametrize("argv, words", [
    (["--target", "B9"], "unknown target"),
    (["--space", "freq=1:0"], "ends below"),
    (["--start", "0.1,0.2,0.3"], "each start is 2 angles"),
    (["--noise-deg", "-1"], "--noise-deg"),
    (["--space", "freq=0.5,omega=2"], "does not take"),
    (["--forcing", "none"], "free swing from rest"),
])
def test_the_command_refuses_bad_input_in_one_line_before_writing(run_folder, argv, words):
    done = cli("design", "fit", "--out", "bad", *argv, cwd=run_folder)
    assert done.returncode == 2, done.stderr
    assert words in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (run_folder / "bad" / "design.json").exists()


# -- validation by simulation (slow) --------------------------------------------------------

@pytest.mark.slow  # six base runs, each fitted, designed and run five times: minutes on 2 cores
def test_the_design_holds_on_a_family_of_generated_base_runs(tmp_path):
    from bayespend.analysis.design_validation import summarise, validate_family

    # The family spans 2 and 3 links, square, sine and free swings, 50-200 Hz,
    # 0.05-0.2 deg; 20-30 s records keep it to minutes (bench_design.py runs
    # 30-100 s).  The rates are the issue's: realised within 1.5x in 80 % of
    # (run, target) pairs, better than a repeat always, than the median of
    # three random runs in 80 %.
    results = validate_family(6, seed=11, folder=tmp_path, n_random=3, durations=(20.0, 30.0),
                              n_workers=2, progress=False)
    summary = summarise(results)
    assert summary["n"] == 6
    assert {r["base"]["forcing"]["type"] for r in results} == {"square", "sine", "none"}
    assert summary["within_factor"] >= 0.8, summary
    assert summary["beats_repeat"] == 1.0, summary
    assert summary["beats_random_median"] >= 0.8, summary


@pytest.mark.slow  # a 100-s triple pendulum: the fit, the design of 100 candidates, two joint fits
def test_on_the_reference_record_the_design_shrinks_c3_more_than_a_second_record(tmp_path):
    from bayespend.analysis.design import realised_sd

    forcing = bp.SquareWave(2.0, 0.4, 0.163)
    times = np.arange(10_001) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, times, noise_sd=NOISE, seed=1)
    experiment = bp.Experiment(record, forcing, name="reference")
    lp = bp.LogPosterior([experiment], start=bp.PAPER_PARAMS)
    model = bp.SavedModel.from_posterior(lp, bp.fit(lp, start=bp.PAPER_PARAMS))
    result = design(model, targets=["c3"])
    assert len(result.scores) == 100 and not result.recommended.chaotic
    truth = bp.params_to_dict(bp.PAPER_PARAMS)
    best = realised_sd(model, result.recommended, [experiment], values=truth, seed=21)["c3"]
    again = realised_sd(model, result.repeat, [experiment], values=truth, seed=22)["c3"]
    assert best < again
    assert best == pytest.approx(result.recommended.expected_sd["c3"], rel=0.5)


# -- discrimination -------------------------------------------------------------------------

def test_a_hypothesis_is_none_or_coefficients_joined_by_plus():
    from bayespend.analysis.discrimination import parse_hypothesis

    assert parse_hypothesis("none", 2) == ()
    assert parse_hypothesis("coulomb_friction[2]+forcing_lag", 2) == ("coulomb_friction[2]",
                                                                      "forcing_lag")
    with pytest.raises(ValueError, match="not an extension parameter"):
        parse_hypothesis("coulomb_friction[3]", 2)
    with pytest.raises(ValueError, match="empty"):
        parse_hypothesis("+", 2)


def test_a_delay_and_a_phase_shift_are_told_apart_only_at_another_frequency():
    # A drive's delay dt and its phase shift -2 pi f dt are the same drive at
    # the frequency f of the run: a new run at f cannot tell them apart (the
    # other hypothesis reaches the true one's prediction), one at f/2 can,
    # where one phase can no longer stand for the delay at both frequencies.
    from bayespend.analysis.discrimination import discriminate

    drive = bp.SquareWave(1.0, 0.5)
    times = np.arange(1501) / 50.0
    record = bp.synthetic_record(DOUBLE, drive, times, noise_sd=NOISE, seed=1,
                                 extensions={"forcing_delay": 0.05})
    base = bp.Experiment(record, drive, name="base")
    lp = bp.LogPosterior([base], start=DOUBLE)
    model = bp.SavedModel.from_posterior(lp, bp.fit(lp, start=DOUBLE))
    same = Candidate(bp.SquareWave(1.5, 0.5), 30.0, 50.0)
    other = Candidate(bp.SquareWave(1.5, 0.25), 30.0, 50.0)
    result = discriminate(model, [base], "forcing_delay", "forcing_phase",
                          candidates=[same, other])
    by_freq = {s.candidate.forcing.freq: s for s in result.scores}
    assert abs(result.current_delta_bic) < 1.0
    assert result.values[0]["forcing_delay"] == pytest.approx(0.05, rel=0.05)
    # To first order exactly zero; second-order terms of the planned
    # coefficients may leave a little, far below the decisive 10.
    assert max(np.abs(by_freq[0.5].delta_bic)) < 3.0, by_freq[0.5].delta_bic
    assert by_freq[0.25].criterion > 10.0, by_freq[0.25].delta_bic
    assert result.recommended.candidate.forcing.freq == 0.25
    with pytest.raises(ValueError, match="the same"):
        discriminate(model, [base], "forcing_delay", "forcing_delay", candidates=[same])


@pytest.mark.files
def test_the_command_discriminates_on_the_run_s_own_records(tmp_path):
    record = bp.synthetic_record(DOUBLE, bp.SquareWave(1.0, 0.5), np.arange(501) / 50.0,
                                 noise_sd=NOISE, seed=8)
    bp.write_record(tmp_path / "base.csv", record)
    # Fitted on the first 8 s of the file: the command refits that stretch.
    experiment = bp.Experiment(bp.read_record(tmp_path / "base.csv").select(end=8.0),
                               bp.SquareWave(1.0, 0.5))
    lp = bp.LogPosterior([experiment], start=DOUBLE)
    (tmp_path / "fit").mkdir()
    bp.SavedModel.from_posterior(lp, bp.fit(lp, start=DOUBLE)).save(tmp_path / "fit" / "model.json")
    done = cli("design", "fit", "--out", "disc", "--discriminate", "forcing_delay,forcing_phase",
               "--space", "freq=0.25:0.5:2,q=1.5", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    data = json.loads((tmp_path / "disc" / "discrimination.json").read_text())
    assert data["labels"] == ["forcing_delay", "forcing_phase"]
    # The hypotheses are refitted on that stretch, not on the whole file.
    (again,) = bp.load_model(tmp_path / "fit").fitted_experiments()
    assert again.record.n_samples == 401 and again.record.times[-1] == pytest.approx(8.0)
    assert data["recommended"]["forcing"]["freq"] == 0.25
    assert (tmp_path / "disc" / "design.png").is_file()
    for argv, words in ((["--discriminate", "none"], "two hypotheses"),
                        (["--discriminate", "none,friction"], "not an extension parameter"),
                        (["--discriminate", "none,forcing_lag", "--target", "c1"], "give one")):
        done = cli("design", "fit", "--out", "bad", *argv, cwd=tmp_path)
        assert done.returncode == 2 and words in done.stderr, done.stderr
    (tmp_path / "base.csv").unlink()
    done = cli("design", "fit", "--out", "bad", "--discriminate", "none,forcing_lag", cwd=tmp_path)
    assert done.returncode == 2 and "gone or changed" in done.stderr, done.stderr
    with pytest.raises(ValueError, match="gone or changed"):
        bp.load_model(tmp_path / "fit").fitted_experiments()


@pytest.mark.slow  # ten cases of a hidden effect, each a few fits of 10-30 s records: about 2 min
def test_the_discrimination_recommends_runs_that_separate_hidden_effects():
    from bayespend.analysis.design_validation import CONFUSABLE, validate_discrimination

    # Two seeds per confusable pair; each base record is made too short and its
    # effect too small for the pair to be told apart (|delta BIC| < 10).  The
    # issue's rate: the recommended run separates them in 80 % of seeds.
    results = [validate_discrimination(seed) for seed in range(2 * len(CONFUSABLE))]
    assert all(r["confusable"] for r in results), [r["base_delta_bic"] for r in results]
    separated = [r["delta_bic"] > 10.0 for r in results]
    assert np.mean(separated) >= 0.8, [(r["effect"], r["rival"], r["delta_bic"]) for r in results]
