"""Residual diagnostics: is the misfit of a fitted model more than noise?

The first step of the discrepancy workflow (docs/design.md §4.3).  After a
fit, the residuals ``r = measured angles - simulated angles`` (shape
``(n_samples, n_links)``, rad) are compared with what measurement noise alone
would give:

- **noise floor** (:func:`bayespend.data.noise_floor.noise_floor`): the noise sd of every channel,
  estimated from the *record itself* with high-order differences, so it does
  not depend on any model.  A perfect model leaves residuals whose rms equals
  this floor; a model that misses physics leaves more;
- **whiteness** (:func:`~bayespend.analysis.whiteness.ljung_box`,
  :func:`~bayespend.analysis.whiteness.autocorrelation`): noise is
  uncorrelated from sample to sample, a model error is smooth and therefore
  strongly autocorrelated;
- **spectrum** (:func:`~bayespend.analysis.whiteness.residual_spectrum`,
  :func:`~bayespend.analysis.whiteness.harmonic_peaks`): a
  misfit driven by the forcing (a lag, a phase error, a wrong amplitude, a
  nonlinearity the drive excites) puts power at the drive's harmonics;
- **correlation with the states and the drive**
  (:func:`~bayespend.analysis.regressors.cross_correlations`):
  each model extension of the library leaves its own signature, e.g. a
  missing Coulomb friction in joint ``j`` makes the residual follow
  ``sign(omega_j - omega_(j-1))``.

:func:`analyse_residuals` runs all of them and returns a
:class:`ResidualAnalysis` with a yes/no ``discrepancy_detected`` (the rule is
in its docstring) and plain-language ``findings``.  The tests themselves
live in :mod:`bayespend.analysis.whiteness` (the residuals alone) and
:mod:`bayespend.analysis.regressors` (against the states and the drive); this
module holds the verdict: its thresholds, its rule and its findings.

All angles are in radians; the findings quote them in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..data.noise_floor import as_channels, checked_times, noise_floor
from .regressors import CrossCorrelations, build_regressors, cross_correlations, regressor_hint
from .whiteness import (
    HARMONIC_RATIO,
    HarmonicPeaks,
    harmonic_peaks,
    ljung_box,
    ljung_box_lags,
    plain_float,
    plain_list,
    residual_spectrum,
    spectrum_nperseg,
)

__all__ = [
    "DETECTION_RULE",
    "ResidualAnalysis",
    "THRESHOLDS",
    "analyse_residuals",
]

#: Thresholds of :func:`analyse_residuals` (its docstring says why):
#:
#: - ``excess``: a channel is misfit when ``residual_rms / noise_floor`` exceeds this;
#: - ``white_p``: residuals are white when the Ljung-Box p-value (of
#:   correlations about zero, so that an offset is not white) exceeds this;
#: - ``harmonic_ratio``: a drive harmonic stands out when its power is this
#:   multiple of the local median power.
THRESHOLDS = {"excess": 1.02, "white_p": 0.01, "harmonic_ratio": HARMONIC_RATIO}

#: The detection rule of :func:`analyse_residuals`, as stated in its output.
DETECTION_RULE = ("discrepancy when some channel has residual_rms / noise_floor > {excess} "
                  "and is not zero-mean white (Ljung-Box about zero, p <= {white_p})")


def _fmt_p(p):
    if p == 0.0:
        return "< 1e-300"
    return f"= {p:.2g}"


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
            "noise_floor": plain_list(self.noise_floor),
            "residual_rms": plain_list(self.residual_rms),
            "residual_mean": plain_list(self.residual_mean),
            "excess": plain_list(self.excess),
            "misfit_beyond_noise": plain_list(self.misfit_beyond_noise),
            "ljung_box": [{"Q": plain_float(q), "p": plain_float(p)} for q, p in self.ljung_box],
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
