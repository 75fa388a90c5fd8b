"""From misfit to cause: hidden effects must be found, clean records must name nothing.

Every hidden-effect record is 20 s of the reference experiment (0.6 Hz) at
0.1 deg noise, generated at a finer step (0.0025 s) than the fits use, with
one extension hidden in it.  A case is keyed by (effect, seed): its placement,
magnitude and noise come from a generator seeded by a stable hash of the
effect's name and the seed, so adding an effect adds its own cases and
leaves every other one as it was.  The
magnitude ranges are what this record can show: measured with the
diagnosis, the lower ends leave the baseline at 1.03x (a sensor gain of
0.02 in channel 2, since raised to the power study's minimal detectable
effect) to 2x (an offset of 0.003 rad) the noise floor, all
structured, with delta BIC of 150 to 4000 for the right extension.

A stiffness in joint 1 has its own range, ten times larger: M1 absorbs most
of it, its gravity torque ``M1 sin(psi1)`` being the same to first order in
the angle (1 N m/rad, 9 % of M1, leaves the baseline at 1.07x the floor, and
a gain of sensor 1 explains it almost as well).
"""

import json
import zlib

import numpy as np
import pytest

import bayespend as bp
from bayespend.analysis.candidates import candidate_parameters, diagnosis_candidates
from bayespend.analysis.discrepancy import diagnose
from bayespend.model.extensions import EXTENSION_NAMES, extension_parameters, get_effect
from bayespend.model.torque_terms import is_torque_term
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior

from cli_runner import run_bayespend, write_cli_inputs

TIMES = np.arange(2001) * 0.01
GENERATOR_STEP = 0.0025

#: Magnitudes (low, high) of each hidden effect, drawn log-uniformly.
MAGNITUDES = {
    "coulomb_friction": (0.01, 0.02),     # N m
    "quadratic_drag": (0.005, 0.01),      # kg m^2
    "joint_stiffness": (0.2, 0.4),        # N m / rad
    "forcing_lag": (0.01, 0.03),          # s
    "forcing_phase": (-0.03, 0.03),       # rad; |value| >= 0.01 below
    "sensor_offset": (0.003, 0.006),      # rad, either sign
    # Either sign; at least the minimal detectable effect that the power study
    # measured here (0.036 at 20 s and 0.1 deg, README): 0.0205 went unseen.
    "sensor_gain": (0.04, 0.08),
}
#: Joint 1 stiffness, see the module docstring.
JOINT1_STIFFNESS = (1.0, 2.0)
#: The effects hidden, by name: a new extension gets its cases by joining
#: this list (and MAGNITUDES), without changing the cases of the others.
HIDDEN_EFFECTS = ["coulomb_friction", "quadratic_drag", "joint_stiffness", "forcing_lag",
                  "forcing_phase", "sensor_offset", "sensor_gain"]
#: Registered extensions not hidden here yet, with the reason.
NOT_HIDDEN = {
    # 0.02 N m in joint 2 or 3 leaves no discrepancy on this record (one seed).
    "stribeck_friction": "new in the registry; its range near detectability is not measured",
    # Named at 0.01 N m in joint 1 and 0.005 N m in joint 3 (one seed, delta BIC 700-1700,
    # sensor_offset the runner-up): far above detectability, the lower end is not measured.
    "torque_bias": "new in the registry; its range near detectability is not measured",
    # forcing_delay is a candidate only with drives at two or more frequencies: on one
    # record it is forcing_phase exactly (phase - 2 pi freq dt).
    "forcing_delay": "needs records at several drive frequencies; these cases have one",
    # These records start at rest, a start known exactly: a start error is a
    # candidate only for a given or read-off start (test_a_wrong_given_start_...).
    "start_angle_error": "these records start at rest",
    "start_rate_error": "these records start at rest",
}
#: Seed of each effect's first case, and of its others.
FAST_SEEDS = [0]
SLOW_SEEDS = [1, 2, 3]
#: Effects whose first case is in the fast tier, one of each kind (a joint
#: torque, the drive, a sensor); the first cases of the others are slow, with
#: the rest (each diagnosis takes 5-15 s, twice in CI's two passes).
FAST_EFFECTS = ["coulomb_friction", "forcing_lag", "sensor_gain"]


