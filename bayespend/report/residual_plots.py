"""Figures of residuals: over time, and their tests (autocorrelation, spectrum, cross-correlations).

What :mod:`bayespend.analysis.residuals` and its tests
(:mod:`bayespend.analysis.whiteness`, :mod:`bayespend.analysis.regressors`)
compute of the residuals of a fit, drawn: whether they are the measurement
noise or hold something the model lacks.  Its own module because the
residual tests share their checks of the input and their colours, and none
of the other figures need them.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from ..analysis.whiteness import (
    autocorrelation,
    residual_spectrum,
    running_mean_sd,
    spectrum_nperseg,
    white_noise_psd,
)
from .figure import (
    BAND_COLOR,
    PAGE_WIDTH,
    MEASUREMENT_COLOR,
    SIMULATION_COLOR,
    align_ylabels,
    channel_label,
    new_figure,
    on_record_grid,
    stacked_axes,
    time_mask,
    unique_legend,
)

__all__ = [
    "plot_cross_correlations",
    "plot_residual_analysis",
    "plot_residual_autocorrelation",
    "plot_residual_spectrum",
    "plot_residuals",
]


#: Residual series longer than this are drawn light, under their running mean
#: and sd: a line through tens of thousands of noisy samples is a solid block
#: that hides a drift or a repeating shape.
LONG_SERIES = 2000


def draw_residual_series(ax, times, residuals_deg, *, lw=0.6):
    """The residual of one channel over time: the samples, and for a long series its trend.

    Up to :data:`LONG_SERIES` samples: one black line (``"residual"``).
    Longer: that line light grey, under the running mean (black,
    ``"running mean"``) and a band of plus and minus one running sd (blue,
    ``"running sd"``) over windows of 1/200 of the series, at least 25
    samples: a slow drift well under the noise shows in the mean.
    """
    if residuals_deg.size <= LONG_SERIES:
        ax.plot(times, residuals_deg, color=SIMULATION_COLOR, lw=lw, label="residual")
        return
    ax.plot(times, residuals_deg, color="0.75", lw=0.4, label="residual", zorder=1)
    window = max(25, residuals_deg.size // 200)
    centre, mean, sd = running_mean_sd(residuals_deg, window)
    keep = slice(None, None, max(1, window // 5))  # a few points per window are enough to draw
    t = times[centre][keep]
    ax.fill_between(t, (mean - sd)[keep], (mean + sd)[keep], color=BAND_COLOR, alpha=0.3, lw=0,
                    label="running sd", zorder=2)
    ax.plot(t, mean[keep], color=SIMULATION_COLOR, lw=1.0, label="running mean", zorder=3)


def plot_residuals(record, residuals, *, noise_floor=None, t_window=None, fig=None):
    """Residuals of each channel over time, in degrees.

    Parameters
    ----------
    record : Record
        Supplies the time grid ``times`` shape (n_samples,) and n_links.
    residuals : ndarray, shape (n_samples, n_links)
        Measurement minus simulation (rad) on the record's grid, as returned
        by ``LogPosterior.residuals``.
    noise_floor : float or ndarray, shape (n_links,), optional
        Noise sd (rad), shared or per channel; dashed lines are drawn at
        plus and minus twice it.
    t_window : (float, float), optional
        Time range to show (s).
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per channel; the residual line is labelled ``"residual"``,
        the floor lines ``"+2 sd"`` and ``"-2 sd"``.  Over
        :data:`LONG_SERIES` samples shown, the residual is drawn light under
        its running mean (``"running mean"``) and sd band (``"running sd"``).
    """
    n = record.n_links
    residuals = on_record_grid("residuals", residuals, record)
    if noise_floor is not None:
        noise_floor = np.broadcast_to(np.asarray(noise_floor, dtype=float), (n,))
        if np.any(noise_floor < 0) or not np.all(np.isfinite(noise_floor)):
            raise ValueError(f"noise_floor must be finite and >= 0, got {noise_floor}")
    shown = time_mask(record.times, t_window)
    fig, axes = stacked_axes(fig, n)
    for i, ax in enumerate(axes):
        ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        draw_residual_series(ax, record.times[shown], np.rad2deg(residuals[shown, i]))
        if noise_floor is not None:
            floor = 2 * np.rad2deg(noise_floor[i])
            ax.axhline(floor, color="tab:red", ls="--", lw=0.9, label="+2 sd")
            ax.axhline(-floor, color="tab:red", ls="--", lw=0.9, label="-2 sd")
        ax.set_ylabel(rf"$\Delta\psi_{i + 1}$ (deg)")
    axes[-1].set_xlabel("t (s)")
    if not fig.legends:
        named = {"residual": "residual", "running mean": "running mean",
                 "running sd": r"$\pm$1 running sd", "+2 sd": r"$\pm$2 noise sd"}
        handles, labels = axes[0].get_legend_handles_labels()
        shown_labels = [(h, named[label]) for h, label in zip(handles, labels) if label in named]
        if len(shown_labels) > 1:
            fig.legend(*zip(*shown_labels), loc="outside upper center", frameon=False,
                       ncols=len(shown_labels))
    return fig


# --------------------------------------------------------------------------- residual tests


WHITE_COLOR = "tab:red"
HARMONIC_COLOR = "tab:green"


def _residual_array(residuals, n_samples=None):
    """`residuals` as a finite float array of shape (n_samples, n_links); 1-D is one channel."""
    array = np.asarray(residuals, dtype=float)
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2 or array.shape[1] < 1:
        raise ValueError("residuals must have shape (n_samples, n_links), "
                         f"got {np.shape(residuals)}")
    if n_samples is not None and array.shape[0] != n_samples:
        raise ValueError(f"residuals must have shape ({n_samples}, n_links) to match times, "
                         f"got {array.shape}")
    if array.shape[0] < 2:
        raise ValueError(f"residuals need at least 2 samples, got {array.shape[0]}")
    if not np.all(np.isfinite(array)):
        raise ValueError("residuals must be finite")
    return array


def _per_channel(name, value, n):
    """A scalar or length-n value as a finite, non-negative float array of shape (n,)."""
    array = np.asarray(value, dtype=float)
    if array.ndim > 1 or (array.ndim == 1 and array.size not in (1, n)):
        raise ValueError(f"{name} must be a float or have shape ({n},), got shape {array.shape}")
    array = np.broadcast_to(array.reshape(-1) if array.ndim else array, (n,))
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {array}")
    return array


def plot_residual_autocorrelation(residuals, *, max_lag=None, fig=None):
    """Autocorrelation of each residual channel with the white-noise band.

    For white residuals of n samples the sample autocorrelation at any lag
    k >= 1 is approximately normal with sd ``1 / sqrt(n)``: about 95 % of the
    lags fall within ``+-1.96 / sqrt(n)``.  A model error is smooth and
    stays far outside the band over many lags.

    Parameters
    ----------
    residuals : ndarray, shape (n_samples, n_links)
        Measured minus simulated angles (rad); a 1-D array is one channel.
    max_lag : int, optional
        Largest lag (samples), ``1 <= max_lag < n_samples``; default
        ``min(50, n_samples - 1)``.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per channel sharing the lag axis.  In each, the line labelled
        ``"autocorrelation"`` holds lags 0..max_lag and
        :func:`bayespend.analysis.whiteness.autocorrelation` of the channel (NaN for a
        constant channel); the lines ``"+1.96/sqrt(n)"`` and ``"-1.96/sqrt(n)"``
        bound the white-noise band.
    """
    residuals = _residual_array(residuals)
    n, n_links = residuals.shape
    if max_lag is None:
        max_lag = min(50, n - 1)
    if isinstance(max_lag, bool) or int(max_lag) != max_lag or not 1 <= max_lag <= n - 1:
        raise ValueError(f"max_lag must be an integer in [1, n_samples - 1 = {n - 1}], "
                         f"got {max_lag!r}")
    max_lag = int(max_lag)
    lags = np.arange(max_lag + 1)
    band = 1.96 / np.sqrt(n)
    fig, axes = stacked_axes(fig, n_links, height=1.2)
    for i, ax in enumerate(axes):
        acf = autocorrelation(residuals[:, i], max_lag=max_lag)
        ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        ax.axhspan(-band, band, color=WHITE_COLOR, alpha=0.08, lw=0, zorder=0)
        ax.axhline(band, color=WHITE_COLOR, ls="--", lw=0.9, label="+1.96/sqrt(n)")
        ax.axhline(-band, color=WHITE_COLOR, ls="--", lw=0.9, label="-1.96/sqrt(n)")
        ax.plot(lags, acf, color=SIMULATION_COLOR, lw=0.9, marker="o", ms=2.0,
                label="autocorrelation")
        ax.set_ylabel(rf"acf {channel_label(i)}")
        low = np.nanmin(acf) if np.any(np.isfinite(acf)) else 0.0
        ax.set_ylim(min(-2.0 * band, low - 0.05), 1.05)
    axes[-1].set_xlim(0, max_lag)
    axes[-1].set_xlabel("lag (samples)")
    align_ylabels(fig, axes)
    if not fig.legends:
        handles = [line for label in ("autocorrelation", "+1.96/sqrt(n)")
                   for line in axes[0].lines if line.get_label() == label]
        fig.legend(handles, ["autocorrelation", r"white noise, 95%: $\pm1.96/\sqrt{n}$"],
                   loc="outside upper center", frameon=False, ncols=1)
    return fig


def plot_residual_spectrum(times, residuals, *, drive_freq=None, noise_floor=None,
                           n_harmonics=10, flagged=None, nperseg=None, fig=None):
    """Welch power spectral density of each residual channel, in deg^2 / Hz, log scale.

    Parameters
    ----------
    times : ndarray, shape (n_samples,)
        Sample times (s), strictly increasing (a non-uniform grid is
        interpolated, as in :func:`bayespend.analysis.whiteness.residual_spectrum`).
    residuals : ndarray, shape (n_samples, n_links)
        Measured minus simulated angles (rad); a 1-D array is one channel.
    drive_freq : float, optional
        Drive frequency (Hz); its harmonics up to `n_harmonics` (and up to the
        Nyquist frequency) are marked by vertical lines.
    noise_floor : float or ndarray, shape (n_links,), optional
        Measurement-noise sd (rad), shared or per channel (e.g.
        ``ResidualAnalysis.noise_floor``).  A horizontal line marks the
        level :func:`bayespend.analysis.whiteness.white_noise_psd` ``= 2 sd^2 dt`` (dt the
        median spacing) that white noise of that sd would give: a model that explains
        everything but the noise has a spectrum scattered about it; power
        above it is misfit beyond noise.
    n_harmonics : int
        Number of drive harmonics marked (as in
        :func:`bayespend.analysis.whiteness.harmonic_peaks`).
    flagged : ndarray of bool, shape (n_flagged, n_links), optional
        Harmonics 1..n_flagged that stand out, per channel, e.g.
        ``HarmonicPeaks.flagged``: their lines are drawn solid and labelled
        ``"flagged harmonic"``.  Needs `drive_freq`.
    nperseg : int, optional
        Welch segment length; by default that of
        :func:`bayespend.analysis.residuals.analyse_residuals`,
        :func:`bayespend.analysis.whiteness.spectrum_nperseg`.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per channel sharing the frequency axis, log y.  In each, the
        line labelled ``"spectrum"`` holds the frequencies (Hz) and the power
        (rad^2 / Hz converted to deg^2 / Hz) of
        :func:`bayespend.analysis.whiteness.residual_spectrum`, without the
        zero-frequency bin (which the segment detrending empties); the lines
        ``"drive harmonic"`` (or ``"flagged harmonic"``) are at
        ``h * drive_freq``; the line
        ``"white noise at floor"`` at ``2 (floor in deg)^2 dt``.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1:
        raise ValueError(f"times must have shape (n_samples,), got {times.shape}")
    residuals = _residual_array(residuals, n_samples=times.size)
    n, n_links = residuals.shape
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise ValueError("times must be finite and strictly increasing")
    dt = float(np.median(np.diff(times)))
    if drive_freq is not None and not (np.isfinite(drive_freq) and drive_freq > 0):
        raise ValueError(f"drive_freq must be a positive number, got {drive_freq!r}")
    if isinstance(n_harmonics, bool) or int(n_harmonics) != n_harmonics or n_harmonics < 1:
        raise ValueError(f"n_harmonics must be a positive integer, got {n_harmonics!r}")
    if noise_floor is not None:
        noise_floor = _per_channel("noise_floor", noise_floor, n_links)
    if flagged is not None:
        if drive_freq is None:
            raise ValueError("flagged needs drive_freq")
        flagged = np.asarray(flagged, dtype=bool)
        if flagged.ndim != 2 or flagged.shape[1] != n_links:
            raise ValueError(f"flagged must have shape (n_flagged, {n_links}), "
                             f"got {flagged.shape}")
    if nperseg is None:
        nperseg = spectrum_nperseg(n, dt, drive_freq)
    freqs, power = residual_spectrum(residuals, times, nperseg=nperseg)
    freqs, power = freqs[1:], np.rad2deg(np.rad2deg(power[1:]))  # rad^2 -> deg^2
    harmonics = []
    if drive_freq is not None:
        harmonics = [h for h in range(1, int(n_harmonics) + 1) if h * drive_freq <= freqs[-1]]
    fig, axes = stacked_axes(fig, n_links, height=1.5)
    for i, ax in enumerate(axes):
        for h in harmonics:
            if flagged is not None and h <= flagged.shape[0] and flagged[h - 1, i]:
                ax.axvline(h * drive_freq, color=WHITE_COLOR, ls="-", lw=1.2,
                           label="flagged harmonic", zorder=1)
            else:
                ax.axvline(h * drive_freq, color=HARMONIC_COLOR, ls=":", lw=0.9,
                           label="drive harmonic", zorder=1)
        ax.plot(freqs, power[:, i], color=SIMULATION_COLOR, lw=0.8, label="spectrum", zorder=2)
        if noise_floor is not None:
            level = white_noise_psd(np.rad2deg(noise_floor[i]), dt)
            ax.axhline(level, color=WHITE_COLOR, ls="--", lw=1.0, label="white noise at floor",
                       zorder=3)
        ax.set_yscale("log")
        ax.set_ylabel(rf"PSD {channel_label(i)}" "\n" r"(deg$^2$/Hz)")
    axes[-1].set_xlim(0.0, freqs[-1])
    axes[-1].set_xlabel("f (Hz)")
    align_ylabels(fig, axes)
    unique_legend(fig, axes, ncols=2)
    return fig


