"""Terms outside the physical library: found in form through output sensitivities.

Three terms are planted in records of the reference experiment (0.6 Hz,
0.1 deg noise, generated at a finer step than the fits use), each with the
library effect that would name it removed from the candidates or with none
that could:

- a Stribeck friction in joint 2 (``stribeck_friction`` removed);
- a detent torque ``-k sin(6 (psi3 - psi2))`` in joint 3.  The joint's
  relative angle swings over +-0.58 rad, so the torque reverses within the
  swing (at +-pi/6 = 0.52 rad): no stiffness mimics it.  Six is the only
  harmonic of the library that does (pi/5 = 0.63 rad is outside the swing);
- a constant torque bias in joint 2 (``torque_bias`` removed).  To first
  order in the swing a constant torque is a constant offset of the angles:
  at 0.005 N m, three sensor offsets bring the residuals to the noise floor
  (seeds 24-26), and the diagnosis is right to stop there; at 0.01 N m they
  leave 1.07-1.09 times the floor in channel 2.

The magnitudes are near what the record shows, as those of the hidden
library effects in tests/test_discrepancy.py: on 20 s each leaves the
baseline at 1.06 to 1.55 times the noise floor in its worst channel
(Stribeck 0.05 N m: 1.06; detent 0.01 N m: 1.36; bias 0.01 N m: 1.55).
A Stribeck friction of 0.02 N m leaves no discrepancy at all on 20 s.

Negative controls: a clean record proposes nothing; a torque at 1.37 Hz
(no drive harmonic, no function of the state) stays unexplained or is
reported as outside the library; a slow drift of a sensor stays unexplained.
"""

import math

import numpy as np
import pytest

import bayespend as bp
import bayespend.analysis.missing_term as missing_term
from bayespend.model.extensions import term
from bayespend.analysis.candidates import candidate_parameters
from bayespend.analysis.discrepancy import diagnose
from bayespend.analysis.path_search import PathSearch
from bayespend.analysis.refit import analyse_records
from bayespend.model.extensions import (EXTENSION_NAMES, Effect, parse_extension_parameter,
                                        register, unregister)
from bayespend.model.torque_terms import (BasisFactor, is_torque_term, register_torque_term,
                                          torque_term_factors)
from bayespend.inference.fit import fit
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior
from bayespend.analysis.missing_term import basis_library, candidate_torque_terms, search_torque_terms
from bayespend.model.priors import Uniform
from test_discrepancy import GENERATOR_STEP, TIMES, disturbed_record

#: The fast tier's records: the first 10 s of the reference experiment.
SHORT_TIMES = TIMES[:1001]
#: The detent: -k sin(DETENT_HARMONIC (psi3 - psi2)) in joint 3.
DETENT = BasisFactor("sin", 3, 2, 6)
#: 99.9 % intervals, as in tests/test_discrepancy.py: with a dozen intervals
#: checked here, 95 % ones would miss one by chance about every other run;
#: a bias of a few sd still fails.
INTERVAL_PROB = 0.999


#: Torque terms a test registers leave the global registry after it.
pytestmark = pytest.mark.usefixtures("no_new_torque_terms")


def planted_record(times, extensions, seed, drive):
    return bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.deg2rad(0.1),
                               seed=seed, extensions=extensions, max_step=GENERATOR_STEP)


def quick_start(lp, truth):
    """The search's starting point without the library path: the model fitted from ``truth``."""
    result = fit(lp, dict(zip(lp.mu_names, truth)), continuation=False, final_nelder_mead=False)
    analyses, _ = analyse_records(lp, result.theta)
    search = PathSearch.start(lp, analyses)
    return search, search.state(lp, result, [], analyses, step=0, cause=None)


def covers(result, name, value):
    """Whether the Laplace interval of ``name`` at INTERVAL_PROB holds ``value``."""
    z = 3.2905  # the normal quantile of 0.9995
    sd = result.sd[name]
    return abs(result.values[name] - value) <= z * sd, (result.values[name], sd, value)


def check_found(d, factors, joint, value):
    """The diagnosis names the planted function in its joint, refitted, its interval over ``value``."""
    assert d.discrepancy_detected and not d.unexplained
    terms = d.outside_library_terms
    assert len(terms) == 1, (terms, d.to_dict()["path"])
    (t,) = terms
    effect, index = parse_extension_parameter(t["parameter"], 3)
    assert torque_term_factors(effect) == tuple(factors) and index + 1 == joint, t
    low, high = t["interval"]
    assert t["interval_prob"] == INTERVAL_PROB and low <= value <= high, t
    assert t["delta_bic"] > 10 and t["outside_library"]
    # The final model holds the term and no library effect: the ones that mimicked
    # it on the way were dropped by the backward step.
    assert d.final.chosen == [t["parameter"]], d.final.chosen
    # Said so in the verdict, and in diagnosis.json.
    assert any("outside the physical library" in line for line in d.verdict_lines())
    out = d.to_dict()
    assert out["outside_library_terms"] == terms and out["outside_library_search"]["added"]
    return t


