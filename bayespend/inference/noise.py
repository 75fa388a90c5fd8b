"""The angle-noise model of the likelihood: Gaussian, optionally AR(1) in time.

For records ``y_ik`` (channel i, sample k) and simulated angles
``psi_i(t_k)`` the residuals ``eps_ik = y_ik - psi_i(t_k)`` are Gaussian with
an sd ``sigma_i`` that is

- ``"shared"``: one sampled ``sigma`` for every channel;
- ``"per_channel"``: sampled ``sigma1..sigmaN``;
- ``"known"``: fixed by ``sd``.

With ``ar1=True`` each channel is a sampled Ornstein-Uhlenbeck process,
``eps_k = rho_k eps_(k-1) + sqrt(1 - rho_k^2) sigma nu_k`` with
``rho_k = ar1 ** (dt_k / dt_median)`` (``ar1`` in [0, 1), the lag-one
correlation at the median sampling interval), exact on non-uniform grids.
:meth:`NoiseModel.whiten` turns such residuals (or their derivatives) into
independent innovations; the log-likelihood and the Gauss-Newton curvature of
:mod:`bayespend.inference.laplace` are both written on them.
"""

from __future__ import annotations

import numpy as np

from ..model.priors import LogUniform, Prior, Uniform

__all__ = ["AR1_DEFAULT", "AR1_PRIOR", "KINDS", "NoiseModel", "SIGMA_DEFAULT", "SIGMA_PRIOR"]

_LOG_2PI = np.log(2 * np.pi)

#: The noise models.
KINDS = ("shared", "per_channel", "known")
#: Default prior of a sampled sd (rad): scale-free from 0.6 millidegree to 57 degrees.
SIGMA_PRIOR = LogUniform(1e-5, 1.0)
#: Default value of a sampled sd (rad), about 0.6 degrees.
SIGMA_DEFAULT = 0.01
#: Default prior of the lag-one correlation; below 1, where the process stops being stationary.
AR1_PRIOR = Uniform(0.0, 0.999)
#: Default value of the lag-one correlation.
AR1_DEFAULT = 0.5


