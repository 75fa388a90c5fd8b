"""The start for mu from the data alone (bayespend.inference.start) and its smoother."""

import json

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.model.parameters import physical_to_params
from bayespend.app.posterior_settings import PosteriorSettings, posterior_from_settings
from bayespend.inference.smoothing import StillRecordError, smoothed_states
from bayespend.inference.start import start_from_data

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
         3: reference_drive(0.6)}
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


@pytest.mark.parametrize("kind, match", [
    ("constant", "every angle is constant over the record"),
    # White noise of 1000 samples spans about 6.5 sds, far below the 10 of a motion.
    ("noise", r"does not move: .*\(the widest, psi\d, spans [0-9.]+ deg, [0-9.]+ times its noise")])
def test_a_record_without_motion_is_refused(kind, match):
    t = np.arange(0, 10, 0.01)
    angles = np.full((t.size, 2), 0.1)
    if kind == "noise":
        angles += NOISE * np.random.default_rng(7).standard_normal(angles.shape)
    record = bp.Record(times=t, angles=angles)
    with pytest.raises(StillRecordError, match=match) as raised:
        start_from_data([record], bp.NoForcing())
    assert raised.value.index == 0  # which record, for a message that names its file


def test_a_record_with_an_absurd_spike_is_refused_not_crashed_on():
    # Once a TypeError in the smoother (a 1e300 overflowed every risk of the
    # window search); then refused there.  Now a Record built in code is
    # checked as read_record checks a file, before any start is looked for.
    t = np.arange(0, 10, 0.01)
    angles = np.column_stack([np.sin(t), 0.5 * np.cos(t)])
    angles[250, 0] = 1e300
    with pytest.raises(bp.RecordError, match=r"Record.angles\[250, 0\] is 1e\+300 rad"):
        start_from_data(bp.Record(times=t, angles=angles), bp.NoForcing())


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


#: Drive amplitudes (N m) of the forced records fitted from the data's start:
#: swings of 35-65 deg, a regular motion; the rigs' DRIVE turns the links over.
FORCED_Q = {1: 0.3, 2: 0.4, 3: 0.5}
#: Length of the forced records (s): a few swings keep each fit to a few seconds.
FORCED_SECONDS = 5.0


def _forced_settings(n_links, kind, folder):
    """A record of RIGS[n_links] from rest, written, and the settings of ``bayespend fit`` on it
    with default flags.

    ``kind`` "square": a square drive given by the flags; "column": a
    measured motor torque (a sine) in the record's tau columns, ``--forcing
    column``.
    """
    mu = RIGS[n_links]
    t = np.arange(0, FORCED_SECONDS + 0.005, 0.01)
    path = folder / f"{n_links}_{kind}.csv"
    if kind == "square":
        drive = bp.SquareWave(FORCED_Q[n_links], 0.6, 0.163)
        bp.write_record(path, bp.synthetic_record(mu, drive, t, noise_sd=NOISE, seed=n_links))
        return PosteriorSettings(data=[path], forcing="square", q=FORCED_Q[n_links],
                                 freq=(0.6,), phase=0.163)
    torque = bp.TabulatedTorque(t, bp.SineWave(FORCED_Q[n_links], 0.6, 0.163)
                                .joint_torques(t, n_links))
    record = bp.synthetic_record(mu, torque, t, noise_sd=NOISE, seed=10 + n_links)
    bp.write_record(path, bp.Record(times=t, angles=record.angles,
                                    torques=torque.joint_torques(t, n_links)))
    return PosteriorSettings(data=[path], forcing="column")


@pytest.mark.parametrize("n_links, kind", [
    # The fast representative: the issue's own case, a 2-link rig with a measured torque.
    (2, "column"),
    *(pytest.param(n, kind, marks=pytest.mark.slow)
      for n, kind in [(1, "square"), (1, "column"), (2, "square"), (3, "square"), (3, "column")])])
def test_a_forced_record_fits_from_the_data_to_the_optimum_of_the_truth(n_links, kind, tmp_path):
    # Issue "Real records": a rig with no hand-made mu, default flags (the
    # settings of `bayespend fit` without options), no --start.
    from bayespend.inference.verdict import fit_warnings

    mu = RIGS[n_links]
    settings = _forced_settings(n_links, kind, tmp_path)
    lp = posterior_from_settings(settings)
    assert lp.start_estimate is not None and not lp.fixed  # a drive fixes the scale
    assert settings.fit_start(lp) is None  # the fit starts at the data's start
    start = lp.start_estimate.mu
    # The 20 % for the start alone (measured: within 6 %, but for c1
    # of the single link on a square drive, 11 % low: its damping acts least).
    assert np.all(_relative_error(start, mu) < TOLERANCE), dict(zip(lp.mu_names, start / mu))
    from_data = bp.fit(lp)
    from_truth = bp.fit(lp, mu)
    # The same optimum: F equal to 1e-6 relative (measured: 4e-14 or closer).
    # One-sided where the data's fit ends below the truth's: a fit started at
    # the truth stops where Nelder-Mead's tolerance stops it (once 4e-4 above
    # the optimum, on 20 s of the 2-link rig), so a lower F is the same
    # optimum found more closely, while another basin would cost far more
    # than 1e-6.  The 1 % floor catches a truth-started fit that went wrong.
    assert from_data.F <= (1 + 1e-6) * from_truth.F, (from_data.F, from_truth.F)
    assert from_data.F >= 0.99 * from_truth.F, (from_data.F, from_truth.F)
    # A sane fit, as the command would say: converged, at the noise floor,
    # nothing on a prior bound.
    assert fit_warnings(lp, from_data) == []
