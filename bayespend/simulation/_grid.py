"""What both kernels share: the step grid, the forcing on it, the statuses (private).

Both drivers (:mod:`bayespend.simulation._scalar`, one simulation, and
:mod:`bayespend.simulation._lanes`, eight side by side) take the same steps:
from one output time to the next, split at every breakpoint of the forcing,
in equal steps of at most ``max_step`` (:func:`segment`).  A fixed grid that
does not depend on ``mu`` keeps F(mu) smooth; one function for both keeps
their results equal to rounding.
"""

import math

import numpy as np
from numba import njit

from ..model._compiled import KIND_SAMPLED, KIND_SQUARE, KIND_TABLE

STATUS_OK = 0
STATUS_NOT_POSITIVE_DEFINITE = 1
STATUS_DIVERGED = 2

# Rates beyond this (rad/s) are taken as a blown-up integration.
RATE_LIMIT = 1.0e4


@njit(cache=True, inline="always", _nrt=False)
def lag_particular(t, kind, fpar, level, lag):
    """A solution of ``lag u' = command(t) - u`` on a smooth piece of a square or sine drive."""
    if kind == KIND_SQUARE:
        return level
    w = 2.0 * math.pi * fpar[1]
    theta = w * t + fpar[2]
    return fpar[0] * (math.sin(theta) - w * lag * math.cos(theta)) / (1.0 + (w * lag) ** 2)


@njit(cache=True, inline="always", _nrt=False)
def table_torque(kind, tab_t, tab_u, tab_i, t, j):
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


@njit(cache=True, _nrt=False)
def table_index(tab_t, t):
    """Index i with tab_t[i] <= t < tab_t[i + 1]; -1 before the table."""
    return np.searchsorted(tab_t, t, side="right") - 1




@njit(cache=True, inline="always", _nrt=False)
def segment(t, target, b, breaks, max_step, kind, fpar, tab_t):
    """The next segment of the step grid, from ``t`` towards the output time ``target``.

    Parameters are the kernels' own: ``b`` the index of the first breakpoint
    not yet passed, ``breaks`` (n_breaks,) the forcing's breakpoints.

    Returns
    -------
    b : int
        The first breakpoint after ``t``.
    seg_end : float
        The segment's end: ``target``, or a breakpoint before it.
    n_sub : int
        Its number of equal steps, the fewest of at most ``max_step``.
    h : float
        Their length.
    level : float
        A square drive's torque on the segment (0 for other kinds).
    tab_i : int
        A measured table's interval holding the segment (0 for other kinds).
    """
    n_breaks = breaks.shape[0]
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
        tab_i = table_index(tab_t, mid)
    return b, seg_end, n_sub, h, level, tab_i
