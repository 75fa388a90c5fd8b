"""The figure of a model comparison: each model's residual rms on each record, side by side.

Drawn as all of bayespend's figures are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it.
"""

from __future__ import annotations

import numpy as np

from .figure import PAGE_WIDTH, single_axes

__all__ = ["plot_comparison"]


def plot_comparison(comparison, *, noise_floor=None, fig=None):
    """Which model predicts the records best?  Residual rms per record, one bar per model.

    Parameters
    ----------
    comparison : Comparison
        Of :func:`bayespend.analysis.model_comparison.compare_models`: ``rms``
        shape (n_models, n_records, n_links), rad.
    noise_floor : float, optional
        The noise sd (rad), drawn as a dashed line: no model predicts below it.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        One group of bars per record (the rms over its channels, in degrees),
        one bar per model; a record a model was fitted on is hatched.
    """
    n_models, n_records, _ = comparison.rms.shape
    fig, ax = single_axes(fig, (PAGE_WIDTH, 3.4))
    width = 0.8 / n_models
    x = np.arange(n_records)
    for m, label in enumerate(comparison.labels):
        rms = np.rad2deg(np.sqrt(np.mean(comparison.rms[m] ** 2, axis=-1)))
        bars = ax.bar(x + (m - (n_models - 1) / 2) * width, rms, width * 0.95, label=label)
        for bar, fitted in zip(bars, comparison.fitted_on[m]):
            if fitted:
                bar.set_hatch("//")
    if noise_floor is not None:
        ax.axhline(np.rad2deg(noise_floor), color="k", ls="--", lw=0.9, label="noise sd")
    ax.set_xticks(x, comparison.records, rotation=20 if n_records > 3 else 0)
    ax.set_ylabel("residual rms (deg)")
    ax.set_title("Residual rms of each model on each record (hatched: fitted on it)", fontsize=10)
    ax.legend(frameon=False, fontsize=8)
    return fig
