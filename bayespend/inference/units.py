"""The unit of every parameter of a posterior, in SI and radians, and relative to the entry that fixes the scale.

A free swing's equations are homogeneous in mu (docs/design.md §1.4): its
fit fixes one entry by convention (``B1 = 1``), and every other entry, and
every torque coefficient, is then known only relative to it.  Their units
say so: with ``B1`` the scale, ``M1`` is in ``B1/s²`` (the kg m² of ``B1``
over s²), ``c2`` in ``B1/s`` and a Coulomb friction in ``B1/s²``, while an
angle, a time or a gain keeps its own unit.  These are the units the JSON
of a run carries beside each value; the pages and the command line show
angles in degrees (:func:`bayespend.report.run_sections.display_unit`).
"""

from __future__ import annotations

import re

import numpy as np

from ..model.extensions import get_effect, parse_extension_parameter

__all__ = ["MU_UNITS", "parameter_unit", "parameter_units", "relative_unit", "shown_in"]

#: The unit of each kind of entry of mu: B and N are inertias, M static
#: moments times g, c joint damping (docs/design.md §1).
MU_UNITS = {"B": "kg m²", "N": "kg m²", "M": "kg m²/s²", "c": "kg m²/s"}

# Each unit that scales with mu, as (power of s, what follows) after kg m²:
# N m is kg m²/s².
_SCALED_UNITS = {"kg m²": (0, ""), "kg m²/s": (-1, ""), "kg m²/s²": (-2, ""),
                 "N m": (-2, ""), "N m / rad": (-2, " per rad")}
_SECONDS = {-2: "/s²", -1: "/s", 0: "", 1: " s", 2: " s²"}


def relative_unit(unit: str, reference: str) -> str:
    """`unit` in terms of entry `reference` of mu, when that entry fixes the scale.

    Parameters
    ----------
    unit : str
        An SI unit, e.g. ``"N m"``.
    reference : str
        A name of mu, e.g. ``"B1"``.

    Returns
    -------
    str
        ``"B1/s²"`` for ``"N m"`` and ``"B1"``; `unit` itself where it does not scale with mu.
    """
    if unit not in _SCALED_UNITS:
        return unit
    power, rest = _SCALED_UNITS[unit]
    power -= _SCALED_UNITS[MU_UNITS[reference[0]]][0]
    return f"{reference}{_SECONDS[power]}{rest}"


def parameter_unit(name: str, n_links: int = 3, *, scale_reference: str | None = None) -> str:
    """The unit of parameter `name` of a posterior: SI, angles in radians.

    Parameters
    ----------
    name : str
        A name of mu, a noise sd (``sigma``, ``sigma2``), ``ar1``, an
        extension coefficient (``coulomb_friction[2]``) or a window state
        (``w3:psi1@...``).
    n_links : int
    scale_reference : str, optional
        The entry of mu that fixes the scale by convention
        (:attr:`~bayespend.inference.likelihood.LogPosterior.scale_reference`):
        units that scale with mu are given relative to it.

    Returns
    -------
    str
        ``""`` for a dimensionless parameter or one the registry does not know.
    """
    if re.fullmatch(r"[BMc]\d+|N\d\d", name):
        unit = MU_UNITS[name[0]]
    elif re.fullmatch(r"sigma\d*", name):
        return "rad"
    elif name == "ar1":
        return ""
    elif state := re.fullmatch(r".+:(psi|omega)\d+@.+", name):
        return "rad" if state.group(1) == "psi" else "rad/s"
    else:
        try:
            unit = get_effect(parse_extension_parameter(name, n_links)[0]).unit
        except (KeyError, ValueError):
            return ""
    return unit if scale_reference is None else relative_unit(unit, scale_reference)


def parameter_units(log_posterior) -> dict[str, str]:
    """The unit of every parameter of `log_posterior`, name -> unit, as a run's JSON carries them.

    Parameters
    ----------
    log_posterior : LogPosterior
    """
    return {name: parameter_unit(name, log_posterior.n_links,
                                 scale_reference=log_posterior.scale_reference)
            for name in log_posterior.names}


_DEG = float(np.rad2deg(1.0))


def shown_in(unit: str) -> tuple[float, str]:
    """How a value in `unit` is shown to people: the factor, and the unit shown.

    Angles and angular rates in degrees, everything else as it is.

    Returns
    -------
    scale : float
        Shown value = ``scale`` * value (180/pi for ``rad`` and ``rad/s``).
    unit : str
    """
    if unit in ("rad", "rad/s"):
        return _DEG, unit.replace("rad", "deg")
    return 1.0, unit
