"""Priors on single parameters, each with the space it is sampled in.

A prior says both what is believed about a parameter and how the samplers
move it: :class:`LogUniform` and :class:`LogNormal` parameters are sampled as
``z = log(x)``, the others as ``x`` itself.  :meth:`Prior.log_density` is the
density of ``z`` (the Jacobian included), so it can be added to a
log-likelihood evaluated at ``x = Prior.to_natural(z)``.

Every prior also answers what the estimators need of it without asking its
kind: its support (:meth:`Prior.bounds`, :meth:`Prior.sampled_bounds`), its
moments (``mean``, :meth:`Prior.variance`, :meth:`Prior.sampled_variance`),
draws (:meth:`Prior.sample`) and its distribution function (:meth:`Prior.cdf`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from ._spec import build

__all__ = ["Prior", "Uniform", "LogUniform", "Normal", "LogNormal", "prior_from_dict"]

_LOG_2PI = np.log(2 * np.pi)


def _check_rng(rng):
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator (np.random.default_rng(seed)), "
                        f"got {rng!r}")
    return rng


class Prior:
    """A prior on one parameter (base class).

    Subclasses provide ``mean`` (the natural-space mean, a property or a
    field), :meth:`log_density`, :meth:`bounds`, :meth:`variance`,
    :meth:`sampled_variance`, :meth:`sample`, :meth:`cdf` and :meth:`to_dict`.
    """

    log_scale = False

    def to_natural(self, z):
        """Natural value from the sampled value, elementwise."""
        return np.exp(z) if self.log_scale else np.asarray(z, dtype=float)

    def to_sampled(self, x):
        """Sampled value from the natural value, elementwise."""
        x = np.asarray(x, dtype=float)
        if self.log_scale:
            with np.errstate(divide="ignore", invalid="ignore"):
                return np.log(x)
        return x

    def log_density(self, z):
        """Log density of the sampled value ``z`` (-inf outside the support)."""
        raise NotImplementedError

    def contains(self, x) -> bool:
        """Whether the natural value ``x`` lies in the support."""
        return bool(np.isfinite(self.log_density(self.to_sampled(x))))

    def bounds(self) -> tuple[float, float]:
        """``(low, high)`` of the support in the natural space (``-inf`` / ``inf`` if unbounded)."""
        raise NotImplementedError

    def sampled_bounds(self) -> tuple[float, float]:
        """``(low, high)`` of the support in the sampled space (``-inf`` / ``inf`` if unbounded)."""
        low, high = self.to_sampled(self.bounds())
        return float(low), float(high)

    def variance(self) -> float:
        """Variance of the natural value ``x``."""
        raise NotImplementedError

    def sampled_variance(self) -> float:
        """Variance of the sampled value ``z`` (``log x`` for a log-scale prior)."""
        raise NotImplementedError

    def sample(self, size, *, rng) -> np.ndarray:
        """Independent draws of the natural value.

        Parameters
        ----------
        size : int or tuple of int
        rng : numpy.random.Generator

        Returns
        -------
        ndarray, shape ``size``
        """
        raise NotImplementedError

    def cdf(self, x) -> np.ndarray:
        """Prior probability of a natural value at most ``x``, elementwise."""
        raise NotImplementedError

    def to_dict(self) -> dict:
        raise NotImplementedError


@dataclass(frozen=True)
class Uniform(Prior):
    """Uniform on ``[low, high]``, sampled as is."""

    low: float
    high: float

    def __post_init__(self):
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"Uniform prior needs finite low < high, got [{self.low}, {self.high}]")

    def log_density(self, z):
        z = np.asarray(z, dtype=float)
        inside = (z >= self.low) & (z <= self.high)
        return np.where(inside, -np.log(self.high - self.low), -np.inf)

    def bounds(self):
        return float(self.low), float(self.high)

    @property
    def mean(self) -> float:
        return 0.5 * (self.low + self.high)

    def variance(self):
        return (self.high - self.low) ** 2 / 12.0

    def sampled_variance(self):
        return self.variance()

    def sample(self, size, *, rng):
        return _check_rng(rng).uniform(self.low, self.high, size)

    def cdf(self, x):
        return np.clip((np.asarray(x, dtype=float) - self.low) / (self.high - self.low), 0.0, 1.0)

    def to_dict(self):
        return {"type": "uniform", "low": float(self.low), "high": float(self.high)}


@dataclass(frozen=True)
class LogUniform(Prior):
    """Uniform in ``log x`` on ``[log low, log high]``: scale-free for a positive parameter."""

    low: float
    high: float
    log_scale = True

    def __post_init__(self):
        if not (0 < self.low < self.high < np.inf):
            raise ValueError(f"LogUniform prior needs 0 < low < high, got [{self.low}, {self.high}]")

    def log_density(self, z):
        z = np.asarray(z, dtype=float)
        lo, hi = np.log(self.low), np.log(self.high)
        return np.where((z >= lo) & (z <= hi), -np.log(hi - lo), -np.inf)

    def bounds(self):
        return float(self.low), float(self.high)

    def _moment(self, k):
        """``E[x^k]`` of the natural value, for k > 0."""
        return (self.high**k - self.low**k) / (k * np.log(self.high / self.low))

    @property
    def mean(self) -> float:
        return float(self._moment(1))

    def variance(self):
        return float(self._moment(2) - self._moment(1) ** 2)

    def sampled_variance(self):
        return float(np.log(self.high / self.low) ** 2 / 12.0)

    def sample(self, size, *, rng):
        return np.exp(_check_rng(rng).uniform(np.log(self.low), np.log(self.high), size))

    def cdf(self, x):
        z = self.to_sampled(np.maximum(np.asarray(x, dtype=float), 0.0))  # log 0 = -inf
        return np.clip((z - np.log(self.low)) / np.log(self.high / self.low), 0.0, 1.0)

    def to_dict(self):
        return {"type": "loguniform", "low": float(self.low), "high": float(self.high)}


@dataclass(frozen=True)
class Normal(Prior):
    """Normal with mean ``mean`` and standard deviation ``sd``, sampled as is."""

    mean: float
    sd: float

    def __post_init__(self):
        if not (np.isfinite(self.mean) and self.sd > 0 and np.isfinite(self.sd)):
            raise ValueError(f"Normal prior needs a finite mean and sd > 0, got {self.mean}, {self.sd}")

    def log_density(self, z):
        u = (np.asarray(z, dtype=float) - self.mean) / self.sd
        return -0.5 * (u * u + _LOG_2PI) - np.log(self.sd)

    def bounds(self):
        return -np.inf, np.inf

    def variance(self):
        return float(self.sd) ** 2

    def sampled_variance(self):
        return self.variance()

    def sample(self, size, *, rng):
        return _check_rng(rng).normal(self.mean, self.sd, size)

    def cdf(self, x):
        return ndtr((np.asarray(x, dtype=float) - self.mean) / self.sd)

    def to_dict(self):
        return {"type": "normal", "mean": float(self.mean), "sd": float(self.sd)}


@dataclass(frozen=True)
class LogNormal(Prior):
    """``log x`` normal with median ``median`` and sd ``log_sd``; sampled as ``log x``."""

    median: float
    log_sd: float
    log_scale = True

    def __post_init__(self):
        if not (self.median > 0 and self.log_sd > 0):
            raise ValueError(f"LogNormal prior needs median > 0 and log_sd > 0, got "
                             f"{self.median}, {self.log_sd}")

    def log_density(self, z):
        u = (np.asarray(z, dtype=float) - np.log(self.median)) / self.log_sd
        return -0.5 * (u * u + _LOG_2PI) - np.log(self.log_sd)

    def bounds(self):
        return 0.0, np.inf

    @property
    def mean(self) -> float:
        return float(self.median * np.exp(0.5 * self.log_sd**2))

    def variance(self):
        return float(np.expm1(self.log_sd**2) * self.median**2 * np.exp(self.log_sd**2))

    def sampled_variance(self):
        return float(self.log_sd) ** 2

    def sample(self, size, *, rng):
        return self.median * np.exp(self.log_sd * _check_rng(rng).standard_normal(size))

    def cdf(self, x):
        z = self.to_sampled(np.maximum(np.asarray(x, dtype=float), 0.0))  # log 0 = -inf
        return ndtr((z - np.log(self.median)) / self.log_sd)

    def to_dict(self):
        return {"type": "lognormal", "median": float(self.median), "log_sd": float(self.log_sd)}


def prior_from_dict(spec: dict) -> Prior:
    """Build a prior from the output of ``Prior.to_dict``."""
    kinds = {"uniform": Uniform, "loguniform": LogUniform, "normal": Normal, "lognormal": LogNormal}
    return build(spec, kinds, "prior")
