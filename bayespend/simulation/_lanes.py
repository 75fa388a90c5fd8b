"""The fast simulator's batch kernel: eight simulations side by side (private).

integrate_lanes takes the same steps as integrate for LANES simulations at
once, one per lane of a scratch array W (rows, LANES).  Every loop over the
lanes is innermost and has no branch or call, so numba's loop vectoriser
(numba leaves LLVM's SLP vectoriser off) makes packed instructions of it:
the loops for three links, the costly case, index the flattened W at fixed
offsets; the general ones take rows of W and run to W.shape[1], which the
compiler does not know, so that it does not unroll them into scalar code.
The lanes' sin and cos cannot come from libm (numba has no SVML here, and a
call does not vectorise): _sincos is fdlibm's, without its branches.
"""

import math

import numpy as np
from numba import njit

from . import _cache
from ._grid import RATE_LIMIT, STATUS_DIVERGED, STATUS_NOT_POSITIVE_DEFINITE, STATUS_OK, segment, table_torque
from ._lane_forms import (
    CONTRACT,
    LANES,
    R_ALIVE,
    R_DECAY,
    R_DRIVE,
    R_F1,
    R_LAG,
    R_MID_WEIGHT,
    R_OK,
    R_U0,
    R_U_NEXT,
    R_ZERO,
    lane_rows,
)
from ._terms import lane_term
from ..model._compiled import ACTS_ON_JOINT, KIND_SAMPLED, KIND_SINE, KIND_SQUARE, KIND_TABLE

# Before any kernel is decorated: their cache is keyed on the files they inline too.
_cache.register()

#: Largest |x| _sincos reduces exactly: the quadrant count stays below 2**20,
#: so its products with the 33-bit parts of pi/2 are exact.  Beyond it (or for
#: a non-finite x) the lane takes math.sin and math.cos.
SINCOS_LIMIT = 1.0e6

# fdlibm's reduction by pi/2 (FreeBSD e_rem_pio2.c): pi/2 in three 33-bit parts and a tail.
_INV_PIO2 = 6.36619772367581382433e-01
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_PIO2_3T = 8.47842766036889956997e-32
# Adding and subtracting 1.5 * 2**52 rounds a double below 2**51 to the nearest integer.
_TO_INT = 6755399441055744.0
# Below this sin x rounds to x (and -0.0 keeps its sign).
_SIN_TINY = 2.0 ** -27
# fdlibm's minimax polynomials on [-pi/4, pi/4] (FreeBSD k_sin.c, k_cos.c).
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _sincos(x):
    """(sin x, cos x) within about an ulp, for ``|x| <= SINCOS_LIMIT``; no branches.

    fdlibm's medium-range reduction, all three rounds always taken, carries
    ``x - k pi/2`` as a double-double ``y + yt`` to about 150 bits of pi/2;
    its kernels take both parts, and the quadrant ``k mod 4`` picks and signs
    them.
    """
    fn = (x * _INV_PIO2 + _TO_INT) - _TO_INT
    # r1 is exact; each later part's product is exact and its subtraction's
    # rounding error (Fast2Sum, or none when the subtraction is exact) is kept.
    r1 = x - fn * _PIO2_1
    w = fn * _PIO2_2
    r2 = r1 - w
    e2 = (r1 - r2) - w
    w = fn * _PIO2_3
    r3 = r2 - w
    e3 = (r2 - r3) - w
    tail = (e2 + e3) - fn * _PIO2_3T
    y = r3 + tail
    yt = (r3 - y) + tail
    z = y * y
    zz = z * z
    v = z * y
    rs = _S2 + z * (_S3 + z * _S4) + z * zz * (_S5 + z * _S6)
    ks = y - ((z * (0.5 * yt - v * rs) - yt) - v * _S1)
    rc = z * (_C1 + z * (_C2 + z * _C3)) + zz * zz * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    wc = 1.0 - hz
    kc = wc + (((1.0 - wc) - hz) + (z * rc - y * yt))
    quadrant = int(fn) & 3
    odd = (quadrant & 1) != 0
    a = kc if odd else ks
    b = ks if odd else kc
    s = -a if (quadrant & 2) != 0 else a
    c = -b if ((quadrant + 1) & 2) != 0 else b
    s = x if abs(x) < _SIN_TINY else s
    return s, c