def hidden_case(effect, seed):
    """(parameter name, value, extensions dict, noise seed) of the case (effect, seed).

    The generator is seeded by the CRC-32 of the name, stable across runs and
    Python versions (unlike ``hash``), and the seed.
    """
    rng = np.random.default_rng([zlib.crc32(effect.encode()), seed])
    names = extension_parameters(3, [effect])
    name = names[rng.integers(len(names))]
    low, high = JOINT1_STIFFNESS if name == "joint_stiffness[1]" else MAGNITUDES[effect]
    if effect == "forcing_phase":
        value = float(rng.choice([-1, 1]) * rng.uniform(0.01, high))
    else:
        value = float(np.exp(rng.uniform(np.log(low), np.log(high))))
        if effect.startswith("sensor_"):
            value *= float(rng.choice([-1, 1]))
    if "[" in name:
        index = int(name[name.index("[") + 1:-1]) - 1
        extensions = {effect: [value if i == index else 0.0 for i in range(3)]}
    else:
        extensions = {effect: value}
    return name, value, extensions, int(rng.integers(2 ** 31))


@pytest.fixture(scope="module")
def record_with(reference_mu, drive_06hz, noise_sd):
    """``record_with(extensions, seed)``: a 20 s record at 0.6 Hz with ``extensions`` hidden."""
    def make(extensions, seed):
        return bp.synthetic_record(reference_mu, drive_06hz, TIMES, noise_sd=noise_sd, seed=seed,
                                   extensions=extensions, max_step=GENERATOR_STEP)
    return make


@pytest.fixture(scope="module")
def run(reference_mu, drive_06hz):
    """``run(record, **options)``: the posterior and diagnosis of ``record`` under the drive."""
    def diagnosis(record, **options):
        lp = LogPosterior(Experiment(record, drive_06hz))
        return lp, diagnose(lp, start=reference_mu, seed=0, **options)
    return diagnosis


def check_hidden_effect(effect, seed, record_with, run):
    name, value, extensions, noise_seed = hidden_case(effect, seed)
    _, d = run(record_with(extensions, noise_seed), interval_prob=0.999)
    assert d.discrepancy_detected, (name, value)
    named = d.named_cause
    assert named is not None, (name, value, [c.to_dict() for c in d.ranked[:3]])
    assert list(named["parameters"]) == [name]
    assert named["effect"] == name.split("[")[0]
    # Every coefficient with its unit (radians in the JSON, degrees where people read it).
    assert named["units"] == {name: get_effect(named["effect"]).unit}
    shown = {"rad": "deg", "rad/s": "deg/s"}.get(named["units"][name], named["units"][name])
    assert f" {shown} (" in d.verdict_lines()[0] or not shown, d.verdict_lines()[0]
    # 99.9 % (3.3 sd) intervals: at 95 % seven cases would miss one in three
    # draws of the noise by chance alone, at 99 % one in fifteen.  A bias of a
    # few sd still fails.
    low, high = named["interval"][name]
    assert low <= value <= high, (name, value, named)
    gain = d.gain
    assert gain["extension"] == name
    assert gain["delta_bic"] > 10 and gain["delta_log_likelihood"] > 5
    assert gain["delta_elpd"] > 0
    # Held out, the extended model predicts better than the baseline.
    assert np.mean(gain["heldout_rms_after"]) < np.mean(gain["heldout_rms_before"])


@pytest.mark.parametrize("seed", FAST_SEEDS)
@pytest.mark.parametrize("effect", [
    effect if effect in FAST_EFFECTS else pytest.param(effect, marks=pytest.mark.slow)
    for effect in HIDDEN_EFFECTS])
def test_a_hidden_effect_is_named_with_its_placement_and_value(effect, seed, record_with, run):
    check_hidden_effect(effect, seed, record_with, run)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SLOW_SEEDS)
@pytest.mark.parametrize("effect", HIDDEN_EFFECTS)
def test_more_hidden_effects_are_named(effect, seed, record_with, run):
    check_hidden_effect(effect, seed, record_with, run)


def test_the_hidden_cases_cover_every_effect():
    assert not set(HIDDEN_EFFECTS) & set(NOT_HIDDEN)
    # Torque terms outside the library are registered by diagnoses, not hidden here.
    library = {name for name in EXTENSION_NAMES if not is_torque_term(name)}
    assert set(HIDDEN_EFFECTS) | set(NOT_HIDDEN) == library
    assert set(MAGNITUDES) == set(HIDDEN_EFFECTS)
    assert set(FAST_EFFECTS) <= set(HIDDEN_EFFECTS)
    for effect in HIDDEN_EFFECTS:
        assert hidden_case(effect, 0)[0].split("[")[0] == effect


