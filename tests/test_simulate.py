"""The simulator: the fast path against physics, analytic solutions and the SciPy reference."""

import re

import numpy as np
import pytest

import bayespend as bp
from reference import reference_drive

REFERENCE_TIMES = np.arange(10001) * 0.01  # the reference experiment: 100 s at 0.01 s
REFERENCE_FORCING = reference_drive(0.4)
# Tests of the equations (not of the default accuracy) run the fast path at a
# quarter of the default step: its error then drops 256-fold, to about 2e-5
# deg, so a bound of 1e-3 deg leaves room only for a wrong equation.
FINE_STEP = 0.0025


@pytest.fixture(scope="module")
def reference_run():
    """The reference experiment by the SciPy path (rtol 1e-10: 2e-8 deg from rtol 1e-11)."""
    return bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, REFERENCE_TIMES, backend="scipy",
                       rtol=1e-10, atol=1e-10)


def max_deg(a, b):
    return float(np.rad2deg(np.max(np.abs(a - b))))


def test_fast_path_matches_reference_on_the_reference_experiment(reference_run):
    assert reference_run.success, reference_run.message
    fast = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, REFERENCE_TIMES)
    assert fast.success and fast.status == 0
    assert fast.angles.shape == fast.rates.shape == (10001, 3)
    # The bound.  Measured: 0.0028 deg at the default step of 0.01 s;
    # stepping across the 80 switches instead costs about 1.4 deg.
    assert max_deg(fast.angles, reference_run.angles) <= 0.005
    # The motion is not trivial: the links swing by tens of degrees.
    assert np.rad2deg(np.abs(reference_run.angles).max(axis=0)).min() > 20
    # Evaluations: 4 per step, one step per sample plus one per switch.
    n_switches = REFERENCE_FORCING.breakpoints(0.0, 100.0).size
    assert n_switches == 80
    assert fast.n_rhs == 4 * (10000 + n_switches)


def test_halving_the_step_shows_fourth_order(reference_run):
    # 20 s keeps the comparison in the asymptotic range: the errors at
    # 0.01 / 0.005 / 0.0025 s are far above the reference's own error.
    times = REFERENCE_TIMES[:2001]
    reference = reference_run.angles[:2001]
    errors = [np.max(np.abs(bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times,
                                        max_step=h).angles - reference))
              for h in (0.01, 0.005, 0.0025)]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # Classical RK4: order 4.  Without the split at the switches the order
    # falls to about 1.
    assert np.all((orders > 3.6) & (orders < 4.4)), orders


def test_free_swing_from_nonzero_angles_matches_reference():
    times = np.arange(2001) * 0.01
    y0 = [0.4, -0.3, 0.6, 0.0, 0.5, -1.0]
    fast = bp.simulate(bp.PAPER_PARAMS, None, times, y0=y0)
    reference = bp.simulate(bp.PAPER_PARAMS, None, times, y0=y0, backend="scipy",
                            rtol=1e-11, atol=1e-11)
    np.testing.assert_array_equal(fast.angles[0], y0[:3])
    np.testing.assert_array_equal(fast.rates[0], y0[3:])
    # Measured 1.5e-4 deg for this 20 s swing.
    assert max_deg(fast.angles, reference.angles) < 1e-3


def test_energy_is_conserved_without_damping_and_forcing():
    mu = np.array(bp.PAPER_PARAMS)
    mu[9:] = 0.0
    y0 = [0.5, -0.3, 0.8, 0.0, 0.0, 0.0]
    run = bp.simulate(mu, None, REFERENCE_TIMES, y0=y0)
    energy = bp.energy(mu, run.angles, run.rates)
    # Relative to the energy above the rest state.  RK4 at 0.01 s drifts by
    # 1.4e-4 over these 100 s (4.5e-6 at 0.005 s); a wrong term in the
    # equations shows up at order 1.
    scale = energy[0] + mu[6:9].sum()
    assert np.max(np.abs(energy - energy[0])) / scale < 5e-4
    assert np.max(np.abs(energy - energy[0])) / scale > 0  # the check is not vacuous
    # With damping the energy must fall.
    damped = bp.simulate(bp.PAPER_PARAMS, None, REFERENCE_TIMES, y0=y0)
    damped_energy = bp.energy(bp.PAPER_PARAMS, damped.angles, damped.rates)
    assert damped_energy[-1] < damped_energy[0] - 0.5 * scale


