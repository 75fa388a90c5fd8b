"""model.json: a run's model written, read back and used as the run's own, bit for bit.

The cases come from the registries (every built-in effect, every built-in
forcing, every basis kind of a term outside the library), so that an entry
added to one is held to the round trip without a new test.  Each case's
posterior is evaluated at points about its defaults before the file is
written and after it is read in a process where the term outside the
library was unregistered (as in a new process): the log posterior and the
simulated angles must agree exactly, not within a tolerance.
"""

import json

import numpy as np
import pytest

import bayespend as bp
from bayespend.inference.fit import FitResult
from bayespend.inference.saved_model import ModelFileError, SavedModel, load_model
from bayespend.model.extensions import EXTENSION_NAMES, get_effect, unregister
from bayespend.model.forcing import FORCING_TYPES
from bayespend.model.torque_terms import BASIS_KINDS, TORQUE_TERM_PREFIX, BasisFactor, register_torque_term
from reference import reference_drive

TIMES = np.arange(151) * 0.01
BUILT_IN_EFFECTS = [name for name in EXTENSION_NAMES if not name.startswith(TORQUE_TERM_PREFIX)]
BUILT_IN_FORCINGS = ("none", "square", "sine", "table")


def record(seed=0):
    return bp.synthetic_record(bp.PAPER_PARAMS, reference_drive(0.6), TIMES,
                               noise_sd=np.deg2rad(0.2), seed=seed)


def forcing_of(kind):
    if kind == "none":
        return bp.NoForcing()
    if kind == "table":
        return bp.TabulatedTorque(TIMES, 0.5 * np.sin(3.0 * TIMES))
    return FORCING_TYPES[kind](2.0, 0.6, 0.163)


def at_defaults(lp):
    """A FitResult at the posterior's defaults, with an arbitrary positive covariance."""
    theta = lp.to_theta()
    values = {k: float(v) for k, v in lp.to_natural(theta).items()}
    covariance = np.diag(np.linspace(1e-4, 2e-4, lp.n_dim))
    return FitResult(mu=lp.mu(theta), values=values, theta=theta, F=1.0, sigma=np.ones(lp.n_links),
                     covariance=covariance, names=list(lp.names), log_scale=lp.log_scale,
                     n_evaluations=1, converged=True, message="")


def round_trip(lp, tmp_path, *, forget=()):
    """lp's model written and read back (after unregistering ``forget``); the rebuilt lp."""
    result = at_defaults(lp)
    rng = np.random.default_rng(1)
    draws = result.theta + 1e-3 * rng.standard_normal((30, lp.n_dim))
    SavedModel.from_posterior(lp, result, draws=draws, source="sample").save(tmp_path)
    text = (tmp_path / "model.json").read_text()
    for name in forget:
        unregister(name)
    model = load_model(tmp_path)
    assert json.loads(text) == model.to_dict()  # nothing lost or changed on the way
    return model, model.log_posterior(lp.experiments), result


def assert_same_posterior(lp, again):
    assert again.names == lp.names
    thetas = lp.to_theta() + 1e-3 * np.random.default_rng(0).standard_normal((4, lp.n_dim))
    assert np.array_equal(lp(thetas), again(thetas), equal_nan=True)
    before, ok = lp.predict(thetas)
    after, ok_again = again.predict(thetas)
    assert np.array_equal(ok, ok_again) and ok.any()
    for a, b in zip(before, after):
        assert np.array_equal(a, b, equal_nan=True)


@pytest.mark.parametrize("effect", BUILT_IN_EFFECTS)
def test_every_built_in_effect_round_trips_free_and_held(effect, tmp_path):
    e = get_effect(effect)
    free = f"{effect}[2]" if e.per_placement else effect
    held = {}
    others = [n for n in BUILT_IN_EFFECTS if n != effect and get_effect(n).placed_on == "joint"
              and not get_effect(n).needs_periodic_drive]
    if others:  # another effect held at a value: extensions, not only free coefficients
        held = {others[0]: [0.0, 0.0, 2 * get_effect(others[0]).secant_step]}
    lp = bp.LogPosterior([bp.Experiment(record(), forcing_of("square"), name="r")],
                         free_extensions=[free], extensions=held, noise="per_channel")
    model, again, _ = round_trip(lp, tmp_path)
    assert model.free_extensions == (free,)
    assert_same_posterior(lp, again)


@pytest.mark.parametrize("kind", BUILT_IN_FORCINGS)
def test_every_built_in_forcing_round_trips(kind, tmp_path):
    lp = bp.LogPosterior([bp.Experiment(record(), forcing_of(kind), name="r",
                                        initial_state="estimate")], ar1=True)
    model, again, _ = round_trip(lp, tmp_path)
    assert model.fitted_on[0]["forcing"]["type"] == kind
    assert_same_posterior(lp, again)


