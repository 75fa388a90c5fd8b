"""Several effects at once: the forward path names each, the backward step adds nothing.

Every compound record is 20 s of the reference experiment (0.6 Hz) at
0.1 deg noise, generated at a finer step (0.0025 s) than the fits use, with
two or three effects of different kinds hidden in it.  A case is drawn from
a generator seeded by the seed alone: the kinds, their placements (joint 1
stiffness excluded: M1 absorbs it, see tests/test_discrepancy.py) and
magnitudes.  The magnitude ranges are those of tests/test_discrepancy.py,
near what one effect alone on this record shows.

Also here: the torque basis term (one compiled term, its settings selecting
the function) against the SciPy path, and the clock offset of the drive.
"""

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive
from bayespend.analysis.discrepancy import diagnose
from bayespend.model.extensions import extension_parameters
from bayespend.model.torque_terms import BasisFactor, register_torque_term
from bayespend.inference.experiment import Experiment
from bayespend.inference.laplace import sensitivities
from bayespend.inference.likelihood import LogPosterior

from rounding import lane_bounds
from test_discrepancy import GENERATOR_STEP, TIMES
from test_discrepancy import MAGNITUDES as HIDDEN_MAGNITUDES

# The hidden-effect cases' grid and magnitudes (tests/test_discrepancy.py), for
# the kinds the drawn compound cases combine (the drive phase is not one).
COMPOUND_KINDS = ("coulomb_friction", "quadratic_drag", "joint_stiffness", "forcing_lag",
                  "sensor_offset", "sensor_gain")
MAGNITUDES = {kind: HIDDEN_MAGNITUDES[kind] for kind in COMPOUND_KINDS}
FAST_SEEDS = [0]
SLOW_SEEDS = list(range(1, 21))


#: Torque terms a test registers leave the global registry after it.
pytestmark = pytest.mark.usefixtures("no_new_torque_terms")


def compound_case(seed):
    """(truth: parameter -> value, extensions dict, noise seed) of compound case ``seed``.

    Two effects for even seeds, three for odd ones, of different kinds.
    """
    rng = np.random.default_rng([20240611, seed])
    kinds = [str(k) for k in rng.choice(sorted(MAGNITUDES), size=2 + seed % 2, replace=False)]
    truth, extensions = {}, {}
    for effect in kinds:
        names = [n for n in extension_parameters(3, [effect]) if n != "joint_stiffness[1]"]
        name = names[rng.integers(len(names))]
        low, high = MAGNITUDES[effect]
        value = float(np.exp(rng.uniform(np.log(low), np.log(high))))
        if effect.startswith("sensor_"):
            value *= float(rng.choice([-1, 1]))
        truth[name] = value
        if "[" in name:
            index = int(name[name.index("[") + 1:-1]) - 1
            extensions[effect] = [value if i == index else 0.0 for i in range(3)]
        else:
            extensions[effect] = value
    return truth, extensions, int(rng.integers(2 ** 31))


def run_compound(seed, reference_mu, drive, noise_sd):
    truth, extensions, noise_seed = compound_case(seed)
    record = bp.synthetic_record(reference_mu, drive, TIMES, noise_sd=noise_sd, seed=noise_seed,
                                 extensions=extensions, max_step=GENERATOR_STEP)
    lp = LogPosterior(Experiment(record, drive))
    return truth, diagnose(lp, start=reference_mu, seed=0, interval_prob=0.999)


def check_compound(truth, d):
    """Every planted effect named, in place, its interval over the truth; extras returned."""
    assert d.discrepancy_detected
    named = {name: c for c in d.named_causes for name in c["parameters"]}
    for name, value in truth.items():
        assert name in named, (name, truth, list(named), d.to_dict()["path"])
        # 99.9 % intervals, as in tests/test_discrepancy.py: with 2-3 terms per
        # case and 20 cases, 95 % ones would miss about three times by chance.
        low, high = named[name]["interval"][name]
        assert low <= value <= high, (name, value, named[name])
        effect = name.split("[")[0]
        assert named[name]["effect"] == effect
    return sorted(set(named) - set(truth))


def check_path(truth, d):
    """The path of a compound case: decisive steps, held-out rms improving, all named."""
    extra = check_compound(truth, d)
    assert not extra, (extra, truth)
    assert not d.unexplained and d.named_cause is not None
    out = d.to_dict()
    path = out["path"]
    assert path[0]["parameter"] is None and len(path) >= 1 + len(truth)
    for before, after in zip(path[:-1], path[1:]):
        assert after["delta_bic"] > 10
        assert np.mean(after["heldout_rms"]) < np.mean(before["heldout_rms"])
    assert path[-1]["explained_fraction"] > 0.8
    assert set(out["gain"]["extensions"]) == set(truth)


