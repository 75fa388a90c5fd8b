"""Torques outside the physical library: basis functions of the state and the drive.

A ``torque_term_*`` extension (:func:`register_torque_term`) is ``c_j f(state,
drive)`` in joint j, ``f`` a basis function (:class:`BasisFactor`: a rate, a
friction sign, a harmonic of a relative angle, the drive, ...) or a product
of two, all on one compiled kernel term
(``bayespend.model._compiled.torque_basis_term``) whose settings select the
function, so a new basis function costs no compilation.  The search for a
missing torque (:mod:`bayespend.analysis.missing_term`) registers them as it
needs them.

Its own module because it is a family of effects made on demand, on top of
the registry of :mod:`bayespend.model.extensions` (which holds the built-in
library): it adds its effects with :func:`bayespend.model.extensions.register`
like any out-of-tree effect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _compiled
from .extensions import FRICTION_EPS, STRIBECK_RATE, Effect, get_effect, is_registered, register
from .priors import Prior, Uniform

__all__ = ["BASIS_KINDS", "TORQUE_TERM_PREFIX", "BasisFactor", "is_torque_term",
           "register_torque_term", "torque_term_factors", "torque_term_name"]

#: Names of torque terms start with this.
TORQUE_TERM_PREFIX = "torque_term_"

#: Kinds of :class:`BasisFactor`: name -> code of the kernels' basis term.
BASIS_KINDS = {"const": _compiled.BASIS_CONST, "rate": _compiled.BASIS_RATE,
               "rate_abs": _compiled.BASIS_RATE_ABS, "sign": _compiled.BASIS_SIGN,
               "stribeck": _compiled.BASIS_STRIBECK, "sin": _compiled.BASIS_SIN,
               "cos": _compiled.BASIS_COS, "drive": _compiled.BASIS_DRIVE}
_STATE_KINDS = ("rate", "rate_abs", "sign", "stribeck", "sin", "cos")


@dataclass(frozen=True)
class BasisFactor:
    """One function of the state or the drive, a factor of a torque term.

    With ``x = psi_a - psi_b`` and ``w = psi_a' - psi_b'`` (1-based links,
    ``b = 0`` the frame, so ``x = psi_a``; a joint's relative angle is
    ``a = j, b = j - 1``):

    ==========  ===========================================
    kind        value
    ==========  ===========================================
    const       1
    rate        ``w``
    rate_abs    ``w |w|``
    sign        ``tanh(w / eps)``, eps = :data:`FRICTION_EPS`
    stribeck    ``exp(-(w / w_s)^2) tanh(w / eps)``, w_s = :data:`STRIBECK_RATE`
    sin, cos    ``sin(h x)``, ``cos(h x)``, ``h = harmonic``
    drive       the applied drive torque
    ==========  ===========================================

    (:data:`FRICTION_EPS` and :data:`STRIBECK_RATE` are those of
    :mod:`bayespend.model.extensions`, the built-in frictions' defaults.)
    """

    kind: str
    a: int = 0
    b: int = 0
    harmonic: int = 1

    def __post_init__(self):
        if self.kind not in BASIS_KINDS:
            raise ValueError(f"basis kind must be one of {', '.join(BASIS_KINDS)}, "
                             f"got {self.kind!r}")
        if self.kind in _STATE_KINDS and not (self.a >= 1 and 0 <= self.b != self.a):
            raise ValueError(f"{self.kind}: needs link a >= 1 and a different b >= 0 "
                             f"(0 the frame), got a = {self.a!r}, b = {self.b!r}")
        if self.kind in ("sin", "cos") and not (int(self.harmonic) == self.harmonic >= 1):
            raise ValueError(f"harmonic must be a positive integer, got {self.harmonic!r}")

    @property
    def name(self) -> str:
        """``"sin6_psi3_psi2"``, ``"stribeck_psi2_psi1"``, ``"const"``."""
        if self.kind not in _STATE_KINDS:
            return self.kind
        kind = f"{self.kind}{self.harmonic}" if self.kind in ("sin", "cos") else self.kind
        return f"{kind}_psi{self.a}" + (f"_psi{self.b}" if self.b else "")

    @property
    def formula(self) -> str:
        """``"sin(6 (psi3 - psi2))"``."""
        x = f"psi{self.a}" + (f" - psi{self.b}" if self.b else "")
        w = f"psi{self.a}'" + (f" - psi{self.b}'" if self.b else "")
        h = "" if self.harmonic == 1 else f"{self.harmonic} "
        inner = f"{h}({x})" if (h and self.b) else f"{h}{x}"
        return {"const": "1", "drive": "u(t)", "rate": f"({w})",
                "rate_abs": f"({w}) |{w}|", "sign": f"sign({w})",
                "stribeck": f"exp(-(({w}) / {STRIBECK_RATE:g})^2) sign({w})",
                "sin": f"sin({inner})", "cos": f"cos({inner})"}[self.kind]

    @property
    def settings(self) -> tuple:
        """``(kind code, a, b, harmonic, scale)``: the kernel term's settings."""
        scale = {"sign": FRICTION_EPS, "stribeck": STRIBECK_RATE}.get(self.kind, 1.0)
        return (float(BASIS_KINDS[self.kind]), float(self.a), float(self.b),
                float(self.harmonic), scale)

    def values(self, psi, omega, drive):
        """The factor at states ``psi, omega`` (shape (..., n)) and drive (shape (...,))."""
        psi = np.asarray(psi, dtype=float)
        omega = np.asarray(omega, dtype=float)
        if self.kind == "const":
            return np.ones(psi.shape[:-1])
        if self.kind == "drive":
            return np.broadcast_to(np.asarray(drive, dtype=float), psi.shape[:-1])

        def relative(z):
            return z[..., self.a - 1] - (z[..., self.b - 1] if self.b else 0.0)

        x, w = relative(psi), relative(omega)
        if self.kind == "rate":
            return w
        if self.kind == "rate_abs":
            return w * np.abs(w)
        if self.kind == "sign":
            return np.tanh(w / FRICTION_EPS)
        if self.kind == "stribeck":
            return np.exp(-(w / STRIBECK_RATE) ** 2) * np.tanh(w / FRICTION_EPS)
        return (np.sin if self.kind == "sin" else np.cos)(self.harmonic * x)


_TORQUE_TERMS: dict[str, tuple] = {}


def torque_term_name(factors) -> str:
    """``"torque_term_sin6_psi3_psi2"``; a product joins its factors with ``_x_``."""
    return TORQUE_TERM_PREFIX + "_x_".join(f.name for f in factors)


def _torque_term_numpy(factors):
    def numpy_term(t, psi, omega, coef, settings, drive):
        psi = np.asarray(psi, dtype=float)
        drive = np.asarray(drive, dtype=float)
        if drive.ndim == psi.ndim:  # a column (..., 1), as the regression of start.py passes it
            drive = drive[..., 0]
        value = np.ones(psi.shape[:-1])
        for f in factors:
            value = value * f.values(psi, omega, drive)
        return np.asarray(coef) * value[..., None]
    return numpy_term


def register_torque_term(factors, *, prior: Prior | None = None) -> Effect:
    """Register a joint torque ``c_j f`` outside the physical library (or return it if known).

    The term runs on the fast path as ``_compiled.torque_basis_term`` with the
    factors' settings, so a new basis function costs no compilation; the
    SciPy path evaluates :meth:`BasisFactor.values`, written apart from it.

    Parameters
    ----------
    factors : BasisFactor or sequence of one or two BasisFactor
        ``f`` is their product.
    prior : Prior, optional
        Of the coefficient (N m per unit of ``f``); ``Uniform(-2, 2)`` by default.

    Returns
    -------
    Effect
        Named :func:`torque_term_name`, placed on a joint.
    """
    factors = (factors,) if isinstance(factors, BasisFactor) else tuple(factors)
    if not 1 <= len(factors) <= 2 or not all(isinstance(f, BasisFactor) for f in factors):
        raise ValueError(f"a torque term is one basis factor or a product of two, got {factors!r}")
    name = torque_term_name(factors)
    if is_torque_term(name):
        return get_effect(name)
    effect = register(Effect(
        name, "joint", "N m", " * ".join(f.formula for f in factors),
        prior=Uniform(-2.0, 2.0) if prior is None else prior, secant_step=1e-3,
        kernel_term=_compiled.torque_basis_term, numpy_term=_torque_term_numpy(factors),
        settings=sum((f.settings for f in factors), ())))
    _TORQUE_TERMS[name] = factors
    return effect


def is_torque_term(name: str) -> bool:
    """Whether ``name`` is an extension registered by :func:`register_torque_term`."""
    return name in _TORQUE_TERMS and is_registered(name)


def torque_term_factors(name: str) -> tuple:
    """The :class:`BasisFactor` s of a registered torque term."""
    if not is_torque_term(name):
        raise ValueError(f"{name!r} is not a registered torque term")
    return _TORQUE_TERMS[name]
