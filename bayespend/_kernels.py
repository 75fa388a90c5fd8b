"""Compiled kernels of the fast simulator (private).

Classical fourth-order Runge-Kutta with a fixed step, aligned to the output
times and split at every breakpoint of the forcing.  A fixed step grid that
does not depend on ``mu`` makes the simulated angles a smooth function of
``mu``, which Nelder-Mead, finite-difference Hessians and the sampler all rely
on; an adaptive step would add step-selection noise to ``F(mu)``.

State vector ``y`` of length ``2 n + 1``: angles, rates, and the lagged drive
torque ``u`` of the ``forcing_lag`` extension (constant when there is no lag).

Model extensions that add torques or forces (docs/design.md §4) enter as
*terms*: compiled functions of signature :data:`TERM_SIGNATURE`,
``term(t, y, n, j, coef, par, drive) -> float``, the torque in joint ``j``
(or the generalised force on link ``j``) for coefficient ``coef``, settings
``par`` and applied drive torque ``drive``.  The terms of the built-in
library are listed in :data:`BUILTIN_TERMS` and called directly (inlined);
a term defined outside the package (a test's toy extension) is passed in a
tuple of first-class functions, so it runs on the fast path without touching
this module.  That tuple is None when there are none: typing a tuple of
functions at each call costs about 45 us per entry, and each tuple length
is a compilation of its own.  ``slots`` lists the (term, placement) pairs to
evaluate.
"""

import math
import warnings

import numpy as np
from numba import njit, prange, types
from numba.extending import overload
from numba.core.errors import NumbaExperimentalFeatureWarning

# The terms are passed as first-class functions, which numba still calls experimental.
warnings.filterwarnings("ignore", message="First-class function type feature is experimental",
                        category=NumbaExperimentalFeatureWarning)

# Forcing kinds; bayespend.forcing uses these codes.
KIND_NONE, KIND_SQUARE, KIND_SINE, KIND_TABLE, KIND_SAMPLED = 0, 1, 2, 3, 4
# How a term acts: a torque in a joint (on links j and j - 1), or a force on one link.
ACTS_ON_JOINT, ACTS_ON_LINK = 0, 1

STATUS_OK = 0
STATUS_NOT_POSITIVE_DEFINITE = 1
STATUS_DIVERGED = 2

# Rates beyond this (rad/s) are taken as a blown-up integration.
RATE_LIMIT = 1.0e4

#: Signature of an extension term: (t, y, n, j, coef, par, drive) -> torque.
TERM_SIGNATURE = types.float64(types.float64, types.float64[::1], types.int64, types.int64,
                               types.float64, types.float64[::1], types.float64)


def term(func):
    """Compile ``func`` as an extension term (:data:`TERM_SIGNATURE`), cached on disk."""
    return njit(TERM_SIGNATURE, cache=True)(func)


@njit(cache=True, inline="always", _nrt=False)
def _joint_rel(y, n, j):
    """(relative angle, relative rate) of joint j; joint 1 is relative to the frame."""
    if j == 0:
        return y[0], y[n]
    return y[j] - y[j - 1], y[n + j] - y[n + j - 1]


# -- the terms of the built-in extensions --------------------------------------------------

@term
def coulomb_friction_term(t, y, n, j, coef, par, drive):
    """``-F tanh(w / eps)``, w the joint's relative rate; ``par = [eps]``."""
    return -coef * math.tanh(_joint_rel(y, n, j)[1] / par[0])


@term
def quadratic_drag_term(t, y, n, j, coef, par, drive):
    """``-d w |w|`` on link j, w its absolute rate."""
    w = y[n + j]
    return -coef * w * abs(w)


@term
def joint_stiffness_term(t, y, n, j, coef, par, drive):
    """``-k x``, x the joint's relative angle."""
    return -coef * _joint_rel(y, n, j)[0]


@term
def stribeck_friction_term(t, y, n, j, coef, par, drive):
    """``-F_s exp(-(w / w_s)^2) tanh(w / eps)``; ``par = [w_s, eps]``."""
    w = _joint_rel(y, n, j)[1]
    return -coef * math.exp(-(w / par[0]) ** 2) * math.tanh(w / par[1])


@term
def torque_bias_term(t, y, n, j, coef, par, drive):
    """A constant torque ``b`` in the joint."""
    return coef


# Kinds of factor of the torque basis term (its ``par[0]`` and ``par[5]``).
(BASIS_CONST, BASIS_RATE, BASIS_RATE_ABS, BASIS_SIGN, BASIS_STRIBECK, BASIS_SIN, BASIS_COS,
 BASIS_DRIVE) = range(8)
#: Smoothing rate (rad/s) of the sign inside the Stribeck factor of the basis term.
BASIS_EPS = 1e-3


