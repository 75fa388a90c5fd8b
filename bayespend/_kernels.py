"""Compiled kernels of the fast simulator (private).

Classical fourth-order Runge-Kutta with a fixed step, aligned to the output
times and split at every breakpoint of the forcing.  A fixed step grid that
does not depend on ``mu`` makes the simulated angles a smooth function of
``mu``, which Nelder-Mead, finite-difference Hessians and the sampler all rely
on; an adaptive step would add step-selection noise to ``F(mu)``.

State vector ``y`` of length ``2 n + 1``: angles, rates, and the lagged drive
torque ``u`` of the ``forcing_lag`` extension (constant when there is no lag).

Extension coefficients ``ext``, shape ``(3 n + 2,)``::

    [F_1..F_n (coulomb_friction), d_1..d_n (quadratic_drag),
     k_1..k_n (joint_stiffness), T (forcing_lag), eps (coulomb smoothing)]
"""

import math

import numpy as np
from numba import njit, prange

# Forcing kinds, as in bayespend.forcing.
KIND_NONE, KIND_SQUARE, KIND_SINE, KIND_TABLE = 0, 1, 2, 3

STATUS_OK = 0
STATUS_NOT_POSITIVE_DEFINITE = 1
STATUS_DIVERGED = 2

# Rates beyond this (rad/s) are taken as a blown-up integration.
RATE_LIMIT = 1.0e4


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
def _table_torque(tab_t, tab_u, tab_i, t, j):
    """Linearly interpolated torque of joint j; tab_i is the interval holding t."""
    m = tab_t.shape[0]
    if tab_i < 0:
        return tab_u[0, j]
    if tab_i >= m - 1:
        return tab_u[m - 1, j]
    w = (t - tab_t[tab_i]) / (tab_t[tab_i + 1] - tab_t[tab_i])
    return tab_u[tab_i, j] + w * (tab_u[tab_i + 1, j] - tab_u[tab_i, j])


@njit(cache=True, inline="always", _nrt=False)
def _passive_torque(j, w, rel, n, c, ext):
    """Torque in joint j from damping, Coulomb friction and stiffness.

    ``w`` and ``rel`` are the joint's relative rate and angle.
    """
    tau = -c[j] * w
    if ext[j] != 0.0:
        tau -= ext[j] * math.tanh(w / ext[3 * n + 1])
    if ext[2 * n + j] != 0.0:
        tau -= ext[2 * n + j] * rel
    return tau