def test_single_link_small_angles_is_the_damped_oscillator():
    B, M, c = 0.05, 1.2, 0.01
    amplitude = 1e-3
    run = bp.simulate([B, M, c], None, REFERENCE_TIMES, y0=[amplitude, 0.0])
    w0 = np.sqrt(M / B)
    zeta = c / (2 * np.sqrt(B * M))
    wd = w0 * np.sqrt(1 - zeta**2)
    t = REFERENCE_TIMES
    expected = amplitude * np.exp(-zeta * w0 * t) * (np.cos(wd * t) + zeta * w0 / wd * np.sin(wd * t))
    # Measured 1.4e-6 of the amplitude: RK4's error; sin(x) - x is 1e-7 here.
    assert np.max(np.abs(run.angles[:, 0] - expected)) < 5e-6 * amplitude


@pytest.mark.parametrize("n", [1, 2])
def test_shorter_chains_match_reference(n):
    rng = np.random.default_rng(n)
    mu = bp.physical_to_params(rng.uniform(0.5, 1.5, n), [0.1] * n, [0.25] * n,
                               [0.005] * n, [0.01] * n)
    times = np.arange(1001) * 0.01
    forcing = bp.SquareWave(0.05, 0.7, 0.3, joint=n)
    fast = bp.simulate(mu, forcing, times, y0=np.r_[[0.2] * n, [0.0] * n], max_step=FINE_STEP)
    reference = bp.simulate(mu, forcing, times, y0=np.r_[[0.2] * n, [0.0] * n],
                            backend="scipy")
    assert fast.angles.shape == (1001, n)
    assert max_deg(fast.angles, reference.angles) < 1e-3


EXTENSION_CASES = {
    "coulomb_friction": {"coulomb_friction": [0.002, 0.001, 0.0005]},
    "quadratic_drag": {"quadratic_drag": [0.01, 0.0, 0.004]},
    "joint_stiffness": {"joint_stiffness": [0.0, 0.3, 0.2]},
    "forcing_lag": {"forcing_lag": 0.05},
    "forcing_phase": {"forcing_phase": 0.2},
}


@pytest.mark.parametrize("name", EXTENSION_CASES)
def test_extensions_match_reference_and_change_the_motion(name):
    times = np.arange(1001) * 0.01
    ext = EXTENSION_CASES[name]
    fast = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, extensions=ext,
                       max_step=FINE_STEP)
    reference = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, extensions=ext,
                            backend="scipy", rtol=1e-10, atol=1e-10)
    plain = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times)
    # tanh(w / 1e-3) is a near-kink at every joint reversal, where RK4 loses
    # its order (measured 1.1e-3 deg at this step): a looser bound there,
    # still a thousandth of the effect (2 deg).
    tolerance = 2e-3 if name == "coulomb_friction" else 1e-3
    assert max_deg(fast.angles, reference.angles) < tolerance
    assert max_deg(fast.angles, plain.angles) > 500 * tolerance


#: Friction cases, with a bound on the fast path's error (deg) at the default step.
#: Measured over 10 s: 0.0016, 0.0043 and 0.0043 deg from DOP853; without the
#: sub-steps near reversals 0.010, 0.051 and 0.117 deg, and 0.0028, 0.014 and
#: 0.014 deg at a global 0.0025 s step.
REVERSAL_CASES = {
    "coulomb2": ({"coulomb_friction": [0.0, 0.01, 0.0]}, 0.0025),
    "stribeck2": ({"stribeck_friction": [0.0, 0.02, 0.0]}, 0.0065),
    "coulomb123": ({"coulomb_friction": [0.005, 0.01, 0.01]}, 0.0065),
}