@pytest.mark.parametrize("effect, seed", [
    ("stribeck_friction", 5),
    # Other draws of the noise: named in each (0.1587-0.1601), on this
    # machine and under the rounding probe; before the step check, whether
    # seed 5 was named depended on the processor.
    *(pytest.param("stribeck_friction", seed, marks=pytest.mark.slow) for seed in (6, 7, 8, 9)),
    # Found on the narrow secant too: a control that the wide ones do not mislead.
    pytest.param("coulomb_friction", 5, marks=pytest.mark.slow)])
def test_a_friction_that_makes_a_joint_stick_is_ranked_first(effect, seed, record_with, run):
    # 0.16 N m in joint 2 makes it stick at reversals, a signature the 2e-3 N m
    # secant misses: a hidden Stribeck friction ranked 15th of 17 on it.  The
    # wide secants (FRICTION_WIDE_STEPS) rank it first and start its refit
    # near the truth, and its refit by continuation reaches the noise floor,
    # so it is named.
    value = 0.16
    _, d = run(record_with({effect: [0.0, value, 0.0]}, seed))
    assert d.ranked[0].parameter == f"{effect}[2]", [c.parameter for c in d.ranked[:5]]
    named = d.named_cause
    assert named is not None and list(named["parameters"]) == [f"{effect}[2]"]
    # At the default step (0.01 s) the fast path simulates the sticking joint
    # 0.018 deg rms off, enough to keep even the true model above the floor
    # (channel 2 at 1.04x): the refit halves the step until its simulation
    # error is a tenth of the floor (refit.STEP_ERROR_SHARE).
    assert d.final.model.max_step < 0.01
    # Within 2 %, not within its interval: the Laplace interval of a sticking
    # friction is narrower than its error (Stribeck: 0.1592, 99.9 % interval
    # +-1.1e-4); a fit of it alone from the truth gives 0.16001 +- 0.00015.
    assert named["parameters"][f"{effect}[2]"] == pytest.approx(value, rel=0.02), named


def test_a_stiffness_that_m1_absorbs_is_named_with_its_rival(record_with, run):
    _, d = run(record_with({"joint_stiffness": [1.0, 0.0, 0.0]}, 13))
    named = d.named_cause
    assert list(named["parameters"]) == ["joint_stiffness[1]"]
    # A gain of sensor 1 also reaches the noise floor, 80 BIC units behind:
    # the diagnosis says so rather than hiding the rival.
    assert "sensor_gain[1]" in named["alternatives"]
    assert named["alternatives"]["sensor_gain[1]"] > 10
    assert any("sensor_gain[1] also brings" in line for line in d.summary_lines())


def test_a_clean_record_names_nothing(record_with, run):
    lp, d = run(record_with({}, 7))
    assert not d.discrepancy_detected
    assert d.named_cause is None and not d.unexplained
    np.testing.assert_array_less(d.residual_rms, 1.1 * d.noise_floor)
    # The best candidates are still refitted, and gain nothing decisive.
    assert d.ranked[0].delta_bic is not None and d.ranked[0].delta_bic < 10


@pytest.mark.slow  # 12 s (its search outside the library); the real triple's is the fast tier's
def test_an_effect_outside_the_library_is_unexplained(record_with, run):
    # A slow drift of the second sensor (0.4 deg over the record): an offset
    # explains part of it but leaves structured residuals.
    record = record_with({}, 8)
    drift = np.zeros_like(record.angles)
    drift[:, 1] = np.deg2rad(0.4) * (TIMES / TIMES[-1] - 0.5)
    drifted = bp.Record(times=record.times, angles=record.angles + drift)
    _, d = run(drifted)
    assert d.discrepancy_detected
    assert d.named_cause is None
    assert d.unexplained
    assert any("channel 2" in f for f in d.to_dict()["findings_after"])


