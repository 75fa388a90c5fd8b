"""The model's compiled pieces, shared by the model and the simulator's kernels (private).

An extension term is a compiled function of signature :data:`TERM_SIGNATURE`,
``term(t, y, n, j, coef, par, drive) -> float``: the torque in joint ``j``
(or the generalised force on link ``j``) for coefficient ``coef``, settings
``par`` and applied drive torque ``drive``, on the state ``y`` (angles, rates,
lagged drive torque; ``2 n + 1`` entries).  :func:`term` compiles one; the
public name of both is :mod:`bayespend.model.extensions`.  The built-in
library's terms are here (the kernels' table of them is
:data:`bayespend.simulation._terms.TERM_TABLE`), with the codes of the drive
kinds and of how a term acts, which :mod:`bayespend.model.forcing` and
:mod:`bayespend.model.extensions` hand to the kernels
(:mod:`bayespend.simulation._scalar`, :mod:`bayespend.simulation._lanes`).
"""

import math

from numba import njit, types

# Forcing kinds; bayespend.model.forcing uses these codes.
KIND_NONE, KIND_SQUARE, KIND_SINE, KIND_TABLE, KIND_SAMPLED = 0, 1, 2, 3, 4
# How a term acts: a torque in a joint (on links j and j - 1), or a force on one link.
ACTS_ON_JOINT, ACTS_ON_LINK = 0, 1

#: Signature of an extension term: (t, y, n, j, coef, par, drive) -> torque.
TERM_SIGNATURE = types.float64(types.float64, types.float64[::1], types.int64, types.int64,
                               types.float64, types.float64[::1], types.float64)


def term(func):
    """Compile ``func`` as an extension term (:data:`TERM_SIGNATURE`), cached on disk."""
    return njit(TERM_SIGNATURE, cache=True)(func)


@njit(cache=True, inline="always", _nrt=False)
def joint_rel(y, n, j):
    """(relative angle, relative rate) of joint j; joint 1 is relative to the frame."""
    if j == 0:
        return y[0], y[n]
    return y[j] - y[j - 1], y[n + j] - y[n + j - 1]


# -- the terms of the built-in extensions --------------------------------------------------

@term
def coulomb_friction_term(t, y, n, j, coef, par, drive):
    """``-F tanh(w / eps)``, w the joint's relative rate; ``par = [eps]``."""
    return -coef * math.tanh(joint_rel(y, n, j)[1] / par[0])


@term
def quadratic_drag_term(t, y, n, j, coef, par, drive):
    """``-d w |w|`` on link j, w its absolute rate."""
    w = y[n + j]
    return -coef * w * abs(w)


@term
def joint_stiffness_term(t, y, n, j, coef, par, drive):
    """``-k x``, x the joint's relative angle."""
    return -coef * joint_rel(y, n, j)[0]


@term
def stribeck_friction_term(t, y, n, j, coef, par, drive):
    """``-F_s exp(-(w / w_s)^2) tanh(w / eps)``; ``par = [w_s, eps]``."""
    w = joint_rel(y, n, j)[1]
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

