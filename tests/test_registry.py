"""The extension registry and the forcing contract: new physics from outside the package."""

import math

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.model.extensions import term
from bayespend.model.extensions import (EXTENSION_NAMES, Effect, extension_parameters, get_effect,
                                  register, unregister)
from bayespend.model.priors import Uniform


# A toy extension defined here, not in the package: a joint torque
# -a sin(2 (psi_j - psi_(j-1))), a detent of two positions per turn.
@term
def _detent_term(t, y, n, j, coef, par, drive):
    rel = y[j] - (y[j - 1] if j > 0 else 0.0)
    return -coef * math.sin(par[0] * rel)


def _detent_numpy(t, psi, omega, coef, settings, drive):
    rel = np.diff(psi, prepend=0.0)
    return -coef * np.sin(settings[0] * rel)


TOY = Effect("toy_detent", "joint", "N m", "-a_j sin(2 x_j)", prior=Uniform(0.0, 1.0),
             secant_step=1e-2, non_negative=True, kernel_term=_detent_term,
             numpy_term=_detent_numpy, settings=(2.0,))


@pytest.fixture
def toy():
    register(TOY)
    yield TOY
    unregister(TOY.name)


def test_a_toy_extension_simulates_on_both_paths_and_changes_the_motion(toy):
    assert "toy_detent" in EXTENSION_NAMES
    assert "toy_detent[2]" in extension_parameters(3)
    times = np.arange(0, 10.001, 0.01)
    drive = reference_drive(0.6)
    ext = {"toy_detent": [0.0, 0.3, 0.0]}
    fast = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext, max_step=0.0025)
    scipy = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext, backend="scipy")
    plain = bp.simulate(bp.PAPER_PARAMS, drive, times, max_step=0.0025)
    assert fast.success and scipy.success
    # RK4 at a quarter of the default step is about 2e-5 deg from the
    # reference; a wrong sign or placement of the term costs degrees.
    assert np.rad2deg(np.abs(fast.angles - scipy.angles).max()) < 1e-3
    assert np.rad2deg(np.abs(fast.angles - plain.angles).max()) > 1.0


def test_a_toy_extension_is_fitted_as_a_free_coefficient(toy):
    times = np.arange(0, 8.001, 0.01)
    drive = reference_drive(0.6)
    truth = 0.2
    run = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions={"toy_detent": [0, truth, 0]})
    rng = np.random.default_rng(7)
    noise = np.deg2rad(0.1)
    record = bp.Record(times=times, angles=run.angles + noise * rng.standard_normal(run.angles.shape))
    lp = bp.LogPosterior(bp.Experiment(record, drive), noise="known", noise_sd=noise,
                         fixed=dict(zip(bp.param_names(3), bp.PAPER_PARAMS)),
                         free_extensions=["toy_detent[2]"])
    assert lp.priors["toy_detent[2]"] == TOY.prior
    result = bp.fit(lp, {"toy_detent[2]": 0.05}, continuation=False, final_nelder_mead=False)
    value = result.values["toy_detent[2]"]
    sd = float(np.sqrt(result.covariance[0, 0]))
    # Only the coefficient is free: it is found within 4 Laplace sd of the
    # truth, and the sd is small against the truth (the effect is decisive).
    assert abs(value - truth) < 4 * sd
    assert sd < 0.05 * truth


def test_replace_checks_what_it_replaces_and_keeps_the_rest(toy):
    # replace() skips rebuilding the record (it runs at every likelihood
    # point): it must still give what a new record of the same values gives.
    from bayespend.model.extensions import Extensions

    unregister(TOY.name)  # a record built before the toy was registered
    base = Extensions.from_dict({"coulomb_friction": [0.0, 0.01, 0.0]}, 3,
                                settings={"coulomb_friction": (2e-4,)})
    register(TOY)
    new = base.replace({"quadratic_drag": [0.1, 0.0, 0.0]})
    rebuilt = Extensions.from_dict({"coulomb_friction": [0.0, 0.01, 0.0],
                                    "quadratic_drag": [0.1, 0.0, 0.0]}, 3,
                                   settings={"coulomb_friction": (2e-4,)})
    assert new.coefficients.keys() == rebuilt.coefficients.keys() == set(EXTENSION_NAMES)
    for name in EXTENSION_NAMES:
        np.testing.assert_array_equal(new.coefficients[name], rebuilt.coefficients[name])
    assert new.settings == rebuilt.settings
    assert new.settings["coulomb_friction"] == (2e-4,)
    assert [e.name for e in new.active_terms()] == ["coulomb_friction", "quadratic_drag"]
    np.testing.assert_array_equal(base.quadratic_drag, 0.0)  # the original is unchanged
    with pytest.raises(ValueError, match="non-negative"):
        base.replace({"quadratic_drag": [-0.1, 0.0, 0.0]})
    with pytest.raises(ValueError, match="needs 3 entries"):
        base.replace({"quadratic_drag": [0.1, 0.0]})
    with pytest.raises(ValueError, match="finite"):
        base.replace({"sensor_offset": [np.nan, 0.0, 0.0]})
    with pytest.raises(ValueError, match="single number"):
        base.replace({"forcing_lag": [0.1, 0.2]})
    with pytest.raises(ValueError, match="unknown"):
        base.replace({"no_such_effect": 1.0})


