"""The table of built-in terms, and the kernels' dispatch of the terms, derived from it (private).

:data:`TERM_TABLE` has one row per built-in term: its compiled term (of
:mod:`bayespend.model._compiled`), its lane form (of
:mod:`bayespend.simulation._lane_forms`, or None: a batch holding the term
runs per simulation) and the rate whose sign switches it (None, or one of
:data:`SWITCHING_RULES`).  A term's code in the kernels is its row's index.
The three dispatches, :func:`builtin_term` (one simulation),
:func:`lane_term` (the lanes) and :func:`switching_rate` (the sub-steps at a
reversal, docs/design.md §5.2), are written from the table when this module
is imported, as chains of static calls the compiler inlines; so a term added
to the table is dispatched everywhere, and a code the table does not have
is no term at all (NaN torques: a failed simulation).  A term defined
outside the package runs through :func:`user_term`, from a tuple of
first-class functions.  :func:`kernel_layout` puts the active terms of a
batch in the kernels' layout.
"""

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit, types
from numba.extending import overload

from ._lane_forms import (
    CONTRACT,
    R_F1,
    lane_joint_stiffness,
    lane_quadratic_drag,
    lane_rows,
    lane_torque_basis,
    lane_torque_bias,
)
from ..model._compiled import (
    ACTS_ON_JOINT,
    ACTS_ON_LINK,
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
from ..model.extensions import EXTENSION_NAMES, Extensions, get_effect

#: What may switch a term: the relative rate of its joint, or the rate inside
#: a sign or Stribeck factor of a torque basis term (:func:`basis_switching_rate`).
SWITCHING_RULES = (None, "joint_rate", "basis_factor")


class BuiltinTerm(NamedTuple):
    """One row of :data:`TERM_TABLE`."""

    #: The compiled term (:data:`bayespend.model.extensions.TERM_SIGNATURE`).
    scalar: object
    #: Its lane form ``(W, stage, n, j, coef, par, value)``, or None.
    lane: object
    #: One of :data:`SWITCHING_RULES`.
    switches_with: object


#: The built-in terms; code k of the kernels is row k.
TERM_TABLE = (
    BuiltinTerm(coulomb_friction_term, None, "joint_rate"),
    BuiltinTerm(quadratic_drag_term, lane_quadratic_drag, None),
    BuiltinTerm(joint_stiffness_term, lane_joint_stiffness, None),
    BuiltinTerm(stribeck_friction_term, None, "joint_rate"),
    BuiltinTerm(torque_bias_term, lane_torque_bias, None),
    BuiltinTerm(torque_basis_term, lane_torque_basis, "basis_factor"),
)


def check_table(table):
    """Refuse a table whose rows the dispatch could not take; ``table`` itself if they can."""
    scalars = [row.scalar for row in table]
    for k, row in enumerate(table):
        if row.switches_with not in SWITCHING_RULES:
            raise ValueError(f"TERM_TABLE[{k}] ({getattr(row.scalar, '__name__', row.scalar)}): "
                             f"switches_with must be one of {SWITCHING_RULES}, got {row.switches_with!r}")
        if scalars.count(row.scalar) > 1:
            raise ValueError(f"TERM_TABLE[{k}]: {row.scalar.__name__} has two rows")
    return table


check_table(TERM_TABLE)

#: Codes of the terms the lane kernel computes lane-wise; a batch holding any
#: other built-in term runs through the per-simulation kernel.
LANE_CODES = frozenset(k for k, row in enumerate(TERM_TABLE) if row.lane is not None)


def builtin_code(kernel_term):
    """The code of a compiled term in :data:`TERM_TABLE`; -1 if it is not a built-in one."""
    for k, row in enumerate(TERM_TABLE):
        if row.scalar is kernel_term:
            return k
    return -1


@njit(cache=True, inline="always", _nrt=False)
def basis_switching_rate(y, n, par):
    """The rate of the first sign or Stribeck factor of a torque basis term; nan if it has none."""
    for k in range(0, min(par.shape[0], 10), 5):
        kind = int(par[k])
        if kind == BASIS_SIGN or kind == BASIS_STRIBECK:
            a, b = int(par[k + 1]), int(par[k + 2])
            return (y[n + a - 1] if a > 0 else 0.0) - (y[n + b - 1] if b > 0 else 0.0)
    return math.nan


def _written(name, source, **flags):
    """Compile the dispatch ``name`` written from the table, in this module's namespace.

    Named after this file and defined among its globals, as a written-out
    function would be, so that numba caches it and finds its globals again
    when it loads it from the cache.
    """
    exec(compile(source, __file__, "exec"), globals())
    return njit(**flags)(globals()[name])


def _dispatch_sources(table):
    """Sources of builtin_term, switching_rate and lane_term for ``table``, and the names they call."""
    names = {f"_scalar_{k}": row.scalar for k, row in enumerate(table)}
    names.update({f"_lane_{k}": row.lane for k, row in enumerate(table) if row.lane is not None})
    scalar = ["def builtin_term(code, t, y, n, j, coef, par, drive):",
              '    """Call the compiled term of row ``code`` of the table (a static call, inlined)."""']
    switching = ["def switching_rate(code, y, n, j, par):",
                 '    """The rate whose sign switches the term of row ``code`` in placement j; nan if none does."""']
    lane = ["def lane_term(W, n, code, j, coef, par, target):",
            '    """Add the term of row ``code`` at placement j to the row ``target`` of every lane.',
            "",
            "    A lane whose coefficient is zero keeps its value, as the scalar kernel skips it.",
            '    """',
            "    stage = lane_rows(n)[1]",
            "    value = W[R_F1]"]
    for k, row in enumerate(table):
        scalar += [f"    if code == {k}:", f"        return _scalar_{k}(t, y, n, j, coef, par, drive)"]
        if row.switches_with == "joint_rate":
            switching += [f"    if code == {k}:", "        return joint_rel(y, n, j)[1]"]
        elif row.switches_with == "basis_factor":
            switching += [f"    if code == {k}:", "        return basis_switching_rate(y, n, par)"]
        if row.lane is not None:
            branch = "elif" if any(line.startswith("    if code") for line in lane) else "if"
            lane += [f"    {branch} code == {k}:", f"        _lane_{k}(W, stage, n, j, coef, par, value)"]
    scalar.append("    return math.nan")
    switching.append("    return math.nan")
    # No lane form: simulate_batch routes such a batch elsewhere; a failure, never another term.
    lane += ["    else:", "        for l in range(W.shape[1]):", "            value[l] = math.nan",
             "    for l in range(W.shape[1]):",
             "        target[l] = target[l] + value[l] if coef[l] != 0.0 else target[l]"]
    return ("\n".join(scalar) + "\n", "\n".join(switching) + "\n", "\n".join(lane) + "\n"), names


_SOURCES, _TERM_NAMES = _dispatch_sources(TERM_TABLE)
globals().update(_TERM_NAMES)  # _scalar_k, _lane_k: row k's compiled term and lane form
builtin_term = _written("builtin_term", _SOURCES[0], cache=True, inline="always", _nrt=False)
switching_rate = _written("switching_rate", _SOURCES[1], cache=True, inline="always", _nrt=False)
lane_term = _written("lane_term", _SOURCES[2], cache=True, _nrt=False, error_model="numpy",
                     fastmath=CONTRACT)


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


def kernel_layout(extensions: Sequence[Extensions]):
    """Terms, coefficients and settings of a batch in the layout of the kernels.

    Parameters
    ----------
    extensions : sequence of Extensions, length k
        One per simulation; the batch shares its terms, the union of the
        active ones.

    Returns
    -------
    user_terms : tuple of compiled terms, or None
        The active terms that are not rows of :data:`TERM_TABLE`.
    codes : ndarray of int64, shape (n_terms,)
        Per active term: its row in :data:`TERM_TABLE`, or ``-1 - i`` for
        ``user_terms[i]``.
    slots : ndarray of int64, shape (m, 2)
        (term, placement) pairs with a non-zero coefficient in some simulation.
    coefs : ndarray, shape (k, n_terms, n)
    pars : ndarray, shape (n_terms, n_settings)
    acts : ndarray of int64, shape (n_terms,)
    """
    n = extensions[0].n_links
    # A batch often shares one record (no free coefficient): each distinct record once.
    distinct = {id(ext): ext for ext in extensions}.values()
    active = {e.name for ext in distinct for e in ext.active_terms()}
    effects = [get_effect(name) for name in EXTENSION_NAMES if name in active]
    n_terms = max(1, len(effects))  # numba wants no zero-sized layouts
    user_terms = []
    codes = np.zeros(n_terms, dtype=np.int64)
    coefs = np.zeros((len(extensions), n_terms, n))
    pars = np.zeros((n_terms, max([1] + [len(e.settings) for e in effects])))
    acts = np.zeros(n_terms, dtype=np.int64)
    for r, e in enumerate(effects):
        codes[r] = builtin_code(e.kernel_term)
        if codes[r] < 0:
            user_terms.append(e.kernel_term)
            codes[r] = -len(user_terms)
        # Extensions built before e was registered hold no entry for it: zero, defaults.
        default = tuple(map(float, e.settings))
        coefs[:, r] = [ext.coefficients.get(e.name, 0.0) for ext in extensions]
        s = extensions[0].settings.get(e.name, default)
        if any(ext.settings.get(e.name, default) != s for ext in extensions):
            raise ValueError(f"settings of {e.name} must be the same for every simulation of a batch")
        pars[r, :len(s)] = s
        acts[r] = ACTS_ON_JOINT if e.placed_on == "joint" else ACTS_ON_LINK
    slots = np.ascontiguousarray(np.argwhere(np.any(coefs != 0.0, axis=0)), dtype=np.int64)
    return tuple(user_terms) or None, codes, slots, coefs, pars, acts
