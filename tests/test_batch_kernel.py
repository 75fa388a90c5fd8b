"""The batch kernel (``bayespend.simulation._lanes.integrate_lanes``): its sin and cos, and its lanes
against the scalar kernel that :func:`bayespend.simulate` runs.

Each lane takes the scalar kernel's steps and only sin and cos differ (by an
ulp at most), so a simulation in a batch must match the one run alone to
rounding, within the bound that tests/rounding.py derives from that ulp for
each trajectory (about 1e-10 to 1e-9 rad over these 10-s runs; measured differences
are about 1e-15 rad), while a term, drive or lag handled wrongly costs
1e-6 rad or far more.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from numba import njit

import bayespend as bp
from bayespend.simulation._lanes import LANES, SINCOS_LIMIT, lane_sincos
from bayespend.model.extensions import unregister
from bayespend.model.torque_terms import BasisFactor, register_torque_term

from rounding import FLOW_GROWTH, flow_growth, lane_bounds

TIMES = np.arange(1001) * 0.01
SQUARE = bp.SquareWave(0.8, 0.4, 0.163)


@njit
def _libm(x, s, c):
    for i in range(x.size):
        s[i] = math.sin(x[i])
        c[i] = math.cos(x[i])


def lane_and_libm(x, alive=None):
    """(s, c) of :func:`lane_sincos` and of libm, for the float array ``x``."""
    x = np.ascontiguousarray(x, dtype=float)
    s, c, libm_s, libm_c = (np.empty_like(x) for _ in range(4))
    lane_sincos(x, s, c, np.ones_like(x) if alive is None else alive)
    _libm(x, libm_s, libm_c)
    return s, c, libm_s, libm_c


def ulps(got, want):
    return np.abs(got - want) / np.spacing(np.abs(want))


def test_sin_and_cos_are_within_an_ulp_of_libm():
    rng = np.random.default_rng(5)
    most = int(SINCOS_LIMIT / (np.pi / 2))
    quarter_turns = np.r_[np.arange(-50_000, 50_001), rng.integers(-most, most, 100_000)] * (np.pi / 2)
    x = np.concatenate([
        rng.uniform(-np.pi / 4, np.pi / 4, 200_000),
        rng.uniform(-1e5, 1e5, 200_000),
        rng.uniform(-SINCOS_LIMIT, SINCOS_LIMIT, 200_000),
        # Magnitudes from subnormal to the limit, both signs.
        np.exp(rng.uniform(np.log(1e-320), np.log(SINCOS_LIMIT), 200_000))
        * rng.choice([-1.0, 1.0], 200_000),
        # Where a reduction loses most: next to multiples of pi/2 (sin or cos near 0).
        quarter_turns, np.nextafter(quarter_turns, np.inf), np.nextafter(quarter_turns, -np.inf),
        [0.0, -0.0, 5e-324, -5e-324, 2.0 ** -27, np.pi / 4, -np.pi / 4, SINCOS_LIMIT, -SINCOS_LIMIT],
    ])
    s, c, libm_s, libm_c = lane_and_libm(x)
    # libm rounds correctly (almost always): within an ulp of it is within 1.5 ulp of the truth.
    assert ulps(s, libm_s).max() <= 1.0
    assert ulps(c, libm_c).max() <= 1.0
    # sin(-0.0) = -0.0, and the sign of every sine of a tiny x is kept.
    np.testing.assert_array_equal(np.signbit(s[x == 0.0]), np.signbit(x[x == 0.0]))


@settings(max_examples=300, deadline=None)
@given(st.floats(min_value=-SINCOS_LIMIT, max_value=SINCOS_LIMIT, allow_nan=False))
def test_sin_and_cos_of_any_double_in_range_are_within_an_ulp(x):
    s, c, libm_s, libm_c = lane_and_libm([x])
    assert ulps(s, libm_s)[0] <= 1.0 and ulps(c, libm_c)[0] <= 1.0


@settings(max_examples=100, deadline=None)
@given(st.one_of(st.floats(min_value=SINCOS_LIMIT, exclude_min=True),
                 st.floats(max_value=-SINCOS_LIMIT, exclude_max=True),
                 st.sampled_from([math.inf, -math.inf, math.nan])))
def test_beyond_the_reduction_a_live_lane_takes_libm_and_the_others_are_untouched(x):
    inside = np.array([0.3, -2.0, 1e5, 7.0])
    alone = lane_and_libm(inside)[:2]
    xs = np.array([0.3, x, -2.0, 1e5, x, 7.0])
    alive = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 1.0])
    s, c, libm_s, libm_c = lane_and_libm(xs, alive)
    np.testing.assert_array_equal(s[1], libm_s[1])  # exactly libm's, NaN for inf and nan
    np.testing.assert_array_equal(c[1], libm_c[1])
    # The lanes in range are those computed without the outsider.
    np.testing.assert_array_equal(s[[0, 2, 3, 5]], alone[0])
    np.testing.assert_array_equal(c[[0, 2, 3, 5]], alone[1])
    # A lane that is not live is not worth a libm call.
    assert (s[4], c[4]) == (0.0, 1.0)


def mu_for(n):
    """A chain of n links that the drives here swing without turning it over (the reference rig for n = 3).

    Where links turn over the motion is chaotic, and the ulp by which sin and
    cos differ grows past 1e-12 rad within seconds: the comparisons need
    motion that stays regular.
    """
    if n == 3:
        return np.array(bp.PAPER_PARAMS)
    return bp.physical_to_params(np.linspace(6.0, 3.0, n), np.full(n, 0.12), np.full(n - 1, 0.25),
                                 np.full(n, 0.01), np.full(n, 0.002))


#: Ten parameter vectors near mu_for(n), not a multiple of LANES (the last chunk has spare
#: lanes), and their initial state.
MUS = {n: mu_for(n) * (1 + 0.01 * np.random.default_rng(3).standard_normal((10, mu_for(n).size)))
       for n in (1, 2, 3, 4)}
Y0 = {n: np.r_[np.linspace(0.3, -0.2, n), np.zeros(n)] for n in (1, 2, 3, 4)}


def batch_and_alone(n, forcing, extensions=None, *, k=10, mus=None, times=TIMES,
                    allow_negative_damping=False):
    """``simulate_batch`` of the first k of ``MUS[n]`` (or of ``mus``), and ``simulate`` of each."""
    mus = MUS[n][:k] if mus is None else mus
    y0 = Y0[n]
    exts = extensions if isinstance(extensions, list) else [extensions] * len(mus)
    batch = bp.simulate_batch(mus, forcing, times, y0=y0, extensions=exts,
                              allow_negative_damping=allow_negative_damping)
    alone = [bp.simulate(mu, forcing, times, y0=y0, extensions=e,
                         allow_negative_damping=allow_negative_damping) for mu, e in zip(mus, exts)]
    return batch, alone


def assert_same_simulations(batch, alone, rows=None, mus=None):
    """Batch rows ``rows`` (all by default) are ``alone``'s simulations of ``mus``, to rounding.

    ``mus`` defaults to the first of ``MUS[n]``; the bound is
    :func:`rounding.lane_bounds` of each row's trajectory.
    """
    rows = range(len(alone)) if rows is None else rows
    mus = MUS[batch.angles.shape[2]][:len(alone)] if mus is None else mus
    assert batch.status.tolist() == [a.status for a in alone]
    assert batch.n_rhs.tolist() == [a.n_rhs for a in alone]
    for i in rows:
        angle_bound, rate_bound = lane_bounds(mus[i], alone[i])
        np.testing.assert_allclose(batch.angles[i], alone[i].angles, rtol=0, atol=angle_bound)
        np.testing.assert_allclose(batch.rates[i], alone[i].rates, rtol=0, atol=rate_bound)


@pytest.mark.parametrize("n", [1, 2, 3, 4])
@pytest.mark.parametrize("drive", ["square", "sine", "none"])
def test_the_flow_does_not_amplify_a_small_error_past_the_bound_s_assumption(n, drive):
    # The assumption of tests/rounding.py's bound, measured where the
    # comparisons here run: an error in the state grows at most FLOW_GROWTH
    # times (measured: 1.2-2 for one link, 10.7 for four).
    assert flow_growth(MUS[n][0], DRIVES[drive], TIMES, Y0[n]) <= FLOW_GROWTH


def assert_lanes_differ_from_scalar(batch, alone):
    """The batch ran in the lanes (sin and cos not libm's), not through the scalar kernel."""
    assert any(not np.array_equal(batch.angles[i], a.angles) for i, a in enumerate(alone))


class Chirp(bp.Forcing):
    """A forcing without a compiled form: the fast path samples it (KIND_SAMPLED)."""

    def joint_torques(self, t, n_links, *, phase_shift=0.0):
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (n_links,))
        out[..., 0] = 0.5 * np.sin(0.3 * t * t)
        return out