class NoiseModel:
    """Gaussian angle noise of an ``n_links`` chain: its parameters and its density.

    Parameters
    ----------
    kind : {"shared", "per_channel", "known"}
    n_links : int
        Channels (one angle per link).
    sd : float or array_like, shape (n_links,), optional
        The noise sd (rad) of ``kind="known"``; finite and positive.  Only
        for that kind.
    ar1 : bool
        Correlated (Ornstein-Uhlenbeck) noise with a sampled lag-one correlation.

    Attributes
    ----------
    kind : str
    n_links : int
    known_sd : ndarray, shape (n_links,), or None
        The sd of ``kind="known"``.
    ar1 : bool
    names : list of str
        The noise parameters: ``"sigma"`` or ``"sigma1".."sigmaN"`` (none
        when known), then ``"ar1"`` with correlation.
    priors : dict
        Name -> default :class:`~bayespend.model.priors.Prior` of each of ``names``.
    defaults : dict
        Name -> default (starting) value of each of ``names``.
    """

    def __init__(self, kind="shared", *, n_links, sd=None, ar1=False):
        if kind not in KINDS:
            raise ValueError(f"noise must be 'shared', 'per_channel' or 'known', got {kind!r}")
        if isinstance(n_links, bool) or int(n_links) != n_links or n_links < 1:
            raise ValueError(f"n_links must be a positive integer, got {n_links!r}")
        if not isinstance(ar1, (bool, np.bool_)):
            raise TypeError(f"ar1 must be True or False, got {ar1!r}")
        self.kind = kind
        self.n_links = int(n_links)
        self.ar1 = bool(ar1)
        self.known_sd = None
        if kind == "known":
            if sd is None:
                raise ValueError("noise='known' needs noise_sd")
            try:
                known = np.broadcast_to(np.asarray(sd, dtype=float), (self.n_links,)).copy()
            except (TypeError, ValueError):
                raise ValueError(f"noise_sd must be one number or {self.n_links} numbers, "
                                 f"got {sd!r}") from None
            # A NaN would pass a plain "<= 0" test and turn every density into NaN.
            if not np.all(np.isfinite(known) & (known > 0)):
                raise ValueError(f"noise_sd must be finite and positive, got {sd!r}")
            self.known_sd = known
            self.names = []
        else:
            if sd is not None:
                raise ValueError(f"noise_sd is the sd of noise='known'; with noise={kind!r} "
                                 f"the sd is sampled (got noise_sd={sd!r})")
            self.names = (["sigma"] if kind == "shared"
                          else [f"sigma{i + 1}" for i in range(self.n_links)])
        self.priors: dict[str, Prior] = {name: SIGMA_PRIOR for name in self.names}
        self.defaults = {name: SIGMA_DEFAULT for name in self.names}
        if self.ar1:
            self.names.append("ar1")
            self.priors["ar1"] = AR1_PRIOR
            self.defaults["ar1"] = AR1_DEFAULT

    def __repr__(self):
        sd = "" if self.known_sd is None else f", sd={self.known_sd.tolist()}"
        return f"NoiseModel({self.kind!r}, n_links={self.n_links}{sd}, ar1={self.ar1})"

    def sigma_and_ar1(self, values, k):
        """The sd of every channel and the correlation at ``k`` points.

        Parameters
        ----------
        values : dict
            Name -> natural values, arrays of shape (k,), holding every name of
            :attr:`names` (fixed ones included, as
            :meth:`bayespend.LogPosterior.to_natural` gives them).
        k : int

        Returns
        -------
        sigma : ndarray, shape (k, n_links)
        ar1 : ndarray, shape (k,), or None
            None without correlation.
        """
        if self.kind == "known":
            sigma = np.broadcast_to(self.known_sd, (k, self.n_links))
        elif self.kind == "shared":
            sigma = np.broadcast_to(np.asarray(values["sigma"], dtype=float)[:, None],
                                    (k, self.n_links))
        else:
            sigma = np.stack([np.asarray(values[f"sigma{i + 1}"], dtype=float)
                              for i in range(self.n_links)], axis=-1)
        ar1 = np.asarray(values["ar1"], dtype=float) if self.ar1 else None
        return sigma, ar1

    @staticmethod
    def whiten(x, times, ar1):
        """AR(1) innovations of ``x`` along time, scaled to the marginal sd.

        ``z_0 = x_0`` and ``z_j = (x_j - rho_j x_(j-1)) / sqrt(1 - rho_j^2)``
        with ``rho_j = ar1 ** (dt_j / dt_median)``: for AR(1) residuals of
        marginal sd ``sigma`` the ``z`` are independent with sd ``sigma``.
        Linear in ``x``, so it whitens derivatives of the residuals too.

        Parameters
        ----------
        x : ndarray, shape (k, n_samples, ...)
            Residuals (or their derivatives) at ``k`` points; trailing axes
            (channels, parameters) are whitened alike.
        times : ndarray, shape (n_samples,)
        ar1 : ndarray, shape (k,), or None
            Lag-one correlation at each point; None for white noise (``x``
            is returned as is).

        Returns
        -------
        z : ndarray, shape of ``x``
        log_scale : ndarray, shape (k, n_samples)
            ``log sqrt(1 - rho_j^2)`` (0 for the first sample): the log of the
            innovation sd over the marginal sd, which the density needs.
        """
        x = np.asarray(x, dtype=float)
        if ar1 is None:
            return x, np.zeros(x.shape[:2])
        dt = np.diff(times)
        rho = np.asarray(ar1, dtype=float)[:, None] ** (dt / np.median(dt))[None, :]
        scale = np.sqrt(1.0 - rho**2)  # (k, n_samples - 1)
        extra = (1,) * (x.ndim - 2)
        rho_x, scale_x = rho.reshape(rho.shape + extra), scale.reshape(scale.shape + extra)
        z = np.concatenate([x[:, :1], (x[:, 1:] - rho_x * x[:, :-1]) / scale_x], axis=1)
        log_scale = np.concatenate([np.zeros((rho.shape[0], 1)), np.log(scale)], axis=1)
        return z, log_scale

    @staticmethod
    def draw(rng, times, sigma, ar1):
        """Noise drawn from the model: what a measurement adds to a simulation.

        The inverse of :meth:`whiten`: independent normal innovations of sd
        ``sigma``, coloured by ``x_0 = z_0``, ``x_j = rho_j x_(j-1) +
        sqrt(1 - rho_j^2) z_j``.

        Parameters
        ----------
        rng : numpy.random.Generator
        times : ndarray, shape (n_samples,)
        sigma : ndarray, shape (k, n_links)
            As :meth:`sigma_and_ar1` returns it.
        ar1 : ndarray, shape (k,), or None

        Returns
        -------
        ndarray, shape (k, n_samples, n_links)
        """
        sigma = np.asarray(sigma, dtype=float)
        z = rng.standard_normal((sigma.shape[0], len(times), sigma.shape[1])) * sigma[:, None, :]
        if ar1 is None:
            return z
        dt = np.diff(times)
        rho = np.asarray(ar1, dtype=float)[:, None] ** (dt / np.median(dt))[None, :]
        scale = np.sqrt(1.0 - rho**2)
        x = np.empty_like(z)
        x[:, 0] = z[:, 0]
        for j in range(1, len(times)):  # a recursion in time: k x n_links at a step
            x[:, j] = rho[:, j - 1, None] * x[:, j - 1] + scale[:, j - 1, None] * z[:, j]
        return x

    def log_likelihood_pointwise(self, residual, times, sigma, ar1):
        """Log density of each sample, channels summed.

        Parameters
        ----------
        residual : ndarray, shape (k, n_samples, n_links)
            Record minus simulation at ``k`` points.
        times : ndarray, shape (n_samples,)
        sigma : ndarray, shape (k, n_links)
        ar1 : ndarray, shape (k,), or None
            As :meth:`sigma_and_ar1` returns them.

        Returns
        -------
        ndarray, shape (k, n_samples)
            The first sample's marginal density, then each innovation's
            density given the sample before: they sum to the joint density.
        """
        z, log_scale = self.whiten(residual, times, ar1)
        # The squares summed over channels first, the constants added once
        # per point: one pass over the (k, n_samples, n_links) residuals
        # fewer, which every posterior evaluation pays.
        squares = z / sigma[:, None, :]
        squares *= squares
        norm = np.log(sigma).sum(axis=-1) + 0.5 * sigma.shape[-1] * _LOG_2PI  # (k,)
        return -0.5 * squares.sum(axis=-1) - norm[:, None] - self.n_links * log_scale