@pytest.mark.parametrize("case", REVERSAL_CASES)
def test_friction_reversals_are_resolved_at_the_default_step(case):
    # The steps near a joint-rate reversal are taken in sub-steps.
    ext, tolerance = REVERSAL_CASES[case]
    times = np.arange(1001) * 0.01
    fast = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, extensions=ext)
    reference = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, extensions=ext,
                            backend="scipy", rtol=1e-10, atol=1e-10)
    plain = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times)
    assert max_deg(fast.angles, reference.angles) < tolerance
    assert max_deg(reference.angles, plain.angles) > 8 * tolerance  # the effect is seen
    # Less work than the global quarter step it replaces (2.1x and 3.6x the plain model's).
    assert fast.n_rhs < 4 * plain.n_rhs


def test_the_misfit_stays_continuous_in_mu_across_reversals():
    # Whether a step is sub-stepped depends on mu; a hard choice made F jump
    # (9 of 800 second differences over 10x their median, up to 60x, along
    # B1 here; about one log-likelihood unit at 0.1 deg noise).  The blended
    # choice leaves none over 10x.
    times = np.arange(2001) * 0.01
    drive = reference_drive(0.6)
    ext = {"coulomb_friction": [0.0, 0.01, 0.0]}
    data = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext, max_step=0.0025).angles
    data = data + np.random.default_rng(1).normal(0.0, np.deg2rad(0.1), data.shape)
    shifts = np.linspace(-2e-3, 2e-3, 801)
    mus = np.array(bp.PAPER_PARAMS) * (1.0 + np.outer(shifts, np.eye(12)[0]))
    misfit = np.array([np.sum((bp.simulate(mu, drive, times, extensions=ext).angles - data) ** 2)
                       for mu in mus])
    second = np.abs(np.diff(misfit, 2))
    assert second.max() < 10 * np.median(second)


SINE_DRIVE = bp.SineWave(2.0, 0.6, 0.163)


# The SciPy reference of a 1 ms lag under a sine takes most of a minute: slow tier.
@pytest.mark.parametrize("lag, drive", [
    pytest.param(0.001, REFERENCE_FORCING, id="0.001-square"),
    pytest.param(0.005, REFERENCE_FORCING, id="0.005-square"),
    pytest.param(0.001, SINE_DRIVE, id="0.001-sine", marks=pytest.mark.slow),
    pytest.param(0.005, SINE_DRIVE, id="0.005-sine")])
def test_a_lag_shorter_than_the_step_is_stable_and_accurate(lag, drive):
    # Explicit RK4 on T u' = f - u diverges for h > 2.8 T; the kernel writes the
    # exact u into the stages instead.  Measured error at the default step,
    # square drive: 8 % of the effect for T = 1 ms, under 1 % for 5 ms (stage
    # values taken plainly from the exact u, without the Simpson-matched mid
    # value: 57 %); sine drive: under 1 % for both.  Over 10 s, as over 20 s
    # (8.2 % for T = 1 ms): the error is set by each switch, not by the length.
    times = np.arange(1001) * 0.01
    ext = {"forcing_lag": lag}
    fast = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext)
    reference = bp.simulate(bp.PAPER_PARAMS, drive, times, extensions=ext,
                            backend="scipy", rtol=1e-10, atol=1e-10)
    plain = bp.simulate(bp.PAPER_PARAMS, drive, times)
    assert fast.status == 0
    assert max_deg(fast.angles, reference.angles) < 0.1 * max_deg(plain.angles, reference.angles)