@njit(cache=True, inline="always", _nrt=False)
def _basis_factor(par, k, y, n, drive):
    """One factor of the torque basis term, read from ``par[k:k + 5]``.

    ``par[k:k + 5] = [kind, a, b, harmonic, scale]``; ``a`` and ``b`` are
    1-based links (0 the frame), ``x = psi_a - psi_b`` and ``w = psi_a' -
    psi_b'``.  A kind of 0 is the constant 1, so zero padding is no factor.
    """
    kind = int(par[k])
    if kind == BASIS_CONST:
        return 1.0
    if kind == BASIS_DRIVE:
        return drive
    a, b = int(par[k + 1]), int(par[k + 2])
    x = (y[a - 1] if a > 0 else 0.0) - (y[b - 1] if b > 0 else 0.0)
    w = (y[n + a - 1] if a > 0 else 0.0) - (y[n + b - 1] if b > 0 else 0.0)
    if kind == BASIS_RATE:
        return w
    if kind == BASIS_RATE_ABS:
        return w * abs(w)
    if kind == BASIS_SIGN:
        return math.tanh(w / par[k + 4])
    if kind == BASIS_STRIBECK:
        return math.exp(-(w / par[k + 4]) ** 2) * math.tanh(w / BASIS_EPS)
    if kind == BASIS_SIN:
        return math.sin(par[k + 3] * x)
    return math.cos(par[k + 3] * x)


@term
def torque_basis_term(t, y, n, j, coef, par, drive):
    """``coef`` times a basis function of the state and drive, or a product of two.

    ``par = [kind, a, b, harmonic, scale]`` for one factor, ten entries for
    a product (see :func:`_basis_factor`): the ``torque_term_*`` extensions
    found outside the physical library share this one compiled term.
    """
    value = coef * _basis_factor(par, 0, y, n, drive)
    if par.shape[0] >= 10:
        value *= _basis_factor(par, 5, y, n, drive)
    return value


#: The built-in terms; code k of the kernels is BUILTIN_TERMS[k].
BUILTIN_TERMS = (coulomb_friction_term, quadratic_drag_term, joint_stiffness_term,
                 stribeck_friction_term, torque_bias_term, torque_basis_term)


@njit(cache=True, inline="always", _nrt=False)
def _builtin_term(code, t, y, n, j, coef, par, drive):
    """Call ``BUILTIN_TERMS[code]`` (a static call the compiler can inline)."""
    if code == 0:
        return coulomb_friction_term(t, y, n, j, coef, par, drive)
    if code == 1:
        return quadratic_drag_term(t, y, n, j, coef, par, drive)
    if code == 2:
        return joint_stiffness_term(t, y, n, j, coef, par, drive)
    if code == 3:
        return stribeck_friction_term(t, y, n, j, coef, par, drive)
    if code == 4:
        return torque_bias_term(t, y, n, j, coef, par, drive)
    return torque_basis_term(t, y, n, j, coef, par, drive)


def _user_term(terms, index, t, y, n, j, coef, par, drive):
    """``terms[index](...)``; typed by :func:`_overload_user_term`."""


@overload(_user_term, inline="always")
def _overload_user_term(terms, index, t, y, n, j, coef, par, drive):
    # Without out-of-tree terms the branch compiles to nothing.
    if isinstance(terms, types.NoneType):
        return lambda terms, index, t, y, n, j, coef, par, drive: 0.0
    return lambda terms, index, t, y, n, j, coef, par, drive: terms[index](t, y, n, j, coef,
                                                                          par, drive)


#: Sub-steps of a step near a reversal of a term's switching rate.
REVERSAL_SUBSTEPS = 8
#: A step whose switching rate, at either end, is within NEAR steps of zero at
#: that end's rate of change is taken in sub-steps; beyond FAR steps it is
#: not; in between, the two results are blended smoothly.
REVERSAL_NEAR, REVERSAL_FAR = 0.5, 1.0


@njit(cache=True, inline="always", _nrt=False)
def _switching_rate(code, y, n, j, par):
    """The rate whose sign switches built-in term ``code`` in placement j; nan if none does.

    Coulomb and Stribeck friction switch with the joint's relative rate, a
    torque basis term with a sign or Stribeck factor with that factor's rate.
    """
    if code == 0 or code == 3:
        return _joint_rel(y, n, j)[1]
    if code == 5:
        for k in range(0, min(par.shape[0], 10), 5):
            kind = int(par[k])
            if kind == BASIS_SIGN or kind == BASIS_STRIBECK:
                a, b = int(par[k + 1]), int(par[k + 2])
                return (y[n + a - 1] if a > 0 else 0.0) - (y[n + b - 1] if b > 0 else 0.0)
    return math.nan


