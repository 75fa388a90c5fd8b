"""The start for mu from the data alone (bayespend.start)."""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.model import physical_to_params
from bayespend.start import smoothed_states, start_from_data

NOISE = np.radians(0.1)

# Realisable rigs: masses (kg), centre-of-mass distances, joint spacings (m),
# inertias (kg m^2), damping (kg m^2/s).
RIGS = {
    1: physical_to_params([1.0], [0.2], [0.4], [0.01], [0.02]),
    2: physical_to_params([1.0, 0.6], [0.15, 0.12], [0.3], [0.01, 0.006], [0.03, 0.01]),
    3: physical_to_params([1.2, 0.8, 0.5], [0.15, 0.12, 0.1], [0.3, 0.25],
                          [0.012, 0.007, 0.004], [0.05, 0.02, 0.01]),
}
DRIVE = {1: bp.SquareWave(1.0, 0.6, 0.163), 2: bp.SquareWave(1.5, 0.6, 0.163),
         3: bp.SquareWave(2.0, 0.6, 0.163)}
# From non-zero angles, so that the free swings move.
SWING = {2: [0.9, -0.6, 0.0, 0.0], 3: [0.9, -0.6, 0.4, 0.0, 0.0, 0.0]}

# 20 %: the brief's target for a start.  The start is far better than that
# on these records (the averaging window of the regression is chosen so that
# noise biases the inertias by well under 1 %; the small damping entries,
# whose effect on the motion is smallest, are the loosest): the test fails on
# a sign or index error in a regressor column, a mismatched drive or a
# smoother that biases the accelerations.
TOLERANCE = 0.2


def _relative_error(estimate, truth):
    return np.abs(np.asarray(estimate) / np.asarray(truth) - 1)


@pytest.mark.parametrize("n_links", [1, 2, 3])
def test_square_drive(n_links):
    mu = RIGS[n_links]
    t = np.arange(0, 30, 0.01)
    record = bp.synthetic_record(mu, DRIVE[n_links], t, noise_sd=NOISE, seed=n_links)
    start = start_from_data(record, DRIVE[n_links])
    assert start.scale_convention is None and start.fixed == {}
    assert start.realisable.realisable
    assert np.all(_relative_error(start.mu, mu) < TOLERANCE), dict(zip(start.names, start.mu / mu))
    json.dumps(start.to_dict())


@pytest.mark.parametrize("n_links, wave", [(1, "sine"), (2, "square"), (3, "sine")])
def test_torque_column(n_links, wave):
    mu = RIGS[n_links]
    t = np.arange(0, 30, 1 / 200)
    cls = bp.SineWave if wave == "sine" else bp.SquareWave
    torque = cls(DRIVE[n_links].q, 0.6, 0.163).joint_torques(t, n_links)
    record = bp.synthetic_record(mu, bp.TabulatedTorque(t, torque), t, noise_sd=NOISE,
                                 seed=10 + n_links)
    assert record.torques is not None
    start = start_from_data(record)  # the forcing comes from the tau columns
    assert start.scale_convention is None
    assert np.all(_relative_error(start.mu, mu) < TOLERANCE), dict(zip(start.names, start.mu / mu))


@pytest.mark.parametrize("n_links", [2, 3])
def test_free_swing_scaled_by_convention(n_links):
    mu = RIGS[n_links]
    t = np.arange(0, 30, 0.01)
    record = bp.synthetic_record(mu, bp.NoForcing(), t, y0=SWING[n_links], noise_sd=NOISE,
                                 seed=20 + n_links)
    start = start_from_data(record, bp.NoForcing())
    assert start.fixed == {"B1": 1.0} and start.mu[0] == 1.0
    assert "B1 = 1" in start.scale_convention
    truth = mu / mu[0]  # the same convention
    assert np.all(_relative_error(start.mu, truth) < TOLERANCE), \
        dict(zip(start.names, start.mu / truth))


def test_several_records_share_mu():
    mu = RIGS[2]
    t = np.arange(0, 15, 0.01)
    driven = bp.synthetic_record(mu, DRIVE[2], t, noise_sd=NOISE, seed=31)
    swing = bp.synthetic_record(mu, bp.NoForcing(), t, y0=SWING[2], noise_sd=NOISE, seed=32)
    start = start_from_data([driven, swing], [DRIVE[2], bp.NoForcing()])
    assert start.scale_convention is None  # the driven record fixes the scale
    assert len(start.window) == 2
    assert np.all(_relative_error(start.mu, mu) < TOLERANCE)