def test_a_friction_and_a_sensor_offset_are_both_named(reference_mu, drive_06hz, noise_sd):
    # The fast tier's compound case: two effects of different kinds and
    # placements (a joint torque, a channel offset) near detectability on
    # 20 s; 5 s of diagnosis on this machine.  The drawn cases are in the slow tier.
    truth = {"coulomb_friction[2]": 0.015, "sensor_offset[3]": 0.004}
    extensions = {"coulomb_friction": [0.0, 0.015, 0.0], "sensor_offset": [0.0, 0.0, 0.004]}
    record = bp.synthetic_record(reference_mu, drive_06hz, TIMES, noise_sd=noise_sd, seed=5,
                                 extensions=extensions, max_step=GENERATOR_STEP)
    d = diagnose(LogPosterior(Experiment(record, drive_06hz)), start=reference_mu, seed=0,
                 interval_prob=0.999)
    check_path(truth, d)
    assert any(line.startswith("| 1 |") for line in d.summary_lines())


@pytest.mark.slow
@pytest.mark.parametrize("seed", FAST_SEEDS)
def test_a_compound_discrepancy_is_named_term_by_term(seed, reference_mu, drive_06hz, noise_sd):
    # Seed 0 (joint_stiffness[3] and forcing_lag): 340 s on this machine.
    truth, d = run_compound(seed, reference_mu, drive_06hz, noise_sd)
    check_path(truth, d)


@pytest.mark.slow
def test_compound_paths_hold_at_most_one_false_term_in_twenty(reference_mu, drive_06hz,
                                                              noise_sd):
    false_paths = []
    for seed in SLOW_SEEDS:
        truth, d = run_compound(seed, reference_mu, drive_06hz, noise_sd)
        extra = check_compound(truth, d)
        if extra:
            false_paths.append((seed, extra))
    # The bound: a term that was not planted in at most 1 of 20 paths.
    assert len(false_paths) <= 1, false_paths


def test_a_torque_basis_term_simulates_alike_on_both_paths():
    detent = register_torque_term(BasisFactor("sin", 3, 2, 6))
    product = register_torque_term([BasisFactor("drive"), BasisFactor("cos", 1, 0, 1)])
    rate = register_torque_term(BasisFactor("rate_abs", 2, 0))
    assert detent.name == "torque_term_sin6_psi3_psi2"
    assert product.name == "torque_term_drive_x_cos1_psi1"
    assert register_torque_term(BasisFactor("sin", 3, 2, 6)) is detent  # idempotent
    times = np.arange(0, 10.001, 0.01)
    drive = reference_drive(0.6)
    ext = {detent.name: [0, 0, -0.05], product.name: [0, 0.05, 0], rate.name: [0.01, 0, 0]}
    fast = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext, max_step=GENERATOR_STEP)
    scipy = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext, backend="scipy")
    plain = bp.simulate(bp.PAPER_PARAMS, drive, times, max_step=GENERATOR_STEP)
    assert fast.success and scipy.success
    # RK4 at a quarter of the default step: 6e-6 deg from the reference
    # (measured); a wrong function, joint or sign costs degrees.
    assert np.rad2deg(np.abs(fast.angles - scipy.angles).max()) < 1e-3
    assert np.rad2deg(np.abs(fast.angles - plain.angles).max()) > 1.0


def test_a_stribeck_basis_term_is_the_stribeck_friction():
    term = register_torque_term(BasisFactor("stribeck", 2, 1))
    times = np.arange(0, 5.001, 0.01)
    drive = reference_drive(0.6)
    basis = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions={term.name: [0, -0.03, 0]})
    library = bp.simulate(bp.PAPER_PARAMS, drive, times,
                          extensions={"stribeck_friction": [0, 0.03, 0]})
    # One formula written twice: rounding alone, within tests/rounding.py's bound.
    np.testing.assert_allclose(basis.angles, library.angles, rtol=0,
                               atol=lane_bounds(bp.PAPER_PARAMS, library)[0])