@njit(cache=True, _nrt=False)
def _sincos_outside(x, s, c, alive):
    """math.sin and math.cos for the live lanes whose x is beyond SINCOS_LIMIT or not finite."""
    for l in range(x.shape[0]):
        if alive[l] != 0.0 and not abs(x[l]) <= SINCOS_LIMIT:
            s[l] = math.sin(x[l])
            c[l] = math.cos(x[l])


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_sincos(x, s, c, alive):
    """Sine and cosine of each ``x[l]``, as the batch kernel computes them.

    Parameters
    ----------
    x : ndarray, shape (m,)
    s, c : ndarray, shape (m,)
        Written in place.
    alive : ndarray, shape (m,)
        Non-zero where the value is wanted: only there does an ``x`` beyond
        :data:`SINCOS_LIMIT` (or not finite) fall back to math.sin and math.cos.
    """
    bad = False
    for l in range(x.shape[0]):
        xl = x[l]
        inside = abs(xl) <= SINCOS_LIMIT
        # A lane out of range gets a harmless argument; the fallback overwrites it.
        sl, cl = _sincos(xl if inside else 0.0)
        s[l] = sl
        c[l] = cl
        bad |= (not inside) & (alive[l] != 0.0)
    if bad:
        _sincos_outside(x, s, c, alive)


# What the bookkeeping after a stage of RK4 does (_lane_tail3).
_FIRST_STAGE, _INNER_STAGE, _LAST_STAGE = 0, 1, 2


def lane_scratch(n, n_terms):
    """Scratch array (rows, :data:`LANES`) of :func:`integrate_lanes`."""
    return np.empty((lane_rows(n)[11] + n_terms * n, LANES))