TABLE = bp.TabulatedTorque(np.linspace(0.0, 10.0, 41),
                           np.random.default_rng(0).normal(0.0, 0.3, (41, 2)))
SINE = bp.SineWave(0.8, 0.7, 0.2)
DRIVES = {"square": SQUARE, "square_joint2": bp.SquareWave(0.8, 0.4, 0.163, joint=2), "sine": SINE,
          "none": bp.NoForcing(), "table": TABLE, "sampled": Chirp()}


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_every_number_of_links_matches_the_scalar_kernel(n):
    # n = 3 has its own closed form; the others the lane-wise Cholesky solve.
    batch, alone = batch_and_alone(n, SQUARE)
    assert_same_simulations(batch, alone)
    assert_lanes_differ_from_scalar(batch, alone)
    assert np.abs(batch.angles).max() > 0.3  # it moves


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("drive", DRIVES)
def test_every_drive_matches_the_scalar_kernel(n, drive):
    batch, alone = batch_and_alone(n, DRIVES[drive])
    assert_same_simulations(batch, alone)
    assert_lanes_differ_from_scalar(batch, alone)


@pytest.mark.parametrize("drive", [SQUARE, SINE], ids=["square", "sine"])
def test_the_exact_lag_matches_the_scalar_kernel_lane_by_lane(drive):
    # Lags of their own in each lane, none in some: the lagged torque is written
    # into each lane's stages, or not at all.
    lags = [0.0, 0.05, 0.002, 0.0, 0.3, 0.01, 1e-4, 0.0, 0.02, 0.1]
    batch, alone = batch_and_alone(3, drive, [{"forcing_lag": lag} for lag in lags])
    assert_same_simulations(batch, alone)
    # The lag matters: the lanes without one differ from those with one.
    assert np.abs(batch.angles[1] - batch.angles[0]).max() > 1e-3


