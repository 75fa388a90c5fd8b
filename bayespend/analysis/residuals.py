"""Residual diagnostics: is the misfit of a fitted model more than noise?

The first step of the discrepancy workflow (docs/design.md §4.3).  After a
fit, the residuals ``r = measured angles - simulated angles`` (shape
``(n_samples, n_links)``, rad) are compared with what measurement noise alone
would give:

- **noise floor** (:func:`bayespend.data.noise_floor.noise_floor`): the noise sd of every channel,
  estimated from the *record itself* with high-order differences, so it does
  not depend on any model.  A perfect model leaves residuals whose rms equals
  this floor; a model that misses physics leaves more;
- **whiteness** (:func:`ljung_box`, :func:`autocorrelation`): noise is
  uncorrelated from sample to sample, a model error is smooth and therefore
  strongly autocorrelated;
- **spectrum** (:func:`residual_spectrum`, :func:`harmonic_peaks`): a
  misfit driven by the forcing (a lag, a phase error, a wrong amplitude, a
  nonlinearity the drive excites) puts power at the drive's harmonics;
- **correlation with the states and the drive** (:func:`cross_correlations`):
  each model extension of the library leaves its own signature, e.g. a
  missing Coulomb friction in joint ``j`` makes the residual follow
  ``sign(omega_j - omega_(j-1))``.

:func:`analyse_residuals` runs all of them and returns a
:class:`ResidualAnalysis` with a yes/no ``discrepancy_detected`` (the rule is
in its docstring) and plain-language ``findings``.

All angles are in radians; the findings quote them in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import re

import numpy as np
from scipy import signal, stats
from scipy.special import comb

from ..data.noise_floor import as_channels, checked_times, is_uniform, noise_floor
from ..model.extensions import EXTENSION_NAMES, get_effect

__all__ = [
    "CrossCorrelations",
    "DETECTION_RULE",
    "HarmonicPeaks",
    "ResidualAnalysis",
    "THRESHOLDS",
    "analyse_residuals",
    "autocorrelation",
    "build_regressors",
    "cross_correlations",
    "harmonic_peaks",
    "ljung_box",
    "ljung_box_lags",
    "regressor_hint",
    "residual_spectrum",
    "running_mean_sd",
    "spectrum_nperseg",
    "white_noise_psd",
]

#: Thresholds of :func:`analyse_residuals` (its docstring says why):
#:
#: - ``excess``: a channel is misfit when ``residual_rms / noise_floor`` exceeds this;
#: - ``white_p``: residuals are white when the Ljung-Box p-value (of
#:   correlations about zero, so that an offset is not white) exceeds this;
#: - ``harmonic_ratio``: a drive harmonic stands out when its power is this
#:   multiple of the local median power.
THRESHOLDS = {"excess": 1.02, "white_p": 0.01, "harmonic_ratio": 10.0}

#: The detection rule of :func:`analyse_residuals`, as stated in its output.
DETECTION_RULE = ("discrepancy when some channel has residual_rms / noise_floor > {excess} "
                  "and is not zero-mean white (Ljung-Box about zero, p <= {white_p})")


# -- helpers ------------------------------------------------------------------------------------

def _plain(x):
    """A Python float, or None for NaN / infinity (strict JSON)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _plain_list(a):
    """Nested lists of plain floats (None for NaN / infinity)."""
    a = np.asarray(a)
    if a.ndim == 0:
        return _plain(a)
    return [_plain_list(x) for x in a]