def plot_cross_correlations(cross, *, top=6, dt=None, fig=None):
    """The regressors each residual channel correlates with most, as horizontal bars.

    Parameters
    ----------
    cross : CrossCorrelations
        From :func:`bayespend.analysis.regressors.cross_correlations` (or
        ``ResidualAnalysis.cross``): ``max_abs``, ``value`` and ``lag`` of shape
        (n_links, n_regressors).
    top : int
        Number of regressors shown per channel (fewer when there are fewer
        non-constant ones).
    dt : float, optional
        Sample spacing (s); when given, lags are quoted in s, else in samples.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per channel.  The bars (one ``BarContainer`` labelled
        ``"correlation"``) are the signed correlation ``value`` at the best lag
        of the `top` regressors by ``max_abs``, the largest at the top (y =
        top - 1 down to 0); the y tick labels are the regressor names, with
        the lag appended when it is not 0.  Bars beyond the white level are
        dark, the others grey; the lines ``"+white level"`` and
        ``"-white level"`` are at ``+-cross.white_level``.  A channel without
        any non-constant regressor says so in its panel.
    """
    for attr in ("names", "max_abs", "value", "lag", "white_level", "ranked"):
        if not hasattr(cross, attr):
            raise ValueError(f"cross must be a CrossCorrelations, it has no {attr!r}")
    if isinstance(top, bool) or int(top) != top or top < 1:
        raise ValueError(f"top must be a positive integer, got {top!r}")
    top = int(top)
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    max_abs = np.asarray(cross.max_abs, dtype=float)
    if max_abs.ndim != 2 or max_abs.shape[1] != len(cross.names):
        raise ValueError(f"cross.max_abs must have shape (n_links, {len(cross.names)}), "
                         f"got {max_abs.shape}")
    n_links = max_abs.shape[0]
    if n_links < 1:
        raise ValueError("cross holds no channel")
    white = float(cross.white_level)
    shown = [cross.ranked(i, top=top) for i in range(n_links)]
    n_rows = max(1, max(len(s) for s in shown))
    longest = max((len(str(name)) for name in cross.names), default=4)
    fig, axes = stacked_axes(fig, n_links, height=0.5 + 0.28 * n_rows,
                        width=max(6.0, 4.5 + 0.09 * longest))
    values = [np.asarray(cross.value, dtype=float)[i, s] for i, s in enumerate(shown)]
    reach = max([white] + [float(np.max(np.abs(v))) for v in values if v.size])
    for i, ax in enumerate(axes):
        picked = shown[i]
        y = np.arange(picked.size)[::-1]
        if picked.size:
            v = values[i]
            colors = [SIMULATION_COLOR if abs(c) > white else MEASUREMENT_COLOR for c in v]
            ax.barh(y, v, height=0.7, color=colors, label="correlation")
            labels = []
            for j in picked:
                name, lag = str(cross.names[j]), int(cross.lag[i, j])
                if lag:
                    name += f" (lag {lag * dt:+.3g} s)" if dt is not None else f" (lag {lag:+d})"
                labels.append(name)
            ax.set_yticks(y, labels, fontsize=8)
        else:
            ax.set_yticks([])
            ax.text(0.5, 0.5, "no non-constant regressor", transform=ax.transAxes,
                    ha="center", va="center", fontsize=9, color="0.4")
        ax.axvline(0.0, color="0.7", lw=0.8, zorder=0)
        ax.axvline(white, color=WHITE_COLOR, ls="--", lw=0.9, label="+white level")
        ax.axvline(-white, color=WHITE_COLOR, ls="--", lw=0.9, label="-white level")
        ax.set_ylim(-0.6, n_rows - 0.4)
        ax.set_ylabel(channel_label(i))
    axes[-1].set_xlim(-1.1 * reach, 1.1 * reach)
    axes[-1].set_xlabel("correlation at the best lag")
    if not fig.legends:
        handles = [line for line in axes[0].lines if line.get_label() == "+white level"]
        fig.legend(handles, [rf"white level $\pm4/\sqrt{{n}}$ = $\pm${white:.3g}"],
                   loc="outside upper center", frameon=False)
    return fig