def test_candidates_follow_the_forcing_and_the_free_parameters(record_with, drive_06hz):
    record = record_with({}, 9)
    lp = LogPosterior(Experiment(record, drive_06hz), free_extensions=["sensor_gain[1]"])
    names = candidate_parameters(lp)
    assert "sensor_gain[1]" not in names and "forcing_lag" in names
    # Every library coefficient but the free one, forcing_delay (one drive
    # frequency) and the six start errors (the record starts at rest).
    library = [n for n in extension_parameters(3) if not is_torque_term(n.split("[")[0])]
    assert "forcing_delay" not in names and not any(n.startswith("start_") for n in names)
    assert len(names) == len(library) - 2 - 6
    free_swing = bp.Record(times=TIMES[:200], angles=record.angles[:200])
    lp = LogPosterior(Experiment(free_swing, bp.NoForcing(), initial_state="record"))
    assert "forcing_lag" not in candidate_parameters(lp)
    assert "start_rate_error[3]" in candidate_parameters(lp)


@pytest.mark.parametrize("candidates, message", [
    (["friction"], "unknown extension"),
    (["coulomb_friction[4]"], "not an extension parameter"),
    ([], "no candidates"),
])
def test_bad_candidates_are_refused(candidates, message, record_with, drive_06hz):
    lp = LogPosterior(Experiment(record_with({}, 9), drive_06hz))
    with pytest.raises(ValueError, match=message):
        diagnose(lp, candidates=candidates)


def test_bad_options_are_refused(record_with, drive_06hz):
    lp = LogPosterior(Experiment(record_with({}, 9), drive_06hz))
    for options, message in [({"interval_prob": 1.0}, "interval_prob"),
                             ({"heldout_fraction": 0.6}, "heldout_fraction"),
                             ({"n_confirm": 0}, "n_confirm")]:
        with pytest.raises(ValueError, match=message):
            diagnose(lp, **options)


@pytest.mark.files  # what the command writes; the numbers of a diagnosis are the tests' above
def test_cli_diagnose_writes_the_diagnosis(tmp_path, record_with, drive_06hz, reference_mu):
    name, value, extensions, seed = "coulomb_friction[3]", 0.015, {"coulomb_friction": [0, 0, 0.015]}, 11
    # 10 s: the friction's score is still thousands (1.1e4 on 20 s), at half the cost.
    record = record_with(extensions, seed).select(end=10.0)
    data, params = write_cli_inputs(tmp_path, record, drive_06hz, reference_mu)
    out = tmp_path / "diag"
    done = run_bayespend("diagnose", data, "--freq", "0.6", "--start", params, "--out", out,
                         "--candidates", "coulomb_friction,sensor_offset", "--quiet",
                         cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    result = json.loads((out / "diagnosis.json").read_text())
    for key in ("discrepancy_detected", "noise_floor", "residual_rms", "ranked_causes",
                "named_cause", "unexplained", "gain"):
        assert key in result
    assert result["discrepancy_detected"] is True and result["unexplained"] is False
    assert len(result["noise_floor"]) == 3 and len(result["residual_rms"]) == 3
    assert len(result["ranked_causes"]) == 6
    assert set(result["ranked_causes"][0]) >= {"effect", "where", "score", "delta_bic",
                                               "explained_fraction"}
    named = result["named_cause"]
    assert (named["effect"], named["where"]) == ("coulomb_friction", "joint 3")
    # The 95 % interval misses the truth one time in twenty; 4 of its sd do not.
    low, high = named["interval"][name]
    sd = (high - low) / (2 * 1.96)
    assert abs(named["parameters"][name] - value) < 4 * sd
    assert set(result["gain"]) >= {"delta_log_likelihood", "delta_bic", "delta_elpd",
                                   "heldout_rms_before", "heldout_rms_after"}
    for png in ("causes", "residuals_baseline", "residuals_extended", "residual_analysis_baseline"):
        assert (out / f"{png}.png").stat().st_size > 0
    assert "Named cause: coulomb_friction at joint 3" in (out / "diagnosis.md").read_text()
    assert "coulomb_friction at joint 3" in done.stdout


def test_cli_diagnose_refuses_unknown_candidates(tmp_path, record_with):
    data = tmp_path / "record.csv"
    bp.write_record(data, record_with({}, 12))
    done = run_bayespend("diagnose", data, "--freq", "0.6", "--out", tmp_path / "d",
                         "--candidates", "magic", cwd=tmp_path)
    assert done.returncode == 2
    assert "unknown extension" in done.stderr and "Traceback" not in done.stderr


def test_the_real_triple_pendulum_misfit_is_unexplained():
    # The real rig (first 5 s, 100 Hz, M1 fixed for the free swing's scale):
    # the plain model misses it by 100-500x the noise floor, and no single
    # extension of the library brings it there -- which is what must be said.
    # One step of the path here, and no search outside the library (the
    # whole path and the search: the slow test below).
    record = bp.real_record(3).select(end=5.0, every=10)
    lp = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="record"),
                      fixed={"M1": 11.02})
    d = diagnose(lp, seed=0, max_terms=1, outside_library=False)
    assert d.discrepancy_detected
    assert np.all(d.residual_rms > 50 * d.noise_floor)
    assert d.named_cause is None and d.unexplained
    assert "forcing_lag" not in {c.parameter for c in d.ranked}
    # A refit holds the baseline, so it is never reported as fitting worse.
    # (A refit pinned at zero sits 1e-9 of its prior width inside: -3e-5 here.)
    assert all(c.delta_log_likelihood > -1e-3 for c in d.ranked if c.refit is not None)