def test_joint_stiffness_sets_the_frequency_of_a_single_link():
    # One link with gravity switched off (M1 ~ 0) oscillates at sqrt(k / B).
    B, k = 0.05, 0.8
    run = bp.simulate([B, 1e-12, 0.0], None, REFERENCE_TIMES[:1001], y0=[1e-3, 0.0],
                      extensions={"joint_stiffness": [k]})
    expected = 1e-3 * np.cos(np.sqrt(k / B) * REFERENCE_TIMES[:1001])
    assert np.max(np.abs(run.angles[:, 0] - expected)) < 1e-8


def test_sensor_extensions_act_on_measured_angles_only():
    times = np.arange(101) * 0.01
    ext = {"sensor_offset": [0.01, 0.0, -0.02], "sensor_gain": [0.0, 0.05, 0.0]}
    run = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, extensions=ext)
    plain = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times)
    np.testing.assert_array_equal(run.angles, plain.angles)
    expected = plain.angles * [1.0, 1.05, 1.0] + [0.01, 0.0, -0.02]
    np.testing.assert_allclose(run.measured_angles, expected, rtol=1e-15, atol=1e-15)


def test_tabulated_torque_matches_reference():
    rng = np.random.default_rng(3)
    table_t = np.linspace(0.0, 10.0, 41)
    torque = np.column_stack([np.cumsum(rng.normal(0, 0.3, 41)), np.zeros(41),
                              rng.normal(0, 0.1, 41)])
    forcing = bp.TabulatedTorque(table_t, torque)
    times = np.arange(1001) * 0.01
    fast = bp.simulate(bp.PAPER_PARAMS, forcing, times, max_step=FINE_STEP)
    reference = bp.simulate(bp.PAPER_PARAMS, forcing, times, backend="scipy",
                            rtol=1e-10, atol=1e-10)
    assert max_deg(fast.angles, reference.angles) < 1e-3
    assert np.rad2deg(np.abs(reference.angles).max()) > 1.0


def test_non_uniform_output_times(reference_run):
    rng = np.random.default_rng(7)
    times = np.sort(rng.choice(REFERENCE_TIMES[:3001], size=400, replace=False))
    times = np.r_[0.0, times[times > 0] + rng.uniform(0, 0.004, times[times > 0].size)]
    fast = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, max_step=FINE_STEP)
    reference = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times, backend="scipy",
                            rtol=1e-10, atol=1e-10)
    assert max_deg(fast.angles, reference.angles) < 1e-3
    # At the default step too the error stays within the reference bound.
    coarse = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, times)
    assert max_deg(coarse.angles, reference.angles) < 0.005


def test_initial_time_before_first_output():
    # Integrating from t0 = 0 to the first output at 5 s takes other steps
    # than the 0.01 s grid, so the two agree to the integration error (1e-7
    # rad at this step), not bit for bit; starting at 5 s would miss by radians.
    run_late = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, REFERENCE_TIMES[500:1001], t0=0.0,
                           max_step=FINE_STEP)
    run_all = bp.simulate(bp.PAPER_PARAMS, REFERENCE_FORCING, REFERENCE_TIMES[:1001],
                          max_step=FINE_STEP)
    np.testing.assert_allclose(run_late.angles, run_all.angles[500:], rtol=0, atol=1e-7)


def test_batch_equals_one_by_one():
    rng = np.random.default_rng(11)
    mus = bp.PAPER_PARAMS * (1 + 0.02 * rng.standard_normal((6, 12)))
    times = REFERENCE_TIMES[:1001]
    batch = bp.simulate_batch(mus, REFERENCE_FORCING, times)
    assert batch.angles.shape == (6, 1001, 3)
    assert batch.n_failed == 0 and batch.success.all()
    # The batch kernel's own sin and cos (bayespend.simulation._lanes.lane_sincos, within
    # 1 ulp of libm's) leave rounding differences alone: about 1e-15 rad after
    # 10 s; 1e-12 rad (1e-11 rad/s for rates) still catches any change of step.
    for k, mu in enumerate(mus):
        one = bp.simulate(mu, REFERENCE_FORCING, times)
        np.testing.assert_allclose(batch.angles[k], one.angles, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.rates[k], one.rates, rtol=0, atol=1e-11)
        assert batch.n_rhs[k] == one.n_rhs
    # Per-member initial states and extensions.
    y0s = rng.normal(0, 0.2, (6, 6))
    exts = [{"joint_stiffness": [0.0, 0.1 * k, 0.0]} for k in range(6)]
    batch = bp.simulate_batch(mus, REFERENCE_FORCING, times, y0=y0s, extensions=exts)
    for k in (0, 5):
        one = bp.simulate(mus[k], REFERENCE_FORCING, times, y0=y0s[k], extensions=exts[k])
        np.testing.assert_allclose(batch.angles[k], one.angles, rtol=0, atol=1e-12)