# -- the library and its candidates -------------------------------------------------------------

def test_every_library_function_is_a_candidate_in_every_joint(reference_mu, drive_06hz):
    record = planted_record(SHORT_TIMES[:201], {}, 1, drive_06hz)
    lp = LogPosterior(Experiment(record, drive_06hz))
    names = candidate_torque_terms(lp)
    # 210 functions in 3 joints, less the model's own: each joint's rate (its
    # damping c_j) and sin(psi1) in joint 1 (the gravity torque M1 sin(psi1)).
    assert len(basis_library(3, driven=True)) == 210
    assert len(names) == 3 * 210 - 4 == len(set(names))
    assert "torque_term_rate_psi2_psi1[2]" not in names
    assert "torque_term_sin1_psi1[1]" not in names and "torque_term_sin1_psi1[2]" in names
    assert {"torque_term_sin6_psi3_psi2[3]", "torque_term_stribeck_psi2_psi1[2]",
            "torque_term_const[1]", "torque_term_drive_x_cos1_psi1[1]"} <= set(names)
    assert all(is_torque_term(parse_extension_parameter(n, 3)[0]) for n in names)
    # A free library effect removes its copy; without a drive, the drive's terms go.
    lp = LogPosterior(Experiment(record, drive_06hz),
                      free_extensions=["torque_bias[2]", "coulomb_friction[3]"])
    names = set(candidate_torque_terms(lp))
    assert "torque_term_const[2]" not in names and "torque_term_const[1]" in names
    assert "torque_term_sign_psi3_psi2[3]" not in names
    free = LogPosterior(Experiment(record, bp.NoForcing()))
    assert len(candidate_torque_terms(free)) == 3 * 194 - 4
    # Library candidates of a diagnosis never include them.
    assert not any(is_torque_term(n.split("[")[0]) for n in candidate_parameters(lp))


# -- found in form: the fast tier ---------------------------------------------------------------

def test_a_detent_is_found_in_form_through_its_output_sensitivity(drive_06hz):
    # 10 s, a detent of 0.01 N m: the baseline is 1.5x the noise floor in
    # channel 3.  The search alone (no library path): about 5 s here.
    k = 0.01
    detent = register_torque_term(DETENT)
    record = planted_record(SHORT_TIMES, {detent.name: [0.0, 0.0, -k]}, 21, drive_06hz)
    lp = LogPosterior(Experiment(record, drive_06hz))
    search, state = quick_start(lp, bp.PAPER_PARAMS)
    assert not state.reaches_noise_floor
    registered = set(EXTENSION_NAMES)
    path = [state]
    end, found = search_torque_terms(search, state, path)
    # Two rounds: the one that finds the detent, and one more at the floor's
    # estimate, where nothing else is decisive (docs/design.md §4.3).
    assert found.n_candidates == 626 and found.failed == [] and found.rounds == 2
    # One term, the planted function in joint 3, and the residuals at the noise floor.
    assert found.added == [f"{detent.name}[3]"] and found.stopped == "noise floor"
    assert end.reaches_noise_floor and end.delta_bic > 10 and path[-1] is end
    ok, numbers = covers(end.fit, f"{detent.name}[3]", -k)
    assert ok, numbers
    # The candidates it did not keep left the registry.
    assert set(EXTENSION_NAMES) == registered


def _nan_term(t, y, n, j, coef, par, drive):
    return coef * math.nan


#: A candidate whose simulation fails whenever its coefficient is not zero.
FAILING = Effect("toy_failing", "joint", "N m", "nan", prior=Uniform(-1.0, 1.0),
                 secant_step=1e-3, kernel_term=term(_nan_term),
                 numpy_term=lambda t, psi, omega, coef, s, drive: coef * np.nan)


@pytest.fixture
def failing():
    register(FAILING)
    yield FAILING
    unregister(FAILING.name)


def test_a_candidate_whose_simulation_fails_is_skipped_and_counted(failing, drive_06hz,
                                                                   monkeypatch):
    k = 0.01
    detent = register_torque_term(DETENT)
    record = planted_record(SHORT_TIMES, {detent.name: [0.0, 0.0, -k]}, 21, drive_06hz)
    lp = LogPosterior(Experiment(record, drive_06hz))
    search, state = quick_start(lp, bp.PAPER_PARAMS)
    # The library replaced by two candidates: the failing one, and the detent.
    monkeypatch.setattr(missing_term, "candidate_torque_terms",
                        lambda model: ["toy_failing[2]", f"{detent.name}[3]"])
    end, found = search_torque_terms(search, state, [state])
    assert found.failed == ["toy_failing[2]"] and found.n_candidates == 2
    assert found.added == [f"{detent.name}[3]"] and end.reaches_noise_floor


