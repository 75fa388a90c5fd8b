"""Plots.  Each function takes an optional figure, returns the figure, never shows it.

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

__all__ = [
    "plot_autocorrelation",
    "plot_corner",
    "plot_correlation",
    "plot_eigenspectrum",
    "plot_predictive",
    "plot_record",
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
        the floor lines ``"+2 sd"`` and ``"-2 sd"``.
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
        ax.plot(record.times[shown], np.rad2deg(residuals[shown, i]), color=SIMULATION_COLOR,
                lw=0.6, label="residual")
        if noise_floor is not None:
            floor = 2 * np.rad2deg(noise_floor[i])
            ax.axhline(floor, color="tab:red", ls="--", lw=0.9, label="+2 sd")
            ax.axhline(-floor, color="tab:red", ls="--", lw=0.9, label="-2 sd")
        ax.set_ylabel(rf"$\Delta\psi_{i + 1}$ (deg)")
    axes[-1].set_xlabel("t (s)")
    if noise_floor is not None and not fig.legends:
        handles = [line for label in ("residual", "+2 sd")
                   for line in axes[0].lines if line.get_label() == label]
        fig.legend(handles, ["residual", r"$\pm$2 noise sd"], loc="outside upper center",
                   frameon=False, ncols=2)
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
        n_dim axes, each with n_walkers lines (x the step number, y the
        walker's value), plus the burn-in line (labelled ``"burn-in"``).
    """
    chain = _chain(chain)
    n_steps, n_walkers, n_dim = chain.shape
    names = _names(names, n_dim, "parameters of the chain")
    fig, axes = _figure(fig, n_dim, height=1.0)
    steps = np.arange(n_steps)
    alpha = float(np.clip(8.0 / n_walkers, 0.15, 0.7))
    for d, ax in enumerate(axes):
        for w in range(n_walkers):
            ax.plot(steps, chain[:, w, d], color="0.3", lw=0.4, alpha=alpha)
        if burn is not None:
            ax.axvline(burn, color="tab:red", ls="--", lw=1.0, label="burn-in")
        ax.set_ylabel(names[d])
        ax.margins(x=0)
    axes[-1].set_xlabel("step")
    fig.align_ylabels(axes)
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
    acf = _walker_mean_autocorrelation(chain)
    taus = np.atleast_1d(integrated_time(chain, tol=0, quiet=True))
    if max_lag is None:
        max_lag = int(np.clip(np.ceil(10 * np.nanmax(taus)), 50, n_steps - 1))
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
        ax.set_ylim(min(-0.2, np.nanmin(acf[: max_lag + 1, d]) - 0.05), 1.05)
        if log_lag:
            ax.set_xscale("log")
    if log_lag:
        axes[-1].set_xlim(1, max_lag)
    else:
        axes[-1].set_xlim(0, max_lag)
    axes[-1].set_xlabel("lag (steps)")
    fig.align_ylabels(axes)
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
