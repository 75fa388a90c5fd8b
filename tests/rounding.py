"""Bounds on what rounding alone may change, for the tests that compare two exact paths.

The batch kernel's lanes compute sin and cos apart from libm, within 1 ulp
of it (``test_sin_and_cos_are_within_an_ulp_of_libm``); every other
operation of a lane is the scalar kernel's, but its order and fused
multiply-adds follow the processor the kernels were compiled for.  So a
simulation in a lane and the same simulation run alone differ by rounding,
and by how much depends on the processor: these bounds say how much it may
be, from the arithmetic (docs/design.md, "Rounding"), not from one
machine's run.

The error model, to first order in the unit roundoff ``u = 2**-53``:

- each right-hand side evaluation reads ``m = n + n (n - 1) / 2`` angles
  and differences through sin and cos, each value off by at most ``u``
  (|value| <= 1), and rounds a few dozen products in solving ``M a = f``.
  Its accelerations are then off by at most
  ``da = K u ||M^-1|| (sum_i |M_i| + sum_i<j |N_ij| (w_i^2 + w_j^2 + |a_i| + |a_j|))``
  along the trajectory, with ``K = 2 m + 32`` counting the sin/cos values
  and the roundings of the 3x3 solve (32 is generous for n <= 4);
- RK4 weighs four evaluations by weights summing to one, so a step of
  length h adds at most ``h da`` to a rate;
- an error in a rate made at time t reaches the angles at T as at most
  ``A (T - t)`` times itself, where A bounds the growth of the linearised
  flow over the run; for the regular, damped motions these comparisons
  use (links that do not turn over), ``test_the_flow_does_not_amplify``
  measures it below ``FLOW_GROWTH``.

Summed over the steps, ``|d psi(T)| <= A da T^2 / 2`` and
``|d omega(T)| <= A da T``.  On 10 s of the reference rig this gives about
1e-9 rad: a term, drive or lag handled wrongly costs 1e-6 rad or more.
"""

import numpy as np

import bayespend as bp
from bayespend.model.parameters import mass_matrix, unpack_params

#: Unit roundoff of float64.
UNIT_ROUNDOFF = 2.0 ** -53
#: Bound on the growth of a small state error over the comparison runs (see the
#: module note); measured 1.2-2 for one link and up to 10.7 for four.
FLOW_GROWTH = 30.0


def _operations(n):
    return 2 * (n + n * (n - 1) // 2) + 32


def acceleration_error(mu, result):
    """Bound on the error of one evaluation's accelerations along ``result`` (rad/s^2)."""
    mu = np.asarray(mu, dtype=float)
    B, N, Mg, _ = unpack_params(mu)
    psi, omega = result.angles, result.rates
    accel = np.gradient(omega, result.times, axis=0)
    n = psi.shape[1]
    inv_norm = 1.0 / np.linalg.eigvalsh(mass_matrix(mu, psi)).min(axis=-1)
    coupling = np.zeros(psi.shape[0])
    for i in range(n):
        for j in range(i + 1, n):
            coupling += abs(N[i, j]) * (omega[:, i] ** 2 + omega[:, j] ** 2
                                        + np.abs(accel[:, i]) + np.abs(accel[:, j]))
    forces = np.sum(np.abs(Mg)) + coupling
    return _operations(n) * UNIT_ROUNDOFF * float(np.max(inv_norm * forces))


def lane_bounds(mu, result, *, growth=FLOW_GROWTH):
    """Bounds on |angle| and |rate| differences of a lane from the scalar kernel over ``result``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    result : SimulationResult
        The scalar kernel's simulation (the bound's trajectory).
    growth : float
        Bound on the flow's amplification over the run.

    Returns
    -------
    angle_bound, rate_bound : float
        rad and rad/s.
    """
    T = float(result.times[-1] - result.times[0])
    da = acceleration_error(mu, result)
    return growth * da * T ** 2 / 2, growth * da * T


def flow_growth(mu, forcing, times, y0, *, size=1e-9, extensions=None):
    """The largest ratio of a state error's effect on the angles to its size, and T; measured.

    Each state component in turn is moved by ``size`` (well above rounding,
    well within the linear range); the angles' largest change over the run,
    divided by ``size`` and by ``max(1, T)`` for a rate (whose effect grows
    as ``(T - t)`` by the module note's model), gives the growth.
    """
    y0 = np.asarray(y0, dtype=float)
    base = bp.simulate(mu, forcing, times, y0=y0, extensions=extensions)
    T = float(times[-1] - times[0])
    n = y0.size // 2
    worst = 0.0
    for k in range(y0.size):
        moved = y0.copy()
        moved[k] += size
        run = bp.simulate(mu, forcing, times, y0=moved, extensions=extensions)
        scale = size * (max(1.0, T) if k >= n else 1.0)
        worst = max(worst, float(np.abs(run.angles - base.angles).max()) / scale)
    return worst


def log_likelihood_bound(residuals, sigma, angle_bound, pointwise):
    """Bound on the change of a Gaussian log-likelihood sum when the simulation moves by rounding.

    ``ll = sum_i -log(2 pi sigma^2) / 2 - r_i^2 / (2 sigma^2)``; moving every
    simulated angle by at most ``d`` moves it by at most
    ``sum_i |r_i| d / sigma^2 + N d^2 / (2 sigma^2)``, and summing the N
    pointwise terms in another order by at most ``N u sum_i |ll_i|``.

    Parameters
    ----------
    residuals : ndarray
        Record minus simulation, any shape (rad).
    sigma : float
        Noise sd (rad).
    angle_bound : float
        Bound on each simulated angle's change (rad).
    pointwise : ndarray
        The pointwise log-likelihood terms.
    """
    r = np.abs(np.asarray(residuals, dtype=float))
    n = r.size
    moved = r.sum() * angle_bound / sigma ** 2 + n * angle_bound ** 2 / (2 * sigma ** 2)
    summed = n * UNIT_ROUNDOFF * float(np.abs(pointwise).sum())
    return moved + summed