def _fmt_p(p):
    if p == 0.0:
        return "< 1e-300"
    return f"= {p:.2g}"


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
    """Lags of the Ljung-Box test used by :func:`analyse_residuals`.

    ``min(20, max(1, n_samples // 5))``: 20 lags for any record of 100
    samples or more (a model error is smooth, so its autocorrelation is large
    at all short lags and a few tens of them suffice; more lags only dilute
    the statistic), fewer for very short series, where the chi-square
    approximation needs ``h << n``.
    """
    return int(min(20, max(1, n_samples // 5)))


# -- spectrum -----------------------------------------------------------------------------------

def spectrum_nperseg(n_samples, dt, drive_freq=None):
    """Welch segment length of :func:`analyse_residuals` (and of the spectrum plots).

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
                "freqs": _plain_list(self.freqs),
                "ratio": _plain_list(self.ratio),
                "flagged": [[bool(b) for b in row] for row in self.flagged],
                "threshold": float(self.threshold)}


def harmonic_peaks(freqs, power, drive_freq, *, n_harmonics=10, threshold=THRESHOLDS["harmonic_ratio"],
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


# -- cross-correlation with states and drive ----------------------------------------------------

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
        return {"names": list(self.names), "max_abs": _plain_list(self.max_abs),
                "value": _plain_list(self.value), "lag": [[int(x) for x in row] for row in self.lag],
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


# -- the analysis -------------------------------------------------------------------------------

@dataclass
class ResidualAnalysis:
    """Residuals of a fit against what measurement noise alone would give.

    Attributes
    ----------
    n_samples : int
    dt : float
        Median sample spacing (s).
    noise_floor : ndarray, shape (n_links,)
        Noise sd per channel from the record (rad), :func:`noise_floor`.
    residual_rms : ndarray, shape (n_links,)
        ``sqrt(mean(r^2))`` per channel (rad), mean included.
    residual_mean : ndarray, shape (n_links,)
        Mean residual (rad): an offset is the signature of ``sensor_offset``.
    excess : ndarray, shape (n_links,)
        ``residual_rms / noise_floor``: about 1 for a model that explains
        everything but the noise.
    misfit_beyond_noise : ndarray, shape (n_links,)
        ``sqrt(max(rms^2 - floor^2, 0))`` (rad): the rms of the part of the
        residual the noise does not explain.
    ljung_box : list of (float, float)
        ``(Q, p)`` per channel, with :attr:`ljung_box_lags` lags.
    ljung_box_lags : int
    white : ndarray of bool, shape (n_links,)
        Ljung-Box ``p > THRESHOLDS["white_p"]``.
    harmonics : HarmonicPeaks or None
        When a drive frequency was given.
    cross : CrossCorrelations or None
        When there were regressors.
    discrepancy_detected : bool
    detected_channels : list of int
        1-based channels that meet the rule.
    rule : str
        The rule, in words.
    thresholds : dict
    findings : list of str
        Plain-language summary, one entry per channel then the verdict.
    """

    n_samples: int
    dt: float
    noise_floor: np.ndarray
    residual_rms: np.ndarray
    residual_mean: np.ndarray
    excess: np.ndarray
    misfit_beyond_noise: np.ndarray
    ljung_box: list
    ljung_box_lags: int
    white: np.ndarray
    harmonics: HarmonicPeaks | None
    cross: CrossCorrelations | None
    discrepancy_detected: bool
    detected_channels: list
    rule: str
    thresholds: dict = field(default_factory=lambda: dict(THRESHOLDS))
    findings: list = field(default_factory=list)

    @property
    def n_links(self) -> int:
        return int(self.noise_floor.size)

    def to_dict(self) -> dict:
        """JSON-serialisable form: plain floats (None for NaN / infinity), lists, bools."""
        return {
            "n_samples": int(self.n_samples),
            "dt": float(self.dt),
            "noise_floor": _plain_list(self.noise_floor),
            "residual_rms": _plain_list(self.residual_rms),
            "residual_mean": _plain_list(self.residual_mean),
            "excess": _plain_list(self.excess),
            "misfit_beyond_noise": _plain_list(self.misfit_beyond_noise),
            "ljung_box": [{"Q": _plain(q), "p": _plain(p)} for q, p in self.ljung_box],
            "ljung_box_lags": int(self.ljung_box_lags),
            "white": [bool(w) for w in self.white],
            "harmonics": None if self.harmonics is None else self.harmonics.to_dict(),
            "cross": None if self.cross is None else self.cross.to_dict(),
            "discrepancy_detected": bool(self.discrepancy_detected),
            "detected_channels": [int(c) for c in self.detected_channels],
            "rule": self.rule,
            "thresholds": {k: float(v) for k, v in self.thresholds.items()},
            "findings": list(self.findings),
        }


def analyse_residuals(times, residuals, *, record_angles, rates=None, angles_sim=None, drive=None,
                      drive_freq=None, max_lag=None, noise_floor_method="difference",
                      thresholds=None):
    """Test the residuals of a fit against noise: floor, whiteness, spectrum, correlations.

    Detection rule: a discrepancy is reported when some channel has
    ``excess = residual_rms / noise_floor > 1.02`` **and** is not zero-mean
    white (Ljung-Box about zero, ``p <= 0.01``).  Why both:

    - whiteness alone is too sensitive on long records: any systematic error,
      however small, is smooth and therefore autocorrelated, and with 10^4
      samples a misfit of a few per cent of the noise variance already gives
      ``p ~ 1e-10``.  Such a misfit is real but not worth a model extension;
    - the excess alone can be an artefact: the floor is an estimate (about
      1-2 % precise for 10^4 samples), and residuals that are white but larger
      than the floor (heavy-tailed noise, a noisier stretch of record) are not
      something a deterministic extension could explain.  A model error
      shows as both more power than the noise *and* structure;
    - 1.02 means the unexplained part has an rms of at least
      ``sqrt(1.02^2 - 1) = 0.2`` of the noise sd.  The floor is 1-2 %
      precise on 10^4 samples, so the excess alone would not carry this; the
      whiteness test does, and p = 0.01 keeps the false alarm rate on a
      right model at 1 % per channel.  A larger threshold (1.1, an
      unexplained rms of 0.46 sd) missed a Coulomb friction worth
      delta BIC 1500 on 100 s of the reference record (excess 1.04): over
      many samples a misfit well below the noise is still plainly there.

    The drive harmonics and the cross-correlations do not enter the rule;
    they say *what kind* of misfit it is (the findings name the strongest
    regressor and the extension it points to, :func:`regressor_hint`).  A
    flagged harmonic in a channel that passes the rule is reported as a
    finding.

    Parameters
    ----------
    times : array_like, shape (n_samples,)
        Sample times (s), strictly increasing.
    residuals : array_like, shape (n_samples, n_links)
        Measured minus simulated angles (rad).
    record_angles : array_like, shape (n_samples, n_links)
        The measured angles (rad), for the noise floor.
    rates : array_like, shape (n_samples, n_links), optional
        Simulated rates (rad/s); differentiated from ``angles_sim`` if missing.
    angles_sim : array_like, shape (n_samples, n_links), optional
        Simulated angles (rad).
    drive : array_like, shape (n_samples,), optional
        Drive torque f(t) (N m); None for a free swing.
    drive_freq : float, optional
        Drive frequency (Hz); None for a free swing or a non-periodic drive.
    max_lag : int, optional
        Cross-correlation lags (samples); by default the number of samples in
        0.05 s (at least 1, at most n // 10) -- short next to the swing periods
        (about 0.3-3 s), so that a peak at a lag reads as a delay and not as a
        quarter-period phase shift turning ``psi`` into ``omega``.
    noise_floor_method : str
        ``method`` of :func:`noise_floor`.
    thresholds : dict, optional
        Overrides of :data:`THRESHOLDS`.

    Returns
    -------
    ResidualAnalysis
    """
    th = dict(THRESHOLDS)
    if thresholds:
        unknown = set(thresholds) - set(th)
        if unknown:
            raise ValueError(f"unknown thresholds {sorted(unknown)}; known: {sorted(th)}")
        th.update({k: float(v) for k, v in thresholds.items()})
    r = as_channels(residuals, "residuals")
    n, n_links = r.shape
    times = checked_times(times, n)
    angles = as_channels(record_angles, "record_angles")
    if angles.shape != r.shape:
        raise ValueError(f"record_angles must have the shape of residuals {r.shape}, got {angles.shape}")
    for name, value in (("rates", rates), ("angles_sim", angles_sim)):
        if value is not None and np.shape(value) != r.shape:
            raise ValueError(f"{name} must have the shape of residuals {r.shape}, got {np.shape(value)}")
    if drive is not None and np.shape(drive) != (n,):
        raise ValueError(f"drive must have shape ({n},), got {np.shape(drive)}")
    dt = float(np.median(np.diff(times)))

    floor = noise_floor(angles, times, method=noise_floor_method)
    rms = np.sqrt(np.mean(r * r, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        excess = np.where(floor > 0, rms / floor, np.inf)
    beyond = np.sqrt(np.maximum(rms ** 2 - floor ** 2, 0.0))
    h = ljung_box_lags(n)
    # About zero, not the mean: residuals of a right model have mean zero,
    # and an offset (sensor_offset) is structure the whiteness test must see.
    lb = [ljung_box(r[:, i], lags=h, demean=False) for i in range(n_links)]
    white = np.array([p > th["white_p"] for _, p in lb])

    harmonics = None
    if drive_freq is not None:
        nperseg = spectrum_nperseg(n, dt, drive_freq)
        freqs, power = residual_spectrum(r, times, nperseg=nperseg)
        harmonics = harmonic_peaks(freqs, power, drive_freq, threshold=th["harmonic_ratio"])

    regs = build_regressors(angles_sim=angles_sim, rates=rates, drive=drive, times=times)
    cross = None
    if regs:
        if max_lag is None:
            max_lag = int(min(max(1, round(0.05 / dt)), max(0, n // 10)))
        cross = cross_correlations(r, regs, max_lag=max_lag)

    detected = [i + 1 for i in range(n_links) if excess[i] > th["excess"] and not white[i]]
    rule = DETECTION_RULE.format(excess=th["excess"], white_p=th["white_p"])

    findings = []
    for i in range(n_links):
        deg = np.rad2deg
        q, p = lb[i]
        text = (f"channel {i + 1}: residual rms {deg(rms[i]):.3g} deg is {excess[i]:.2f}x the noise "
                f"floor {deg(floor[i]):.3g} deg")
        if excess[i] > th["excess"]:
            text += f" (misfit beyond noise {deg(beyond[i]):.3g} deg rms)"
        text += ("; residuals are white" if white[i] else "; residuals are correlated") + \
            f" (Ljung-Box p {_fmt_p(p)}, {h} lags)"
        if not white[i] and not excess[i] > th["excess"]:
            text += f" -- a structured misfit, but too small to count (excess <= {th['excess']:g})"
        if abs(np.mean(r[:, i])) > 3 * rms[i] / math.sqrt(n) and abs(np.mean(r[:, i])) > 0.2 * rms[i]:
            text += f"; mean offset {deg(np.mean(r[:, i])):.3g} deg (signature of sensor_offset)"
        if cross is not None:
            best = cross.strongest(i)
            if best is not None and abs(best[1]) > cross.white_level:
                name, value, lag = best
                text += f"; strongest correlation with {name} ({value:.2f}"
                text += f" at lag {lag * dt:+.3g} s)" if lag else ")"
                hint = regressor_hint(name)
                if hint and i + 1 in detected:
                    text += f", the signature of {hint}"
        if harmonics is not None:
            hs = harmonics.flagged_harmonics(i)
            if hs:
                ratios = ", ".join(f"{harmonics.ratio[h_ - 1, i]:.3g}" for h_ in hs)
                text += (f"; power at drive harmonic(s) {', '.join(map(str, hs))} "
                         f"is {ratios}x the local median")
        findings.append(text)
    if detected:
        findings.append(f"discrepancy detected in channel(s) {', '.join(map(str, detected))}: "
                        f"{rule}")
    else:
        findings.append(f"no discrepancy beyond the noise ({rule})")

    return ResidualAnalysis(
        n_samples=n, dt=dt, noise_floor=floor, residual_rms=rms, residual_mean=r.mean(axis=0),
        excess=excess, misfit_beyond_noise=beyond, ljung_box=lb, ljung_box_lags=h, white=white,
        harmonics=harmonics, cross=cross, discrepancy_detected=bool(detected),
        detected_channels=detected, rule=rule, thresholds=th, findings=findings)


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