def test_a_clock_offset_of_the_drive_is_its_phase_shift():
    times = np.arange(0, 10.001, 0.01)
    drive = reference_drive(0.6)
    dt = 0.05
    delayed = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions={"forcing_delay": dt})
    shifted = bp.simulate(bp.PAPER_PARAMS, drive, times,
                          extensions={"forcing_phase": -2 * np.pi * drive.freq * dt})
    reference = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions={"forcing_delay": dt},
                            backend="scipy")
    np.testing.assert_array_equal(delayed.angles, shifted.angles)
    # The default step, 0.0028 deg from the reference on the reference experiment.
    assert np.rad2deg(np.abs(delayed.angles - reference.angles).max()) < 0.005
    # A batch of different offsets runs as one batch per drive phase.
    batch = bp.simulate_batch(np.array([bp.PAPER_PARAMS] * 3), drive, times,
                              extensions=[{"forcing_delay": dt}, {}, {"forcing_delay": dt}])
    # Rounding alone between the batch kernel and simulate's (its own sin and
    # cos), within tests/rounding.py's bound.
    bound = lane_bounds(bp.PAPER_PARAMS, delayed)[0]
    np.testing.assert_allclose(batch.angles[0], delayed.angles, rtol=0, atol=bound)
    np.testing.assert_allclose(batch.angles[2], delayed.angles, rtol=0, atol=bound)
    assert np.abs(batch.angles[1] - delayed.angles).max() > 1e-3


def test_a_decisive_step_that_predicts_the_held_out_end_worse_is_not_kept():
    # The forward step's rule alone, on stand-ins for the refits: of two
    # decisive refits the better by delta BIC predicts the held-out end worse
    # than the model before it, so the other one is kept and the first is
    # recorded as rejected.
    from types import SimpleNamespace

    from bayespend.analysis.path_search import PathSearch

    heldout = {None: [1.0, 1.0], "a[1]": [0.8, 1.2], "b[1]": [0.9, 1.0]}

    class Search(PathSearch):
        def state(self, model, result, chosen, analyses, *, step, cause, delta_bic=None):
            return SimpleNamespace(model=model, fit=result, chosen=chosen, step=step,
                                   parameter=cause.parameter, delta_bic=delta_bic,
                                   reaches_noise_floor=False, misfit=1.0,
                                   heldout_rms=np.array(heldout[cause.parameter]))

        def _refits(self, state, remaining, min_score=0.0):
            return [], {}

        def widened(self, step):  # no fit to widen the bounds of
            return step

    search = Search(None, weights=np.array([1.0, 2.0]), total=1.0, misfit=1.0, n_confirm=2,
                    heldout_fraction=0.25, max_terms=3, progress=False)
    before = SimpleNamespace(model=SimpleNamespace(extension_names=[]), chosen=[], step=0,
                             reaches_noise_floor=False, heldout_rms=np.array(heldout[None]))
    causes = [SimpleNamespace(parameter=name, delta_bic=bic, analyses=None,
                              refit=SimpleNamespace(values={name: 1.0}))
              for name, bic in (("a[1]", 50.0), ("b[1]", 20.0))]
    models = {name: SimpleNamespace(extension_names=[name]) for name in ("a[1]", "b[1]")}
    path = [before]
    end = search.forward(before, ["a[1]", "b[1]"], path, first_refits=(causes, models))
    # Sums of squares: a 0.64 + 1.44 = 2.08 > 2 before (though better in
    # channel 1); b 0.81 + 1 = 1.81 < 2.
    assert end.parameter == "b[1]" and end.model is models["b[1]"] and len(path) == 2
    assert [r["parameter"] for r in search.rejected] == ["a[1]"]
    assert search.rejected[0]["after_step"] == 0 and search.stopped == "nothing decisive"


# --------------------------------------------------------------------------- weak beside strong

#: What a weak effect adds to the chi-squared of a 20-s record at 0.1 deg
#: (6003 residuals) once the rig's parameters and the strong effect have
#: taken up what they can of it (the linearised profile, below), drawn
#: log-uniformly.  Decisive once alone in the residuals: delta BIC > 10 asks
#: for 18.7, which a noncentral chi-squared of 45 exceeds in 99 % of records;
#: and yet under the detection rule's 1.02 x floor in every channel, which
#: asks for about 80 in one channel of 2001 samples.
WEAK_CHI2 = (45.0, 70.0)
WEAK_SEEDS = list(range(10))


def _placed(effect, value, rng):
    """(name, extensions entry) of ``effect`` at a random placement with coefficient ``value``."""
    names = [n for n in extension_parameters(3, [effect]) if n != "joint_stiffness[1]"]
    name = names[rng.integers(len(names))]
    if "[" not in name:
        return name, value
    index = int(name[name.index("[") + 1:-1]) - 1
    return name, [value if i == index else 0.0 for i in range(3)]