@pytest.mark.parametrize("kind", sorted(BASIS_KINDS))
def test_every_basis_function_outside_the_library_round_trips_into_a_new_registry(kind, tmp_path):
    factors = (BasisFactor(kind, 3, 2, 2) if kind not in ("const", "drive") else BasisFactor(kind),
               BasisFactor("rate", 2, 1))
    effect = register_torque_term(factors)
    try:
        lp = bp.LogPosterior([bp.Experiment(record(), forcing_of("square"), name="r")],
                             free_extensions=[f"{effect.name}[3]"])
        model, again, _ = round_trip(lp, tmp_path, forget=[effect.name])
        assert bp.model.extensions.is_registered(effect.name)  # registered again by the load
        assert model.torque_terms[effect.name] == factors
        assert_same_posterior(lp, again)
    finally:
        if bp.model.extensions.is_registered(effect.name):
            unregister(effect.name)


def test_a_users_registered_forcing_round_trips_and_predicts_a_record_it_drives(tmp_path):
    from bayespend.inference.prediction import predict

    before = dict(FORCING_TYPES)
    try:
        class Ramp(bp.PeriodicDrive):
            type_name = "test_saved_ramp"

            def _drive(self, t, phase_shift):
                return self.q * ((self.freq * t + self.phase + phase_shift) % 1.0 - 0.5)

        drive = Ramp(2.0, 0.6, 0.1)
        rec = bp.synthetic_record(bp.PAPER_PARAMS, drive, TIMES, noise_sd=np.deg2rad(0.2), seed=3)
        lp = bp.LogPosterior([bp.Experiment(rec, drive, name="r")])
        model, again, _ = round_trip(lp, tmp_path)
        assert model.fitted_on[0]["forcing"] == drive.to_dict()
        assert_same_posterior(lp, again)
        # The model refuses a square drive of its rig and predicts the ramp at the noise
        # (0.2 deg; the start estimated: read off the smoothed record's edge it is 0.5 deg off).
        with pytest.raises(ValueError, match="fitted on test_saved_ramp on joint 1"):
            predict(model, rec, forcing=forcing_of("square"))
        shown = predict(model, rec, forcing=drive, initial_state="estimate")
        assert np.all(np.rad2deg(shown.rms) < 0.25), np.rad2deg(shown.rms)
    finally:
        FORCING_TYPES.clear()
        FORCING_TYPES.update(before)


def test_a_free_swing_keeps_its_scale_convention(tmp_path):
    free = bp.synthetic_record(bp.PAPER_PARAMS, None, np.arange(601) * 0.01,
                               y0=[0.3, -0.2, 0.1, 0, 0, 0],
                               noise_sd=np.deg2rad(0.2), seed=2)
    experiments = [bp.Experiment(free, None, name="swing")]
    lp = bp.LogPosterior(experiments, start=bp.search_start(experiments).estimate)
    model, again, _ = round_trip(lp, tmp_path)
    assert model.scale_reference == lp.scale_reference == "B1"
    assert model.fixed == lp.fixed == again.fixed and lp.fixed["B1"] == 1.0
    assert_same_posterior(lp, again)


def test_the_draws_and_covariance_of_the_model_parameters_are_kept_and_the_states_left_out(tmp_path):
    lp = bp.LogPosterior([bp.Experiment(record(), forcing_of("none"), name="r",
                                        initial_state="estimate")])
    model, again, result = round_trip(lp, tmp_path)
    assert lp.state_names and not set(lp.state_names) & set(model.names)
    keep = [lp.names.index(n) for n in model.names]
    assert np.array_equal(model.covariance, result.covariance[np.ix_(keep, keep)])
    assert model.draws.shape == (30, len(model.names))
    # Draws put back on the posterior: the model's coordinates exactly, the states its defaults.
    thetas = model.draw_thetas(again)
    natural = again.to_natural(thetas)
    for j, name in enumerate(model.names):
        np.testing.assert_allclose(natural[name], model.draws[:, j], rtol=1e-13)


@pytest.mark.parametrize("damage, words", [
    (lambda d: {**d, "format": "other"}, "not a bayespend model file"),
    (lambda d: {**d, "version": 99}, "version 99"),
    (lambda d: {k: v for k, v in d.items() if k != "priors"}, "damaged"),
    (lambda d: {**d, "free_extensions": ["no_such_effect[2]"]}, "no_such_effect"),
    (lambda d: {**d, "torque_terms": {"torque_term_x": {"factors": [{"kind": "cube", "a": 1,
                                                                      "b": 0, "harmonic": 1}]}}},
     "basis kind"),
])
def test_a_damaged_or_foreign_model_file_is_refused_in_words(damage, words, tmp_path):
    lp = bp.LogPosterior([bp.Experiment(record(), forcing_of("square"), name="r")])
    SavedModel.from_posterior(lp, at_defaults(lp)).save(tmp_path)
    data = json.loads((tmp_path / "model.json").read_text())
    (tmp_path / "model.json").write_text(json.dumps(damage(data)))
    with pytest.raises(ModelFileError, match=words):
        load_model(tmp_path)


def test_a_folder_without_a_model_is_refused(tmp_path):
    with pytest.raises(ModelFileError, match="holds no model"):
        load_model(tmp_path)