@pytest.fixture(scope="module")
def torque_terms():
    """Torque basis terms without a sign or Stribeck factor, removed afterwards."""
    factors = {"sin6_psi2_psi1": BasisFactor("sin", 2, 1, 6),
               "drive_x_cos1_psi1": [BasisFactor("drive"), BasisFactor("cos", 1, 0, 1)],
               "rate_psi1": BasisFactor("rate", 1, 0),
               "rate_abs_psi2_psi1": BasisFactor("rate_abs", 2, 1), "const": BasisFactor("const")}
    known = set(bp.model.extensions.EXTENSION_NAMES)
    names = {key: register_torque_term(f).name for key, f in factors.items()}
    yield names
    for name in names.values():
        if name not in known:
            unregister(name)


# Coefficients per placement, each lane's a multiple (zero in one lane).
TERMS = {"quadratic_drag": [0.01, 0.02, 0.005], "joint_stiffness": [0.1, 0.0, 0.05],
         "torque_bias": [0.02, -0.01, 0.0]}
BASIS_TERMS = {"sin6_psi2_psi1": [0.01, 0.02, -0.01], "drive_x_cos1_psi1": [0.1, 0.05, 0.0],
               "rate_psi1": [-0.01, 0.0, -0.005], "rate_abs_psi2_psi1": [0.0, -0.01, 0.0],
               "const": [0.02, 0.0, -0.01]}