@njit(cache=True, _nrt=False)
def _pair_row(n, i, j):
    """Row of N_ij (i < j) within mu."""
    return n + i * n - i * (i + 1) // 2 + j - i - 1


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_forces(W, n, kind, command, drive_joint, tt):
    """:func:`bayespend.simulation._scalar._forces` without the terms for every lane: torques, link forces, drive, du/dt.

    ``command`` is the drive's command and ``tt`` the tabulated torques at
    the stage's time, the same in every lane.
    """
    lanes = W.shape[1]
    _, stage, deriv, _, _, _, tau, link, par, _, _, _ = lane_rows(n)
    damping = par + (n * n + 3 * n) // 2
    u, lag, drive, du = W[stage + 2 * n], W[R_LAG], W[R_DRIVE], W[deriv + 2 * n]
    for l in range(lanes):
        lagged = lag[l] > 0.0
        drive[l] = u[l] if lagged else command
        du[l] = (command - u[l]) / lag[l] if lagged else 0.0
    tabulated = kind == KIND_TABLE or kind == KIND_SAMPLED
    for j in range(n):
        tj, cj, lj = W[tau + j], W[damping + j], W[link + j]
        # The joint's relative rate; joint 1's is against the frame (the zero row).
        outer, inner = W[stage + n + j], W[stage + n + j - 1 if j > 0 else R_ZERO]
        for l in range(lanes):
            tj[l] = -cj[l] * (outer[l] - inner[l])
            lj[l] = 0.0
        if tabulated:
            torque = tt[j]
            for l in range(lanes):
                tj[l] += torque
        elif j == drive_joint:
            for l in range(lanes):
                tj[l] += drive[l]
    if tabulated:
        t0, c0, rate0 = W[tau], W[damping], W[stage + n]
        for l in range(lanes):
            drive[l] = t0[l] + c0[l] * rate0[l]


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_head3(w, kind, command, drive_joint, tt):
    """First half of a stage of three links, in one loop at fixed offsets.

    sin and cos of the angles, then :func:`_lane_forces`'s torques, link
    forces, drive and du/dt.  Returns whether a live lane has an angle
    beyond :data:`SINCOS_LIMIT` (whose sin and cos the caller then mends).
    ``w`` is the lane scratch flattened.
    """
    _, stage, deriv, _, sin, cos, tau, link, par, _, _, _ = lane_rows(3)
    tabulated = kind == KIND_TABLE or kind == KIND_SAMPLED
    # What each joint adds to its damping torque: its tabulated torque, or the drive.
    drive1 = not tabulated and drive_joint == 0
    drive2 = not tabulated and drive_joint == 1
    drive3 = not tabulated and drive_joint == 2
    add1, add2, add3 = (tt[0], tt[1], tt[2]) if tabulated else (0.0, 0.0, 0.0)
    bad = False
    for l in range(LANES):
        live = w[R_ALIVE * LANES + l] != 0.0
        for i in range(3):
            x = w[(stage + i) * LANES + l]
            inside = abs(x) <= SINCOS_LIMIT
            # An angle out of range gets a harmless argument; the caller mends it.
            si, ci = _sincos(x if inside else 0.0)
            w[(sin + i) * LANES + l] = si
            w[(cos + i) * LANES + l] = ci
            bad |= (not inside) & live
        u = w[(stage + 6) * LANES + l]
        lag = w[R_LAG * LANES + l]
        lagged = lag > 0.0
        applied = u if lagged else command
        w[(deriv + 6) * LANES + l] = (command - u) / lag if lagged else 0.0
        o1 = w[(stage + 3) * LANES + l]
        o2 = w[(stage + 4) * LANES + l]
        o3 = w[(stage + 5) * LANES + l]
        c1 = w[(par + 9) * LANES + l]
        t1 = -c1 * o1
        t2 = -w[(par + 10) * LANES + l] * (o2 - o1)
        t3 = -w[(par + 11) * LANES + l] * (o3 - o2)
        t1 = t1 + add1 if tabulated else (t1 + applied if drive1 else t1)
        t2 = t2 + add2 if tabulated else (t2 + applied if drive2 else t2)
        t3 = t3 + add3 if tabulated else (t3 + applied if drive3 else t3)
        w[tau * LANES + l] = t1
        w[(tau + 1) * LANES + l] = t2
        w[(tau + 2) * LANES + l] = t3
        w[link * LANES + l] = 0.0
        w[(link + 1) * LANES + l] = 0.0
        w[(link + 2) * LANES + l] = 0.0
        w[R_DRIVE * LANES + l] = t1 + c1 * o1 if tabulated else applied
    return bad


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _lane_accelerations3(w, l):
    """:func:`bayespend.simulation._scalar._accelerations3` for lane l of the flat scratch: (accelerations, positive definite)."""
    _, stage, _, _, sin, cos, tau, link, par, _, _, _ = lane_rows(3)
    s1, c1 = w[sin * LANES + l], w[cos * LANES + l]
    s2, c2 = w[(sin + 1) * LANES + l], w[(cos + 1) * LANES + l]
    s3, c3 = w[(sin + 2) * LANES + l], w[(cos + 2) * LANES + l]
    o1 = w[(stage + 3) * LANES + l]
    o2 = w[(stage + 4) * LANES + l]
    o3 = w[(stage + 5) * LANES + l]
    t1, t2, t3 = w[tau * LANES + l], w[(tau + 1) * LANES + l], w[(tau + 2) * LANES + l]
    q1 = t1 - t2 + w[link * LANES + l] - w[(par + 6) * LANES + l] * s1
    q2 = t2 - t3 + w[(link + 1) * LANES + l] - w[(par + 7) * LANES + l] * s2
    q3 = t3 + w[(link + 2) * LANES + l] - w[(par + 8) * LANES + l] * s3
    n12, n13, n23 = w[(par + 3) * LANES + l], w[(par + 4) * LANES + l], w[(par + 5) * LANES + l]
    a12 = n12 * (c1 * c2 + s1 * s2)
    a13 = n13 * (c1 * c3 + s1 * s3)
    a23 = n23 * (c2 * c3 + s2 * s3)
    b12 = n12 * (s1 * c2 - c1 * s2)
    b13 = n13 * (s1 * c3 - c1 * s3)
    b23 = n23 * (s2 * c3 - c2 * s3)
    q1 -= b12 * o2 * o2 + b13 * o3 * o3
    q2 += b12 * o1 * o1 - b23 * o3 * o3
    q3 += b13 * o1 * o1 + b23 * o2 * o2
    a11, a22, a33 = w[par * LANES + l], w[(par + 1) * LANES + l], w[(par + 2) * LANES + l]
    k11 = a22 * a33 - a23 * a23
    k12 = a13 * a23 - a12 * a33
    k13 = a12 * a23 - a13 * a22
    k22 = a11 * a33 - a13 * a13
    k23 = a12 * a13 - a11 * a23
    k33 = a11 * a22 - a12 * a12
    det = a11 * k11 + a12 * k12 + a13 * k13
    positive = (a11 > 0.0) & (k33 > 0.0) & (det > 0.0)
    inv = 1.0 / det
    return ((k11 * q1 + k12 * q2 + k13 * q3) * inv, (k12 * q1 + k22 * q2 + k23 * q3) * inv,
            (k13 * q1 + k23 * q2 + k33 * q3) * inv, positive)


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_tail3(w, mode, h):
    """Second half of a stage of three links: the accelerations, then RK4's bookkeeping.

    One loop at fixed offsets per ``mode``: after the first stage
    (:data:`_FIRST_STAGE`) the running sum is k1, after the second and
    third (:data:`_INNER_STAGE`) it gains 2 k, and the next stage's input is
    y + h k (``h`` being the weight); after the last (:data:`_LAST_STAGE`)
    y += h / 6 (sum + k4) and the next step starts from it.  The lagged
    torque of a lane with a lag comes from its row instead.  ``w`` is the
    lane scratch flattened.
    """
    y, stage, deriv, acc, _, _, _, _, _, _, _, _ = lane_rows(3)
    if mode == _LAST_STAGE:
        h6 = h / 6.0
        for l in range(LANES):
            d3, d4, d5, positive = _lane_accelerations3(w, l)
            w[R_OK * LANES + l] = w[R_OK * LANES + l] if positive else 0.0
            d = (w[(stage + 3) * LANES + l], w[(stage + 4) * LANES + l], w[(stage + 5) * LANES + l],
                 d3, d4, d5, w[(deriv + 6) * LANES + l])
            for i in range(7):
                yi = w[(y + i) * LANES + l] + h6 * (w[(acc + i) * LANES + l] + d[i])
                if i == 6:
                    yi = w[R_U_NEXT * LANES + l] if w[R_LAG * LANES + l] > 0.0 else yi
                w[(y + i) * LANES + l] = yi
                w[(stage + i) * LANES + l] = yi
        return
    first = mode == _FIRST_STAGE
    for l in range(LANES):
        d3, d4, d5, positive = _lane_accelerations3(w, l)
        w[R_OK * LANES + l] = w[R_OK * LANES + l] if positive else 0.0
        d = (w[(stage + 3) * LANES + l], w[(stage + 4) * LANES + l], w[(stage + 5) * LANES + l],
             d3, d4, d5, w[(deriv + 6) * LANES + l])
        for i in range(7):
            w[(acc + i) * LANES + l] = d[i] if first else w[(acc + i) * LANES + l] + 2.0 * d[i]
            si = w[(y + i) * LANES + l] + h * d[i]
            if i == 6:
                si = w[R_U_NEXT * LANES + l] if w[R_LAG * LANES + l] > 0.0 else si
            w[(stage + i) * LANES + l] = si


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_accelerations(W, n):
    """The general-n accelerations of :func:`bayespend.simulation._scalar._derivative` for every lane (lane-wise Cholesky).

    The same operations in the same order, except that sin and cos of an
    angle difference come from those of the angles.  A lane that is not
    positive definite gets NaN where the scalar kernel would stop.
    """
    lanes = W.shape[1]
    _, stage, deriv, _, sin, cos, tau, link, par, q, a, _ = lane_rows(n)
    ok, tmp = W[R_OK], W[R_F1]
    mg = par + (n * n + n) // 2
    for i in range(n):
        qi, ti, li, mi, si = W[q + i], W[tau + i], W[link + i], W[mg + i], W[sin + i]
        for l in range(lanes):
            qi[l] = ti[l] + li[l] - mi[l] * si[l]
        if i + 1 < n:
            tn = W[tau + i + 1]
            for l in range(lanes):
                qi[l] -= tn[l]
        rate, dyi, bi, aii = W[stage + n + i], W[deriv + i], W[par + i], W[a + i * n + i]
        for l in range(lanes):
            dyi[l] = rate[l]
            aii[l] = bi[l]
    for i in range(n):
        for j in range(i + 1, n):
            si, ci, sj, cj = W[sin + i], W[cos + i], W[sin + j], W[cos + j]
            nij = W[par + _pair_row(n, i, j)]
            # The lower triangle, which the factorisation reads.
            aji = W[a + j * n + i]
            for l in range(lanes):
                aji[l] = nij[l] * (ci[l] * cj[l] + si[l] * sj[l])
            for l in range(lanes):
                tmp[l] = nij[l] * (si[l] * cj[l] - ci[l] * sj[l])
            qi, qj, wi, wj = W[q + i], W[q + j], W[stage + n + i], W[stage + n + j]
            for l in range(lanes):
                qi[l] -= tmp[l] * wj[l] * wj[l]
            for l in range(lanes):
                qj[l] += tmp[l] * wi[l] * wi[l]
    for j in range(n):
        ajj = W[a + j * n + j]
        for l in range(lanes):
            tmp[l] = ajj[l]
        for k in range(j):
            ajk = W[a + j * n + k]
            for l in range(lanes):
                tmp[l] -= ajk[l] * ajk[l]
        for l in range(lanes):
            ok[l] = ok[l] if tmp[l] > 0.0 else 0.0
            ajj[l] = math.sqrt(tmp[l])
        for i in range(j + 1, n):
            aij = W[a + i * n + j]
            for k in range(j):
                aik, ajk = W[a + i * n + k], W[a + j * n + k]
                for l in range(lanes):
                    aij[l] -= aik[l] * ajk[l]
            for l in range(lanes):
                aij[l] = aij[l] / ajj[l]
    for i in range(n):
        qi = W[q + i]
        for k in range(i):
            aik, qk = W[a + i * n + k], W[q + k]
            for l in range(lanes):
                qi[l] -= aik[l] * qk[l]
        aii = W[a + i * n + i]
        for l in range(lanes):
            qi[l] = qi[l] / aii[l]
    for i in range(n - 1, -1, -1):
        qi = W[q + i]
        for k in range(i + 1, n):
            aki, qk = W[a + k * n + i], W[q + k]
            for l in range(lanes):
                qi[l] -= aki[l] * qk[l]
        aii, dyi = W[a + i * n + i], W[deriv + n + i]
        for l in range(lanes):
            qi[l] = qi[l] / aii[l]
            dyi[l] = qi[l]


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_tail(W, n, mode, h):
    """RK4's bookkeeping after a stage, for any n: :func:`_lane_tail3` without the accelerations."""
    size = 2 * n + 1
    y, stage, deriv, acc, _, _, _, _, _, _, _, _ = lane_rows(n)
    lanes = W.shape[1]
    yv, sv = W[y:y + size].reshape(size * lanes), W[stage:stage + size].reshape(size * lanes)
    dv, av = W[deriv:deriv + size].reshape(size * lanes), W[acc:acc + size].reshape(size * lanes)
    uy, us, lag, u_next = W[y + 2 * n], W[stage + 2 * n], W[R_LAG], W[R_U_NEXT]
    if mode == _LAST_STAGE:
        h6 = h / 6.0
        for e in range(size * lanes):
            yv[e] += h6 * (av[e] + dv[e])
        for l in range(lanes):
            uy[l] = u_next[l] if lag[l] > 0.0 else uy[l]
        for e in range(size * lanes):
            sv[e] = yv[e]
        return
    if mode == _FIRST_STAGE:
        for e in range(size * lanes):
            av[e] = dv[e]
    else:
        for e in range(size * lanes):
            av[e] += 2.0 * dv[e]
    for e in range(size * lanes):
        sv[e] = yv[e] + h * dv[e]
    for l in range(lanes):
        us[l] = u_next[l] if lag[l] > 0.0 else us[l]