def _profile_chi2(reference_mu, drive, strong_name, strong_entry, extensions, noise_sd):
    """The chi-squared ``extensions`` add beside the strong effect, less what the model absorbs.

    The difference the weak effect makes to the angles, projected off the
    sensitivities of the model the path has after its first step (mu and
    the strong effect's coefficient) at the truth.
    """
    strong = strong_name.split("[")[0]
    base = bp.synthetic_record(reference_mu, drive, TIMES, extensions={strong: strong_entry},
                               max_step=GENERATOR_STEP)
    both = bp.synthetic_record(reference_mu, drive, TIMES,
                               extensions={strong: strong_entry, **extensions},
                               max_step=GENERATOR_STEP)
    lp = LogPosterior(Experiment(base, drive), free_extensions=[strong_name])
    value = strong_entry if not isinstance(strong_entry, list) else max(strong_entry, key=abs)
    theta = lp.to_theta({**dict(zip(lp.mu_names, reference_mu)), strong_name: value})
    _, (jacobian,) = sensitivities(lp, theta)
    jacobian = jacobian.reshape(-1, jacobian.shape[-1])
    signal = (both.angles - base.angles).ravel()
    fitted = jacobian @ np.linalg.lstsq(jacobian, signal, rcond=None)[0]
    return float(np.sum((signal - fitted) ** 2)) / noise_sd ** 2


def weak_beside_strong_case(seed, reference_mu, drive, noise_sd):
    """(truth, extensions, noise seed, the weak one's name) of a strong effect and a weak one.

    The strong one is drawn as :func:`compound_case` draws; the weak one, of
    another kind and at its own random placement, is scaled so that its
    linearised profile chi-squared (:func:`_profile_chi2`) is drawn from
    :data:`WEAK_CHI2`: a small effect moves the angles in proportion to its
    coefficient.
    """
    rng = np.random.default_rng([20261225, seed])
    strong, weak = (str(k) for k in rng.choice(sorted(MAGNITUDES), size=2, replace=False))
    low, high = MAGNITUDES[strong]
    value = float(np.exp(rng.uniform(np.log(low), np.log(high))))
    strong_name, strong_entry = _placed(strong, value, rng)
    unit = MAGNITUDES[weak][0]
    weak_name, unit_entry = _placed(weak, unit, rng)
    chi2 = _profile_chi2(reference_mu, drive, strong_name, strong_entry, {weak: unit_entry},
                         noise_sd)
    sign = float(rng.choice([-1, 1])) if weak.startswith("sensor_") else 1.0
    scale = sign * float(np.sqrt(np.exp(rng.uniform(*np.log(WEAK_CHI2))) / chi2))
    weak_entry = (np.multiply(unit_entry, scale).tolist() if isinstance(unit_entry, list)
                  else unit * scale)
    truth = {strong_name: value, weak_name: unit * scale}
    return truth, {strong: strong_entry, weak: weak_entry}, int(rng.integers(2 ** 31)), weak_name


@pytest.mark.slow
def test_a_weak_effect_beside_a_strong_one_is_named_past_the_floor_estimate(
        reference_mu, drive_06hz, noise_sd):
    # Issue 23: with effects hidden in one record the path named the strong
    # ones and stopped at 1.0025 x the floor estimate, while a refit of the
    # weak one was still decisive.  The floor estimate has its own error
    # (about 1.1 / sqrt(2001) = 2.5 % here), so the path looks once more at
    # the floor and keeps what is decisive and predicts the held-out end better.
    found, missed, extra = [], [], []
    for seed in WEAK_SEEDS:
        truth, extensions, noise_seed, weak = weak_beside_strong_case(seed, reference_mu,
                                                                      drive_06hz, noise_sd)
        record = bp.synthetic_record(reference_mu, drive_06hz, TIMES, noise_sd=noise_sd,
                                     seed=noise_seed, extensions=extensions,
                                     max_step=GENERATOR_STEP)
        d = diagnose(LogPosterior(Experiment(record, drive_06hz)), start=reference_mu, seed=0,
                     interval_prob=0.999)
        chosen = set(d.final.chosen)
        (found if weak in chosen else missed).append((seed, truth, sorted(chosen)))
        if chosen - set(truth):
            extra.append((seed, truth, sorted(chosen)))
    # Measured before the score gate at the floor: 10 of 10 found, none with a
    # term that was not planted; the rule that stopped at the floor estimate
    # found 0 of 10.  With the gate it passes (the count is not printed).  Each case is decisive
    # with probability 0.99 or more (WEAK_CHI2), and the held-out end is a
    # second, noisier test: at 0.95 a case, 8 or more of 10 in 98.8 % of draws.
    assert len(found) >= 8, missed
    assert len(extra) <= 1, extra