SCALES = [1.0, 0.0, 0.5, 2.0, 1.0, 0.3, 1.5, 0.7, 0.1, 1.0]


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("term", list(TERMS) + list(BASIS_TERMS))
def test_every_built_in_term_matches_the_scalar_kernel(n, term, torque_terms):
    name = torque_terms.get(term, term)
    base = np.array({**TERMS, **BASIS_TERMS}[term][:n])
    exts = [{name: list(base * scale)} for scale in SCALES]
    batch, alone = batch_and_alone(n, SQUARE, exts)
    assert_same_simulations(batch, alone)
    # The term acts, lane by lane: not at all where its coefficients are zero.
    plain = bp.simulate_batch(MUS[n], SQUARE, TIMES, y0=Y0[n])
    assert np.abs(batch.angles[0] - plain.angles[0]).max() > 1e-4
    np.testing.assert_array_equal(batch.angles[1], plain.angles[1])


def test_uneven_output_times_an_earlier_start_and_a_state_per_lane_match_the_scalar_kernel():
    # As the likelihood's windows call it: each simulation from its own state.
    rng = np.random.default_rng(8)
    times = np.sort(rng.uniform(1.0, 10.0, 300))
    y0s = np.column_stack([rng.normal(0.0, 0.3, (10, 3)), rng.normal(0.0, 0.5, (10, 3))])
    batch = bp.simulate_batch(MUS[3], SINE, times, y0=y0s, t0=0.5)
    for i in range(10):
        alone = bp.simulate(MUS[3][i], SINE, times, y0=y0s[i], t0=0.5)
        assert batch.n_rhs[i] == alone.n_rhs
        np.testing.assert_allclose(batch.angles[i], alone.angles, rtol=0,
                                   atol=lane_bounds(MUS[3][i], alone)[0])


def test_a_failing_lane_fails_as_alone_and_leaves_the_others_alone():
    good = mu_for(3) * (1 + 0.01 * np.random.default_rng(4).standard_normal((8, 12)))
    singular = np.array(bp.PAPER_PARAMS)
    singular[3] = 0.25  # N12^2 > B1 B2: M(psi) singular when psi1 - psi2 is near 0
    unstable = np.array(bp.PAPER_PARAMS)
    unstable[9] = -5.0  # strong negative damping: diverges
    mus = np.concatenate([good[:3], [singular], good[3:5], [unstable], good[5:]])
    times = np.arange(2001) * 0.01
    batch, alone = batch_and_alone(3, SQUARE, mus=mus, times=times, allow_negative_damping=True)
    assert batch.status.tolist() == [0, 0, 0, 1, 0, 0, 2, 0, 0, 0]
    ok = [0, 1, 2, 4, 5, 7, 8, 9]
    assert_same_simulations(batch, alone, rows=ok, mus=mus)
    for i in (3, 6):
        failed_from = np.flatnonzero(np.isnan(alone[i].angles[:, 0]))[0]
        assert failed_from > 0
        assert np.isnan(batch.angles[i, failed_from:]).all()
        assert np.isnan(batch.rates[i, failed_from:]).all()
        # Up to there the same motion, but the instability amplifies the ulp of
        # sin and cos (to 4e-9 rad in 10 rad as the divergence takes hold).
        np.testing.assert_allclose(batch.angles[i, :failed_from], alone[i].angles[:failed_from],
                                   rtol=1e-6)
    # The good lanes are those of a batch without the failures, to the bit.
    clean = bp.simulate_batch(good, SQUARE, times, y0=Y0[3])
    np.testing.assert_array_equal(batch.angles[ok], clean.angles)


def test_a_lane_s_result_does_not_depend_on_its_place_in_the_batch():
    # Batches of 2, 9 and 19 put the same simulation in different lanes,
    # chunks and threads, next to different neighbours.
    rng = np.random.default_rng(6)
    mu = mu_for(3)
    probe = mu * 1.003
    results = []
    for k, place in ((2, 1), (9, 8), (19, 11)):
        mus = mu * (1 + 0.01 * rng.standard_normal((k, 12)))
        mus[place] = probe
        results.append(bp.simulate_batch(mus, SQUARE, TIMES).angles[place])
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], results[2])


