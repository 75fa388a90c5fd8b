"""Residuals against the states and the drive: cross-correlations and what they hint at.

Each model extension of the library leaves its own signature in the
residuals of a model without it, e.g. a missing Coulomb friction in joint
``j`` makes the residual follow ``sign(omega_j - omega_(j-1))``.
:func:`build_regressors` makes the standard regressors (states, their signs,
relative joint quantities, the drive), :func:`cross_correlations` the largest
normalised cross-correlation of each residual channel with each
(:class:`CrossCorrelations`), and :func:`regressor_hint` names the
extension a regressor is the signature of.

Its own module: these say *what kind* of misfit there is, from the model's
states, where the whiteness tests (:mod:`bayespend.analysis.whiteness`)
need the residuals alone.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from scipy import signal

from ..data.noise_floor import as_channels
from ..model.extensions import EXTENSION_NAMES, get_effect
from .whiteness import plain_list

__all__ = [
    "CrossCorrelations",
    "build_regressors",
    "cross_correlations",
    "regressor_hint",
]


@dataclass
class CrossCorrelations:
    """Largest normalised cross-correlation of each residual channel with each regressor.

    The correlation at lag ``L`` is
    ``c(L) = sum_t r'_t x'_(t-L) / sqrt(sum r'^2 sum x'^2)`` (``'``: mean
    removed): a positive lag means the regressor *leads* the residual by
    ``L`` samples.  Under white residuals ``c(L)`` has sd ``1 / sqrt(n)`` for
    any fixed regressor (see :attr:`white_level`).

    Attributes
    ----------
    names : list of str
        Regressors, in column order.
    max_abs : ndarray, shape (n_links, n_regressors)
        ``max_L |c(L)|`` over ``-max_lag <= L <= max_lag``; NaN for a constant regressor.
    value : ndarray, shape (n_links, n_regressors)
        The signed ``c(L)`` there.
    lag : ndarray of int, shape (n_links, n_regressors)
        The lag (samples) where it occurs.
    max_lag : int
    n_samples : int
    """

    names: list
    max_abs: np.ndarray
    value: np.ndarray
    lag: np.ndarray
    max_lag: int
    n_samples: int

    @property
    def white_level(self) -> float:
        """``4 / sqrt(n)``: what white residuals rarely exceed, even maximised over lags and regressors."""
        return 4.0 / math.sqrt(self.n_samples)

    def ranked(self, channel, *, top=None):
        """Regressors of ``channel`` (0-based) by decreasing ``max_abs``.

        Constant regressors (NaN) are left out; ties keep the column order.

        Parameters
        ----------
        channel : int
        top : int, optional
            Keep only the first ``top``.

        Returns
        -------
        ndarray of int, shape (n_ranked,)
            Column indices into :attr:`names`, at most ``top`` of them.
        """
        row = np.asarray(self.max_abs[channel], dtype=float)
        finite = np.flatnonzero(np.isfinite(row))
        order = finite[np.argsort(-row[finite], kind="stable")]
        return order if top is None else order[:top]

    def strongest(self, channel):
        """``(name, value, lag)`` of the largest ``|c|`` of ``channel`` (0-based); None if no regressor."""
        best = self.ranked(channel, top=1)
        if best.size == 0:
            return None
        j = int(best[0])
        return self.names[j], float(self.value[channel, j]), int(self.lag[channel, j])

    def to_dict(self) -> dict:
        return {"names": list(self.names), "max_abs": plain_list(self.max_abs),
                "value": plain_list(self.value), "lag": [[int(x) for x in row] for row in self.lag],
                "max_lag": int(self.max_lag), "n_samples": int(self.n_samples),
                "white_level": float(self.white_level)}


def cross_correlations(r, regressors, *, max_lag):
    """Max absolute normalised cross-correlation of each residual channel with each regressor.

    Parameters
    ----------
    r : array_like, shape (n_samples, n_links) or (n_samples,)
        Residuals.
    regressors : dict of str to array_like, shape (n_samples,)
        E.g. ``{"drive": f, "omega1": ..., "sign(omega2 - omega1)": ...}``
        (:func:`build_regressors` makes the standard set).
    max_lag : int
        Lags ``-max_lag .. max_lag`` (samples) are searched; ``0 <= max_lag < n_samples``.

    Returns
    -------
    CrossCorrelations
    """
    r = as_channels(r, "r")
    n, n_links = r.shape
    if isinstance(max_lag, bool) or int(max_lag) != max_lag or not 0 <= max_lag < n:
        raise ValueError(f"max_lag must be an integer in [0, {n - 1}], got {max_lag!r}")
    max_lag = int(max_lag)
    names = list(regressors)
    max_abs = np.full((n_links, len(names)), np.nan)
    value = np.full((n_links, len(names)), np.nan)
    lag = np.zeros((n_links, len(names)), dtype=int)
    lags = signal.correlation_lags(n, n, mode="full")
    window = np.abs(lags) <= max_lag
    lags = lags[window]
    rc = r - r.mean(axis=0)
    r_norm = np.sqrt(np.sum(rc * rc, axis=0))
    for j, name in enumerate(names):
        x = np.asarray(regressors[name], dtype=float)
        if x.shape != (n,):
            raise ValueError(f"regressor {name!r} must have shape ({n},), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError(f"regressor {name!r} must be finite")
        xc = x - x.mean()
        x_norm = math.sqrt(float(np.dot(xc, xc)))
        if x_norm <= 1e-12 * max(1.0, float(np.max(np.abs(x)))) * math.sqrt(n):
            continue  # constant regressor: no correlation defined
        for i in range(n_links):
            if r_norm[i] == 0.0:
                continue
            c = signal.correlate(rc[:, i], xc, mode="full", method="fft")[window]
            c = c / (r_norm[i] * x_norm)
            k = int(np.argmax(np.abs(c)))
            max_abs[i, j] = abs(c[k])
            value[i, j] = c[k]
            lag[i, j] = int(lags[k])
    return CrossCorrelations(names=names, max_abs=max_abs, value=value, lag=lag, max_lag=max_lag,
                             n_samples=n)


def build_regressors(*, angles_sim=None, rates=None, drive=None, times=None):
    """The standard regressors: states, their signs, relative joint quantities, the drive.

    Per link ``i`` (1-based), when available: ``psi{i}`` and, for ``i > 1``,
    ``psi{i} - psi{i-1}`` (angles); ``omega{i}``, ``sign(omega{i})``,
    ``omega{i}|omega{i}|`` and, for ``i > 1``, ``omega{i} - omega{i-1}`` and
    ``sign(omega{i} - omega{i-1})`` (rates; joint 1's relative rate is
    ``omega1`` itself); and ``drive``.  :func:`regressor_hint` names the
    extension each one is the signature of.

    Parameters
    ----------
    angles_sim : array_like, shape (n_samples, n_links), optional
        Simulated angles (rad).
    rates : array_like, shape (n_samples, n_links), optional
        Simulated rates (rad/s).  If missing but ``angles_sim`` and ``times``
        are given, they are differentiated numerically (``numpy.gradient``,
        second order; the simulated angles are smooth, so this is accurate).
    drive : array_like, shape (n_samples,), optional
        Drive torque f(t) (N m); None for a free swing.
    times : array_like, shape (n_samples,), optional

    Returns
    -------
    dict of str to ndarray, shape (n_samples,)
    """
    out = {}
    if angles_sim is not None:
        psi = as_channels(angles_sim, "angles_sim")
        for i in range(psi.shape[1]):
            out[f"psi{i + 1}"] = psi[:, i]
            if i > 0:
                out[f"psi{i + 1} - psi{i}"] = psi[:, i] - psi[:, i - 1]
        if rates is None and times is not None and psi.shape[0] >= 3:
            rates = np.gradient(psi, np.asarray(times, dtype=float), axis=0, edge_order=2)
    if rates is not None:
        w = as_channels(rates, "rates")
        for i in range(w.shape[1]):
            out[f"omega{i + 1}"] = w[:, i]
            out[f"sign(omega{i + 1})"] = np.sign(w[:, i])
            out[f"omega{i + 1}|omega{i + 1}|"] = w[:, i] * np.abs(w[:, i])
            if i > 0:
                rel = w[:, i] - w[:, i - 1]
                out[f"omega{i + 1} - omega{i}"] = rel
                out[f"sign(omega{i + 1} - omega{i})"] = np.sign(rel)
    if drive is not None:
        out["drive"] = np.asarray(drive, dtype=float)
    return out


# Regressors of a wrong base model rather than a missing extension.
_BASE_HINTS = [(re.compile(r"omega(\d+)(?: - omega\d+)?"), "a wrong viscous damping c{}")]
#: Highest joint, link or channel index searched for a signature.
_MAX_INDEX = 16


def regressor_hint(name):
    """The model extensions (docs/design.md §4.2) whose signature regressor ``name`` is, or None.

    Read off each registered :class:`~bayespend.model.extensions.Effect`'s
    ``signature``; several effects can share one (Coulomb and Stribeck
    friction both leave ``sign(w)``).  A correlation is a hint, not a proof:
    the fit absorbs part of any missing term, and the regressors are
    correlated among themselves.
    """
    found = []
    for effect_name in EXTENSION_NAMES:
        effect = get_effect(effect_name)
        if effect.signature is None:
            continue
        indices = range(1, _MAX_INDEX + 1) if effect.per_placement else [None]
        for index in indices:
            if effect.signature(index) == name:
                where = f"{effect.placed_on} {index}" if index else "the drive"
                found.append(f"{effect.name} in {where}")
                break
    if found:
        hint = " or ".join(found)
        return hint + " (or a wrong drive amplitude)" if name == "drive" else hint
    for pattern, hint in _BASE_HINTS:
        m = pattern.fullmatch(name)
        if m:
            return hint.format(m[1])
    return None


