"""Figures of posterior samples: the corner plot, the walkers' traces and their autocorrelation.

What a sampling run drew (:mod:`bayespend.sampling`), and how well the
chain mixed; the correlations and eigen-directions of the posterior are in
:mod:`bayespend.report.identifiability_plots`.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    PAGE_WIDTH,
    align_ylabels,
    checked_names,
    new_figure,
    stacked_axes,
)

__all__ = [
    "plot_autocorrelation",
    "plot_corner",
    "plot_traces",
]


def _chain(chain):
    chain = np.asarray(chain, dtype=float)
    if chain.ndim != 3:
        raise ValueError(f"chain must have shape (n_steps, n_walkers, n_dim), got {chain.shape}")
    return chain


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
    names = checked_names(names, n_dim, "dimensions of draws")
    if truths is not None and len(truths) != n_dim:
        raise ValueError(f"truths: {len(truths)} given for {n_dim} dimensions")
    from matplotlib.ticker import ScalarFormatter

    new = fig is None
    crowded = n_dim > 4
    if new:
        # corner's own 2 in per panel, up to the page's width: a wider figure
        # is shrunk on the page, its text under 9 pt.
        side = min(2.0 * n_dim + 1.4, PAGE_WIDTH)
        fig = new_figure((side, side), layout=None)
    fig = corner.corner(draws, labels=names, truths=truths, fig=fig,
                        max_n_ticks=2 if n_dim > 8 else 3 if crowded else 5,
                        labelpad=0.3 if crowded else 0.0,
                        label_kwargs={"fontsize": 9 if crowded else 11})
    if crowded:
        for ax in fig.axes:
            ax.tick_params(labelsize=8)
            # Labels longer than a panel: turned, so that they do not run into the next.
            ax.xaxis.label.set(rotation=30, ha="right", rotation_mode="anchor")
            ax.yaxis.label.set(rotation=60, ha="right", rotation_mode="anchor")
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
        margin = 1.5 if crowded else 1.2  # room for the turned labels
        fig.subplots_adjust(left=margin / side, bottom=margin / side, right=1 - 0.3 / side,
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
    names = checked_names(names, n_dim, "parameters of the chain")
    fig, axes = stacked_axes(fig, n_dim, height=1.0)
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
    align_ylabels(fig, axes)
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
    names = checked_names(names, n_dim, "parameters of the chain")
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
    fig, axes = stacked_axes(fig, n_dim, height=1.0)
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
    align_ylabels(fig, axes)
    return fig