@njit(cache=True, inline="always", _nrt=False)
def _steps_to_reversal(y, dy, h, n, codes, slots, coefs, pars):
    """The fewest steps h in which a switching rate of an active built-in term reaches zero.

    ``dy`` is the derivative at ``y``, so :func:`_switching_rate` of it is
    the rate's own rate of change; inf without such terms.
    """
    fewest = math.inf
    for s in range(slots.shape[0]):
        r, j = slots[s, 0], slots[s, 1]
        code = codes[r]
        if code < 0 or coefs[r, j] == 0.0:
            continue
        w = abs(_switching_rate(code, y, n, j, pars[r]))
        a = abs(_switching_rate(code, dy, n, j, pars[r])) * h
        if w < fewest * a:
            fewest = w / a
    return fewest


@njit(cache=True, inline="always", _nrt=False)
def _has_switches(codes, slots, pars, n, y):
    """Whether any evaluated built-in term switches with the sign of a rate."""
    for s in range(slots.shape[0]):
        r = slots[s, 0]
        if codes[r] >= 0 and not math.isnan(_switching_rate(codes[r], y, n, slots[s, 1], pars[r])):
            return True
    return False


@njit(cache=True, inline="always", _nrt=False)
def _substep_weight(steps):
    """1 within REVERSAL_NEAR steps of a reversal, 0 beyond REVERSAL_FAR, a C1 blend between.

    A smooth weight keeps F(mu) continuous: a hard choice between one step
    and sub-steps jumps (by about one log-likelihood unit, measured) when a
    reversal moves across the threshold.
    """
    if steps <= REVERSAL_NEAR:
        return 1.0
    if steps >= REVERSAL_FAR:
        return 0.0
    x = (REVERSAL_FAR - steps) / (REVERSAL_FAR - REVERSAL_NEAR)
    return x * x * (3.0 - 2.0 * x)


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
def _lag_particular(t, kind, fpar, level, lag):
    """A solution of ``lag u' = command(t) - u`` on a smooth piece of a square or sine drive."""
    if kind == KIND_SQUARE:
        return level
    w = 2.0 * math.pi * fpar[1]
    theta = w * t + fpar[2]
    return fpar[0] * (math.sin(theta) - w * lag * math.cos(theta)) / (1.0 + (w * lag) ** 2)


@njit(cache=True, inline="always", _nrt=False)
def _table_torque(kind, tab_t, tab_u, tab_i, t, j):
    """Linearly interpolated torque of joint j from a table.

    ``KIND_TABLE``: measured nodes, which are breakpoints, so ``tab_i`` (the
    interval holding the segment) is known.  ``KIND_SAMPLED``: a smooth drive
    sampled on the uniform grid ``tab_t[0] + k tab_t[1]``, located here.
    """
    m = tab_u.shape[0]
    if kind == KIND_SAMPLED:
        x = (t - tab_t[0]) / tab_t[1]
        i = min(max(int(math.floor(x)), 0), m - 2)
        w = x - i
        return tab_u[i, j] + w * (tab_u[i + 1, j] - tab_u[i, j])
    if tab_i < 0:
        return tab_u[0, j]
    if tab_i >= m - 1:
        return tab_u[m - 1, j]
    w = (t - tab_t[tab_i]) / (tab_t[tab_i + 1] - tab_t[tab_i])
    return tab_u[tab_i, j] + w * (tab_u[tab_i + 1, j] - tab_u[tab_i, j])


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
            tau[j] += _table_torque(kind, tab_t, tab_u, tab_i, t, j)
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
            value = _builtin_term(code, t, y, n, j, coef, pars[r], applied)
        else:
            value = _user_term(terms, -code - 1, t, y, n, j, coef, pars[r], applied)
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
def _table_index(tab_t, t):
    """Index i with tab_t[i] <= t < tab_t[i + 1]; -1 before the table."""
    return np.searchsorted(tab_t, t, side="right") - 1


