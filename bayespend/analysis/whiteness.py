"""Is a residual series white noise?  Tests in time and in frequency.

Measurement noise is uncorrelated from sample to sample, with a flat
spectrum and a steady mean and sd; a model error is smooth, so it is
autocorrelated, and a misfit the drive excites puts power at the drive's
harmonics:

- in time: :func:`autocorrelation` and the Ljung-Box test
  (:func:`ljung_box`, with :func:`ljung_box_lags` lags);
- in frequency: the Welch spectrum (:func:`residual_spectrum`, segments
  :func:`spectrum_nperseg`) against the white level
  (:func:`white_noise_psd`), and lines at the drive harmonics
  (:func:`harmonic_peaks`, :class:`HarmonicPeaks`);
- along the record: the running mean and sd (:func:`running_mean_sd`).

Its own module: these tests need nothing but the series, and the figures
(:mod:`bayespend.report.residual_plots`) use them as the verdict
(:func:`bayespend.analysis.residuals.analyse_residuals`) does.  It also holds
:func:`plain_float` and :func:`plain_list`, the strict-JSON numbers of the
residual results' ``to_dict``.

All angles are in radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from ..data.noise_floor import as_channels, checked_times, is_uniform

__all__ = [
    "HARMONIC_RATIO",
    "HarmonicPeaks",
    "autocorrelation",
    "harmonic_peaks",
    "ljung_box",
    "ljung_box_lags",
    "plain_float",
    "plain_list",
    "residual_spectrum",
    "running_mean_sd",
    "spectrum_nperseg",
    "white_noise_psd",
]

#: Default ``threshold`` of :func:`harmonic_peaks` (and
#: ``THRESHOLDS["harmonic_ratio"]`` of
#: :func:`~bayespend.analysis.residuals.analyse_residuals`): a drive harmonic
#: stands out when its power is this multiple of the local median power.
HARMONIC_RATIO = 10.0


# -- strict-JSON numbers ------------------------------------------------------------------------

def plain_float(x):
    """A Python float, or None for NaN / infinity (strict JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None


def plain_list(a):
    """Nested lists of plain floats (None for NaN / infinity), as :func:`plain_float` makes them."""
    a = np.asarray(a)
    if a.ndim == 0:
        return plain_float(a)
    return [plain_list(x) for x in a]


# -- whiteness ----------------------------------------------------------------------------------

def autocorrelation(x, *, max_lag, demean=True):
    """Sample autocorrelation of a 1-D series.

    ``rho_k = sum_t (x_t - m)(x_(t+k) - m) / sum_t (x_t - m)^2`` (the usual
    biased estimator: always a valid autocorrelation sequence).

    Parameters
    ----------
    x : array_like, shape (n,)
    max_lag : int
        Largest lag, ``0 <= max_lag < n``.
    demean : bool
        ``m`` is the sample mean; with False, ``m = 0``: for residuals that
        should have mean zero, so that an offset counts as correlation.

    Returns
    -------
    ndarray, shape (max_lag + 1,)
        ``rho_0 = 1, rho_1, ..., rho_max_lag``; NaN for a constant series.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"x must be 1-D, got shape {x.shape}")
    if isinstance(max_lag, bool) or int(max_lag) != max_lag or not 0 <= max_lag < x.size:
        raise ValueError(f"max_lag must be an integer in [0, {x.size - 1}], got {max_lag!r}")
    max_lag = int(max_lag)
    y = x - x.mean() if demean else x
    denom = float(np.dot(y, y))
    if denom == 0.0:
        return np.full(max_lag + 1, np.nan)
    n = y.size
    if max_lag > 64:
        nfft = 1 << int(np.ceil(np.log2(2 * n)))
        spec = np.fft.rfft(y, nfft)
        acov = np.fft.irfft(spec * np.conj(spec), nfft)[: max_lag + 1]
    else:
        acov = np.array([np.dot(y[: n - k], y[k:]) for k in range(max_lag + 1)])
    return acov / denom


def ljung_box(x, *, lags=20, demean=True):
    """Ljung-Box portmanteau test of whiteness of a 1-D series.

    ``Q = n (n + 2) sum_(k=1..h) rho_k^2 / (n - k)``, chi-square with ``h``
    degrees of freedom under white noise.

    Parameters
    ----------
    x : array_like, shape (n,)
    lags : int
        Number of lags ``h`` (1 <= h < n).
    demean : bool
        As in :func:`autocorrelation`; False tests for zero-mean white noise.

    Returns
    -------
    Q : float
    p_value : float
        ``P(chi2_h >= Q)``; small when the series is autocorrelated.
    """
    x = np.asarray(x, dtype=float)
    if isinstance(lags, bool) or int(lags) != lags or not 1 <= lags < x.size:
        raise ValueError(f"lags must be an integer in [1, {x.size - 1}], got {lags!r}")
    lags = int(lags)
    rho = autocorrelation(x, max_lag=lags, demean=demean)[1:]
    n = x.size
    q = float(n * (n + 2) * np.sum(rho * rho / (n - np.arange(1, lags + 1))))
    return q, float(stats.chi2.sf(q, lags))


def ljung_box_lags(n_samples):
    """Lags of the Ljung-Box test used by :func:`~bayespend.analysis.residuals.analyse_residuals`.

    ``min(20, max(1, n_samples // 5))``: 20 lags for any record of 100
    samples or more (a model error is smooth, so its autocorrelation is large
    at all short lags and a few tens of them suffice; more lags only dilute
    the statistic), fewer for very short series, where the chi-square
    approximation needs ``h << n``.
    """
    return int(min(20, max(1, n_samples // 5)))


# -- spectrum -----------------------------------------------------------------------------------

def spectrum_nperseg(n_samples, dt, drive_freq=None):
    """Welch segment length of the residual analysis (and of the spectrum plots).

    As :func:`~bayespend.analysis.residuals.analyse_residuals` takes it:
    ``min(n, max(256, n // 4))``: about seven half-overlapping Hann segments.
    With a drive frequency, lengthened to hold 8 drive periods, so that the
    harmonics are resolved.

    Parameters
    ----------
    n_samples : int
    dt : float
        Sample spacing (s).
    drive_freq : float, optional
        Drive frequency (Hz).

    Returns
    -------
    int
    """
    n = int(n_samples)
    if drive_freq is None:
        return min(n, max(256, n // 4))
    return min(n, max(256, n // 4, int(np.ceil(8.0 / (drive_freq * dt)))))


def white_noise_psd(sd, dt):
    """One-sided power spectral density of white noise of sd `sd` sampled every `dt`.

    White noise of variance ``sd^2`` sampled at ``fs = 1 / dt`` spreads its
    variance evenly over ``0 .. fs / 2``; the one-sided density (the scaling of
    ``scipy.signal.welch`` and :func:`residual_spectrum`) is therefore
    ``sd^2 / (fs / 2) = 2 sd^2 dt``: the level about which the spectrum of
    residuals that are noise alone scatters.

    Parameters
    ----------
    sd : float or ndarray
        Noise sd (rad, or any unit u).
    dt : float
        Sample spacing (s), > 0.

    Returns
    -------
    float or ndarray
        ``2 sd^2 dt`` (rad^2 / Hz, or u^2 / Hz), the shape of `sd`.
    """
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    return 2.0 * np.square(sd) * dt


def residual_spectrum(r, times, *, nperseg=None):
    """One-sided power spectral density of the residuals, per channel (Welch).

    Parameters
    ----------
    r : array_like, shape (n_samples, n_links) or (n_samples,)
        Residuals (rad).
    times : array_like, shape (n_samples,)
        Sample times (s).  Welch's method needs a uniform grid: a non-uniform
        one is first interpolated linearly onto a uniform grid of the median
        spacing (which smooths the noise a little at high frequencies).
    nperseg : int, optional
        Segment length; by default :func:`spectrum_nperseg` without a drive
        frequency, ``min(n, max(256, n // 4))`` -- about seven
        half-overlapping Hann segments, a frequency resolution of
        ``4 / duration``.

    Returns
    -------
    freqs : ndarray, shape (n_freqs,)
        Frequencies (Hz), 0 to Nyquist.
    power : ndarray, shape (n_freqs, n_links)
        Power spectral density (rad^2 / Hz).
    """
    r = as_channels(r, "r")
    n = r.shape[0]
    times = checked_times(times, n)
    if n < 8:
        raise ValueError(f"need at least 8 samples for a spectrum, got {n}")
    dt = float(np.median(np.diff(times)))
    if not is_uniform(times):
        grid = times[0] + dt * np.arange(int(np.floor((times[-1] - times[0]) / dt)) + 1)
        r = np.column_stack([np.interp(grid, times, r[:, i]) for i in range(r.shape[1])])
        n = r.shape[0]
    if nperseg is None:
        nperseg = spectrum_nperseg(n, dt)
    nperseg = int(min(nperseg, n))
    freqs, power = signal.welch(r, fs=1.0 / dt, nperseg=nperseg, axis=0)
    return freqs, power


@dataclass
class HarmonicPeaks:
    """Power of the residuals at the drive's harmonics.

    Attributes
    ----------
    drive_freq : float
        Drive frequency (Hz).
    harmonics : ndarray of int, shape (n_harmonics,)
        1, 2, ..., n_harmonics.
    freqs : ndarray, shape (n_harmonics,)
        ``harmonics * drive_freq`` (Hz).
    ratio : ndarray, shape (n_harmonics, n_links)
        Peak power within one frequency bin of the harmonic over the median
        power of its neighbourhood; NaN above the Nyquist frequency.
    flagged : ndarray of bool, shape (n_harmonics, n_links)
        ``ratio > threshold``.
    threshold : float
    """

    drive_freq: float
    harmonics: np.ndarray
    freqs: np.ndarray
    ratio: np.ndarray
    flagged: np.ndarray
    threshold: float

    def flagged_harmonics(self, channel):
        """Harmonic numbers flagged in ``channel`` (0-based), ascending."""
        return [int(h) for h in self.harmonics[self.flagged[:, channel]]]

    def to_dict(self) -> dict:
        return {"drive_freq": float(self.drive_freq),
                "harmonics": [int(h) for h in self.harmonics],
                "freqs": plain_list(self.freqs),
                "ratio": plain_list(self.ratio),
                "flagged": [[bool(b) for b in row] for row in self.flagged],
                "threshold": float(self.threshold)}


def harmonic_peaks(freqs, power, drive_freq, *, n_harmonics=10, threshold=HARMONIC_RATIO,
                   half_width=None):
    """Power at the drive harmonics relative to the local median power.

    For harmonic ``h`` at ``f_h = h * drive_freq``: the largest power in the
    bins within one bin of ``f_h`` (a sinusoid leaks into the neighbouring
    bins of a Hann window), divided by the median power of the bins within
    ``half_width`` of ``f_h`` but more than three bins away from it.  Under
    white residuals this ratio fluctuates around 1 (with the default seven
    Welch segments it rarely exceeds 3); the default threshold 10 (10 dB)
    flags only a clear line.

    Parameters
    ----------
    freqs : array_like, shape (n_freqs,)
        Uniformly spaced frequencies (Hz), as from :func:`residual_spectrum`.
    power : array_like, shape (n_freqs, n_links) or (n_freqs,)
    drive_freq : float
        Drive frequency (Hz), > 0.
    n_harmonics : int
    threshold : float
    half_width : float, optional
        Half width (Hz) of the neighbourhood; by default
        ``max(drive_freq / 2, 10 bins)``.

    Returns
    -------
    HarmonicPeaks
    """
    freqs = np.asarray(freqs, dtype=float)
    power = as_channels(power, "power")
    if freqs.ndim != 1 or freqs.size != power.shape[0] or freqs.size < 8:
        raise ValueError("freqs must be 1-D with one entry per row of power (at least 8)")
    if not (drive_freq is not None and np.isfinite(drive_freq) and drive_freq > 0):
        raise ValueError(f"drive_freq must be a positive number, got {drive_freq!r}")
    if isinstance(n_harmonics, bool) or int(n_harmonics) != n_harmonics or n_harmonics < 1:
        raise ValueError(f"n_harmonics must be a positive integer, got {n_harmonics!r}")
    df = float(freqs[1] - freqs[0])
    if half_width is None:
        half_width = max(drive_freq / 2.0, 10 * df)
    harmonics = np.arange(1, int(n_harmonics) + 1)
    f_h = harmonics * float(drive_freq)
    ratio = np.full((harmonics.size, power.shape[1]), np.nan)
    for i, fh in enumerate(f_h):
        if fh > freqs[-1]:
            continue
        k = int(np.argmin(np.abs(freqs - fh)))
        peak = power[max(k - 1, 0): k + 2].max(axis=0)
        distance = np.abs(np.arange(freqs.size) - k)
        local = (np.abs(freqs - fh) <= half_width) & (distance > 3)
        if np.count_nonzero(local) < 4:
            continue
        med = np.median(power[local], axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio[i] = np.where(med > 0, peak / med, np.inf)
    flagged = np.nan_to_num(ratio, nan=0.0) > threshold
    return HarmonicPeaks(drive_freq=float(drive_freq), harmonics=harmonics, freqs=f_h, ratio=ratio,
                         flagged=flagged, threshold=float(threshold))


# -- along the record ---------------------------------------------------------------------------

def running_mean_sd(values, window):
    """Mean and sd of ``values`` over a centred moving window of ``window`` samples.

    Parameters
    ----------
    values : ndarray, shape (n_samples,)
    window : int
        At least 2 and at most n_samples.

    Returns
    -------
    centre : ndarray of int, shape (n_samples - window + 1,)
        Index of each window's middle sample.
    mean, sd : ndarray, shape (n_samples - window + 1,)
    """
    values = np.asarray(values, dtype=float)
    window = int(window)
    if not 2 <= window <= values.size:
        raise ValueError(f"window must be 2 to {values.size} samples, got {window}")
    # Sums by differences of cumulative sums, about the overall mean so that
    # the squares keep their digits.
    shifted = values - values.mean()
    sums = np.concatenate([[0.0], np.cumsum(shifted)])
    squares = np.concatenate([[0.0], np.cumsum(shifted * shifted)])
    mean = (sums[window:] - sums[:-window]) / window
    variance = (squares[window:] - squares[:-window]) / window - mean**2
    sd = np.sqrt(np.clip(variance * window / (window - 1), 0.0, None))
    return np.arange(mean.size) + (window - 1) // 2, mean + values.mean(), sd
