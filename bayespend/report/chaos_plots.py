"""Figures of chaos: the bifurcation diagram and the reference study's response.

The figures of :mod:`bayespend.simulation.chaos` and of the reference study
(periodic or chaotic response against the drive frequency).

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    MEASUREMENT_COLOR,
    SIMULATION_COLOR,
    align_ylabels,
    figure_legend,
    link_label,
    on_record_grid,
    stacked_axes,
    time_mask,
)

__all__ = [
    "plot_bifurcation",
    "plot_reference_response",
]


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
    fig, axes = stacked_axes(fig, n + 1, height=1.6)
    for i, ax in enumerate(axes[:-1]):
        for point in sweep:
            angles = np.rad2deg(point.section_angles[:, i])
            ax.plot(np.full(angles.size, point.freq), angles, ".", ms=1.5, mew=0,
                    color=SIMULATION_COLOR)
        ax.set_ylim(-180, 180)
        ax.set_yticks([-180, -90, 0, 90, 180])
        ax.set_ylabel(link_label(i))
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
    align_ylabels(fig, axes)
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
    simulated = on_record_grid("simulated_angles", simulated_angles, record)
    shown = time_mask(record.times, t_window)
    fig, axes = stacked_axes(fig, record.n_links)
    times = record.times[shown]
    for i, ax in enumerate(axes):
        ax.plot(times, np.rad2deg(record.angles[shown, i]), color=MEASUREMENT_COLOR, lw=1.6,
                label="measurement")
        ax.plot(times, np.rad2deg(simulated[shown, i]), color=SIMULATION_COLOR, lw=0.8,
                label="simulation")
        ax.set_ylabel(link_label(i))
        ax.margins(x=0)
    axes[-1].set_xlabel("t (s)")
    figure_legend(fig, axes, ncols=2)
    if title is not None:
        axes[0].set_title(title, loc="left")  # left: the legend sits at the centre
    return fig
