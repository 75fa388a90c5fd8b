"""The lane kernel's scratch layout and the lane forms of the built-in terms (private).

:func:`bayespend.simulation._lanes.integrate_lanes` keeps :data:`LANES`
simulations side by side in the columns of one scratch array ``W`` (rows,
lanes).  The rows are laid out here (:func:`lane_rows`), beside the lane
forms of the terms that read them: each is the lane-wise twin of a compiled
term of :mod:`bayespend.model._compiled`, named in the table of built-in
terms (:data:`bayespend.simulation._terms.TERM_TABLE`).
"""

import math

from numba import njit

from ..model._compiled import BASIS_CONST, BASIS_COS, BASIS_DRIVE, BASIS_RATE, BASIS_RATE_ABS, BASIS_SIN

#: Simulations the batch kernel advances together, one per lane of its arrays.
LANES = 8

# Multiply-adds fused where the hardware has them; nothing else of fastmath.
CONTRACT = {"contract"}

# Rows of the lane scratch whose place does not depend on n: the drive torque
# the terms see, the lag, its decay and mid-step weight over a step, its
# offset from the particular solution at the step's start, the lagged torque
# of the next stage, the positive-definiteness flag of the step (1 or 0), the
# live lanes (1 or 0), zeros (the frame's angle and rate), and two rows of
# intermediate values.
(R_DRIVE, R_LAG, R_DECAY, R_MID_WEIGHT, R_U0, R_U_NEXT, R_OK, R_ALIVE, R_ZERO, R_F1,
 R_F2) = range(11)

@njit(cache=True, _nrt=False)
def lane_rows(n):
    """First rows of the blocks of the lane scratch that depend on n.

    Returns ``(y, stage, deriv, acc, sin, cos, tau, link, par, q, a, coef,
    total)``: the state, the stage's input and its derivative (2 n + 1 rows
    each), the running sum ``k1 + 2 k2 + 2 k3`` of RK4, sin and cos of the
    stage's angles, the joint torques and link forces, mu in its order (B, N
    by rows of the upper triangle, Mg, c), the general-n solve's
    right-hand side and matrix, and the first row of the term coefficients
    (n rows per term).
    """
    size = 2 * n + 1
    y = R_F2 + 1
    stage = y + size
    deriv = stage + size
    acc = deriv + size
    sin = acc + size
    cos = sin + n
    tau = cos + n
    link = tau + n
    par = link + n
    q = par + (n * n + 5 * n) // 2
    a = q + n
    coef = a + n * n
    return y, stage, deriv, acc, sin, cos, tau, link, par, q, a, coef


@njit(cache=True, _nrt=False)
def link_row(base, a):
    """Row of 1-based link ``a`` in the block starting at ``base``; the zero row for the frame."""
    return base + a - 1 if a > 0 else R_ZERO


@njit(cache=True, _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_basis_factor(W, stage, n, par, k, out):
    """:func:`bayespend.model._compiled._basis_factor` for every lane, into the row ``out`` (not a sign or Stribeck factor)."""
    lanes = W.shape[1]
    kind = int(par[k])
    a, b = int(par[k + 1]), int(par[k + 2])
    xa, xb = W[link_row(stage, a)], W[link_row(stage, b)]
    va, vb = W[link_row(stage + n, a)], W[link_row(stage + n, b)]
    if kind == BASIS_CONST:
        for l in range(lanes):
            out[l] = 1.0
    elif kind == BASIS_DRIVE:
        drive = W[R_DRIVE]
        for l in range(lanes):
            out[l] = drive[l]
    elif kind == BASIS_RATE:
        for l in range(lanes):
            out[l] = va[l] - vb[l]
    elif kind == BASIS_RATE_ABS:
        for l in range(lanes):
            v = va[l] - vb[l]
            out[l] = v * abs(v)
    elif kind == BASIS_SIN:
        harmonic = par[k + 3]
        for l in range(lanes):
            out[l] = math.sin(harmonic * (xa[l] - xb[l]))
    elif kind == BASIS_COS:
        harmonic = par[k + 3]
        for l in range(lanes):
            out[l] = math.cos(harmonic * (xa[l] - xb[l]))


# -- the lane forms of the built-in terms (rows of simulation._terms.TERM_TABLE) ------------
#
# Each writes the term's value at placement j into the row ``value`` of every
# lane, for coefficients ``coef`` (one per lane) and settings ``par``; the
# table's dispatch (simulation._terms.lane_term) adds it to its target.  They
# are inlined there, so they compile under its flags.

@njit(cache=True, inline="always", _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_quadratic_drag(W, stage, n, j, coef, par, value):
    """``-d w |w|`` on link j, w its absolute rate (:func:`bayespend.model._compiled.quadratic_drag_term`)."""
    v_out = W[stage + n + j]
    for l in range(W.shape[1]):
        value[l] = -coef[l] * v_out[l] * abs(v_out[l])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_joint_stiffness(W, stage, n, j, coef, par, value):
    """``-k x``, x the joint's relative angle (:func:`bayespend.model._compiled.joint_stiffness_term`)."""
    # Joint 1's angle is against the frame (the zero row).
    x_out, x_in = W[stage + j], W[stage + j - 1 if j > 0 else R_ZERO]
    for l in range(W.shape[1]):
        value[l] = -coef[l] * (x_out[l] - x_in[l])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_torque_bias(W, stage, n, j, coef, par, value):
    """A constant torque (:func:`bayespend.model._compiled.torque_bias_term`)."""
    for l in range(W.shape[1]):
        value[l] = coef[l]


@njit(cache=True, inline="always", _nrt=False, error_model="numpy", fastmath=CONTRACT)
def lane_torque_basis(W, stage, n, j, coef, par, value):
    """A basis function or a product of two (:func:`bayespend.model._compiled.torque_basis_term`).

    Not a sign or Stribeck factor: those switch, and a batch holding them
    runs per simulation (:func:`bayespend.simulation._terms.has_switches`).
    """
    lane_basis_factor(W, stage, n, par, 0, value)
    for l in range(W.shape[1]):
        value[l] = coef[l] * value[l]
    if par.shape[0] >= 10:
        second = W[R_F2]
        lane_basis_factor(W, stage, n, par, 5, second)
        for l in range(W.shape[1]):
            value[l] *= second[l]
