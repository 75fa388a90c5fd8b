"""Figures of what the data determine: the correlation matrix, the eigen-directions, the classes.

The figures of :mod:`bayespend.analysis.identifiability`: which parameters
the posterior pins down on their own, which only in combination, and along
which directions it is stiff or sloppy.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    MEASUREMENT_COLOR,
    checked_names,
    single_axes,
)

__all__ = [
    "plot_correlation",
    "plot_eigenspectrum",
    "plot_identifiability",
]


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
    names = checked_names(names, n, "rows of corr")
    side = max(4.0, 0.45 * n + 2.0)
    fig, ax = single_axes(fig, (side + 0.9, side), n_axes=2)
    new = len(fig.axes) == 1
    image = ax.imshow(corr, cmap="RdBu_r", vmin=-1.0, vmax=1.0, interpolation="nearest")
    ax.set_xticks(np.arange(n), names, rotation=90)
    ax.set_yticks(np.arange(n), names)
    ax.tick_params(length=0)
    if n <= 14:
        fontsize = 8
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
        labels = checked_names(labels, n, "eigen-directions")
    longest = max((len(s) for s in labels), default=0) if labels is not None else 0
    fig, ax = single_axes(fig, (max(5.0, 0.45 * n + 2.0), 3.6 + 0.07 * min(longest, 40)))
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


CLASS_COLORS = {"well_determined": "tab:green", "combination_only": "tab:orange",
                "not_determined": "tab:red"}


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
    fig, ax = single_axes(fig, (8.0, 1.3 + 0.32 * len(names)))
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
