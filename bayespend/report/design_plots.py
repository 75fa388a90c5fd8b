"""The figure of an experiment design: the expected sd of each target over the candidate space.

Drawn as all of bayespend's figures are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it.
"""

from __future__ import annotations

import numpy as np

from .figure import PAGE_WIDTH, new_figure

__all__ = ["plot_design", "varying_axes"]

#: Units of a periodic drive's entries, for the axis labels.
UNITS = {"freq": "Hz", "q": "N m", "phase": "rad"}


def _axis_label(name):
    return f"{name} ({UNITS[name]})" if name in UNITS else name


def varying_axes(scores) -> list:
    """The forcing entries (``freq``, ``q``, ...) that differ between the candidates."""
    specs = [s.candidate.forcing.to_dict() for s in scores]
    keys = dict.fromkeys(k for spec in specs for k, v in spec.items()
                         if isinstance(v, (int, float)) and not isinstance(v, bool))
    return [k for k in keys if len({spec.get(k) for spec in specs}) > 1]


def plot_design(design, *, fig=None):
    """Where in the candidate space is each target pinned down best?

    Parameters
    ----------
    design : Design
        Of :func:`bayespend.analysis.design.design`.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        One panel per target (at most three): the expected sd relative to
        the current one.  Over two varying drive entries, a map with one
        dot per candidate; over one, a line; otherwise (free swings from
        several starts) the candidates in rank order.  Chaotic candidates
        are crosses, the recommended one a star, the repeat of the run's own
        experiment a dashed line.
    """
    targets = list(design.targets)[:3]
    scores = design.scores
    axes_names = varying_axes(scores) if len({s.candidate.start for s in scores}) == 1 else []
    if fig is None:
        fig = new_figure((PAGE_WIDTH, 3.4))
    if fig.axes:
        raise ValueError(f"fig holds {len(fig.axes)} axes; pass an empty figure or none")
    axes = fig.subplots(1, len(targets), squeeze=False)[0]
    best = design.recommended
    chaotic = np.array([s.chaotic for s in scores])
    for ax, target in zip(axes, targets):
        ratio = np.array([s.expected_sd[target] for s in scores]) / design.current_sd[target]
        repeat = (None if design.repeat is None
                  else design.repeat.expected_sd[target] / design.current_sd[target])
        best_ratio = best.expected_sd[target] / design.current_sd[target]
        if len(axes_names) == 2:
            x, y = ([s.candidate.forcing.to_dict()[k] for s in scores] for k in axes_names)
            x, y = np.asarray(x), np.asarray(y)
            dots = ax.scatter(x[~chaotic], y[~chaotic], c=ratio[~chaotic], cmap="viridis_r",
                              s=40, vmin=ratio.min(), vmax=ratio.max())
            ax.scatter(x[chaotic], y[chaotic], c=ratio[chaotic], cmap="viridis_r", marker="x",
                       s=30, vmin=ratio.min(), vmax=ratio.max())
            fx, fy = (best.candidate.forcing.to_dict()[k] for k in axes_names)
            ax.scatter([fx], [fy], marker="*", s=180, facecolor="none", edgecolor="r")
            fig.colorbar(dots, ax=ax, label="expected sd / current sd (yellow: lowest)", shrink=0.9)
            ax.set_xlabel(_axis_label(axes_names[0]))
            ax.set_ylabel(_axis_label(axes_names[1]))
        else:
            if len(axes_names) == 1:
                x = np.array([s.candidate.forcing.to_dict()[axes_names[0]] for s in scores])
                order = np.argsort(x)
                ax.plot(x[order], ratio[order], "-", color="0.6", lw=0.8)
                ax.set_xlabel(_axis_label(axes_names[0]))
                bx = best.candidate.forcing.to_dict()[axes_names[0]]
            else:
                x = np.arange(len(scores))
                ax.set_xlabel("candidate, in rank order")
                bx = 0
            ax.plot(x[~chaotic], ratio[~chaotic], "o", ms=4, color="C0")
            ax.plot(x[chaotic], ratio[chaotic], "x", ms=5, color="C3", label="chaotic")
            ax.plot([bx], [best_ratio], "*", ms=13, mfc="none", mec="r", label="recommended")
            if repeat is not None:
                ax.axhline(repeat, color="k", ls="--", lw=0.9, label="repeat the run")
            ax.set_ylabel("expected sd / current sd")
            ax.legend(frameon=False, fontsize=7)
        title = f"{target}: best {best_ratio:.2g}"
        if repeat is not None:
            title += f", repeat {repeat:.2g}"
        ax.set_title(title, fontsize=9)
    fig.suptitle("Expected posterior sd after the next run, relative to now "
                 "(x: chaotic; star: recommended)", fontsize=10)
    return fig