# -- found in form by the whole diagnosis: the slow tier ----------------------------------------

def diagnose_planted(drive, extensions, seed, without=None):
    """Diagnose 20 s with ``extensions`` planted, the library effect ``without`` not a candidate."""
    lp = LogPosterior(Experiment(planted_record(TIMES, extensions, seed, drive), drive))
    candidates = [n for n in candidate_parameters(lp) if n.split("[")[0] != without]
    return diagnose(lp, start=bp.PAPER_PARAMS, seed=0, candidates=candidates,
                    interval_prob=INTERVAL_PROB)


@pytest.mark.slow
def test_a_stribeck_friction_outside_the_candidates_is_found_in_form(drive_06hz):
    # 0.05 N m in joint 2: 1.06x the floor.  The basis function is
    # exp(-(w / 0.1)^2) tanh(w / eps), the library's Stribeck friction with
    # the opposite sign: its coefficient is -S.
    S = 0.05
    d = diagnose_planted(drive_06hz, {"stribeck_friction": [0.0, S, 0.0]}, 22,
                         without="stribeck_friction")
    check_found(d, [BasisFactor("stribeck", 2, 1)], 2, -S)


@pytest.mark.slow
def test_a_detent_is_found_in_form_by_the_diagnosis(drive_06hz):
    # 0.01 N m: 1.36x the floor in channel 3.  The library's effects that
    # mimic part of it on the way (a stiffness, gains) are dropped once it is in.
    k = 0.01
    detent = register_torque_term(DETENT)
    d = diagnose_planted(drive_06hz, {detent.name: [0.0, 0.0, -k]}, 23)
    check_found(d, [DETENT], 3, -k)


@pytest.mark.slow
def test_a_torque_bias_outside_the_candidates_is_found_in_form(drive_06hz):
    # 0.01 N m in joint 2: 1.55x the floor in channel 2; sensor offsets
    # explain most of it first (see the module docstring) and are dropped.
    b = 0.01
    d = diagnose_planted(drive_06hz, {"torque_bias": [0.0, b, 0.0]}, 24, without="torque_bias")
    check_found(d, [BasisFactor("const")], 2, b)
    summary = "\n".join(d.summary_lines())
    assert "## Outside the physical library" in summary and "joint 2 torque: " in summary


# -- negative controls -----------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("seed", [31, 32, 33])
def test_a_clean_record_proposes_nothing(drive_06hz, seed):
    d = diagnose_planted(drive_06hz, {}, seed)
    assert not d.discrepancy_detected and not d.unexplained
    assert d.outside is None and d.outside_library_terms == [] and d.named_causes == []
    assert d.to_dict()["outside_library_search"] is None


@pytest.mark.slow
def test_a_torque_at_a_frequency_of_its_own_is_unexplained_or_outside_the_library(
        reference_mu, drive_06hz, noise_sd):
    # 0.03 N m at 1.37 Hz on joint 2 (not a drive harmonic, not a function of
    # the state), as a tabulated torque the fitted model does not know.
    lp = LogPosterior(Experiment(disturbed_record(reference_mu, drive_06hz, noise_sd), drive_06hz))
    # The library path is cut at two terms: the whole path on this record is
    # tests/test_discrepancy.py's test of it (an hour here), and this control
    # is about the search outside the library that starts where the path ends.
    d = diagnose(lp, start=reference_mu, seed=0, interval_prob=INTERVAL_PROB, max_terms=2)
    assert d.discrepancy_detected and d.outside is not None
    # Explained only with a term outside the library, said so: never by the
    # library's physical effects alone.
    assert d.unexplained or d.outside_library_terms, d.to_dict()["path"]
    if not d.unexplained:
        assert any("outside the physical library" in line for line in d.verdict_lines())


@pytest.mark.slow
def test_a_sensor_drift_stays_unexplained(reference_mu, drive_06hz, noise_sd):
    # Sensor 2 drifts by 0.4 deg over the record (as in tests/test_discrepancy.py):
    # neither a torque nor any library effect is that.
    record = planted_record(TIMES, {}, 8, drive_06hz)
    drift = np.zeros_like(record.angles)
    drift[:, 1] = np.deg2rad(0.4) * (TIMES / TIMES[-1] - 0.5)
    lp = LogPosterior(Experiment(bp.Record(times=record.times, angles=record.angles + drift),
                                 drive_06hz))
    d = diagnose(lp, start=reference_mu, seed=0, interval_prob=INTERVAL_PROB)
    assert d.discrepancy_detected and d.outside is not None
    assert d.unexplained and d.named_cause is None
