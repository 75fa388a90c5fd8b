"""The figure of an experiment design: the expected sd of each target over the candidate space.

Drawn as all of bayespend's figures are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it.
"""

from __future__ import annotations

import numpy as np

from .figure import PAGE_WIDTH, new_figure

__all__ = ["plot_design", "plot_discrimination", "varying_axes"]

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


def _space_panel(fig, ax, scores, value, *, label, cmap, reference=None,
                 reference_label=None):
    """``value`` (one per candidate) over the candidate space; the first candidate starred."""
    names = varying_axes(scores) if len({s.candidate.start for s in scores}) == 1 else []
    chaotic = np.array([s.chaotic for s in scores])
    value = np.asarray(value, dtype=float)
    if len(names) == 2:
        x, y = (np.array([s.candidate.forcing.to_dict()[k] for s in scores]) for k in names)
        scale = dict(cmap=cmap, vmin=value.min(), vmax=value.max())
        dots = ax.scatter(x[~chaotic], y[~chaotic], c=value[~chaotic], s=40, **scale)
        ax.scatter(x[chaotic], y[chaotic], c=value[chaotic], marker="x", s=30, **scale)
        ax.scatter(x[:1], y[:1], marker="*", s=180, facecolor="none", edgecolor="r")
        fig.colorbar(dots, ax=ax, label=label, shrink=0.9)
        ax.set_xlabel(_axis_label(names[0]))
        ax.set_ylabel(_axis_label(names[1]))
        return
    if len(names) == 1:
        x = np.array([s.candidate.forcing.to_dict()[names[0]] for s in scores])
        order = np.argsort(x)
        ax.plot(x[order], value[order], "-", color="0.6", lw=0.8)
        ax.set_xlabel(_axis_label(names[0]))
    else:
        x = np.arange(len(scores))
        ax.set_xlabel("candidate, in rank order")
    ax.plot(x[~chaotic], value[~chaotic], "o", ms=4, color="C0")
    ax.plot(x[chaotic], value[chaotic], "x", ms=5, color="C3", label="chaotic")
    ax.plot(x[:1], value[:1], "*", ms=13, mfc="none", mec="r", label="recommended")
    if reference is not None:
        ax.axhline(reference, color="k", ls="--", lw=0.9, label=reference_label)
    ax.set_ylabel(label)
    ax.legend(frameon=False, fontsize=7)


def _empty_figure(fig, n_axes):
    if fig is None:
        fig = new_figure((PAGE_WIDTH, 3.4))
    if fig.axes:
        raise ValueError(f"fig holds {len(fig.axes)} axes; pass an empty figure or none")
    return fig, fig.subplots(1, n_axes, squeeze=False)[0]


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
    fig, axes = _empty_figure(fig, len(targets))
    for ax, target in zip(axes, targets):
        now = design.current_sd[target]
        ratio = [s.expected_sd[target] / now for s in design.scores]
        repeat = None if design.repeat is None else design.repeat.expected_sd[target] / now
        _space_panel(fig, ax, design.scores, ratio, cmap="viridis_r", reference=repeat,
                     reference_label="repeat the run",
                     label="expected sd / current sd (yellow: lowest)")
        title = f"{target}: best {ratio[0]:.2g}"
        if repeat is not None:
            title += f", repeat {repeat:.2g}"
        ax.set_title(title, fontsize=9)
    fig.suptitle("Expected posterior sd after the next run, relative to now "
                 "(x: chaotic; star: recommended)", fontsize=10)
    return fig


def plot_discrimination(discrimination, *, fig=None):
    """Where in the candidate space would a run tell the two hypotheses apart?

    Parameters
    ----------
    discrimination : Discrimination
        Of :func:`bayespend.analysis.discrimination.discriminate`.
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
        One panel: the expected delta BIC of the joint fit, the smaller of
        its two directions (log scale above 1), over the space as
        :func:`plot_design` draws it; the decisive level, 10, dashed where
        the panel is a line.
    """
    fig, (ax,) = _empty_figure(fig, 1)
    value = [np.log10(max(s.criterion, 1.0)) for s in discrimination.scores]
    a, b = discrimination.labels
    _space_panel(fig, ax, discrimination.scores, value, cmap="viridis", reference=1.0,
                 reference_label="delta BIC 10",
                 label="log10 expected delta BIC (yellow: most decisive)")
    ax.set_title(f"{a} against {b}: best {discrimination.recommended.criterion:.3g}, now "
                 f"{discrimination.current_delta_bic:.3g}", fontsize=9)
    return fig