@njit(cache=True, inline="always", _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_stage(W, w, n, t, mode, h, codes, slots, pars, acts, kind, fpar, level, tab_t, tab_u, tab_i, tt):
    """One stage of RK4 for every lane: :func:`bayespend.simulation._scalar._derivative` at time t, then the bookkeeping.

    ``w`` is ``W`` flattened; ``mode`` and ``h`` as in :func:`_lane_tail3`
    (inlined: it is called once, in a loop).  A lane whose mass matrix
    is not positive definite gets a zero in the ``R_OK`` row.  ``tt`` (n,)
    is scratch for the tabulated torques.
    """
    _, stage, _, _, sin, cos, tau, link, _, _, _, coef = lane_rows(n)
    # The drive's command and the tabulated torques are the same in every lane.
    command = 0.0
    if kind == KIND_SQUARE:
        command = level
    elif kind == KIND_SINE:
        command = fpar[0] * math.sin(2.0 * math.pi * fpar[1] * t + fpar[2])
    elif kind == KIND_TABLE or kind == KIND_SAMPLED:
        for j in range(n):
            tt[j] = table_torque(kind, tab_t, tab_u, tab_i, t, j)
    if n == 3:
        if _lane_head3(w, kind, command, int(fpar[3]), tt):
            for i in range(3):
                _sincos_outside(W[stage + i], W[sin + i], W[cos + i], W[R_ALIVE])
    else:
        for i in range(n):
            lane_sincos(W[stage + i], W[sin + i], W[cos + i], W[R_ALIVE])
        _lane_forces(W, n, kind, command, int(fpar[3]), tt)
    for s in range(slots.shape[0]):
        r, j = slots[s, 0], slots[s, 1]
        target = W[(tau if acts[r] == ACTS_ON_JOINT else link) + j]
        lane_term(W, n, codes[r], j, W[coef + r * n + j], pars[r], target)
    if n == 3:
        _lane_tail3(w, mode, h)
    else:
        _lane_accelerations(W, n)
        _lane_tail(W, n, mode, h)


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_lag_next(W, t, kind, fpar, level, weight_row):
    """The lagged torque at the next stage, time t: ``p(t) + u0 weight`` (:func:`bayespend.simulation._grid.lag_particular`)."""
    lanes = W.shape[1]
    u_next, lag, u0, weight = W[R_U_NEXT], W[R_LAG], W[R_U0], W[weight_row]
    if kind == KIND_SQUARE:
        for l in range(lanes):
            u_next[l] = level + u0[l] * weight[l]
        return
    omega = 2.0 * math.pi * fpar[1]
    theta = omega * t + fpar[2]
    sin_theta, cos_theta = math.sin(theta), math.cos(theta)
    for l in range(lanes):
        p = fpar[0] * (sin_theta - omega * lag[l] * cos_theta) / (1.0 + (omega * lag[l]) ** 2)
        u_next[l] = p + u0[l] * weight[l]


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def _lane_lag_start(W, n, t, kind, fpar, level):
    """``u0 = u - p(t)`` at the start of a step (:func:`bayespend.simulation._grid.lag_particular`)."""
    lanes = W.shape[1]
    u0, lag, u = W[R_U0], W[R_LAG], W[lane_rows(n)[0] + 2 * n]
    if kind == KIND_SQUARE:
        for l in range(lanes):
            u0[l] = u[l] - level
        return
    omega = 2.0 * math.pi * fpar[1]
    theta = omega * t + fpar[2]
    sin_theta, cos_theta = math.sin(theta), math.cos(theta)
    for l in range(lanes):
        p = fpar[0] * (sin_theta - omega * lag[l] * cos_theta) / (1.0 + (omega * lag[l]) ** 2)
        u0[l] = u[l] - p


@njit(cache=True, _nrt=False)
def _lane_fail(W, n, l, code, lane, n_done, status, n_rhs):
    """Stop lane l: record its status and evaluations; its state is NaN from now on."""
    status[lane] = code
    n_rhs[lane] = n_done
    W[R_ALIVE, l] = 0.0
    y, stage = lane_rows(n)[:2]
    for i in range(2 * n + 1):
        W[y + i, l] = math.nan
        W[stage + i, l] = math.nan


@njit(cache=True, nogil=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def integrate_lanes(lo, hi, mus, n, codes, slots, coefs, pars, acts, lags, kind, fpar, tab_t, tab_u, breaks,
                    times, t0, y0s, max_step, angles, rates, status, n_rhs, W, tt):
    """Integrate simulations ``lo`` to ``hi - 1``, :data:`LANES` at a time side by side.

    The arguments from ``mus`` to ``n_rhs`` are those of :func:`integrate`
    for a batch: ``mus`` (k, n_params), ``coefs`` (k, n_terms, n), ``lags``
    (k,), ``y0s`` (k, 2 n + 1); ``angles`` and ``rates`` (k, n_times, n),
    ``status`` and ``n_rhs`` (k,) are written in place.  No ``terms``:
    built-in terms only (every ``codes[r] >= 0``), and none that switches with the sign of a rate
    (:func:`has_switches`): :func:`integrate` takes sub-steps where such a
    rate reverses, a step grid of each simulation's own, which lanes that
    share their steps cannot follow.  Each lane takes :func:`integrate`'s
    steps with :func:`_sincos` for sin and cos, so the results agree with it
    to rounding.  A lane that fails stops as :func:`integrate` does: its status
    and evaluations are recorded and its angles and rates are NaN from the
    output time it was heading for; the other lanes go on.  ``W``
    (:func:`lane_scratch`) and ``tt`` (n,) are scratch space.  The GIL is
    released, so threads may run disjoint ranges of one batch.
    """
    size = 2 * n + 1
    y, stage, _, _, _, _, _, _, par, _, _, coef = lane_rows(n)
    w = W.reshape(W.size)
    for first in range(lo, hi, LANES):
        last = min(hi, first + LANES)
        count = last - first
        W[:] = 0.0
        # Spare lanes (a chunk of fewer than LANES simulations) are dead from the
        # start: NaN states, the parameters of the chunk's first simulation.
        exact_lag = False
        for l in range(LANES):
            live = l < count
            m = first + l if live else first
            for p in range((n * n + 5 * n) // 2):
                W[par + p, l] = mus[m, p]
            for i in range(size):
                W[y + i, l] = y0s[m, i] if live else math.nan
                W[stage + i, l] = W[y + i, l]
            for r in range(coefs.shape[1]):
                for j in range(n):
                    W[coef + r * n + j, l] = coefs[m, r, j]
            W[R_LAG, l] = lags[m]
            W[R_ALIVE, l] = 1.0 if live else 0.0
            exact_lag |= live and lags[m] > 0.0
        # As in integrate: the lagged torque of a square or sine drive is written
        # into the stages, not integrated.
        exact_lag &= kind == KIND_SQUARE or kind == KIND_SINE
        lag, ok, alive = W[R_LAG], W[R_OK], W[R_ALIVE]
        n_done = 0
        b = 0
        t = t0
        h_lag = math.nan
        for out in range(times.shape[0]):
            target = times[out]
            while t < target:
                b, seg_end, n_sub, h, level, tab_i = segment(t, target, b, breaks, max_step, kind, fpar,
                                                              tab_t)
                t_seg = t
                # The lag's decay over a step depends on the step alone.
                if exact_lag and h != h_lag:
                    h_lag = h
                    for l in range(LANES):
                        if lag[l] > 0.0:
                            x = h / lag[l]
                            decay = math.exp(-x)
                            W[R_DECAY, l] = decay
                            W[R_MID_WEIGHT, l] = (-6.0 * math.expm1(-x) / x - 1.0 - decay) / 4.0
                for step in range(n_sub):
                    ts = t_seg + step * h
                    if exact_lag:
                        _lane_lag_start(W, n, ts, kind, fpar, level)
                        _lane_lag_next(W, ts + 0.5 * h, kind, fpar, level, R_MID_WEIGHT)
                    ok[:] = 1.0
                    for q in range(4):
                        if q == 2 and exact_lag:
                            _lane_lag_next(W, ts + h, kind, fpar, level, R_DECAY)
                        # The stages' times and weights of integrate; the mode a variable, not a
                        # constant, so that one compilation serves all four.
                        t_q = ts if q == 0 else (ts + h if q == 3 else ts + 0.5 * h)
                        mode = _FIRST_STAGE if q == 0 else (_LAST_STAGE if q == 3 else _INNER_STAGE)
                        _lane_stage(W, w, n, t_q, mode, 0.5 * h if q < 2 else h, codes, slots, pars, acts,
                                    kind, fpar, level, tab_t, tab_u, tab_i, tt)
                    n_done += 4
                    # integrate stops before moving y; here a failed lane's y is discarded.
                    for l in range(LANES):
                        if alive[l] != 0.0 and ok[l] == 0.0:
                            _lane_fail(W, n, l, STATUS_NOT_POSITIVE_DEFINITE, first + l, n_done, status,
                                       n_rhs)
                t = seg_end
                for l in range(LANES):
                    if alive[l] != 0.0:
                        for i in range(n):
                            if not (abs(W[y + n + i, l]) < RATE_LIMIT and math.isfinite(W[y + i, l])):
                                _lane_fail(W, n, l, STATUS_DIVERGED, first + l, n_done, status, n_rhs)
                                break
            # A failed lane's state is NaN, and so are its outputs from here on.
            for l in range(count):
                for i in range(n):
                    angles[first + l, out, i] = W[y + i, l]
                    rates[first + l, out, i] = W[y + n + i, l]
        for l in range(count):
            if alive[l] != 0.0:
                status[first + l] = STATUS_OK
                n_rhs[first + l] = n_done