def test_the_registry_refuses_bad_records():
    with pytest.raises(ValueError, match="already registered"):
        register(get_effect("coulomb_friction"))
    with pytest.raises(ValueError, match="needs kernel_term and numpy_term"):
        Effect("half_done", "joint", "N m", "x", prior=Uniform(0, 1), secant_step=1e-3)
    with pytest.raises(ValueError, match="holds 0"):
        Effect("no_plain_model", "channel", "", "x", prior=Uniform(0.1, 1), secant_step=1e-3,
               measure=lambda a, c: a)
    with pytest.raises(ValueError, match="unknown extension 'nope'"):
        bp.simulate(bp.PAPER_PARAMS, None, [0.0, 0.1], extensions={"nope": 1.0})
    with pytest.raises(ValueError, match="state_part"):
        Effect("no_half", "start", "rad", "x", prior=Uniform(-1, 1), secant_step=1e-3)
    with pytest.raises(ValueError, match="wide_secant_steps are one-sided steps beyond"):
        Effect("two_sided_wide", "channel", "", "x", prior=Uniform(-1, 1), secant_step=1e-3,
               wide_secant_steps=(0.1,), measure=lambda a, c: a)
    with pytest.raises(ValueError, match="wide_secant_steps are one-sided steps beyond"):
        Effect("narrow_wide", "channel", "", "x", prior=Uniform(0, 1), secant_step=1e-3,
               non_negative=True, wide_secant_steps=(1e-4,), measure=lambda a, c: a)


@pytest.mark.parametrize("backend", ["fast", "scipy"])
def test_a_start_error_is_the_start_it_adds_to(backend):
    times = np.linspace(0.0, 2.0, 201)
    given = np.array([0.3, 0.1, 0.0, 0.0, 0.0, 0.0])
    error = {"start_angle_error": [0.0, 0.02, 0.0], "start_rate_error": [0.0, 0.0, -0.1]}
    moved = bp.simulate(bp.PAPER_PARAMS, None, times, y0=given, extensions=error, backend=backend)
    truth = bp.simulate(bp.PAPER_PARAMS, None, times, y0=given + [0, 0.02, 0, 0, 0, -0.1],
                        backend=backend)
    np.testing.assert_allclose(moved.angles, truth.angles, atol=1e-12)
    batch = bp.simulate_batch(np.tile(bp.PAPER_PARAMS, (2, 1)), None, times, y0=given,
                              extensions=[error, {}])
    fast = bp.simulate(bp.PAPER_PARAMS, None, times, y0=given + [0, 0.02, 0, 0, 0, -0.1])
    np.testing.assert_allclose(batch.angles[0], fast.angles, atol=1e-12)
    assert np.all(batch.angles[1, 0] == given[:3])


def test_a_likelihood_applies_a_start_error_to_the_record_start_alone():
    # Windows after the first start from the record; the error is the given start's.
    from bayespend.inference.experiment import Experiment
    from bayespend.inference.likelihood import LogPosterior

    times = np.arange(0, 2.0001, 0.01)
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, times, y0=[0.3, 0.1, 0, 0, 0, 0], seed=2)
    lp = LogPosterior(Experiment(record, None, initial_state="record", window=1.0),
                      free_extensions=["start_rate_error[2]"])
    theta = lp.to_theta(lp.defaults)
    moved = theta.copy()
    moved[lp.names.index("start_rate_error[2]")] = 0.2
    (plain,), _ = lp.predict(theta[None])
    (shifted,), _ = lp.predict(moved[None])
    first, later = times < 1.0, times >= 1.0
    assert np.max(np.abs(shifted[0, first] - plain[0, first])) > 1e-3
    np.testing.assert_array_equal(shifted[0, later], plain[0, later])


