"""The figure every plot draws into, and what the plots share: colours, labels, legends, checks.

The figures themselves are in the ``*_plots`` modules of this layer, one per
concept (records and fits, residuals, the posterior, identifiability, the
diagnosis, chaos, calibration); what a plot shows is computed by the module
of its concept (:mod:`bayespend.analysis.residuals`,
:mod:`bayespend.simulation.chaos`, ...) and drawn there.  This module holds
what they all build on, so that each of them only draws.

Figures are built with :class:`matplotlib.figure.Figure` directly, not with
pyplot, so they need no display and leave no global state behind:
``fig.savefig("out.png")`` works on a headless machine.  matplotlib is
imported only inside the functions, never when a module is imported.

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
    "BAND_COLOR",
    "PAGE_WIDTH",
    "MEASUREMENT_COLOR",
    "SIMULATION_COLOR",
    "align_ylabels",
    "channel_label",
    "checked_names",
    "figure_legend",
    "link_label",
    "new_figure",
    "on_record_grid",
    "single_axes",
    "stacked_axes",
    "time_mask",
    "unique_legend",
]


#: Colours of the measurement (grey), of a simulation or fit (black) and of bands (blue).
MEASUREMENT_COLOR = "0.6"
SIMULATION_COLOR = "k"
BAND_COLOR = "tab:blue"
#: The widest figure (inches) a page shows at its own size, its text at the
#: size given: :data:`bayespend.report.html.COLUMN_PX` at its ``DPI``.  A
#: wider figure is shrunk to the column, and 8-pt text under 9 pt with it.
PAGE_WIDTH = 8.8


# --------------------------------------------------------------------------- figures and axes


def new_figure(figsize, *, layout="constrained"):
    """A new, empty :class:`matplotlib.figure.Figure` of ``figsize`` (inches), without pyplot."""
    from matplotlib.figure import Figure

    return Figure(figsize=figsize, layout=layout)


def stacked_axes(fig, n_rows, *, height=1.8, width=8.0, sharex=True):
    """A figure with `n_rows` stacked axes: `fig` itself, filled, or a new one.

    Returns
    -------
    fig : matplotlib.figure.Figure
    axes : list of matplotlib.axes.Axes, length n_rows
    """
    if fig is None:
        fig = new_figure((width, 0.6 + height * n_rows))
    if len(fig.axes) == n_rows:
        return fig, list(fig.axes)
    if fig.axes:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {n_rows}: "
                         "pass an empty figure, one from the same plot, or none")
    axes = fig.subplots(n_rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, list(axes)


def single_axes(fig, figsize, *, n_axes=1):
    """The one axes of a single-panel plot (which may add `n_axes - 1` colorbars)."""
    if fig is None:
        fig = new_figure(figsize)
    if not fig.axes:
        return fig, fig.add_subplot()
    if len(fig.axes) == n_axes:
        return fig, fig.axes[0]
    raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {n_axes}: "
                     "pass an empty figure, one from the same plot, or none")


def align_ylabels(fig, axes):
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


# --------------------------------------------------------------------------- labels and legends


def link_label(i):
    """The y label of link ``i``'s angle panel (0-based ``i``): ``psi_{i+1} (deg)``."""
    return rf"$\psi_{i + 1}$ (deg)"


def channel_label(i):
    """The name of residual channel ``i`` (0-based): ``Delta psi_{i+1}``, in mathtext."""
    return rf"$\Delta\psi_{i + 1}$"


def figure_legend(fig, axes, ncols):
    """One legend above the panels, from the first panel's labelled artists."""
    if fig.legends:  # drawn into again: keep the first legend
        return
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", frameon=False, ncols=ncols)


def unique_legend(fig, axes, ncols=None):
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


# --------------------------------------------------------------------------- checks of the inputs


def checked_names(names, n_dim, what):
    """``names`` as a list of str, checked to be ``n_dim`` long (``what`` names the dimensions)."""
    names = [str(n) for n in names]
    if len(names) != n_dim:
        raise ValueError(f"names: {len(names)} given for {n_dim} {what}")
    return names


def time_mask(times, t_window):
    """Boolean mask of the ``times`` inside ``t_window = (t0, t1)`` (all of them for None)."""
    lo, hi = t_window if t_window is not None else (times[0], times[-1])
    if not lo < hi:
        raise ValueError(f"t_window must be (t0, t1) with t0 < t1, got {t_window!r}")
    shown = (times >= lo) & (times <= hi)
    if not shown.any():
        raise ValueError(f"t_window {t_window!r} holds no sample of the record "
                         f"({times[0]:g} to {times[-1]:g} s)")
    return shown


def on_record_grid(name, value, record, extra_leading=()):
    """`value` as a float array of shape extra_leading + (n_samples, n_links)."""
    array = np.asarray(value, dtype=float)
    expected = tuple(extra_leading) + (record.times.size, record.n_links)
    if array.ndim != len(expected) or array.shape[-2:] != expected[-2:]:
        shape = ("(n_draws, " if extra_leading else "(") + "n_samples, n_links)"
        raise ValueError(f"{name} must have shape {shape} on the record's grid "
                         f"(n_samples={record.times.size}, n_links={record.n_links}), "
                         f"got {array.shape}")
    return array
