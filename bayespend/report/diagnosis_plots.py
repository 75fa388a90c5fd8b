"""Figures of a diagnosis: the ranked causes, the held-out gain and the path of extensions.

The figures of :mod:`bayespend.analysis.discrepancy`: what was missing from
the model and whether adding it helped.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    BAND_COLOR,
    PAGE_WIDTH,
    MEASUREMENT_COLOR,
    SIMULATION_COLOR,
    channel_label,
    new_figure,
    single_axes,
    unique_legend,
)

__all__ = [
    "plot_causes",
    "plot_heldout",
    "plot_path",
]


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
        fig = new_figure((max(7.0, 5.5 + 0.08 * longest), 1.0 + 0.35 * n))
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
    fig, ax = single_axes(fig, (max(5.0, 1.6 * n + 2.0), 3.4))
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
    ax.set_xticks(x, [channel_label(i) for i in range(n)])
    ax.set_ylabel("held-out residual rms (deg)")
    ax.set_ylim(0, None)
    ax.grid(True, axis="y", color="0.9", lw=0.8)
    ax.set_axisbelow(True)
    if not fig.legends:
        unique_legend(fig, [ax], ncols=3)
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
        fig = new_figure((PAGE_WIDTH, 3.4 + 0.12 * max(len(s) for s in labels)))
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
            ax_heldout.plot(x, heldout[:, i], "o-", lw=1.0, label=channel_label(i))
        if noise_floor is not None:
            floor = np.rad2deg(np.broadcast_to(np.asarray(noise_floor, float), (heldout.shape[1],)))
            for i, f in enumerate(floor):
                ax_heldout.axhline(f, color=f"C{i}", ls="--", lw=0.8)
    ax_heldout.set_ylabel("held-out residual rms (deg)")
    for ax in (ax_misfit, ax_heldout):
        ax.set_xticks(x, labels, rotation=35 if len(steps) > 3 else 20, ha="right",
                      rotation_mode="anchor", fontsize=8)
        ax.set_xlabel("step of the path")
        ax.grid(True, axis="y", color="0.9", lw=0.8)
        ax.set_axisbelow(True)
        ax.set_xlim(-0.4, len(steps) - 0.6)
    if not fig.legends:
        unique_legend(fig, [ax_misfit, ax_heldout])
    return fig