@njit(cache=True, inline="always", _nrt=False)
def _derivative(t, y, dy, n, B, Nm, Mg, c, ext, kind, fpar, level,
                tab_t, tab_u, tab_i, A, Q):
    """dy = f(t, y) for any n.  Returns False if M(psi) is not positive definite."""
    if n == 3:
        return _derivative3(t, y, dy, B, Nm, Mg, c, ext, kind, fpar, level, tab_t, tab_u, tab_i)
    applied, dy[2 * n] = _drive(t, y[2 * n], kind, fpar, level, ext[3 * n])
    drive_joint = int(fpar[3])
    # Q first holds the torque in each joint ...
    for j in range(n):
        if j > 0:
            tau = _passive_torque(j, y[n + j] - y[n + j - 1], y[j] - y[j - 1], n, c, ext)
        else:
            tau = _passive_torque(0, y[n], y[0], n, c, ext)
        if kind == KIND_TABLE:
            tau += _table_torque(tab_t, tab_u, tab_i, t, j)
        elif j == drive_joint:
            tau += applied
        Q[j] = tau
    # ... then the generalised force: a joint torque acts on both links it joins.
    for i in range(n):
        if i + 1 < n:
            Q[i] -= Q[i + 1]
        om = y[n + i]
        Q[i] -= Mg[i] * math.sin(y[i])
        if ext[n + i] != 0.0:
            Q[i] -= ext[n + i] * om * abs(om)
        dy[i] = om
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
def _derivative3(t, y, dy, B, Nm, Mg, c, ext, kind, fpar, level, tab_t, tab_u, tab_i):
    """:func:`_derivative` written out in scalars for three links, the main case.

    Same equations; about three times faster, because the compiler keeps
    everything in registers and the 3x3 solve (adjugate over determinant)
    has no serial chain of square roots and divisions.
    """
    p1, p2, p3 = y[0], y[1], y[2]
    o1, o2, o3 = y[3], y[4], y[5]
    applied, dy[6] = _drive(t, y[6], kind, fpar, level, ext[9])
    tau1 = _passive_torque(0, o1, p1, 3, c, ext)
    tau2 = _passive_torque(1, o2 - o1, p2 - p1, 3, c, ext)
    tau3 = _passive_torque(2, o3 - o2, p3 - p2, 3, c, ext)
    if kind == KIND_TABLE:
        tau1 += _table_torque(tab_t, tab_u, tab_i, t, 0)
        tau2 += _table_torque(tab_t, tab_u, tab_i, t, 1)
        tau3 += _table_torque(tab_t, tab_u, tab_i, t, 2)
    elif fpar[3] == 0.0:
        tau1 += applied
    elif fpar[3] == 1.0:
        tau2 += applied
    else:
        tau3 += applied
    s1, c1 = math.sin(p1), math.cos(p1)
    s2, c2 = math.sin(p2), math.cos(p2)
    s3, c3 = math.sin(p3), math.cos(p3)
    q1 = tau1 - tau2 - Mg[0] * s1
    q2 = tau2 - tau3 - Mg[1] * s2
    q3 = tau3 - Mg[2] * s3
    if ext[3] != 0.0 or ext[4] != 0.0 or ext[5] != 0.0:
        q1 -= ext[3] * o1 * abs(o1)
        q2 -= ext[4] * o2 * abs(o2)
        q3 -= ext[5] * o3 * abs(o3)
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
def integrate(mu, n, ext, kind, fpar, tab_t, tab_u, breaks, times, t0, y0,
              max_step, angles, rates, mats, vecs):
    """Integrate one trajectory, writing ``angles`` and ``rates`` (n_times, n).

    ``mats`` (2, n, n) and ``vecs`` (10, 2 n + 1) are scratch space from
    :func:`scratch`: the kernel allocates nothing, so numba compiles it
    without reference counting, which would otherwise cost half its time.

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
    _unpack(mu, n, B, Nm, Mg, c)
    for i in range(size):
        y[i] = y0[i]
    n_rhs = 0
    n_breaks = breaks.shape[0]
    b = 0
    t = t0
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
            t_seg = t
            # The lagged torque solves T u' = f - u exactly, u = p + (u0 - p0)
            # exp(-s / T) with p a particular solution (the level of a square
            # drive; a phase-shifted, damped copy of a sine), and is written
            # into the stages instead of integrated: a lag far shorter than the
            # step stays stable (explicit RK4 would need h < 2.8 T).  The
            # mid-step stages get the decay that makes RK4's Simpson weights
            # integrate it exactly over the step (it tends to exp(-h / 2T) as T
            # grows), so the impulse of a short lag at each switch is right too.
            lag = ext[3 * n]
            exact_lag = (kind == KIND_SQUARE or kind == KIND_SINE) and lag > 0.0
            decay = 0.0
            mid_weight = 0.0
            if exact_lag:
                x = h / lag
                decay = math.exp(-x)
                mid_weight = (-6.0 * math.expm1(-x) / x - 1.0 - decay) / 4.0
            for step in range(n_sub):
                ts = t_seg + step * h
                p0 = p_mid = p1 = u0 = 0.0
                if exact_lag:
                    p0 = _lag_particular(ts, kind, fpar, level, lag)
                    p_mid = _lag_particular(ts + 0.5 * h, kind, fpar, level, lag)
                    p1 = _lag_particular(ts + h, kind, fpar, level, lag)
                    u0 = y[2 * n] - p0
                ok = _derivative(ts, y, k1, n, B, Nm, Mg, c, ext, kind, fpar, level,
                                 tab_t, tab_u, tab_i, A, Q)
                for i in range(size):
                    tmp[i] = y[i] + 0.5 * h * k1[i]
                if exact_lag:
                    tmp[2 * n] = p_mid + u0 * mid_weight
                ok &= _derivative(ts + 0.5 * h, tmp, k2, n, B, Nm, Mg, c, ext, kind, fpar,
                                  level, tab_t, tab_u, tab_i, A, Q)
                for i in range(size):
                    tmp[i] = y[i] + 0.5 * h * k2[i]
                if exact_lag:
                    tmp[2 * n] = p_mid + u0 * mid_weight
                ok &= _derivative(ts + 0.5 * h, tmp, k3, n, B, Nm, Mg, c, ext, kind, fpar,
                                  level, tab_t, tab_u, tab_i, A, Q)
                for i in range(size):
                    tmp[i] = y[i] + h * k3[i]
                if exact_lag:
                    tmp[2 * n] = p1 + u0 * decay
                ok &= _derivative(ts + h, tmp, k4, n, B, Nm, Mg, c, ext, kind, fpar,
                                  level, tab_t, tab_u, tab_i, A, Q)
                n_rhs += 4
                if not ok:
                    _fill_nan(angles, rates, out)
                    return STATUS_NOT_POSITIVE_DEFINITE, n_rhs, ts
                for i in range(size):
                    y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
                if exact_lag:
                    y[2 * n] = p1 + u0 * decay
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
    return np.empty((2, n, n)), np.empty((10, 2 * n + 1))


@njit(cache=True, parallel=True)
def integrate_batch(mus, n, exts, kind, fpar, tab_t, tab_u, breaks, times, t0, y0s,
                    max_step, angles, rates, status, n_rhs):
    """Integrate ``mus.shape[0]`` trajectories in parallel over cores.

    ``mus`` (k, n_params), ``exts`` (k, 3 n + 2), ``y0s`` (k, 2 n + 1);
    ``angles`` and ``rates`` (k, n_times, n), ``status`` and ``n_rhs`` (k,)
    are written in place.
    """
    for i in prange(mus.shape[0]):
        mats = np.empty((2, n, n))
        vecs = np.empty((10, 2 * n + 1))
        st, nr, _ = integrate(mus[i], n, exts[i], kind, fpar, tab_t, tab_u, breaks, times,
                              t0, y0s[i], max_step, angles[i], rates[i], mats, vecs)
        status[i] = st
        n_rhs[i] = nr
