"""The noise floor of a record: its measurement-noise sd, from the record alone.

No model enters: high-order differences of the measured angles see the
noise and almost none of a smooth swing (the derivation is in
:func:`noise_floor`).  The start from the data, the fit's verdict and the
residual analysis all compare with it (docs/design.md §4.3).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats
from scipy.special import comb

__all__ = ["NOISE_FLOOR_METHODS", "as_channels", "checked_times", "is_uniform", "noise_floor"]

#: Methods of :func:`noise_floor`.
NOISE_FLOOR_METHODS = ("difference", "mad", "rms")

_MAD_TO_SD = 1.0 / stats.norm.ppf(0.75)  # 1.4826: sd of a Gaussian from its MAD


def as_channels(x, name):
    """``x`` as finite channels of shape (n_samples, n_links); a 1-D ``x`` is one channel."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2:
        raise ValueError(f"{name} must have shape (n_samples,) or (n_samples, n_links), got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must be finite")
    return x


def checked_times(times, n_samples):
    """``times`` as a finite, strictly increasing float array of shape (n_samples,)."""
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size != n_samples:
        raise ValueError(f"times must have shape ({n_samples},), got {times.shape}")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("times must be finite and strictly increasing")
    return times


def is_uniform(times, rtol=1e-6):
    """Whether the grid is uniform to ``rtol`` of its median spacing."""
    dt = np.diff(times)
    h = np.median(dt)
    return bool(np.all(np.abs(dt - h) <= rtol * h))


def _difference_weights(times, order):
    """Unit-norm divided-difference weights of every window of ``order + 1`` samples.

    Returns
    -------
    ndarray, shape (n_samples - order, order + 1)
        Row ``i`` holds ``w / ||w||`` with ``w_j = 1 / prod_{m != j} (t_(i+j) - t_(i+m))``,
        the weights of the ``order``-th divided difference on ``t_i .. t_(i+order)``.
        On a uniform grid this is ``(-1)^(order-j) binom(order, j) / sqrt(binom(2 order, order))``.
    """
    n = times.size
    windows = np.lib.stride_tricks.sliding_window_view(times, order + 1)   # (n - k, k + 1)
    windows = windows - windows[:, :1]                                     # shift: better rounding
    # Scale every window to unit length: the normalised weights do not depend
    # on it, and the products stay O(1).
    span = windows[:, -1:, None]
    gaps = (windows[:, :, None] - windows[:, None, :]) / span              # t_j - t_m
    idx = np.arange(order + 1)
    gaps[:, idx, idx] = 1.0
    w = 1.0 / np.prod(gaps, axis=2)
    assert w.shape == (n - order, order + 1)
    return w / np.linalg.norm(w, axis=1, keepdims=True)


def _normalised_differences(angles, times, order):
    """Combinations of ``order + 1`` neighbouring samples with unit noise gain.

    For white noise of sd sigma every entry has sd sigma exactly; a smooth
    signal contributes its ``order``-th derivative times ``dt^order`` (small).
    """
    if is_uniform(times):
        # k-th difference: sum of squared weights = binom(2k, k).
        return np.diff(angles, n=order, axis=0) / math.sqrt(comb(2 * order, order, exact=True))
    w = _difference_weights(times, order)
    windows = np.lib.stride_tricks.sliding_window_view(angles, order + 1, axis=0)  # (n-k, L, k+1)
    return np.einsum("ilj,ij->il", windows, w)