def test_failures_are_reported_not_hidden():
    times = REFERENCE_TIMES[:2001]
    bad = np.array(bp.PAPER_PARAMS)
    bad[3] = 0.25  # N12^2 > B1 B2: M(psi) singular when psi1 - psi2 is near 0
    run = bp.simulate(bad, REFERENCE_FORCING, times)
    assert not run.success and run.status == 1
    assert "positive definite" in run.message and "t = 0" in run.message
    np.testing.assert_array_equal(run.angles[0], 0.0)  # the initial state is valid
    assert np.isnan(run.angles[1:]).all()
    reference = bp.simulate(bad, REFERENCE_FORCING, times[:50], backend="scipy")
    assert reference.status == 1 and "positive definite" in reference.message
    # Strong negative damping, asked for, blows the solution up.
    unstable = np.array(bp.PAPER_PARAMS)
    unstable[9] = -5.0
    run = bp.simulate(unstable, REFERENCE_FORCING, times, allow_negative_damping=True)
    assert run.status == 2 and "diverged" in run.message
    failed_from = np.argmax(np.isnan(run.angles[:, 0]))
    assert failed_from > 0 and np.isnan(run.angles[failed_from:]).all()
    assert np.isfinite(run.angles[:failed_from]).all()
    # In a batch the failure stays with its member.
    batch = bp.simulate_batch(np.stack([bp.PAPER_PARAMS, bad, unstable]), REFERENCE_FORCING, times,
                              allow_negative_damping=True)
    np.testing.assert_array_equal(batch.status, [0, 1, 2])
    assert batch.n_failed == 2 and np.isfinite(batch.angles[0]).all()


@pytest.mark.parametrize("entry, value, match", [
    # Before: status 0 and a swing grown to 34 rad; status 1 and NaN angles.
    (9, -0.5, "c1 = -0.5: a damping c_i must not be negative"),
    (0, -0.27, "B1 = -0.27: an inertia B_i must be positive"),
    (1, 0.0, "B2 = 0: an inertia B_i must be positive"),
    (6, np.inf, "M1 = inf: must be a finite number"),
])
@pytest.mark.parametrize("backend", ["fast", "scipy", "batch"])
def test_a_mu_no_pendulum_has_is_refused_naming_the_entry(entry, value, match, backend):
    mu = np.array(bp.PAPER_PARAMS)
    mu[entry] = value
    times = REFERENCE_TIMES[:101]
    if backend == "batch":
        with pytest.raises(ValueError, match=rf"^mus\[1\]: {re.escape(match)}$"):
            bp.simulate_batch(np.stack([bp.PAPER_PARAMS, mu]), REFERENCE_FORCING, times)
    else:
        with pytest.raises(ValueError, match=rf"^mu: {re.escape(match)}$"):
            bp.simulate(mu, REFERENCE_FORCING, times, backend=backend)


def test_negative_damping_is_simulated_when_asked_for():
    mu = np.array(bp.PAPER_PARAMS)
    mu[9] = -0.5
    times = REFERENCE_TIMES[:501]
    run = bp.simulate(mu, REFERENCE_FORCING, times, allow_negative_damping=True)
    batch = bp.simulate_batch(np.stack([mu, mu]), REFERENCE_FORCING, times,
                              allow_negative_damping=True)
    assert run.success and batch.success.all()
    np.testing.assert_array_equal(batch.angles[0], batch.angles[1])
    # A phase per simulation splits the batch; the permission goes with it.
    split = bp.simulate_batch(np.stack([mu, mu]), REFERENCE_FORCING, times, allow_negative_damping=True,
                              extensions=[{"forcing_phase": 0.0}, {"forcing_phase": 0.1}])
    assert split.success.all()