def test_an_angle_beyond_the_reduction_takes_libm_in_its_lane_alone():
    # Unwrapped angles of a link that has turned over 200 000 times.
    turns = 2 * np.pi * 200_000
    assert turns > SINCOS_LIMIT
    mus = mu_for(3) * (1 + 0.01 * np.random.default_rng(7).standard_normal((LANES, 12)))
    y0 = np.tile(np.r_[0.3, -0.2, 0.1, 0.0, 0.0, 0.0], (LANES, 1))
    far = y0.copy()
    far[2, :3] += turns
    near = bp.simulate_batch(mus, SQUARE, TIMES, y0=y0)
    batch = bp.simulate_batch(mus, SQUARE, TIMES, y0=far)
    alone = bp.simulate(mus[2], SQUARE, TIMES, y0=far[2])
    assert batch.success.all()
    # Angles near 1.3e6 rad are as precise as their ulp, 2.3e-10 rad.
    np.testing.assert_allclose(batch.angles[2], alone.angles, rtol=0, atol=1e-8)
    np.testing.assert_allclose(batch.angles[2] - turns, near.angles[2], rtol=0, atol=1e-8)
    np.testing.assert_array_equal(np.delete(batch.angles, 2, axis=0), np.delete(near.angles, 2, axis=0))


@pytest.mark.parametrize("case", ["one simulation", "coulomb_friction", "stribeck_friction",
                                  "sign torque term"])
def test_what_the_lanes_do_not_take_runs_as_simulate_runs_it(case):
    # One simulation, or a term that switches with the sign of a rate (which
    # simulate sub-steps where the rate reverses): the scalar kernel, the
    # same results as simulate's to the bit.  (An out-of-tree term takes the
    # same route.)
    k, ext, sign = 3, None, None
    if case == "one simulation":
        k = 1
    elif case == "sign torque term":
        known = set(bp.model.extensions.EXTENSION_NAMES)
        sign = register_torque_term(BasisFactor("sign", 2, 1)).name
        ext = {sign: [0.0, 0.01, 0.0]}
    else:
        ext = {case: [0.01, 0.005, 0.0]}
    try:
        batch, alone = batch_and_alone(3, SQUARE, ext, k=k)
    finally:
        if sign is not None and sign not in known:
            unregister(sign)
    for i, a in enumerate(alone):
        np.testing.assert_array_equal(batch.angles[i], a.angles)
        assert batch.n_rhs[i] == a.n_rhs


@pytest.mark.parametrize("case", ["lanes", "coulomb_friction"])
def test_one_batch_thread_runs_the_batch_in_the_caller_alone_with_the_same_results(case, monkeypatch):
    import importlib
    import threading

    # The module, not bp.simulate, the function that shadows its name in the package.
    simulate_module = importlib.import_module("bayespend.simulation.simulate")

    ext = None if case == "lanes" else {case: [0.01, 0.005, 0.0]}
    mus = np.tile(bp.PAPER_PARAMS, (2 * LANES + 1, 1)) * np.linspace(0.99, 1.01, 2 * LANES + 1)[:, None]
    shared = bp.simulate_batch(mus, SQUARE, TIMES, extensions=ext)

    def no_pool(count):
        raise AssertionError("the pool was asked for threads")

    done = {}

    def in_a_worker_thread():
        # The limit is the calling thread's: a Dask task's, not its worker's.
        simulate_module.set_batch_threads(1)
        done["batch"] = bp.simulate_batch(mus, SQUARE, TIMES, extensions=ext)

    monkeypatch.setattr(simulate_module, "_pool", no_pool)
    worker = threading.Thread(target=in_a_worker_thread)
    worker.start()
    worker.join()
    np.testing.assert_array_equal(done["batch"].angles, shared.angles)
    with pytest.raises(ValueError, match="positive integer"):
        simulate_module.set_batch_threads(0)