def noise_floor(record_angles, times, *, method="difference", order=4, clip=5.0):
    """Measurement-noise sd of every channel, from the record alone.

    The ``order``-th difference ``D^k y_i = sum_j (-1)^(k-j) binom(k, j) y_(i+j)``
    of white noise of sd sigma has variance ``binom(2k, k) sigma^2``
    (70 sigma^2 for k = 4), while a smooth signal sampled finely contributes
    almost nothing: a component ``A sin(2 pi f t)`` has a k-th difference of
    amplitude ``A (2 sin(pi f dt))^k ~ A (2 pi f dt)^k``.  After dividing by
    ``sqrt(binom(2k, k))`` such a component adds in quadrature: the estimate is

        sigma_hat^2 ~ sigma^2 + sum over components  b^2,
        b = A (2 pi f dt)^k / sqrt(2 binom(2k, k))     (the rms it adds, rad),

    a relative overestimate of ``b^2 / (2 sigma^2)``: for f << 1/dt it falls
    like ``(2 pi f dt)^(2k)``.  Example, k = 4, dt = 0.01 s: a swing of 0.5 rad
    at 1 Hz gives b = 7e-7 rad, at 2 Hz 1e-5 rad, against sigma = 0.05 deg =
    8.7e-4 rad -- a relative bias below 1e-4.

    Why k = 4: k = 1 and 2 see the signal (on the reference experiment at
    dt = 0.01 s they overestimate a 0.05 deg noise by factors of 7-36 and
    1.1-3.8 depending on the channel); k = 3 is already close (within about 2 %),
    k = 4 leaves a bias well below 0.1 % with a margin for faster swings or
    coarser sampling.  Higher orders shrink the smooth part further (the
    normalised gain falls like ``(pi f dt)^k (pi k)^(1/4)``, so while
    ``pi f dt < 1``) but average less: the normalised differences are an MA(k)
    process whose squared autocorrelations sum to ``binom(4k, 2k) / binom(2k, k)^2``,
    so the relative sd of the estimate is ``sqrt(that / (2 n))`` -- ``1.15 / sqrt(n)``
    for k = 4, ``1.26 / sqrt(n)`` for k = 6 -- and every isolated defect (a jump
    of the drive, hence of the angular acceleration) spoils k + 1 differences
    instead of fewer.

    Robustness: a square-wave drive makes the angular acceleration jump at
    every switch, and a defect in the data (a glitch, an encoder step) makes a
    spike.  The default ``"difference"`` first estimates sigma from the median
    absolute deviation (MAD) of the normalised differences, then drops the
    differences beyond ``clip`` times that and takes the rms of the rest
    (corrected for the Gaussian tails cut off, a factor 1 - 1.5e-5 in variance
    at clip = 5): as robust to sparse spikes as the MAD, and nearly as precise
    as the plain rms.  Spikes below ``clip`` sigma stay in; they add little
    (the drive switches of the reference experiment add 0.015-0.04 sigma in
    quadrature at sigma = 0.05 deg, a bias below 0.1 %).  Measured on the
    reference experiment (10^4 samples, k = 4, sigma = 0.2 and 0.05 deg,
    40 seeds each): relative sd of the estimate 0.8-1.3 % for
    ``"difference"``, 0.9-1.2 % for ``"rms"``, 1.2-1.8 % for ``"mad"``; the
    mean within 0.5 % of the true sd for every method.

    Parameters
    ----------
    record_angles : array_like, shape (n_samples, n_links) or (n_samples,)
        The measured angles (rad), not residuals: the estimate needs no model.
    times : array_like, shape (n_samples,)
        Sample times (s), strictly increasing.  A non-uniform grid is handled
        with divided differences: every window of ``order + 1`` samples gets
        the weights of the ``order``-th divided difference on its own times,
        scaled to unit norm (on a uniform grid they are the binomial weights
        above); the signal bias is then that of the local spacing.
    method : {"difference", "mad", "rms"}
        ``"difference"``: MAD-screened rms of the normalised differences
        (default); ``"mad"``: the MAD estimate alone; ``"rms"``: the plain rms
        (efficient, not robust).
    order : int
        Order k of the differences (>= 1).
    clip : float
        Screening threshold of ``"difference"`` in units of the MAD estimate.

    Returns
    -------
    ndarray, shape (n_links,)
        Noise sd per channel (rad).  Quantised data whose differences are
        mostly zero (MAD 0) fall back to the plain rms.

    Raises
    ------
    ValueError
        Bad shapes, a grid that is not strictly increasing, fewer than
        ``order + 2`` samples, or an unknown method.
    """
    if method not in NOISE_FLOOR_METHODS:
        raise ValueError(f"method must be one of {NOISE_FLOOR_METHODS}, got {method!r}")
    if isinstance(order, bool) or int(order) != order or order < 1:
        raise ValueError(f"order must be a positive integer, got {order!r}")
    order = int(order)
    if not clip > 0:
        raise ValueError(f"clip must be positive, got {clip!r}")
    angles = as_channels(record_angles, "record_angles")
    n = angles.shape[0]
    if n < order + 2:
        raise ValueError(f"need at least order + 2 = {order + 2} samples, got {n}")
    times = checked_times(times, n)
    d = _normalised_differences(angles, times, order)                     # (n - k, n_links)
    rms = np.sqrt(np.mean(d * d, axis=0))
    if method == "rms":
        return rms
    mad = _MAD_TO_SD * np.median(np.abs(d - np.median(d, axis=0)), axis=0)
    if method == "mad":
        return np.where(mad > 0, mad, rms)
    # Variance of a standard normal truncated to [-clip, clip].
    keep_var = 1.0 - 2.0 * clip * stats.norm.pdf(clip) / (2.0 * stats.norm.cdf(clip) - 1.0)
    out = np.empty(angles.shape[1])
    for i in range(angles.shape[1]):
        if mad[i] == 0.0:
            out[i] = rms[i]
            continue
        kept = d[np.abs(d[:, i]) <= clip * mad[i], i]
        out[i] = math.sqrt(np.mean(kept * kept) / keep_var)
    return out