@pytest.mark.slow
def test_the_real_triple_pendulum_path_improves_held_out_rms_at_every_step():
    # Issue "Diagnose real rigs": the path on 5 s at 100 Hz.  Its numbers go in
    # the closing note; here every kept step must be decisive and predict the
    # held-out quarter better than the step before.
    record = bp.real_record(3).select(end=5.0, every=10)
    lp = LogPosterior(Experiment(record, bp.NoForcing(), initial_state="record"),
                      fixed={"M1": 11.02})
    d = diagnose(lp, seed=0)
    path = d.to_dict()["path"]
    assert len(path) >= 2
    for before, after in zip(path[:-1], path[1:]):
        assert after["delta_bic"] > 10
        # The rms over every held-out sample and channel.
        assert np.sum(np.square(after["heldout_rms"])) < np.sum(np.square(before["heldout_rms"]))


def disturbed_record(mu, drive, noise_sd):
    """TIMES of ``drive`` plus 0.03 N m at 1.37 Hz on joint 2 (not a drive harmonic).

    Generated as a tabulated torque at 1 ms; the record holds the angles alone,
    so a model fitted to it knows only ``drive``.
    """
    fine = np.arange(round(TIMES[-1] / 0.001) + 1) * 0.001
    torques = np.zeros((fine.size, 3))
    torques[:, 0] = drive.joint_torques(fine, 3)[:, 0]
    torques[:, 1] = 0.03 * np.sin(2 * np.pi * 1.37 * fine)
    record = bp.synthetic_record(mu, bp.TabulatedTorque(fine, torques), TIMES,
                                 noise_sd=noise_sd, seed=14)
    return bp.Record(times=record.times, angles=record.angles)


@pytest.mark.slow
def test_a_disturbance_torque_outside_the_library_is_unexplained(reference_mu, drive_06hz,
                                                                    noise_sd, run):
    _, d = run(disturbed_record(reference_mu, drive_06hz, noise_sd))
    assert d.discrepancy_detected and d.unexplained and d.named_cause is None


def test_no_stiffness_or_gain_where_a_link_turns_over():
    # Link 2 turns over (unwrapped past a turn, as video-tracked rigs do):
    # joint 2 and channel 2 lose the stiffness and the gain, nothing else.
    times = np.arange(0, 5.001, 0.01)
    angles = np.stack([0.3 * np.sin(times), 4.0 * times, 0.2 * np.sin(2 * times)], axis=1)
    lp = LogPosterior(Experiment(bp.Record(times=times, angles=angles), bp.NoForcing()))
    names = candidate_parameters(lp)
    assert "joint_stiffness[2]" not in names and "sensor_gain[2]" not in names
    # Joint 3 turns too (psi3 - psi2 spans 20 rad); joint 1 and channels 1, 3 do not.
    assert "joint_stiffness[3]" not in names
    assert {"joint_stiffness[1]", "sensor_gain[1]", "sensor_gain[3]",
            "coulomb_friction[2]", "sensor_offset[2]"} <= set(names)


def test_a_wrong_given_start_is_named_as_a_start_error():
    # A free swing whose given start is 0.05 rad/s off in link 2's rate: the
    # misfit it leaves (1.4x the floor in channel 2) is the start's, not a
    # torque's, and the diagnosis says so with the value (truth -0.05).
    times = np.arange(0, 5.0001, 0.01)
    y0 = np.array([0.6, 0.3, -0.2, 0.0, 0.0, 0.0])
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.NoForcing(), times, y0=y0,
                                 noise_sd=np.deg2rad(0.1), seed=5, max_step=GENERATOR_STEP)
    given = y0 + np.array([0, 0, 0, 0, 0.05, 0])
    lp = LogPosterior(Experiment(record, bp.NoForcing(), initial_state=given),
                      fixed={"M1": bp.PAPER_PARAMS[6]})
    d = diagnose(lp, start=bp.PAPER_PARAMS, seed=0)
    assert d.final.chosen == ["start_rate_error[2]"] and not d.unexplained
    (low, high), = d.named_cause["interval"].values()
    assert low < -0.05 < high and d.named_cause["where"] == "link 2 start"