class Chirp(bp.Forcing):
    """A user's drive with no compiled form: a sine sweeping 0.3 -> 0.9 Hz in joint 1."""

    def __init__(self, q, f0, f1, duration):
        self.q, self.f0, self.f1, self.duration = q, f0, f1, duration

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        t = np.asarray(t, dtype=float)
        rate = (self.f1 - self.f0) / self.duration
        out = np.zeros(t.shape + (n_links,))
        out[..., 0] = self.q * np.sin(2 * np.pi * (self.f0 * t + 0.5 * rate * t * t))
        return out


@pytest.mark.parametrize("n", [1, 3])
def test_a_user_forcing_runs_on_the_fast_path_as_on_the_reference(n):
    # A 20-s sweep through the rig's resonances: the links swing by 46-82 deg.
    # (Over 30 s they reach 103 deg and RK4 at the default step is itself
    # 0.0056 deg off; the sampled torque is not what limits it, see below.)
    times = np.arange(0, 20.001, 0.01)
    mu = bp.PAPER_PARAMS if n == 3 else np.array([0.27, 11.0, 0.12])
    chirp = Chirp(2.0, 0.3, 0.9, 20.0)
    fast = bp.simulate(mu, chirp, times)
    scipy = bp.simulate(mu, chirp, times, backend="scipy")
    assert fast.success and scipy.success
    # The bound for a user forcing at the default step (measured:
    # 0.0018 deg for three links).
    assert np.rad2deg(np.abs(fast.angles - scipy.angles).max()) <= 0.005
    # It is driven: tens of degrees, not the zero torque of a silent fallback.
    assert np.rad2deg(np.abs(scipy.angles).max()) > 10


class UserSine(bp.Forcing):
    """The built-in sine drive, written as a user would, without a compiled form."""

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        out = np.zeros(np.shape(t) + (n_links,))
        out[..., 0] = 2.0 * np.sin(2 * np.pi * 0.6 * np.asarray(t, dtype=float) + 0.163)
        return out


def test_a_sampled_user_drive_equals_the_compiled_one():
    # The sampled torque is read at RK4's stage times, which fall on the
    # sampling grid when the steps are aligned: the two agree to rounding.
    times = np.arange(0, 100.001, 0.01)
    user = bp.simulate(bp.PAPER_PARAMS, UserSine(), times)
    builtin = bp.simulate(bp.PAPER_PARAMS, bp.SineWave(2.0, 0.6, 0.163), times)
    assert np.rad2deg(np.abs(user.angles - builtin.angles).max()) < 1e-9


def test_a_forcing_without_joint_torques_is_refused_when_defined():
    with pytest.raises(TypeError, match="must define joint_torques"):
        class Silent(bp.Forcing):  # noqa: F841 - defining it is the test
            pass


def test_periodic_drives_share_a_public_base():
    assert isinstance(bp.SquareWave(1.0, 0.5), bp.PeriodicDrive)
    assert isinstance(bp.SineWave(1.0, 0.5), bp.PeriodicDrive)
    assert not isinstance(bp.NoForcing(), bp.PeriodicDrive)
    with pytest.raises(ValueError, match="act on a periodic drive"):
        bp.simulate(bp.PAPER_PARAMS, Chirp(1.0, 0.3, 0.9, 10.0), [0.0, 0.1],
                    extensions={"forcing_lag": 0.01})


def test_the_plain_model_follows_every_change_of_the_registry():
    # The plain model is cached per registry.  Keyed by the ids of the effects, it was
    # handed out stale once a new effect took the id of one unregistered before (in
    # tests/test_saved_model.py's sequence; ids are reused only when the memory is, so
    # this loop does not force it): it lacked the new effect's name.  The key is now the
    # registry's count of changes; this holds the contract, whatever the key.
    from bayespend.model.extensions import Extensions, is_registered, unregister
    from bayespend.model.torque_terms import BasisFactor, register_torque_term

    def register_check_unregister(harmonic):
        # The effect is freed on return, so the next one may take its id.
        name = register_torque_term(BasisFactor("cos", 3, 1, harmonic)).name
        try:
            assert name in Extensions.from_dict(None, 3).coefficients
        finally:
            unregister(name)
        assert name not in Extensions.from_dict(None, 3).coefficients
        assert not is_registered(name)

    for harmonic in range(2, 42):
        register_check_unregister(harmonic)
