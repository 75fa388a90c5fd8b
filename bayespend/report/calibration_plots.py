"""Figures of a calibration: the rank histograms of an SBC and the power curves of the diagnosis.

The figures of :mod:`bayespend.analysis.sbc` and
:mod:`bayespend.analysis.diagnosis_power`; they share a grid of panels that
none of the other figures uses.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    BAND_COLOR,
    PAGE_WIDTH,
    new_figure,
)

__all__ = [
    "plot_power_curves",
    "plot_rank_histograms",
]


def _grid_axes(fig, n_panels, *, n_cols, panel=(2.2, 1.7)):
    """``n_panels`` axes in a grid of ``n_cols`` columns: ``fig`` itself, filled, or a new one."""
    n_rows = -(-n_panels // n_cols)
    if fig is None:
        fig = new_figure((panel[0] * n_cols, 0.4 + panel[1] * n_rows))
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
    sbc : bayespend.analysis.sbc.SBCResult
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
        ax.tick_params(labelsize=8)
    fig.suptitle(f"SBC ranks: {sbc.n_datasets} datasets, ranks among {sbc.n_draws} draws, "
                 f"{100 * prob:g} % band of uniform ranks", fontsize=9)
    return fig


def plot_power_curves(power, *, duration=None, noise_deg=None, effects=None, level=0.8,
                      across_conditions=False, fig=None):
    """Power of the diagnosis against effect size: one panel per effect.

    Parameters
    ----------
    power : bayespend.analysis.diagnosis_power.PowerResult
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
    fig, axes = _grid_axes(fig, len(effects), n_cols=min(3, len(effects)), panel=(PAGE_WIDTH / 3, 2.3))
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
        ax.tick_params(labelsize=8)
        ax.legend(fontsize=8, loc="lower right", frameon=False)
    fig.suptitle(title, fontsize=9)
    return fig