#: Behind a number written over a curve: readable where the curve runs under it.
_TEXT_BOX = {"facecolor": "white", "alpha": 0.85, "linewidth": 0, "pad": 1.5}


def plot_residual_analysis(times, residuals, analysis, *, max_lag=None, top=6, fig=None):
    """One-figure summary of a :class:`~bayespend.analysis.residuals.ResidualAnalysis`.

    One panel per channel in each of three blocks: the autocorrelation
    with its white-noise band (:func:`plot_residual_autocorrelation`, the
    Ljung-Box p-value written in the panel); the spectrum with the level of
    white noise at the analysis's noise floor and the drive harmonics
    (:func:`plot_residual_spectrum`, the ratio rms / floor written in the
    panel; harmonics the analysis flagged drawn solid and labelled
    ``"flagged harmonic"``); and, when the analysis has them, the
    cross-correlations (:func:`plot_cross_correlations`).  The first two
    side by side, the cross-correlations under them across the figure's
    width.  The title is the verdict.

    Parameters
    ----------
    times : ndarray, shape (n_samples,)
        The times the analysis was made on (s).
    residuals : ndarray, shape (n_samples, n_links)
        The residuals the analysis was made of (rad).
    analysis : ResidualAnalysis
        From :func:`bayespend.analysis.residuals.analyse_residuals`.
    max_lag : int, optional
        Of the autocorrelation column.
    top : int
        Of the cross-correlation column.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the subfigures of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        With 2 subfigures (autocorrelation, spectrum) or 3 (and
        cross-correlations), each holding n_links axes, so ``fig.axes`` has
        2 or 3 times n_links axes.
    """
    for attr in ("noise_floor", "n_samples", "dt", "harmonics", "cross", "ljung_box", "excess"):
        if not hasattr(analysis, attr):
            raise ValueError(f"analysis must be a ResidualAnalysis, it has no {attr!r}")
    n_links = int(np.size(analysis.noise_floor))
    residuals = _residual_array(residuals)
    if residuals.shape != (analysis.n_samples, n_links):
        raise ValueError(f"residuals must have the analysis's shape "
                         f"({analysis.n_samples}, {n_links}), got {residuals.shape}")
    n_columns = 3 if analysis.cross is not None else 2
    # The autocorrelation and the spectrum side by side, the cross-correlations
    # under them at the page's width: three columns in one page's width left
    # no room for the regressors' names at a readable size.
    top_height = 0.6 + 1.4 * n_links
    cross_height = n_links * (0.3 + 0.22 * top) if n_columns == 3 else 0.0
    if fig is None:
        fig = new_figure((PAGE_WIDTH, 0.4 + top_height + cross_height))
    if not fig.axes and not fig.subfigs:
        rows = fig.add_gridspec(2 if n_columns == 3 else 1, 2,
                                height_ratios=[top_height, cross_height] if n_columns == 3 else None)
        subfigs = [fig.add_subfigure(rows[0, 0]), fig.add_subfigure(rows[0, 1])]
        if n_columns == 3:
            subfigs.append(fig.add_subfigure(rows[1, :]))
    elif (len(fig.subfigs) == n_columns and len(fig.axes) == n_columns * n_links
          and all(len(s.axes) == n_links for s in fig.subfigs)):
        subfigs = list(fig.subfigs)
    else:
        raise ValueError(f"fig holds {len(fig.axes)} axes in {len(fig.subfigs)} subfigures, this "
                         f"plot needs {n_columns} subfigures of {n_links} axes: pass an empty "
                         "figure, one from the same plot, or none")
    drive_freq = analysis.harmonics.drive_freq if analysis.harmonics is not None else None

    plot_residual_autocorrelation(residuals, max_lag=max_lag, fig=subfigs[0])
    for i, ax in enumerate(subfigs[0].axes):
        p = analysis.ljung_box[i][1]
        text = "< 1e-300" if p == 0.0 else f"= {p:.2g}"
        ax.text(0.99, 0.92, f"Ljung-Box p {text}", transform=ax.transAxes, ha="right",
                va="top", fontsize=8, bbox=_TEXT_BOX)

    harmonics = analysis.harmonics
    plot_residual_spectrum(times, residuals, drive_freq=drive_freq,
                           noise_floor=analysis.noise_floor,
                           n_harmonics=10 if harmonics is None else harmonics.harmonics.size,
                           flagged=None if harmonics is None else harmonics.flagged,
                           fig=subfigs[1])
    for i, ax in enumerate(subfigs[1].axes):
        ax.text(0.99, 0.92, f"rms / floor = {analysis.excess[i]:.3g}", transform=ax.transAxes,
                ha="right", va="top", fontsize=8, bbox=_TEXT_BOX)

    if analysis.cross is not None:
        plot_cross_correlations(analysis.cross, top=top, dt=analysis.dt, fig=subfigs[2])
    titles = ["autocorrelation", "spectrum", "cross-correlation"]
    for subfig, title in zip(subfigs, titles):
        subfig.axes[0].set_title(title, fontsize=10)

    if analysis.discrepancy_detected:
        channels = ", ".join(str(c) for c in analysis.detected_channels)
        verdict = f"discrepancy detected in channel(s) {channels}"
    else:
        verdict = "no discrepancy beyond the noise"
    fig.suptitle(verdict)
    return fig
