"""The continuation within windows: every window of estimated start states grows at once (issue 22).

A window simulated whole from the state read off its start can lose a
chaotic record; its first part follows.  ``LogPosterior.within_windows``
cuts every window to its first part, keeping every parameter, and the fit
grows the windows by halves (docs/design.md §3.4).
"""

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference.fit import WITHIN_WINDOW_HALVINGS, WITHIN_WINDOW_SAMPLES, fit
from bayespend.inference.likelihood import LogPosterior
from bayespend.inference.smoothing import smoothed_states

DRIVE = bp.SquareWave(2.0, 0.68, 0.163)  # the reference rig's chaotic band


def chaotic(duration=6.0, rate=100.0, seed=1):
    times = np.arange(round(duration * rate) + 1) / rate
    return bp.synthetic_record(bp.PAPER_PARAMS, DRIVE, times, noise_sd=np.radians(0.2), seed=seed)


def kept_samples(experiment, horizon, rate=100.0):
    """The samples of the first ``horizon`` s of every window, by hand: counted in samples."""
    starts = list(experiment.window_starts) + [experiment.record.n_samples]
    return np.concatenate([[i for i in range(lo, hi) if i - lo <= round(horizon * rate)]
                           for lo, hi in zip(starts[:-1], starts[1:])]).astype(int)


@pytest.fixture(scope="module")
def windowed():
    e = bp.Experiment(chaotic(), DRIVE, window=0.5, window_states="estimate")
    return LogPosterior([e], start=bp.PAPER_PARAMS)


def test_record_take_keeps_the_samples_asked_for_and_refuses_others():
    record = chaotic(duration=1.0)
    keep = np.array([0, 3, 4, 50, 100])
    taken = record.take(keep)
    assert np.array_equal(taken.times, record.times[keep])
    assert np.array_equal(taken.angles, record.angles[keep])
    assert taken.metadata == record.metadata
    assert np.array_equal(record.select(0.2, 0.5).times, record.take(np.arange(20, 51)).times)
    for bad in ([0], [3, 2], [0, 101], [0.0, 1.0], [-1, 2]):
        with pytest.raises(ValueError):
            record.take(np.asarray(bad))


def test_smoothing_taken_reads_the_whole_records_states_at_the_samples_kept():
    record = chaotic(duration=2.0)
    smoothed = smoothed_states(record)
    keep = np.array([0, 1, 2, 40, 41, 150, 200])
    taken = smoothed.taken(record.take(keep), keep)
    assert np.array_equal(taken.rates, smoothed.rates[keep])
    assert np.array_equal(taken.angles_error, smoothed.angles_error[keep])
    assert np.array_equal(smoothed.prefix(record.select(end=0.5)).rates, smoothed.rates[:51])
    with pytest.raises(ValueError):
        smoothed.taken(record.take(keep), keep + 1)


def test_within_windows_keeps_every_parameter_and_its_prior(windowed):
    within = windowed.within_windows(0.2)
    assert within.names_all == windowed.names_all
    assert len(windowed.state_names) == 6 * 11  # 12 windows, the first from rest
    for name in windowed.state_names:
        assert within.priors[name].to_dict() == windowed.priors[name].to_dict()
    e, = windowed.experiments
    assert np.array_equal(within.experiments[0].record.times, e.record.times[kept_samples(e, 0.2)])


def test_within_windows_residuals_are_the_whole_windows_first_parts(windowed):
    # Each window is simulated from the same state over the first part of its
    # times: the same numbers, bit for bit, as the whole window's there.
    theta = windowed.to_theta()
    e, = windowed.experiments
    full, = windowed.residuals(theta)
    for horizon in (0.05, 0.2, 0.37):
        part, = windowed.within_windows(horizon).residuals(theta)
        assert np.array_equal(part, full[kept_samples(e, horizon)])
    assert windowed.within_windows(0.5).sum_of_squares(theta) == windowed.sum_of_squares(theta)


def test_a_record_without_windows_is_one_window(windowed):
    e = bp.Experiment(chaotic(duration=3.0), DRIVE, initial_state="rest")
    lp = LogPosterior([e], start=bp.PAPER_PARAMS)
    theta = lp.to_theta()
    assert lp.within_windows(1.3).sum_of_squares(theta) == lp.restricted(1.3).sum_of_squares(theta)


def test_the_fit_grows_windows_of_estimated_states_by_halves(windowed, capsys):
    result = fit(windowed, final_nelder_mead=False, progress=True)
    grown = [s for s in result.stages if s["within_windows"]]
    # 0.5-s windows at 100 Hz: halves down to 20 samples (0.2 s) -> one stage of 0.25 s.
    expected = [0.5 / 2 ** j for j in range(WITHIN_WINDOW_HALVINGS, 0, -1)
                if 0.5 / 2 ** j >= WITHIN_WINDOW_SAMPLES * 0.01]
    assert [s["horizon"] for s in grown] == expected == [0.25]
    assert result.stages[-1]["within_windows"] is False
    assert "the first 0.25 s of every window" in capsys.readouterr().err
    # At the rig's own mu the states alone move: the fit ends at the noise.
    assert abs(np.degrees(np.mean(result.sigma)) / 0.2 - 1) < 0.05


def test_windows_of_states_read_off_keep_the_continuation_in_time():
    e = bp.Experiment(chaotic(duration=6.0), DRIVE, window=0.5)
    stages = fit(LogPosterior([e], start=bp.PAPER_PARAMS), final_nelder_mead=False).stages
    assert [s["horizon"] for s in stages] == [1.0, 2.0, 6.0]
    assert not any(s["within_windows"] for s in stages)
