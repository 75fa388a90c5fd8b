"""Dispatch of the extension terms in the kernels, and the sub-steps at a term's switch (private).

A built-in term is called by its code (its index in
:data:`bayespend.model._compiled.BUILTIN_TERMS`) through
:func:`builtin_term`, a static call the compiler inlines; a term defined
outside the package through :func:`user_term`, from a tuple of first-class
functions.  Terms that switch with the sign of a rate (friction) have their
switching rate here (:func:`switching_rate`): near its reversal a step is
taken in sub-steps (docs/design.md §5.2).  The lane kernel's own forms of the
terms are in :mod:`bayespend.simulation._lanes` (:data:`LANE_TERMS`).
"""

import math

from numba import njit, types
from numba.extending import overload

from ..model._compiled import (
    BASIS_SIGN,
    BASIS_STRIBECK,
    coulomb_friction_term,
    joint_rel,
    joint_stiffness_term,
    quadratic_drag_term,
    stribeck_friction_term,
    torque_basis_term,
    torque_bias_term,
)

@njit(cache=True, inline="always", _nrt=False)
def builtin_term(code, t, y, n, j, coef, par, drive):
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
    if code == 5:
        return torque_basis_term(t, y, n, j, coef, par, drive)
    return math.nan


def user_term(terms, index, t, y, n, j, coef, par, drive):
    """``terms[index](...)``; typed by :func:`_overload_user_term`."""


@overload(user_term, inline="always")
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
def switching_rate(code, y, n, j, par):
    """The rate whose sign switches built-in term ``code`` in placement j; nan if none does.

    Coulomb and Stribeck friction switch with the joint's relative rate, a
    torque basis term with a sign or Stribeck factor with that factor's rate.
    """
    if code == 0 or code == 3:
        return joint_rel(y, n, j)[1]
    if code == 5:
        for k in range(0, min(par.shape[0], 10), 5):
            kind = int(par[k])
            if kind == BASIS_SIGN or kind == BASIS_STRIBECK:
                a, b = int(par[k + 1]), int(par[k + 2])
                return (y[n + a - 1] if a > 0 else 0.0) - (y[n + b - 1] if b > 0 else 0.0)
    return math.nan


@njit(cache=True, inline="always", _nrt=False)
def steps_to_reversal(y, dy, h, n, codes, slots, coefs, pars):
    """The fewest steps h in which a switching rate of an active built-in term reaches zero.

    ``dy`` is the derivative at ``y``, so :func:`switching_rate` of it is
    the rate's own rate of change; inf without such terms.
    """
    fewest = math.inf
    for s in range(slots.shape[0]):
        r, j = slots[s, 0], slots[s, 1]
        code = codes[r]
        if code < 0 or coefs[r, j] == 0.0:
            continue
        w = abs(switching_rate(code, y, n, j, pars[r]))
        a = abs(switching_rate(code, dy, n, j, pars[r])) * h
        if w < fewest * a:
            fewest = w / a
    return fewest


@njit(cache=True, inline="always", _nrt=False)
def has_switches(codes, slots, pars, n, y):
    """Whether any evaluated built-in term switches with the sign of a rate."""
    for s in range(slots.shape[0]):
        r = slots[s, 0]
        if codes[r] >= 0 and not math.isnan(switching_rate(codes[r], y, n, slots[s, 1], pars[r])):
            return True
    return False


@njit(cache=True, inline="always", _nrt=False)
def substep_weight(steps):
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