def test_rates_do_not_depend_on_the_sampling_rate():
    mu = RIGS[2]
    y0 = [0.9, -0.6, 1.5, -1.0]
    states = {}
    for rate in (1000, 400, 200, 100):
        t = np.arange(0, 10 + 0.5 / rate, 1 / rate)
        record = bp.synthetic_record(mu, bp.NoForcing(), t, y0=y0, noise_sd=NOISE, seed=rate)
        states[rate] = smoothed_states(record)
    coarse = states[100]
    common = np.arange(1.0, 9.0, 0.01)  # away from the ends of every record
    for rate, s in states.items():
        # Within 3 stated sds of each other, at t = 0 and over the record
        # (3 sd: the errors are estimates, from the noise floor and the bias
        # between windows, and a 3 sd miss is rare for either).
        sd0 = np.hypot(s.rates_error[0], coarse.rates_error[0])
        assert np.all(np.abs(s.rates[0] - coarse.rates[0]) <= 3 * sd0), (rate, s.rates[0])
        here = np.stack([np.interp(common, s.times, s.rates[:, i]) for i in range(2)], axis=1)
        there = np.stack([np.interp(common, coarse.times, coarse.rates[:, i]) for i in range(2)],
                         axis=1)
        err = np.stack([np.interp(common, x.times, x.rates_error[:, i]) for x in (s, coarse)
                        for i in range(2)], axis=1).reshape(common.size, 2, 2)
        sd = np.sqrt(np.mean(np.sum(err**2, axis=1), axis=0))
        rms = np.sqrt(np.mean((here - there) ** 2, axis=0))
        assert np.all(rms <= 3 * sd), (rate, rms, sd)
    # The error estimates are honest against the truth at 100 Hz as well.
    truth = bp.simulate(mu, bp.NoForcing(), coarse.times, y0=y0).rates
    valid = coarse.valid
    miss = np.sqrt(np.mean((coarse.rates - truth)[valid] ** 2, axis=0))
    stated = np.sqrt(np.mean(coarse.rates_error[valid] ** 2, axis=0))
    # A factor 2 either way: the bias part of the estimate is an approximation.
    assert np.all(miss < 2 * stated) and np.all(miss > stated / 2), (miss, stated)
    # Faster sampling at the same noise per sample: a narrower window.
    assert states[1000].window < states[100].window


def test_non_uniform_record():
    mu = RIGS[2]
    rng = np.random.default_rng(5)
    t = np.cumsum(rng.uniform(0.007, 0.013, 3000))
    t -= t[0]
    record = bp.synthetic_record(mu, DRIVE[2], t, noise_sd=NOISE, seed=6)
    s = smoothed_states(record)
    assert s.rates.shape == record.angles.shape
    start = start_from_data(record, DRIVE[2])
    assert np.all(_relative_error(start.mu, mu) < TOLERANCE)


def test_planted_coulomb_friction():
    mu = RIGS[2]
    t = np.arange(0, 30, 0.01)
    record = bp.synthetic_record(mu, DRIVE[2], t, noise_sd=NOISE, seed=41,
                                 extensions={"coulomb_friction": [0.0, 0.02]})
    start = start_from_data(record, DRIVE[2], extensions=["coulomb_friction[2]"])
    assert set(start.extension_values) == {"coulomb_friction[2]"}
    # 20 %: the friction torque is a few % of the joint torques on this
    # record; the regression recovers it, not a rough magnitude.
    assert abs(start.extension_values["coulomb_friction[2]"] / 0.02 - 1) < TOLERANCE
    assert np.all(_relative_error(start.mu, mu) < TOLERANCE)


def test_extension_that_is_not_linear_is_refused():
    t = np.arange(0, 10, 0.01)
    record = bp.synthetic_record(RIGS[1], DRIVE[1], t, noise_sd=NOISE, seed=1)
    with pytest.raises(ValueError, match="linearly"):
        start_from_data(record, DRIVE[1], extensions=["sensor_offset[1]"])


def test_constant_record_is_refused():
    t = np.arange(0, 10, 0.01)
    record = bp.Record(times=t, angles=np.full((t.size, 2), 0.1))
    with pytest.raises(ValueError, match="does not move"):
        start_from_data(record, bp.NoForcing())


def test_too_few_samples_are_refused():
    t = np.arange(0, 0.2, 0.01)
    record = bp.Record(times=t, angles=np.sin(t)[:, None])
    with pytest.raises(ValueError, match="too few samples"):
        start_from_data(record, bp.NoForcing())


def test_not_realisable_is_refused_or_reported():
    # A drive with the wrong sign makes the regression's mu negative (the
    # bounds then pin it at zero): refused, naming the failed check.
    mu = RIGS[1]
    t = np.arange(0, 30, 0.01)
    record = bp.synthetic_record(mu, DRIVE[1], t, noise_sd=NOISE, seed=3)
    wrong = bp.SquareWave(-1.0, 0.6, 0.163)
    with pytest.raises(ValueError, match="not realisable: entries with the wrong sign"):
        start_from_data(record, wrong)
    start = start_from_data(record, wrong, require_realisable=False)
    assert not start.realisable.realisable


def test_a_posterior_without_start_fits_a_new_rig_to_the_optimum_of_the_truth():
    # Issue "Real records": a 2-link rig with no hand-made mu.  The fit from
    # the data's own start must end where a fit started at the truth ends:
    # F no higher than that fit's, to 1e-6 relative.  (It may end lower: the
    # fit from the truth itself stops 4e-4 above the optimum here, Nelder-
    # Mead's own tolerance; a different basin would cost far more.)
    mu = physical_to_params([1.0, 0.6], [0.12, 0.1], [0.25, 0.2], [0.01, 0.004],
                            damping=[0.05, 0.01])
    times = np.arange(0, 20.001, 0.01)
    drive = bp.SquareWave(1.0, 0.7, 0.1)
    run = bp.simulate(mu, drive, times)
    rng = np.random.default_rng(3)
    record = bp.Record(times=times, angles=run.angles
                       + np.deg2rad(0.1) * rng.standard_normal(run.angles.shape))
    lp = bp.LogPosterior(bp.Experiment(record, drive))
    assert lp.start_estimate is not None and not lp.fixed  # a drive fixes the scale
    from_data = bp.fit(lp)
    from_truth = bp.fit(lp, mu)
    assert from_data.F <= (1 + 1e-6) * from_truth.F
    assert from_data.F >= 0.99 * from_truth.F
