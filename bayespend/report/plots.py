"""Plots: every figure bayespend makes.  Each takes an optional figure, returns it, never shows it.

The figures of every concept are here -- records and fits, posterior
samples, covariance, residual diagnostics, ranked causes, chaos (the
bifurcation diagram, the reference study's response) -- and only figures:
what a plot shows is computed by the module of its concept
(:mod:`bayespend.analysis.residuals`, :mod:`bayespend.simulation.chaos`, ...) and drawn here.

Figures are built with :class:`matplotlib.figure.Figure` directly, not with
pyplot, so they need no display and leave no global state behind:
``fig.savefig("out.png")`` works on a headless machine.  matplotlib is
imported only here, inside the functions.

Angles are passed in radians, as everywhere in bayespend, and drawn in
degrees.  The style is that of the reference figures: the links stacked over
a time window, measurement in grey, simulation in black over it.

Passing ``fig``: an empty figure is filled; a figure that already holds
exactly the axes a function makes (for instance from an earlier call of the
same function) is drawn into again, over what is there; any other figure is
refused with a ValueError rather than overdrawn.
"""

from __future__ import annotations

import numpy as np

from ..analysis.residuals import (
    autocorrelation,
    residual_spectrum,
    running_mean_sd,
    spectrum_nperseg,
    white_noise_psd,
)

__all__ = [
    "plot_autocorrelation",
    "plot_bifurcation",
    "plot_causes",
    "plot_corner",
    "plot_correlation",
    "plot_cross_correlations",
    "plot_eigenspectrum",
    "plot_fit",
    "plot_heldout",
    "plot_identifiability",
    "plot_path",
    "plot_power_curves",
    "plot_predictive",
    "plot_rank_histograms",
    "plot_record",
    "plot_reference_response",
    "plot_residual_analysis",
    "plot_residual_autocorrelation",
    "plot_residual_spectrum",
    "plot_residuals",
    "plot_traces",
]

MEASUREMENT_COLOR = "0.6"
SIMULATION_COLOR = "k"
BAND_COLOR = "tab:blue"


# --------------------------------------------------------------------------- helpers

def _new_figure(figsize, *, layout="constrained"):
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout=layout)


