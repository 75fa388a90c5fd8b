"""The fast simulator's kernel for one simulation (private).

Classical fourth-order Runge-Kutta with a fixed step, aligned to the output
times and split at every breakpoint of the forcing.  A fixed step grid that
does not depend on ``mu`` makes the simulated angles a smooth function of
``mu``, which Nelder-Mead, finite-difference Hessians and the sampler all rely
on; an adaptive step would add step-selection noise to ``F(mu)``.

State vector ``y`` of length ``2 n + 1``: angles, rates, and the lagged drive
torque ``u`` of the ``forcing_lag`` extension (constant when there is no lag).

Model extensions that add torques or forces (docs/design.md §4) enter as
*terms*: compiled functions of signature
:data:`bayespend.model._compiled.TERM_SIGNATURE`, defined with the model.
The terms of the built-in library are listed in
:data:`bayespend.simulation._terms.TERM_TABLE` and called directly (inlined);
a term defined outside the package (a test's toy extension) is passed in a
tuple of first-class functions, so it runs on the fast path without touching
this module.  That tuple is None when there are none: typing a tuple of
functions at each call costs about 45 us per entry, and each tuple length
is a compilation of its own.  ``slots`` lists the (term, placement) pairs to
evaluate.

:func:`integrate` runs one simulation (threads of :mod:`bayespend.simulation.simulate` run one per core);
:func:`bayespend.simulation._lanes.integrate_lanes` takes the same steps
(:func:`bayespend.simulation._grid.segment`) for eight simulations side by
side in vector instructions, for a batch of built-in terms that do not
switch with the sign of a rate.  The terms are dispatched by
:mod:`bayespend.simulation._terms`.
"""

import math
import warnings

import numpy as np
from numba import njit
from numba.core.errors import NumbaExperimentalFeatureWarning

from . import _cache
from ._grid import (
    RATE_LIMIT,
    STATUS_DIVERGED,
    STATUS_NOT_POSITIVE_DEFINITE,
    STATUS_OK,
    lag_particular,
    segment,
    table_torque,
)
from ._terms import REVERSAL_SUBSTEPS, builtin_term, has_switches, steps_to_reversal, substep_weight, user_term
from ..model._compiled import ACTS_ON_JOINT, KIND_SAMPLED, KIND_SINE, KIND_SQUARE, KIND_TABLE

# Before any kernel is decorated: their cache is keyed on the files they inline too.
_cache.register()

# The terms are passed as first-class functions, which numba still calls experimental.
warnings.filterwarnings("ignore", message="First-class function type feature is experimental",
                        category=NumbaExperimentalFeatureWarning)


# -- the integrator -------------------------------------------------------------------------

@njit(cache=True, _nrt=False)
def _unpack(mu, n, B, Nm, Mg, c):
    k = n
    for i in range(n):
        B[i] = mu[i]
    for i in range(n):
        Nm[i, i] = 0.0
        for j in range(i + 1, n):
            Nm[i, j] = mu[k]
            Nm[j, i] = mu[k]
            k += 1
    for i in range(n):
        Mg[i] = mu[k + i]
        c[i] = mu[k + n + i]


@njit(cache=True, inline="always", _nrt=False)
def _drive(t, u, kind, fpar, level, lag):
    """(applied torque, du/dt) of a square or sine drive; zeros for other kinds."""
    if kind == KIND_SQUARE:
        command = level
    elif kind == KIND_SINE:
        command = fpar[0] * math.sin(2.0 * math.pi * fpar[1] * t + fpar[2])
    else:
        return 0.0, 0.0
    if lag > 0.0:
        return u, (command - u) / lag
    return command, 0.0


@njit(cache=True, inline="always", _nrt=False)
def _forces(t, y, n, c, terms, codes, slots, coefs, pars, acts, kind, fpar, level, lag, tab_t, tab_u,
            tab_i, tau, link):
    """Joint torques ``tau`` and extra link forces ``link`` at (t, y); returns du/dt of the lag."""
    applied, du = _drive(t, y[2 * n], kind, fpar, level, lag)
    drive_joint = int(fpar[3])
    tabulated = kind == KIND_TABLE or kind == KIND_SAMPLED
    for j in range(n):
        w = y[n] if j == 0 else y[n + j] - y[n + j - 1]
        tau[j] = -c[j] * w
        if tabulated:
            tau[j] += table_torque(kind, tab_t, tab_u, tab_i, t, j)
        elif j == drive_joint:
            tau[j] += applied
        link[j] = 0.0
    if tabulated:
        applied = tau[0] + c[0] * y[n]
    for s in range(slots.shape[0]):
        r, j = slots[s, 0], slots[s, 1]
        coef = coefs[r, j]
        if coef == 0.0:
            continue
        code = codes[r]
        if code >= 0:
            value = builtin_term(code, t, y, n, j, coef, pars[r], applied)
        else:
            value = user_term(terms, -code - 1, t, y, n, j, coef, pars[r], applied)
        if acts[r] == ACTS_ON_JOINT:
            tau[j] += value
        else:
            link[j] += value
    return du