@njit(cache=True, _nrt=False)
def _rk4_step(ts, h, y, k1, k2, k3, k4, tmp, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts,
              kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link, exact_lag, k1_ready):
    """One RK4 step of size h from (ts, y), in place; False if M(psi) was not positive definite.

    ``k1_ready``: ``k1`` already holds the derivative at (ts, y).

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
        p_mid = _lag_particular(ts + 0.5 * h, kind, fpar, level, lag)
        p1 = _lag_particular(ts + h, kind, fpar, level, lag)
        u0 = y[2 * n] - _lag_particular(ts, kind, fpar, level, lag)
    ok = True
    if not k1_ready:
        ok = _derivative(ts, y, k1, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts, kind,
                         fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
    for i in range(size):
        tmp[i] = y[i] + 0.5 * h * k1[i]
    if exact_lag:
        tmp[2 * n] = p_mid + u0 * mid_weight
    ok &= _derivative(ts + 0.5 * h, tmp, k2, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars,
                      acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
    for i in range(size):
        tmp[i] = y[i] + 0.5 * h * k2[i]
    if exact_lag:
        tmp[2 * n] = p_mid + u0 * mid_weight
    ok &= _derivative(ts + 0.5 * h, tmp, k3, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars,
                      acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
    for i in range(size):
        tmp[i] = y[i] + h * k3[i]
    if exact_lag:
        tmp[2 * n] = p1 + u0 * decay
    ok &= _derivative(ts + h, tmp, k4, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts,
                      kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
    for i in range(size):
        y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    if exact_lag:
        y[2 * n] = p1 + u0 * decay
    return ok


@njit(cache=True, _nrt=False)
def integrate(mu, n, terms, codes, slots, coefs, pars, acts, lag, kind, fpar, tab_t, tab_u, breaks, times, t0,
              y0, max_step, angles, rates, mats, vecs):
    """Integrate one trajectory, writing ``angles`` and ``rates`` (n_times, n).

    Term r of the active extensions is ``BUILTIN_TERMS[codes[r]]`` for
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
    (:func:`_steps_to_reversal`) are taken in :data:`REVERSAL_SUBSTEPS`
    sub-steps, blended with the plain step by :func:`_substep_weight`, so the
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
    n_breaks = breaks.shape[0]
    b = 0
    t = t0
    exact_lag = (kind == KIND_SQUARE or kind == KIND_SINE) and lag > 0.0
    switches = _has_switches(codes, slots, pars, n, y)
    for out in range(times.shape[0]):
        target = times[out]
        while t < target:
            while b < n_breaks and breaks[b] <= t:
                b += 1
            seg_end = target
            if b < n_breaks and breaks[b] < target:
                seg_end = breaks[b]
            length = seg_end - t
            n_sub = max(1, int(math.ceil(length / max_step - 1e-9)))
            h = length / n_sub
            # The forcing is smooth inside a segment: read its level at the middle.
            mid = t + 0.5 * length
            level = 0.0
            tab_i = 0
            if kind == KIND_SQUARE:
                s = math.sin(2.0 * math.pi * fpar[1] * mid + fpar[2])
                level = fpar[0] if s > 0.0 else (-fpar[0] if s < 0.0 else 0.0)
            elif kind == KIND_TABLE:
                tab_i = _table_index(tab_t, mid)
            k1_ready = False  # k1 at the step's start, left by the step before in this segment
            for step in range(n_sub):
                ts = t + step * h
                ok = True
                if switches and not k1_ready:
                    ok = _derivative(ts, y, k1, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars, acts,
                                     kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
                    n_rhs += 1
                    k1_ready = True
                near = math.inf
                if switches:
                    near = _steps_to_reversal(y, k1, h, n, codes, slots, coefs, pars)
                    for i in range(size):
                        before[i] = y[i]
                ok &= _rk4_step(ts, h, y, k1, k2, k3, k4, tmp, n, B, Nm, Mg, c, terms, codes, slots, coefs,
                                pars, acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link,
                                exact_lag, k1_ready)
                n_rhs += 3 if k1_ready else 4
                k1_ready = False
                if switches and ok:
                    # The end's derivative: the next step's k1, and the end's distance to a reversal.
                    ok &= _derivative(ts + h, y, k1, n, B, Nm, Mg, c, terms, codes, slots, coefs, pars,
                                      acts, kind, fpar, level, lag, tab_t, tab_u, tab_i, A, Q, tau, link)
                    n_rhs += 1
                    k1_ready = True
                    weight = _substep_weight(min(near, _steps_to_reversal(y, k1, h, n, codes, slots, coefs,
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


@njit(cache=True, parallel=True)
def integrate_batch(mus, n, terms, codes, slots, coefs, pars, acts, lags, kind, fpar, tab_t, tab_u, breaks,
                    times, t0, y0s, max_step, angles, rates, status, n_rhs):
    """Integrate ``mus.shape[0]`` trajectories in parallel over cores.

    ``mus`` (k, n_params), ``coefs`` (k, n_terms, n), ``lags`` (k,),
    ``y0s`` (k, 2 n + 1); ``angles`` and ``rates`` (k, n_times, n),
    ``status`` and ``n_rhs`` (k,) are written in place.
    """
    for i in prange(mus.shape[0]):
        mats = np.empty((2, n, n))
        vecs = np.empty((14, 2 * n + 1))
        st, nr, _ = integrate(mus[i], n, terms, codes, slots, coefs[i], pars, acts, lags[i], kind, fpar, tab_t,
                              tab_u, breaks, times, t0, y0s[i], max_step, angles[i], rates[i],
                              mats, vecs)
        status[i] = st
        n_rhs[i] = nr