def _figure(fig, n_rows, *, height=1.8, width=8.0, sharex=True):
    """A figure with `n_rows` stacked axes: `fig` itself, filled, or a new one.

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : list of matplotlib.axes.Axes, length n_rows
    """
    if fig is None:
        fig = _new_figure((width, 0.6 + height * n_rows))
    if len(fig.axes) == n_rows:
        return fig, list(fig.axes)
    if fig.axes:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {n_rows}: "
                         "pass an empty figure, one from the same plot, or none")
    axes = fig.subplots(n_rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def _align_ylabels(fig, axes):
    """Put the y labels of stacked ``axes`` at one distance from their left edges.

    What ``fig.align_ylabels(axes)`` gives, at a fraction of its cost: that
    makes every axes measure the tick labels of all the others at every
    draw (constrained layout draws several times), quadratic in the panels,
    half the saving time of a 13-panel figure.  Here the widest tick label
    is measured once, when the plot is made.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.transforms import ScaledTranslation

    # One renderer for all the labels (without one, each label makes its own).
    root = fig.figure
    canvas = root.canvas if isinstance(root.canvas, FigureCanvasAgg) else FigureCanvasAgg(root)
    renderer = canvas.get_renderer()
    widths = [label.get_window_extent(renderer).width / fig.dpi  # inches
              for ax in axes for label in ax.get_yticklabels() if label.get_text()]
    for ax in axes:
        ticks = ax.yaxis.get_major_ticks()
        pad = (ticks[0].get_pad() if ticks else 0.0) + ax.yaxis.labelpad  # points
        offset = max(widths, default=0.0) + pad / 72.0
        ax.yaxis.set_label_coords(0.0, 0.5, transform=ax.transAxes + ScaledTranslation(
            -offset, 0.0, fig.dpi_scale_trans))


def _single_axes(fig, figsize, *, n_axes=1):
    """The one axes of a single-panel plot (which may add `n_axes - 1` colorbars)."""
    if fig is None:
        fig = _new_figure(figsize)
    if not fig.axes:
        return fig, fig.add_subplot()
    if len(fig.axes) == n_axes:
        return fig, fig.axes[0]
    raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {n_axes}: "
                     "pass an empty figure, one from the same plot, or none")


def _names(names, n_dim, what):
    names = [str(n) for n in names]
    if len(names) != n_dim:
        raise ValueError(f"names: {len(names)} given for {n_dim} {what}")
    return names


def _chain(chain):
    chain = np.asarray(chain, dtype=float)
    if chain.ndim != 3:
        raise ValueError(f"chain must have shape (n_steps, n_walkers, n_dim), got {chain.shape}")
    return chain


def _time_mask(times, t_window):
    lo, hi = t_window if t_window is not None else (times[0], times[-1])
    if not lo < hi:
        raise ValueError(f"t_window must be (t0, t1) with t0 < t1, got {t_window!r}")
    shown = (times >= lo) & (times <= hi)
    if not shown.any():
        raise ValueError(f"t_window {t_window!r} holds no sample of the record "
                         f"({times[0]:g} to {times[-1]:g} s)")
    return shown


def _on_record_grid(name, value, record, extra_leading=()):
    """`value` as a float array of shape extra_leading + (n_samples, n_links)."""
    array = np.asarray(value, dtype=float)
    expected = tuple(extra_leading) + (record.times.size, record.n_links)
    if array.ndim != len(expected) or array.shape[-2:] != expected[-2:]:
        shape = ("(n_draws, " if extra_leading else "(") + "n_samples, n_links)"
        raise ValueError(f"{name} must have shape {shape} on the record's grid "
                         f"(n_samples={record.times.size}, n_links={record.n_links}), "
                         f"got {array.shape}")
    return array


def _figure_legend(fig, axes, ncols):
    """One legend above the panels, from the first panel's labelled artists."""
    if fig.legends:  # drawn into again: keep the first legend
        return
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", frameon=False, ncols=ncols)


def _link_label(i):
    return rf"$\psi_{i + 1}$ (deg)"


# --------------------------------------------------------------------------- records

def plot_record(record, *, simulation=None, t_window=None, fig=None):
    """Link angles over time, in the style of the reference figures.

    The measurement is drawn in grey, a simulation (if given) in black over it.

    Parameters
    ----------
    record : Record
        ``times`` shape (n_samples,), ``angles`` shape (n_samples, n_links), rad.
    simulation : SimulationResult, optional
        A simulation on the record's time grid (or any grid): ``times`` shape
        (n_times,), ``angles`` shape (n_times, n_links), rad.
    t_window : (float, float), optional
        Time range to show (s).
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per link, angles in degrees.
    """
    n = record.n_links
    fig, axes = _figure(fig, n)
    shown = _time_mask(record.times, t_window)
    lo, hi = record.times[shown][[0, -1]]
    for i, ax in enumerate(axes):
        ax.plot(record.times[shown], np.rad2deg(record.angles[shown, i]),
                color=MEASUREMENT_COLOR, lw=1.2, label="measurement")
        if simulation is not None:
            sim_shown = (simulation.times >= lo) & (simulation.times <= hi)
            ax.plot(simulation.times[sim_shown], np.rad2deg(simulation.angles[sim_shown, i]),
                    color=SIMULATION_COLOR, lw=0.8, label="simulation")
        ax.set_ylabel(_link_label(i))
    axes[-1].set_xlabel("t (s)")
    if simulation is not None:
        _figure_legend(fig, axes, ncols=2)
    return fig


def plot_predictive(record, *, best=None, bands=None, t_window=None, levels=(0.5, 0.9),
                    fig=None):
    """Posterior predictive check: measurement, best fit and quantile bands.

    One panel per link.  The measurement is drawn in grey, the posterior
    predictive bands shaded over it (widest level lightest), the best-fit
    simulation in black on top.

    Parameters
    ----------
    record : Record
        ``times`` shape (n_samples,), ``angles`` shape (n_samples, n_links), rad.
    best : ndarray, shape (n_samples, n_links), or SimulationResult, optional
        The best-fit simulated angles (rad) on the record's time grid; a
        SimulationResult may be on any grid.
    bands : ndarray, shape (n_draws, n_samples, n_links), optional
        Simulated angles (rad) on the record's grid, one trajectory per
        posterior draw.  Failed simulations (NaN) are left out of the quantiles.
    t_window : (float, float), optional
        Time range to show (s).
    levels : sequence of float in (0, 1)
        Central probability of each band: level ``p`` shades between the
        ``(1 - p) / 2`` and ``(1 + p) / 2`` quantiles over the draws.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per link, angles in degrees.  Band artists are labelled
        ``"90% band"`` etc., measurement ``"measurement"``, best fit ``"best fit"``.
    """
    from matplotlib.colors import to_rgba

    n = record.n_links
    shown = _time_mask(record.times, t_window)
    times = record.times[shown]
    levels = sorted((float(p) for p in levels), reverse=True)  # widest drawn first
    if any(not 0.0 < p < 1.0 for p in levels):
        raise ValueError(f"levels must lie in (0, 1), got {levels}")
    if bands is not None:
        bands = _on_record_grid("bands", bands, record, extra_leading=(None,))[:, shown, :]
        if bands.shape[0] < 2:
            raise ValueError("bands needs at least 2 draws")
    if best is not None and not hasattr(best, "angles"):
        best = _on_record_grid("best", best, record)
    fig, axes = _figure(fig, n)
    for i, ax in enumerate(axes):
        ax.plot(times, np.rad2deg(record.angles[shown, i]), color=MEASUREMENT_COLOR, lw=1.2,
                label="measurement", zorder=1)
        if bands is not None:
            degrees = np.rad2deg(bands[:, :, i])
            for k, p in enumerate(levels):
                low, high = np.nanquantile(degrees, [(1 - p) / 2, (1 + p) / 2], axis=0)
                alpha = 0.25 + 0.35 * (k + 1) / len(levels)
                ax.fill_between(times, low, high, color=to_rgba(BAND_COLOR, alpha), lw=0,
                                label=f"{100 * p:g}% band", zorder=2)
        if best is not None:
            if hasattr(best, "angles"):
                lo, hi = times[0], times[-1]
                in_window = (best.times >= lo) & (best.times <= hi)
                ax.plot(best.times[in_window], np.rad2deg(best.angles[in_window, i]),
                        color=SIMULATION_COLOR, lw=0.8, label="best fit", zorder=3)
            else:
                ax.plot(times, np.rad2deg(best[shown, i]), color=SIMULATION_COLOR, lw=0.8,
                        label="best fit", zorder=3)
        ax.set_ylabel(_link_label(i))
    axes[-1].set_xlabel("t (s)")
    if best is not None or bands is not None:
        _figure_legend(fig, axes, ncols=2 + len(levels))
    return fig


#: Residual series longer than this are drawn light, under their running mean
#: and sd: a line through tens of thousands of noisy samples is a solid block
#: that hides a drift or a repeating shape.
LONG_SERIES = 2000


def _draw_residual_series(ax, times, residuals_deg, *, lw=0.6):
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
    residuals = _on_record_grid("residuals", residuals, record)
    if noise_floor is not None:
        noise_floor = np.broadcast_to(np.asarray(noise_floor, dtype=float), (n,))
        if np.any(noise_floor < 0) or not np.all(np.isfinite(noise_floor)):
            raise ValueError(f"noise_floor must be finite and >= 0, got {noise_floor}")
    shown = _time_mask(record.times, t_window)
    fig, axes = _figure(fig, n)
    for i, ax in enumerate(axes):
        ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        _draw_residual_series(ax, record.times[shown], np.rad2deg(residuals[shown, i]))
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


# --------------------------------------------------------------------------- chaos

def plot_bifurcation(sweep, *, fig=None):
    """Bifurcation diagram: section angles of each link and the Lyapunov exponent vs frequency.

    Parameters
    ----------
    sweep : sequence of SweepPoint
        As returned by :func:`bayespend.simulation.chaos.bifurcation_sweep`.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links + 1 axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per link (section angles in degrees, one dot per point)
        over a panel of the Lyapunov exponent (1/s), periodic frequencies
        marked with open circles, the others filled.
    """
    if len(sweep) == 0:
        raise ValueError("sweep is empty")
    n = sweep[0].section_angles.shape[1]
    fig, axes = _figure(fig, n + 1, height=1.6)
    for i, ax in enumerate(axes[:-1]):
        for point in sweep:
            angles = np.rad2deg(point.section_angles[:, i])
            ax.plot(np.full(angles.size, point.freq), angles, ".", ms=1.5, mew=0,
                    color=SIMULATION_COLOR)
        ax.set_ylim(-180, 180)
        ax.set_yticks([-180, -90, 0, 90, 180])
        ax.set_ylabel(_link_label(i))
    freqs = np.array([p.freq for p in sweep])
    lyap = np.array([p.lyapunov for p in sweep])
    periodic = np.array([p.periodic for p in sweep])
    ax = axes[-1]
    ax.axhline(0.0, color="0.7", lw=0.8, zorder=0)
    ax.plot(freqs, lyap, color=SIMULATION_COLOR, lw=0.8)
    ax.plot(freqs[periodic], lyap[periodic], "o", mfc="white", mec=SIMULATION_COLOR, ms=3.5,
            label="periodic")
    ax.plot(freqs[~periodic], lyap[~periodic], "o", color=SIMULATION_COLOR, ms=3.5,
            label="not periodic")
    ax.set_ylabel(r"$\lambda_1$ (1/s)")
    ax.set_xlabel("drive frequency (Hz)")
    if not ax.get_legend():
        ax.legend(loc="best", frameon=False, fontsize=8)
    _align_ylabels(fig, axes)
    return fig


def plot_reference_response(record, simulated_angles, *, t_window=(200.0, 300.0), title=None,
                            fig=None):
    """Simulated link angles over a measurement, as in the reference study's figures.

    Parameters
    ----------
    record : Record
        The measurement: ``times`` shape (n_samples,), ``angles`` shape
        (n_samples, n_links), rad; drawn in grey.
    simulated_angles : ndarray, shape (n_samples, n_links)
        Simulated angles (rad) on the record's grid; drawn in black over it.
    t_window : (float, float)
        Time range shown (s).
    title : str, optional
        Title of the top panel, e.g. the drive frequency.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per link, angles in degrees; lines labelled
        ``"measurement"`` and ``"simulation"``.
    """
    simulated = _on_record_grid("simulated_angles", simulated_angles, record)
    shown = _time_mask(record.times, t_window)
    fig, axes = _figure(fig, record.n_links)
    times = record.times[shown]
    for i, ax in enumerate(axes):
        ax.plot(times, np.rad2deg(record.angles[shown, i]), color=MEASUREMENT_COLOR, lw=1.6,
                label="measurement")
        ax.plot(times, np.rad2deg(simulated[shown, i]), color=SIMULATION_COLOR, lw=0.8,
                label="simulation")
        ax.set_ylabel(_link_label(i))
        ax.margins(x=0)
    axes[-1].set_xlabel("t (s)")
    _figure_legend(fig, axes, ncols=2)
    if title is not None:
        axes[0].set_title(title, loc="left")  # left: the legend sits at the centre
    return fig


# --------------------------------------------------------------------------- samples

def plot_corner(draws, names, *, truths=None, fig=None):
    """Corner plot of posterior draws (``corner.corner``).

    Parameters
    ----------
    draws : ndarray, shape (n_draws, n_dim)
    names : sequence of str, length n_dim
        Axis labels (may hold matplotlib mathtext).
    truths : ndarray, shape (n_dim,), optional
        Reference values, drawn as lines (None entries are skipped).
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_dim * n_dim axes of an earlier call.  The
        figure made here has no layout engine: corner places the axes itself.

    Returns
    -------
    matplotlib.figure.Figure
        n_dim * n_dim axes, the upper triangle hidden.
    """
    import corner

    draws = np.asarray(draws, dtype=float)
    if draws.ndim != 2:
        raise ValueError(f"draws must have shape (n_draws, n_dim), got {draws.shape}")
    n_dim = draws.shape[1]
    names = _names(names, n_dim, "dimensions of draws")
    if truths is not None and len(truths) != n_dim:
        raise ValueError(f"truths: {len(truths)} given for {n_dim} dimensions")
    from matplotlib.ticker import ScalarFormatter

    new = fig is None
    if new:
        # corner's own size is 2 in per panel; large posteriors get smaller panels.
        panel = 2.0 if n_dim <= 6 else max(1.2, 12.0 / n_dim)
        side = panel * n_dim + 1.4
        fig = _new_figure((side, side), layout=None)
    crowded = n_dim > 6
    fig = corner.corner(draws, labels=names, truths=truths, fig=fig,
                        max_n_ticks=3 if crowded else 5, labelpad=0.15 if crowded else 0.0,
                        label_kwargs={"fontsize": 11})
    if crowded:
        for ax in fig.axes:
            ax.tick_params(labelsize=8)
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            formatter = axis.get_major_formatter()
            if isinstance(formatter, ScalarFormatter):
                # A posterior narrow against its value got an offset
                # ("1e-5+1.176e-1") printed over the next panel's label.
                formatter.set_useOffset(False)
    if new:
        # corner sets its margins for its own figure size: fix them in inches here.
        side = fig.get_figwidth()
        fig.subplots_adjust(left=1.2 / side, bottom=1.2 / side, right=1 - 0.3 / side,
                            top=1 - 0.3 / side)
    return fig


def plot_traces(chain, names, *, burn=None, fig=None):
    """Walker traces: one row per parameter, every walker a thin grey line.

    Parameters
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
        As emcee's ``get_chain()``.
    names : sequence of str, length n_dim
    burn : int, optional
        Steps discarded as burn-in, marked by a vertical dashed line.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_dim axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        n_dim axes, each with one line collection of n_walkers segments
        (x the step number, y the walker's value), plus the burn-in line
        (labelled ``"burn-in"``).
    """
    from matplotlib.collections import LineCollection

    chain = _chain(chain)
    n_steps, n_walkers, n_dim = chain.shape
    names = _names(names, n_dim, "parameters of the chain")
    fig, axes = _figure(fig, n_dim, height=1.0)
    steps = np.arange(n_steps, dtype=float)
    alpha = float(np.clip(8.0 / n_walkers, 0.15, 0.7))
    for d, ax in enumerate(axes):
        # One collection, not a line per walker: a tenth of the drawing time
        # of a 13 x 32 panel of traces.
        walkers = np.stack([np.broadcast_to(steps, (n_walkers, n_steps)), chain[:, :, d].T], axis=-1)
        ax.add_collection(LineCollection(walkers, colors="0.3", linewidths=0.4, alpha=alpha))
        ax.autoscale_view()
        if burn is not None:
            ax.axvline(burn, color="tab:red", ls="--", lw=1.0, label="burn-in")
        ax.set_ylabel(names[d])
        ax.margins(x=0)
    axes[-1].set_xlabel("step")
    _align_ylabels(fig, axes)
    return fig


def _walker_mean_autocorrelation(chain):
    """Normalised autocorrelation function of each parameter, averaged over walkers.

    The average of ``emcee.autocorr.function_1d`` over the walkers, the
    function whose sum ``emcee.autocorr.integrated_time`` takes.

    Parameters
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)

    Returns
    -------
    ndarray, shape (n_steps, n_dim)
        Autocorrelation at lag 0, 1, ..., n_steps - 1 (1 at lag 0).
    """
    from emcee.autocorr import function_1d

    chain = _chain(chain)
    n_steps, n_walkers, n_dim = chain.shape
    acf = np.zeros((n_steps, n_dim))
    for d in range(n_dim):
        for w in range(n_walkers):
            acf[:, d] += function_1d(chain[:, w, d])
    return acf / n_walkers


def plot_autocorrelation(chain, names, *, max_lag=None, log_lag=False, fig=None):
    """Autocorrelation function of each parameter with its integrated time.

    Parameters
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
        As emcee's ``get_chain()`` (after burn-in, usually).
    names : sequence of str, length n_dim
    max_lag : int, optional
        Largest lag shown; default ``10 * max(tau)``, at least 50 and at most
        ``n_steps - 1``.
    log_lag : bool
        Logarithmic lag axis (lag 0 is then not shown).
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_dim axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        n_dim axes sharing the lag axis.  In each, the first line is the
        walker-averaged autocorrelation (the mean over walkers of
        ``emcee.autocorr.function_1d``) at lags 0..max_lag; a vertical line
        labelled ``"tau"`` marks the integrated autocorrelation time
        ``emcee.autocorr.integrated_time(chain, tol=0)``, whose value is also
        written in the panel.
    """
    from emcee.autocorr import integrated_time

    chain = _chain(chain)
    n_steps, _, n_dim = chain.shape
    names = _names(names, n_dim, "parameters of the chain")
    # A parameter that never moves (a stuck chain) has a NaN autocorrelation
    # and tau: its panel is left empty, and the others are drawn.
    with np.errstate(invalid="ignore", divide="ignore"):
        acf = _walker_mean_autocorrelation(chain)
        taus = np.atleast_1d(integrated_time(chain, tol=0, quiet=True))
    if max_lag is None:
        finite = taus[np.isfinite(taus)]
        longest = float(finite.max()) if finite.size else 0.0
        max_lag = int(np.clip(np.ceil(10 * longest), 50, n_steps - 1))
    max_lag = int(max_lag)
    if not 1 <= max_lag <= n_steps - 1:
        raise ValueError(f"max_lag must be in [1, n_steps - 1 = {n_steps - 1}], got {max_lag}")
    lags = np.arange(max_lag + 1)
    fig, axes = _figure(fig, n_dim, height=1.0)
    for d, ax in enumerate(axes):
        ax.plot(lags, acf[: max_lag + 1, d], color="k", lw=1.0)
        ax.axhline(0.0, color="0.7", lw=0.8, zorder=0)
        ax.axvline(taus[d], color="tab:red", ls="--", lw=1.0, label="tau")
        ax.text(0.99, 0.92, rf"$\tau$ = {taus[d]:.1f}", transform=ax.transAxes,
                ha="right", va="top", fontsize=9, color="tab:red")
        ax.set_ylabel(names[d])
        shown = acf[: max_lag + 1, d]
        lowest = np.min(shown[np.isfinite(shown)], initial=0.0)
        ax.set_ylim(min(-0.2, lowest - 0.05), 1.05)
        if log_lag:
            ax.set_xscale("log")
    if log_lag:
        axes[-1].set_xlim(1, max_lag)
    else:
        axes[-1].set_xlim(0, max_lag)
    axes[-1].set_xlabel("lag (steps)")
    _align_ylabels(fig, axes)
    return fig


# --------------------------------------------------------------------------- covariance

def plot_correlation(corr, names, *, fig=None):
    """Correlation matrix as an image on a diverging colormap fixed to [-1, 1].

    Parameters
    ----------
    corr : ndarray, shape (n, n)
        Correlation coefficients.
    names : sequence of str, length n
        Tick labels of rows and columns.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the two axes (matrix, colorbar) of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes: the matrix (its image's array is `corr`) and the colorbar.
        Values are written in the cells when n <= 14.
    """
    corr = np.asarray(corr, dtype=float)
    if corr.ndim != 2 or corr.shape[0] != corr.shape[1]:
        raise ValueError(f"corr must be a square matrix, got shape {corr.shape}")
    n = corr.shape[0]
    names = _names(names, n, "rows of corr")
    side = max(4.0, 0.45 * n + 2.0)
    fig, ax = _single_axes(fig, (side + 0.9, side), n_axes=2)
    new = len(fig.axes) == 1
    image = ax.imshow(corr, cmap="RdBu_r", vmin=-1.0, vmax=1.0, interpolation="nearest")
    ax.set_xticks(np.arange(n), names, rotation=90)
    ax.set_yticks(np.arange(n), names)
    ax.tick_params(length=0)
    if n <= 14:
        fontsize = 8 if n <= 10 else 7
        for i in range(n):
            for j in range(n):
                value = corr[i, j]
                ax.text(j, i, f"{value:.2f}", ha="center", va="center", fontsize=fontsize,
                        color="w" if abs(value) > 0.6 else "k")
    if new:
        fig.colorbar(image, ax=ax, shrink=0.8, label="correlation")
    return fig


def plot_eigenspectrum(rel_sds, labels=None, *, fig=None):
    """Posterior standard deviation along each eigen-direction, stiffest to sloppiest.

    Parameters
    ----------
    rel_sds : ndarray, shape (n,)
        Relative sd (> 0) along each eigen-direction of the posterior
        covariance (for instance of log-parameters).  Drawn in increasing
        order, whatever the order given.
    labels : sequence of str, length n, optional
        Text for each direction, in the order of `rel_sds`; written as the
        x tick label under its point.  Without labels the ticks are the ranks.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the one axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One axes with log y; its first line holds the points, x = 0..n-1 and
        y = sorted `rel_sds`.
    """
    rel_sds = np.asarray(rel_sds, dtype=float)
    if rel_sds.ndim != 1 or rel_sds.size == 0:
        raise ValueError(f"rel_sds must have shape (n,), got {rel_sds.shape}")
    if np.any(~(rel_sds > 0)) or not np.all(np.isfinite(rel_sds)):
        raise ValueError("rel_sds must be positive and finite (log scale)")
    n = rel_sds.size
    order = np.argsort(rel_sds, kind="stable")
    if labels is not None:
        labels = _names(labels, n, "eigen-directions")
    longest = max((len(s) for s in labels), default=0) if labels is not None else 0
    fig, ax = _single_axes(fig, (max(5.0, 0.45 * n + 2.0), 3.6 + 0.07 * min(longest, 40)))
    x = np.arange(n)
    ax.plot(x, rel_sds[order], color="k", marker="o", ms=5, lw=0.8)
    ax.set_yscale("log")
    if labels is not None:
        ax.set_xticks(x, [labels[k] for k in order], rotation=45, ha="right",
                      rotation_mode="anchor", fontsize=8)
    else:
        ax.set_xticks(x, [str(k + 1) for k in x])
    ax.grid(True, which="major", color="0.9", lw=0.8)
    ax.set_axisbelow(True)
    ax.set_xlabel("eigen-direction, stiffest to sloppiest")
    ax.set_ylabel("relative sd")
    return fig


# --------------------------------------------------------------------------- residual diagnostics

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


def _unique_legend(fig, axes, ncols=None):
    """One legend above the panels from the labelled artists of all `axes`, each label once."""
    if fig.legends:  # drawn into again: keep the first legend
        return
    seen = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside upper center", frameon=False,
                   ncols=ncols or (len(seen) if len(seen) <= 3 else (len(seen) + 1) // 2))


def _channel_label(i):
    return rf"$\Delta\psi_{i + 1}$"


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
        :func:`bayespend.analysis.residuals.autocorrelation` of the channel (NaN for a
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
    fig, axes = _figure(fig, n_links, height=1.2)
    for i, ax in enumerate(axes):
        acf = autocorrelation(residuals[:, i], max_lag=max_lag)
        ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        ax.axhspan(-band, band, color=WHITE_COLOR, alpha=0.08, lw=0, zorder=0)
        ax.axhline(band, color=WHITE_COLOR, ls="--", lw=0.9, label="+1.96/sqrt(n)")
        ax.axhline(-band, color=WHITE_COLOR, ls="--", lw=0.9, label="-1.96/sqrt(n)")
        ax.plot(lags, acf, color=SIMULATION_COLOR, lw=0.9, marker="o", ms=2.0,
                label="autocorrelation")
        ax.set_ylabel(rf"acf {_channel_label(i)}")
        low = np.nanmin(acf) if np.any(np.isfinite(acf)) else 0.0
        ax.set_ylim(min(-2.0 * band, low - 0.05), 1.05)
    axes[-1].set_xlim(0, max_lag)
    axes[-1].set_xlabel("lag (samples)")
    _align_ylabels(fig, axes)
    if not fig.legends:
        handles = [line for label in ("autocorrelation", "+1.96/sqrt(n)")
                   for line in axes[0].lines if line.get_label() == label]
        fig.legend(handles, ["autocorrelation", r"white noise, 95%: $\pm1.96/\sqrt{n}$"],
                   loc="outside upper center", frameon=False, ncols=2)
    return fig


def plot_residual_spectrum(times, residuals, *, drive_freq=None, noise_floor=None,
                           n_harmonics=10, flagged=None, nperseg=None, fig=None):
    """Welch power spectral density of each residual channel, in deg^2 / Hz, log scale.

    Parameters
    ----------
    times : ndarray, shape (n_samples,)
        Sample times (s), strictly increasing (a non-uniform grid is
        interpolated, as in :func:`bayespend.analysis.residuals.residual_spectrum`).
    residuals : ndarray, shape (n_samples, n_links)
        Measured minus simulated angles (rad); a 1-D array is one channel.
    drive_freq : float, optional
        Drive frequency (Hz); its harmonics up to `n_harmonics` (and up to the
        Nyquist frequency) are marked by vertical lines.
    noise_floor : float or ndarray, shape (n_links,), optional
        Measurement-noise sd (rad), shared or per channel (e.g.
        ``ResidualAnalysis.noise_floor``).  A horizontal line marks the
        level :func:`bayespend.analysis.residuals.white_noise_psd` ``= 2 sd^2 dt`` (dt the median
        spacing) that white noise of that sd would give: a model that explains
        everything but the noise has a spectrum scattered about it; power
        above it is misfit beyond noise.
    n_harmonics : int
        Number of drive harmonics marked (as in
        :func:`bayespend.analysis.residuals.harmonic_peaks`).
    flagged : ndarray of bool, shape (n_flagged, n_links), optional
        Harmonics 1..n_flagged that stand out, per channel, e.g.
        ``HarmonicPeaks.flagged``: their lines are drawn solid and labelled
        ``"flagged harmonic"``.  Needs `drive_freq`.
    nperseg : int, optional
        Welch segment length; by default that of
        :func:`bayespend.analysis.residuals.analyse_residuals`,
        :func:`bayespend.analysis.residuals.spectrum_nperseg`.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per channel sharing the frequency axis, log y.  In each, the
        line labelled ``"spectrum"`` holds the frequencies (Hz) and the power
        (rad^2 / Hz converted to deg^2 / Hz) of
        :func:`bayespend.analysis.residuals.residual_spectrum`, without the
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
    fig, axes = _figure(fig, n_links, height=1.5)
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
        ax.set_ylabel(rf"PSD {_channel_label(i)}" "\n" r"(deg$^2$/Hz)")
    axes[-1].set_xlim(0.0, freqs[-1])
    axes[-1].set_xlabel("f (Hz)")
    _align_ylabels(fig, axes)
    _unique_legend(fig, axes)
    return fig


def plot_cross_correlations(cross, *, top=6, dt=None, fig=None):
    """The regressors each residual channel correlates with most, as horizontal bars.

    Parameters
    ----------
    cross : CrossCorrelations
        From :func:`bayespend.analysis.residuals.cross_correlations` (or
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
    fig, axes = _figure(fig, n_links, height=0.5 + 0.28 * n_rows,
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
        ax.set_ylabel(_channel_label(i))
    axes[-1].set_xlim(-1.1 * reach, 1.1 * reach)
    axes[-1].set_xlabel("correlation at the best lag")
    if not fig.legends:
        handles = [line for line in axes[0].lines if line.get_label() == "+white level"]
        fig.legend(handles, [rf"white level $\pm4/\sqrt{{n}}$ = $\pm${white:.3g}"],
                   loc="outside upper center", frameon=False)
    return fig


def plot_residual_analysis(times, residuals, analysis, *, max_lag=None, top=6, fig=None):
    """One-figure summary of a :class:`~bayespend.analysis.residuals.ResidualAnalysis`.

    Side by side, one panel per channel in each column: the autocorrelation
    with its white-noise band (:func:`plot_residual_autocorrelation`, the
    Ljung-Box p-value written in the panel); the spectrum with the level of
    white noise at the analysis's noise floor and the drive harmonics
    (:func:`plot_residual_spectrum`, the ratio rms / floor written in the
    panel; harmonics the analysis flagged drawn solid and labelled
    ``"flagged harmonic"``); and, when the analysis has them, the
    cross-correlations (:func:`plot_cross_correlations`).  The title is the
    verdict.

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
    if fig is None:
        fig = _new_figure((5.0 * n_columns, 1.2 + 1.7 * n_links))
    if not fig.axes and not fig.subfigs:
        subfigs = list(fig.subfigures(1, n_columns, wspace=0.02))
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
                va="top", fontsize=8)

    harmonics = analysis.harmonics
    plot_residual_spectrum(times, residuals, drive_freq=drive_freq,
                           noise_floor=analysis.noise_floor,
                           n_harmonics=10 if harmonics is None else harmonics.harmonics.size,
                           flagged=None if harmonics is None else harmonics.flagged,
                           fig=subfigs[1])
    for i, ax in enumerate(subfigs[1].axes):
        ax.text(0.99, 0.92, f"rms / floor = {analysis.excess[i]:.3g}", transform=ax.transAxes,
                ha="right", va="top", fontsize=8)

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


_CAUSE_KEYS = ("effect", "where", "score", "delta_bic", "explained_fraction")


def _optional_float(cause, key, k):
    value = cause[key]
    if value is None:
        return np.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"ranked_causes[{k}][{key!r}] must be a number or None, "
                         f"got {value!r}") from None


def plot_causes(ranked_causes, *, fig=None):
    """Ranked candidate model extensions: explained fraction and score.

    Parameters
    ----------
    ranked_causes : sequence of dict
        Best first.  Each has the keys ``"effect"`` (str, e.g.
        ``"coulomb_friction"``), ``"where"`` (e.g. ``"joint 2"``), ``"score"``
        (float, the ranking score; drawn on a log scale, so values <= 0 or
        None get no bar), ``"delta_bic"`` (float, BIC of the refitted
        extended model minus that of the base model; None when the candidate
        was not refitted) and ``"explained_fraction"`` (float, the fraction of
        the misfit the candidate explains; None gets no bar).
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the two axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes side by side sharing y, the candidates from top (the first
        given, y = n - 1) to bottom (y = 0), y tick labels
        ``"effect @ where"``.  Left: a ``BarContainer`` labelled
        ``"explained fraction"``, refitted candidates annotated
        ``"ΔBIC = ..."`` at their bar.  Right: a ``BarContainer`` labelled
        ``"score"``, log x.

    Raises
    ------
    ValueError
        An empty list, a candidate that is not a dict with the five keys, or
        a value that is not a number.
    """
    causes = list(ranked_causes)
    if not causes:
        raise ValueError("ranked_causes is empty: nothing to plot")
    for k, cause in enumerate(causes):
        problem = None
        if not isinstance(cause, dict):
            problem = f"must be a dict, got {type(cause).__name__}"
        elif any(key not in cause for key in _CAUSE_KEYS):
            problem = f"lacks the key(s) {[key for key in _CAUSE_KEYS if key not in cause]}"
        if problem:
            raise ValueError(f"ranked_causes[{k}] {problem}")
    n = len(causes)
    labels = [f"{c['effect']} @ {c['where']}" for c in causes]
    fraction = np.array([_optional_float(c, "explained_fraction", k) for k, c in enumerate(causes)])
    score = np.array([_optional_float(c, "score", k) for k, c in enumerate(causes)])
    delta_bic = np.array([_optional_float(c, "delta_bic", k) for k, c in enumerate(causes)])
    y = np.arange(n)[::-1]  # the first candidate on top
    longest = max(len(s) for s in labels)

    if fig is None:
        fig = _new_figure((max(7.0, 5.5 + 0.08 * longest), 1.0 + 0.35 * n))
    if not fig.axes:
        ax_fraction, ax_score = fig.subplots(1, 2, sharey=True, width_ratios=(3, 2))
    elif len(fig.axes) == 2:
        ax_fraction, ax_score = fig.axes
    else:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs 2: "
                         "pass an empty figure, one from the same plot, or none")

    refitted = np.isfinite(delta_bic)
    colors = [BAND_COLOR if r else MEASUREMENT_COLOR for r in refitted]
    drawn_fraction = np.where(np.isfinite(fraction), fraction, 0.0)
    ax_fraction.barh(y, drawn_fraction, height=0.7, color=colors, label="explained fraction")
    ax_fraction.axvline(0.0, color="0.7", lw=0.8, zorder=0)
    hi = max(1.0, float(np.nanmax(fraction)) if np.any(np.isfinite(fraction)) else 1.0)
    lo = min(0.0, float(np.nanmin(fraction)) if np.any(np.isfinite(fraction)) else 0.0)
    for yk, f, d in zip(y, drawn_fraction, delta_bic):
        if np.isfinite(d):
            ax_fraction.text(max(f, 0.0) + 0.01 * (hi - lo), yk, f"ΔBIC = {d:.3g}", va="center",
                             ha="left", fontsize=8)
    ax_fraction.set_xlim(lo - 0.02 * (hi - lo), hi + 0.3 * (hi - lo))  # room for the ΔBIC text
    ax_fraction.set_yticks(y, labels, fontsize=8)
    ax_fraction.set_ylim(-0.6, n - 0.4)
    ax_fraction.set_xlabel("explained fraction of the misfit")

    positive = np.isfinite(score) & (score > 0)
    drawn_score = np.where(positive, score, np.nan)
    ax_score.barh(y, drawn_score, height=0.7, color=colors, label="score")
    ax_score.set_xscale("log")
    if positive.any():
        s_lo, s_hi = np.min(score[positive]), np.max(score[positive])
        ax_score.set_xlim(s_lo / 3.0, s_hi * 1.5)
    ax_score.set_xlabel("score")
    ax_score.tick_params(axis="y", left=False)
    if not fig.legends:
        from matplotlib.patches import Patch

        fig.legend([Patch(color=BAND_COLOR), Patch(color=MEASUREMENT_COLOR)],
                   ["refitted (ΔBIC shown)", "not refitted"], loc="outside upper center",
                   frameon=False, ncols=2)
    return fig


# --------------------------------------------------------------------------- the report page's questions

CLASS_COLORS = {"well_determined": "tab:green", "combination_only": "tab:orange",
                "not_determined": "tab:red"}


def plot_fit(record, fitted, residuals, *, noise_sd=None, title=None, fig=None):
    """Does the fit match the data?  Each link's record with the fit, and the residuals beside it.

    Parameters
    ----------
    record : Record
        ``times`` shape (n_samples,), ``angles`` shape (n_samples, n_links), rad.
    fitted : ndarray, shape (n_samples, n_links)
        The fitted model's predicted angles (rad) on the record's grid.
    residuals : ndarray, shape (n_samples, n_links)
        Measurement minus fit (rad).
    noise_sd : float or ndarray, shape (n_links,), optional
        Noise sd (rad) of the fit; dashed lines at plus and minus twice it.
    title : str, optional
        Names the record, in the panel titles.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the 2 n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        n_links rows of two axes: left the measurement (grey, ``"measurement"``)
        and the fit (black, ``"fit"``) in degrees, right the residual in
        degrees; time in s on the bottom row.
    """
    n = record.n_links
    fitted = _on_record_grid("fitted", fitted, record)
    residuals = _on_record_grid("residuals", residuals, record)
    if noise_sd is not None:
        noise_sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (n,))
    if fig is None:
        fig = _new_figure((10.0, 0.9 + 1.9 * n))
    if not fig.axes:
        axes = fig.subplots(n, 2, sharex=True, squeeze=False, width_ratios=(3, 2))
    elif len(fig.axes) == 2 * n:
        axes = np.array(fig.axes).reshape(n, 2)
    else:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {2 * n}: "
                         "pass an empty figure, one from the same plot, or none")
    t = record.times
    for i in range(n):
        left, right = axes[i]
        # Wide and light under the fit, so that the record shows wherever the fit leaves it.
        left.plot(t, np.rad2deg(record.angles[:, i]), color="0.72", lw=2.4,
                  label="measurement")
        left.plot(t, np.rad2deg(fitted[:, i]), color=SIMULATION_COLOR, lw=0.7, label="fit")
        left.set_ylabel(_link_label(i))
        right.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        _draw_residual_series(right, t, np.rad2deg(residuals[:, i]), lw=0.5)
        if noise_sd is not None:
            for sign in (1, -1):
                right.axhline(sign * 2 * np.rad2deg(noise_sd[i]), color="tab:red", ls="--",
                              lw=0.9, label=r"$\pm$2 noise sd" if sign > 0 else None)
        right.set_ylabel(rf"$\Delta\psi_{i + 1}$ (deg)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    # The record's name goes in the panel titles: a suptitle would sit on the legend.
    prefix = f"{title}: " if title else ""
    axes[0, 0].set_title(f"{prefix}record and fit", fontsize=10)
    axes[0, 1].set_title(f"{prefix}residual = record - fit", fontsize=10)
    if not fig.legends:
        handles, labels = axes[0, 0].get_legend_handles_labels()
        more, more_labels = axes[0, 1].get_legend_handles_labels()
        fig.legend(handles + more[1:], labels + more_labels[1:], loc="outside upper center",
                   frameon=False, ncols=4)
    return fig


def plot_identifiability(names, classes, rel_sd, conditional_rel_sd=None, *, threshold=0.1,
                         fig=None):
    """Which parameters are pinned down?  Relative posterior sd of each, coloured by class.

    Parameters
    ----------
    names : sequence of str
        The parameters, drawn top to bottom in this order.
    classes : dict
        Name -> ``"well_determined"``, ``"combination_only"`` or ``"not_determined"``.
    rel_sd : dict
        Name -> marginal relative posterior sd (> 0; log scale).
    conditional_rel_sd : dict, optional
        Name -> relative sd with the other parameters held fixed, drawn as a
        marker (``"others held fixed"``).
    threshold : float
        Relative sd at which a parameter counts as determined: a dashed line.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the one axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One axes, log x (relative sd, dimensionless), one bar per parameter.
    """
    from matplotlib.patches import Patch

    names = [str(n) for n in names]
    if not names:
        raise ValueError("names is empty: nothing to plot")
    missing = [n for n in names if n not in classes or n not in rel_sd]
    if missing:
        raise ValueError(f"classes and rel_sd need every name; missing {missing}")
    fig, ax = _single_axes(fig, (8.0, 1.3 + 0.32 * len(names)))
    y = np.arange(len(names))[::-1]
    values = np.array([rel_sd[n] if rel_sd[n] is not None else np.nan for n in names], float)
    drawn = np.where(np.isfinite(values) & (values > 0), values, np.nan)
    colors = [CLASS_COLORS.get(classes[n], MEASUREMENT_COLOR) for n in names]
    ax.barh(y, drawn, height=0.65, color=colors, label="relative sd")
    if conditional_rel_sd is not None:
        cond = np.array([conditional_rel_sd.get(n) or np.nan for n in names], float)
        ax.plot(cond, y, "k|", ms=12, mew=2, label="others held fixed")
    ax.axvline(threshold, color="k", ls="--", lw=0.9)
    ax.set_xscale("log")
    ax.set_yticks(y, names, fontsize=9)
    ax.set_ylim(-0.6, len(names) - 0.4)
    ax.set_xlabel("relative posterior sd (dimensionless; log scale)")
    ax.grid(True, axis="x", which="major", color="0.9", lw=0.8)
    ax.set_axisbelow(True)
    handles = [Patch(color=c, label=k.replace("_", " ")) for k, c in CLASS_COLORS.items()]
    if conditional_rel_sd is not None:
        handles.append(ax.lines[0])
    if not fig.legends:
        fig.legend(handles=handles, loc="outside upper center", frameon=False,
                   ncols=len(handles))
    return fig


def plot_heldout(before, after, *, noise_floor=None, labels=("baseline", "extended"), fig=None):
    """Did it help?  Residual rms on the held-out part of the records, before and after.

    Parameters
    ----------
    before, after : array_like, shape (n_links,)
        Held-out residual rms per channel (rad) of the baseline and of the
        extended model, each fitted without the held-out part.
    noise_floor : array_like, shape (n_links,), optional
        Noise floor per channel (rad), drawn as a dash over each pair.
    labels : (str, str)
        Names of the two models.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the one axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One axes: two bars per channel (deg), labelled by ``labels``.
    """
    before = np.atleast_1d(np.asarray(before, dtype=float))
    after = np.atleast_1d(np.asarray(after, dtype=float))
    if before.shape != after.shape or before.ndim != 1:
        raise ValueError(f"before and after must have one shape (n_links,), got "
                         f"{before.shape} and {after.shape}")
    n = before.size
    fig, ax = _single_axes(fig, (max(5.0, 1.6 * n + 2.0), 3.4))
    x = np.arange(n)
    ax.bar(x - 0.2, np.rad2deg(before), width=0.38, color=MEASUREMENT_COLOR, label=labels[0])
    ax.bar(x + 0.2, np.rad2deg(after), width=0.38, color=BAND_COLOR, label=labels[1])
    if noise_floor is not None:
        floor = np.rad2deg(np.broadcast_to(np.asarray(noise_floor, dtype=float), (n,)))
        ax.hlines(floor, x - 0.45, x + 0.45, color="tab:red", ls="--", lw=1.2,
                  label="noise floor")
    if noise_floor is not None:
        # The excess over the floor is what the question is about: say it in numbers.
        for shift, values in ((-0.2, before), (0.2, after)):
            for xk, value, f in zip(x, np.rad2deg(values), floor):
                ax.text(xk + shift, value, f"{value / f:.2f}x", ha="center", va="bottom",
                        fontsize=8)
    ax.set_xticks(x, [_channel_label(i) for i in range(n)])
    ax.set_ylabel("held-out residual rms (deg)")
    ax.set_ylim(0, None)
    ax.grid(True, axis="y", color="0.9", lw=0.8)
    ax.set_axisbelow(True)
    if not fig.legends:
        _unique_legend(fig, [ax], ncols=3)
    return fig


def plot_path(steps, *, noise_floor=None, fig=None):
    """What was missing, step by step: the misfit and the held-out residuals along a diagnosis's path.

    Parameters
    ----------
    steps : sequence of dict
        In order, the baseline first.  Each with ``"parameter"`` (str, the
        extension added at the step; None for the baseline), ``"misfit"``
        (residual rms over the noise floor, dimensionless) and optionally
        ``"heldout_rms"`` (per channel, rad).
    noise_floor : array_like, shape (n_links,), optional
        Noise floor per channel (rad), drawn dashed on the held-out panel.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the two axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes side by side, x the steps: left the misfit (x noise floor,
        a dotted line at 1), right the held-out rms of each channel (deg).
    """
    steps = list(steps)
    if not steps:
        raise ValueError("steps is empty: nothing to plot")
    labels = ["baseline" if s.get("parameter") is None else f"+ {s['parameter']}" for s in steps]
    if fig is None:
        fig = _new_figure((max(8.0, 1.6 * len(steps) + 5.0), 3.4))
    if not fig.axes:
        ax_misfit, ax_heldout = fig.subplots(1, 2)
    elif len(fig.axes) == 2:
        ax_misfit, ax_heldout = fig.axes
    else:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs 2: "
                         "pass an empty figure, one from the same plot, or none")
    x = np.arange(len(steps))
    misfit = np.array([np.nan if s.get("misfit") is None else float(s["misfit"]) for s in steps])
    ax_misfit.plot(x, misfit, "o-", color=SIMULATION_COLOR, label="misfit")
    ax_misfit.axhline(1.0, color="tab:red", ls=":", lw=1.0, label="noise floor")
    ax_misfit.set_ylabel("residual rms / noise floor")
    heldout = [s.get("heldout_rms") for s in steps]
    if all(h is not None for h in heldout):
        heldout = np.rad2deg(np.array(heldout, dtype=float))
        for i in range(heldout.shape[1]):
            ax_heldout.plot(x, heldout[:, i], "o-", lw=1.0, label=_channel_label(i))
        if noise_floor is not None:
            floor = np.rad2deg(np.broadcast_to(np.asarray(noise_floor, float), (heldout.shape[1],)))
            for i, f in enumerate(floor):
                ax_heldout.axhline(f, color=f"C{i}", ls="--", lw=0.8)
    ax_heldout.set_ylabel("held-out residual rms (deg)")
    for ax in (ax_misfit, ax_heldout):
        ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
        ax.set_xlabel("step of the path")
        ax.grid(True, axis="y", color="0.9", lw=0.8)
        ax.set_axisbelow(True)
        ax.set_xlim(-0.4, len(steps) - 0.6)
    if not fig.legends:
        _unique_legend(fig, [ax_misfit, ax_heldout])
    return fig


# --------------------------------------------------------------------------- calibration

def _grid_axes(fig, n_panels, *, n_cols, panel=(2.2, 1.7)):
    """``n_panels`` axes in a grid of ``n_cols`` columns: ``fig`` itself, filled, or a new one."""
    n_rows = -(-n_panels // n_cols)
    if fig is None:
        fig = _new_figure((panel[0] * n_cols, 0.4 + panel[1] * n_rows))
    if len(fig.axes) == n_panels:
        return fig, list(fig.axes)
    if fig.axes:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {n_panels}: "
                         "pass an empty figure, one from the same plot, or none")
    grid = fig.subplots(n_rows, n_cols, squeeze=False).ravel()
    for ax in grid[n_panels:]:
        ax.remove()
    return fig, list(grid[:n_panels])


def plot_rank_histograms(sbc, *, n_bins=None, prob=0.99, fig=None):
    """Rank histograms of a simulation-based calibration, with the band uniform ranks fill.

    Parameters
    ----------
    sbc : bayespend.analysis.calibrate.SBCResult
    n_bins : int, optional
        Bins per histogram; ``sbc.default_bins()`` by default.
    prob : float
        Probability of the band (:meth:`SBCResult.band`): a histogram of
        uniform ranks lies wholly inside it with at least this probability.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per parameter: the counts per bin (bars, red where outside
        the band), the band shaded, the expected count dashed.
    """
    counts, edges = sbc.histograms(n_bins)
    low, high = sbc.band(counts.shape[1], prob)
    fig, axes = _grid_axes(fig, len(sbc.names), n_cols=4)
    centres = 0.5 * (edges[:-1] + edges[1:]) - 0.5
    widths = np.diff(edges)
    expected = sbc.n_datasets * widths / (sbc.n_draws + 1)
    for ax, name, c in zip(axes, sbc.names, counts):
        ax.fill_between(np.repeat(edges, 2)[1:-1] - 0.5, np.repeat(low, 2), np.repeat(high, 2),
                        color=BAND_COLOR, alpha=0.2, lw=0)
        outside = (c < low) | (c > high)
        ax.bar(centres, c, width=0.9 * widths,
               color=np.where(outside, "tab:red", "0.45").tolist())
        ax.step(edges - 0.5, np.append(expected, expected[-1]), where="post", color="k", ls="--",
                lw=0.8)
        ax.set_title(name, fontsize=9)
        ax.set_xlim(-0.5, sbc.n_draws + 0.5)
        ax.tick_params(labelsize=7)
    fig.suptitle(f"SBC ranks: {sbc.n_datasets} datasets, ranks among {sbc.n_draws} draws, "
                 f"{100 * prob:g} % band of uniform ranks", fontsize=9)
    return fig


def plot_power_curves(power, *, duration=None, noise_deg=None, effects=None, level=0.8,
                      across_conditions=False, fig=None):
    """Power of the diagnosis against effect size: one panel per effect.

    Parameters
    ----------
    power : bayespend.analysis.calibrate.PowerResult
    duration, noise_deg : float, optional
        The record length and noise of the curves drawn; by default the
        first of the study's.  Ignored with ``across_conditions``.
    effects : sequence of str, optional
        Effects drawn; every one with curves by default.
    level : float
        The power at which the minimal detectable effect is marked.
    across_conditions : bool
        One line per record length and noise (of each effect's first
        placement) instead of one per placement at one length and noise.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        Share of records whose hidden coefficient the diagnosis names (solid)
        and share flagged as a discrepancy (dotted), against the magnitude
        (log scale); the minimal detectable effect marked on the level line.
    """
    from matplotlib.ticker import NullFormatter

    curves = power.curves()
    if not curves:
        raise ValueError("the power study holds no curves")
    if across_conditions:
        first = {}
        for c in curves:
            first.setdefault(c["effect"], c["parameter"])
        curves = [c for c in curves if c["parameter"] == first[c["effect"]]]
        title = "diagnosis power: named (solid), flagged (dotted)"
    else:
        duration = curves[0]["duration"] if duration is None else float(duration)
        noise_deg = curves[0]["noise_deg"] if noise_deg is None else float(noise_deg)
        curves = [c for c in curves if c["duration"] == duration and c["noise_deg"] == noise_deg]
        if not curves:
            raise ValueError(f"no curves for {duration:g} s at {noise_deg:g} deg")
        title = (f"diagnosis power, {duration:g} s at {noise_deg:g} deg noise: named (solid), "
                 "flagged (dotted)")
    effects = list(dict.fromkeys(c["effect"] for c in curves)) if effects is None else list(effects)
    conditions = sorted({(c["duration"], c["noise_deg"]) for c in curves})
    fig, axes = _grid_axes(fig, len(effects), n_cols=min(3, len(effects)), panel=(3.0, 2.3))
    for ax, effect in zip(axes, effects):
        mine = [c for c in curves if c["effect"] == effect]
        if across_conditions:
            mine.sort(key=lambda c: conditions.index((c["duration"], c["noise_deg"])))
        for k, c in enumerate(mine):
            where = c["parameter"][len(effect):] or "drive"
            label = (f"{c['duration']:g} s, {c['noise_deg']:g} deg" if across_conditions
                     else where)
            ax.plot(c["magnitudes"], c["power"], "o-", color=f"C{k}", ms=3, lw=1.2,
                    label=label + ("" if c["mde"] is None else f" (MDE {c['mde']:.2g})"))
            ax.plot(c["magnitudes"], c["detection"], ":", color=f"C{k}", lw=1.0)
            if c["mde"] is not None:
                ax.plot([c["mde"]], [level], "v", color=f"C{k}", ms=6)
        ax.axhline(level, color="0.5", lw=0.8, ls="--")
        ax.set_xscale("log")
        # A grid within one decade would label every minor tick, overlapping.
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(effect + (mine[0]["parameter"][len(effect):] if across_conditions and mine
                               else ""), fontsize=9)
        ax.set_ylabel("power")
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="lower right", frameon=False)
    fig.suptitle(title, fontsize=9)
    return fig