@njit(cache=True, inline="always", _nrt=False)
def _derivative(t, y, dy, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts, kind, fpar, level, lag,
                tab_t, tab_u, tab_i, A, Q, tau, link):
    """dy = f(t, y) for any n.  Returns False if M(psi) is not positive definite."""
    dy[2 * n] = _forces(t, y, n, c, terms, codes, slots, coefs, pars, acts, kind, fpar, level, lag,
                        tab_t, tab_u, tab_i, tau, link)
    if n == 3:
        return _accelerations3(y, dy, B, Nm, Mg, tau, link)
    # The generalised force: a joint torque acts on both links it joins.
    for i in range(n):
        Q[i] = tau[i] + link[i] - Mg[i] * math.sin(y[i])
        if i + 1 < n:
            Q[i] -= tau[i + 1]
        dy[i] = y[n + i]
        A[i, i] = B[i]
    for i in range(n):
        for j in range(i + 1, n):
            d = y[i] - y[j]
            s = Nm[i, j] * math.sin(d)
            A[i, j] = Nm[i, j] * math.cos(d)
            A[j, i] = A[i, j]
            Q[i] -= s * y[n + j] * y[n + j]
            Q[j] += s * y[n + i] * y[n + i]
    # Cholesky in place in the lower triangle of A, then two triangular solves.
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        A[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / A[j, j]
    for i in range(n):
        s = Q[i]
        for k in range(i):
            s -= A[i, k] * Q[k]
        Q[i] = s / A[i, i]
    for i in range(n - 1, -1, -1):
        s = Q[i]
        for k in range(i + 1, n):
            s -= A[k, i] * Q[k]
        Q[i] = s / A[i, i]
        dy[n + i] = Q[i]
    return True


@njit(cache=True, inline="always", _nrt=False)
def _accelerations3(y, dy, B, Nm, Mg, tau, link):
    """The accelerations of :func:`_derivative` written out in scalars for three links.

    Same equations; about three times faster, because the compiler keeps
    everything in registers and the 3x3 solve (adjugate over determinant)
    has no serial chain of square roots and divisions.
    """
    p1, p2, p3 = y[0], y[1], y[2]
    o1, o2, o3 = y[3], y[4], y[5]
    s1, c1 = math.sin(p1), math.cos(p1)
    s2, c2 = math.sin(p2), math.cos(p2)
    s3, c3 = math.sin(p3), math.cos(p3)
    q1 = tau[0] - tau[1] + link[0] - Mg[0] * s1
    q2 = tau[1] - tau[2] + link[1] - Mg[1] * s2
    q3 = tau[2] + link[2] - Mg[2] * s3
    # cos and sin of the angle differences from those of the angles.
    a12 = Nm[0, 1] * (c1 * c2 + s1 * s2)
    a13 = Nm[0, 2] * (c1 * c3 + s1 * s3)
    a23 = Nm[1, 2] * (c2 * c3 + s2 * s3)
    b12 = Nm[0, 1] * (s1 * c2 - c1 * s2)
    b13 = Nm[0, 2] * (s1 * c3 - c1 * s3)
    b23 = Nm[1, 2] * (s2 * c3 - c2 * s3)
    q1 -= b12 * o2 * o2 + b13 * o3 * o3
    q2 += b12 * o1 * o1 - b23 * o3 * o3
    q3 += b13 * o1 * o1 + b23 * o2 * o2
    # Sylvester's criterion, then x = adj(A) q / det(A).
    a11, a22, a33 = B[0], B[1], B[2]
    k11 = a22 * a33 - a23 * a23
    k12 = a13 * a23 - a12 * a33
    k13 = a12 * a23 - a13 * a22
    k22 = a11 * a33 - a13 * a13
    k23 = a12 * a13 - a11 * a23
    k33 = a11 * a22 - a12 * a12
    det = a11 * k11 + a12 * k12 + a13 * k13
    if not (a11 > 0.0 and k33 > 0.0 and det > 0.0):
        return False
    inv = 1.0 / det
    dy[0] = o1
    dy[1] = o2
    dy[2] = o3
    dy[3] = (k11 * q1 + k12 * q2 + k13 * q3) * inv
    dy[4] = (k12 * q1 + k22 * q2 + k23 * q3) * inv
    dy[5] = (k13 * q1 + k23 * q2 + k33 * q3) * inv
    return True


@njit(cache=True, _nrt=False)
def _rk4_step(ts, h, y, k1, k2, k3, k4, tmp, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts,
              kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link, exact_lag, k1_ready):
    """One RK4 step of size h from (ts, y), in place; False if M(psi) was not positive definite.

    ``k1`` to ``k4`` receive the stages' derivatives; ``k1_ready``: ``k1``
    already holds the _derivative at (ts, y).

    The four stages run through one call of :func:`_derivative` in a loop:
    numba inlines that function whole at each call site: six sites (four
    here, two in :func:`integrate`) compiled in 61 s, the two now in 20 s,
    in every process that meets a new term tuple, for 3-8 % of speed
    (docs/design.md, section 5.2).

    The lagged torque solves T u' = f - u exactly, u = p + (u0 - p0)
    exp(-s / T) with p a particular solution (the level of a square drive; a
    phase-shifted, damped copy of a sine), and is written into the stages
    instead of integrated: a lag far shorter than the step stays stable
    (explicit RK4 would need h < 2.8 T).  The mid-step stages get the decay
    that makes RK4's Simpson weights integrate it exactly over the step (it
    tends to exp(-h / 2T) as T grows), so the impulse of a short lag at each
    switch is right too.
    """
    size = 2 * n + 1
    p_mid = p1 = u0 = decay = mid_weight = 0.0
    if exact_lag:
        x = h / lag
        decay = math.exp(-x)
        mid_weight = (-6.0 * math.expm1(-x) / x - 1.0 - decay) / 4.0
        p_mid = lag_particular(ts + 0.5 * h, kind, fpar, level, lag)
        p1 = lag_particular(ts + h, kind, fpar, level, lag)
        u0 = y[2 * n] - lag_particular(ts, kind, fpar, level, lag)
    ok = True
    for q in range(1 if k1_ready else 0, 4):
        # Stage q: (ts, y), then (ts + h/2, y + h/2 k1), (ts + h/2, y + h/2 k2), (ts + h, y + h k3).
        step = 0.0 if q == 0 else (h if q == 3 else 0.5 * h)
        # Rows, not a 2-D slice: numba would type a slice's rows as strided.
        k = k1 if q == 0 else (k2 if q == 1 else (k3 if q == 2 else k4))
        if q == 0:
            for i in range(size):
                tmp[i] = y[i]
        else:
            before = k1 if q == 1 else (k2 if q == 2 else k3)
            for i in range(size):
                tmp[i] = y[i] + step * before[i]
            if exact_lag:
                tmp[2 * n] = p1 + u0 * decay if q == 3 else p_mid + u0 * mid_weight
        ok &= _derivative(ts + step, tmp, k, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars,
                          acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
    for i in range(size):
        y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if exact_lag:
        y[2 * n] = p1 + u0 * decay
    return ok


@njit(cache=True, _nrt=False)
def _derivative_at(t, y, dy, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts, kind, fpar, level,
                   lag, tab_t, tab_u, tab_i, A, Q, tau, link):
    """:func:`_derivative`, compiled once for :func:`integrate`'s calls outside a step."""
    return _derivative(t, y, dy, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts, kind, fpar,
                       level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)


@njit(cache=True, nogil=True, _nrt=False)
def integrate(mu, n, terms, codes, slots, coefs, pars, acts, lag, kind, fpar, tab_t, tab_u, breaks, times, t0,
              y0, max_step, angles, rates, mats, vecs):
    """Integrate one trajectory, writing ``angles`` and ``rates`` (n_times, n).

    Term r of the active extensions is row ``codes[r]`` of ``TERM_TABLE`` for
    ``codes[r] >= 0``, else ``terms[-codes[r] - 1]`` (``terms`` a tuple of
    out-of-tree terms, or None); ``slots`` (m, 2) are the (term, placement)
    pairs to evaluate, ``coefs`` (n_terms, n) the coefficients per
    placement, ``pars`` (n_terms, n_settings) the settings, ``acts``
    (n_terms,) how each acts (:data:`ACTS_ON_JOINT`, :data:`ACTS_ON_LINK`);
    ``lag`` is the ``forcing_lag`` time constant.
    ``mats`` (2, n, n) and ``vecs`` (14, 2 n + 1) are scratch space from
    :func:`scratch`: the kernel allocates nothing, so numba compiles it
    without reference counting, which would otherwise cost half its time.

    A built-in term that switches with the sign of a rate (friction's
    tanh(w / eps), a kink at the default step) costs RK4 its order in the
    step where that rate reverses: the steps near a reversal
    (:func:`steps_to_reversal`) are taken in :data:`REVERSAL_SUBSTEPS`
    sub-steps, blended with the plain step by :func:`substep_weight`, so the
    kink is resolved where it is instead of by a smaller step everywhere,
    and F(mu) stays continuous (docs/design.md §5.2).

    Returns
    -------
    status : int
    n_rhs : int
        Right-hand-side evaluations.
    t_fail : float
        Time of failure (nan on success).
    """
    size = 2 * n + 1
    Nm, A = mats[0], mats[1]
    B, Mg, c, Q = vecs[0, :n], vecs[1, :n], vecs[2, :n], vecs[3, :n]
    y, k1, k2, k3, k4, tmp = vecs[4], vecs[5], vecs[6], vecs[7], vecs[8], vecs[9]
    tau, link = vecs[10, :n], vecs[11, :n]
    before, coarse = vecs[12], vecs[13]
    _unpack(mu, n, B, Nm, Mg, c)
    for i in range(size):
        y[i] = y0[i]
    n_rhs = 0
    b = 0
    t = t0
    exact_lag = (kind == KIND_SQUARE or kind == KIND_SINE) and lag > 0.0
    switches = has_switches(codes, slots, pars, n, y)
    for out in range(times.shape[0]):
        target = times[out]
        while t < target:
            b, seg_end, n_sub, h, level, tab_i = segment(t, target, b, breaks, max_step, kind, fpar, tab_t)
            k1_ready = False  # k1 at the step's start, left by the step before in this segment
            for step in range(n_sub):
                ts = t + step * h
                ok = True
                if switches and not k1_ready:
                    ok = _derivative_at(ts, y, k1, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts,
                                        kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
                    n_rhs += 1
                    k1_ready = True
                near = math.inf
                if switches:
                    near = steps_to_reversal(y, k1, h, n, codes, slots, coefs, pars)
                    for i in range(size):
                        before[i] = y[i]
                ok &= _rk4_step(ts, h, y, k1, k2, k3, k4, tmp, n, B, Nm, Mg, c, terms, codes, slots, coefs,
                                pars, acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link,
                                exact_lag, k1_ready)
                n_rhs += 3 if k1_ready else 4
                k1_ready = False
                if switches and ok:
                    # The end's _derivative: the next step's k1, and the end's distance to a reversal.
                    ok &= _derivative_at(ts + h, y, k1, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars,
                                         acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
                    n_rhs += 1
                    k1_ready = True
                    weight = substep_weight(min(near, steps_to_reversal(y, k1, h, n, codes, slots, coefs,
                                                                          pars)))
                    if weight > 0.0:
                        for i in range(size):
                            coarse[i] = y[i]
                            y[i] = before[i]
                        hr = h / REVERSAL_SUBSTEPS
                        for q in range(REVERSAL_SUBSTEPS):
                            ok &= _rk4_step(ts + q * hr, hr, y, k1, k2, k3, k4, tmp, n, B, Nm, Mg, c,
                                            terms, codes, slots, coefs, pars, acts, kind, fpar, level, lag,
                                            tab_t, tab_u, tab_i, A, Q, tau, link, exact_lag, False)
                        n_rhs += 4 * REVERSAL_SUBSTEPS
                        for i in range(size):
                            y[i] = weight * y[i] + (1.0 - weight) * coarse[i]
                        k1_ready = False
                if not ok:
                    _fill_nan(angles, rates, out)
                    return STATUS_NOT_POSITIVE_DEFINITE, n_rhs, ts
            t = seg_end
            for i in range(n):
                if not (abs(y[n + i]) < RATE_LIMIT and math.isfinite(y[i])):
                    _fill_nan(angles, rates, out)
                    return STATUS_DIVERGED, n_rhs, t
        for i in range(n):
            angles[out, i] = y[i]
            rates[out, i] = y[n + i]
    return STATUS_OK, n_rhs, math.nan


@njit(cache=True, _nrt=False)
def _fill_nan(angles, rates, start):
    for k in range(start, angles.shape[0]):
        for i in range(angles.shape[1]):
            angles[k, i] = math.nan
            rates[k, i] = math.nan


def scratch(n):
    """Scratch arrays ``(mats, vecs)`` for :func:`integrate`."""
    return np.empty((2, n, n)), np.empty((14, 2 * n + 1))