@pytest.mark.parametrize("kwargs, match", [
    ({"mu": np.ones(11)}, "11 entries"),
    ({"mu": np.r_[bp.PAPER_PARAMS[:-1], np.nan]}, "mu: c3 = nan: must be a finite number"),
    ({"times": [0.0, 0.2, 0.1]}, r"strictly increasing: times\[2\]"),
    ({"times": [[0.0, 0.1]]}, "1-D"),
    ({"y0": [0.1, 0.2]}, "3 angles then 3 rates"),
    ({"backend": "euler"}, "backend must be"),
    ({"t0": 1.0}, "after the first output time"),
    ({"max_step": 0.0}, "max_step must be positive"),
    ({"extensions": {"magnetic": 1.0}}, "unknown extension"),
    ({"extensions": {"coulomb_friction": [1.0, 2.0]}}, "needs 3 entries"),
    ({"extensions": {"forcing_lag": 0.1}, "forcing": bp.NoForcing()}, "act on a periodic drive"),
    ({"forcing": bp.SquareWave(1.0, 0.5, joint=4)}, "joint 4"),
])
def test_bad_input_is_rejected(kwargs, match):
    args = {"mu": bp.PAPER_PARAMS, "forcing": REFERENCE_FORCING, "times": [0.0, 0.1, 0.2]}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        bp.simulate(args.pop("mu"), args.pop("forcing"), args.pop("times"), **args)



def test_prepare_kernels_says_so_only_when_it_takes_long(monkeypatch):
    # The demo's first 95 s were silent compilation: prepare_kernels calls
    # its notice once the kernels take longer than `after`.  A first
    # simulation slowed to 0.3 s stands for a compilation (after = 0.05 s:
    # the margin covers a loaded machine's thread start), and the kernels
    # already loaded (about a millisecond) for none.
    import importlib
    import time

    module = importlib.import_module("bayespend.simulation.simulate")
    real = module.simulate
    said = []
    assert module.prepare_kernels(notice=lambda: said.append(1), after=2.0) < 2.0
    assert said == []

    def compiling(*args, **kwargs):
        time.sleep(0.3)
        return real(*args, **kwargs)

    monkeypatch.setattr(module, "simulate", compiling)
    assert module.prepare_kernels(notice=lambda: said.append(1), after=0.05) >= 0.3
    assert said == [1]


def test_prepare_kernels_compiles_the_lanes_beside_a_slow_first_kernel(monkeypatch, tmp_path):
    # A first kernel still running after COMPILING_AFTER is compiling: the
    # lanes kernel then compiles in a helper process meanwhile (33 -> 20 s
    # after an installation, on two cores).  Here the first call is slowed
    # to 0.5 s past a threshold of 0.05 s, and the helper's command is
    # replaced by one that leaves a file; a fast first call starts none.
    import importlib
    import time

    module = importlib.import_module("bayespend.simulation.simulate")
    real = module.simulate
    mark = tmp_path / "helper-ran"
    monkeypatch.setattr(module, "_LANES_COMMAND", f"open({str(mark)!r}, 'w').close()")
    monkeypatch.setattr(module, "COMPILING_AFTER", 0.05)
    monkeypatch.setattr(module, "simulate", lambda *a, **k: (time.sleep(0.5), real(*a, **k))[1])
    module.prepare_kernels()
    assert mark.exists()
    mark.unlink()
    monkeypatch.setattr(module, "simulate", real)
    monkeypatch.setattr(module, "COMPILING_AFTER", 2.0)
    module.prepare_kernels()
    assert not mark.exists()