def test_start_errors_are_candidates_only_where_the_start_is_given():
    times = np.arange(0, 1.0001, 0.01)
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.NoForcing(), times,
                                 y0=[0.3, 0, 0, 0, 0, 0], seed=1)
    starts = {mode: {c for c in candidate_parameters(LogPosterior(
        Experiment(record, bp.NoForcing(), initial_state=mode))) if c.startswith("start_")}
        for mode in ("record", "rest", "estimate")}
    assert len(starts["record"]) == 6 and starts["rest"] == starts["estimate"] == set()
    two = LogPosterior([Experiment(record, bp.NoForcing(), initial_state="record", name=name)
                        for name in ("a", "b")])
    assert not any(c.startswith("start_") for c in candidate_parameters(two))


def test_window_starts_read_off_a_noisy_record_are_named_as_the_cause():
    # The model is exact, but the windows after the first start where the
    # smoothed noisy record puts them: on a swing from 1.2 rad the misfit
    # that leaves (1.5-3.2x the floor) is the starts', one candidate for all.
    from bayespend.analysis.candidates import WINDOW_STARTS

    times = np.arange(0, 6.0001, 0.01)
    y0 = np.array([1.2, 0.8, -0.6, 0.0, 0.0, 0.0])
    record = bp.synthetic_record(bp.PAPER_PARAMS, None, times, y0=y0, noise_sd=np.deg2rad(0.1),
                                 seed=3, max_step=GENERATOR_STEP)
    lp = LogPosterior(Experiment(record, None, initial_state=y0, window=1.5),
                      fixed={"M1": bp.PAPER_PARAMS[6]})
    assert WINDOW_STARTS in diagnosis_candidates(lp)
    d = diagnose(lp, start=bp.PAPER_PARAMS, seed=0)
    assert d.final.chosen == [WINDOW_STARTS] and not d.unexplained
    assert d.named_cause["effect"] == WINDOW_STARTS and "3 windows" in d.named_cause["formula"]
    assert d.final.model.experiments[0].window_states == "estimate"
    path = json.loads(json.dumps(d.to_dict()))["path"]  # plain JSON, no NaN
    assert path[1]["effect"] == WINDOW_STARTS and path[1]["value"] is None
    with pytest.raises(ValueError, match="cannot be a candidate here"):
        diagnosis_candidates(LogPosterior(Experiment(record, None, initial_state=y0)),
                             WINDOW_STARTS)


def test_a_named_term_whose_fit_ends_on_a_default_bound_is_refitted_with_the_bound_widened(tmp_path):
    # A Coulomb friction of 0.015 N m in joint 3 (10 s at 0.6 Hz, 0.1 deg noise) makes the
    # start from the data put c2 at 1.2e-4, 20 times below the rig's 0.0025: the default prior
    # [1.2e-5, 1.2e-3] excludes it.  The model with the friction named then held c2 on the upper
    # bound, 1.07 noise floors and "unexplained", and reached for a term outside the library.
    record = bp.synthetic_record(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.6, 0.163),
                                 np.arange(1001) * 0.01, noise_sd=np.deg2rad(0.1), seed=0,
                                 extensions={"coulomb_friction": [0.0, 0.0, 0.015]})
    bp.write_record(tmp_path / "rec.csv", record)
    done = run_bayespend("diagnose", "rec.csv", "--out", "diag", "--quiet", cwd=tmp_path)
    assert done.returncode == 0, done.stderr  # explained
    model = bp.load_model(tmp_path / "diag")
    assert model.free_extensions == ("coulomb_friction[3]",)
    low, high = model.priors["c2"].bounds()
    assert low < bp.PAPER_PARAMS[10] < high
    np.testing.assert_allclose(model.values["c2"], bp.PAPER_PARAMS[10], rtol=0.2)
    np.testing.assert_allclose(model.values["coulomb_friction[3]"], 0.015, rtol=0.05)
