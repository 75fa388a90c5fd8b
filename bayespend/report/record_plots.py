"""Figures of records and fits: link angles over time with a simulation, a fit, or predictive bands.

The plots of what was measured against what the model predicts; the
residual alone and its tests are in :mod:`bayespend.report.residual_plots`.

Every plot here is drawn as all of bayespend's are (:mod:`bayespend.report.figure`):
it takes an optional ``fig``, returns the figure and never shows it, and
imports matplotlib only inside the function.
"""

from __future__ import annotations

import numpy as np

from .figure import (
    BAND_COLOR,
    MEASUREMENT_COLOR,
    SIMULATION_COLOR,
    figure_legend,
    link_label,
    new_figure,
    on_record_grid,
    stacked_axes,
    time_mask,
)
from .residual_plots import draw_residual_series

__all__ = [
    "plot_fit",
    "plot_prediction",
    "plot_predictive",
    "plot_record",
]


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
    fig, axes = stacked_axes(fig, n)
    shown = time_mask(record.times, t_window)
    lo, hi = record.times[shown][[0, -1]]
    for i, ax in enumerate(axes):
        ax.plot(record.times[shown], np.rad2deg(record.angles[shown, i]),
                color=MEASUREMENT_COLOR, lw=1.2, label="measurement")
        if simulation is not None:
            sim_shown = (simulation.times >= lo) & (simulation.times <= hi)
            ax.plot(simulation.times[sim_shown], np.rad2deg(simulation.angles[sim_shown, i]),
                    color=SIMULATION_COLOR, lw=0.8, label="simulation")
        ax.set_ylabel(link_label(i))
    axes[-1].set_xlabel("t (s)")
    if simulation is not None:
        figure_legend(fig, axes, ncols=2)
    return fig


def plot_predictive(record, *, best=None, bands=None, t_window=None, levels=(0.5, 0.9),
                    about_best=False, fig=None):
    """Posterior predictive check: measurement, best fit and quantile bands.

    One panel per link.  The posterior predictive bands are shaded (widest
    level lightest), the measurement drawn in grey over them, the best-fit
    simulation in black on top.  With ``about_best`` everything is drawn
    less the best fit: the measurement as points, the best fit the zero
    line, and bands of the width of the noise visible beside swings of tens
    of degrees.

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
    about_best : bool
        Draw the measurement and the bands less ``best`` (an array on the
        record's grid, required).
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
    shown = time_mask(record.times, t_window)
    times = record.times[shown]
    levels = sorted((float(p) for p in levels), reverse=True)  # widest drawn first
    if any(not 0.0 < p < 1.0 for p in levels):
        raise ValueError(f"levels must lie in (0, 1), got {levels}")
    if bands is not None:
        bands = on_record_grid("bands", bands, record, extra_leading=(None,))[:, shown, :]
        if bands.shape[0] < 2:
            raise ValueError("bands needs at least 2 draws")
    if best is not None and not hasattr(best, "angles"):
        best = on_record_grid("best", best, record)
    if about_best and (best is None or hasattr(best, "angles")):
        raise ValueError("about_best needs best as an array on the record's grid")
    centre = best[shown] if about_best else np.zeros((times.size, n))
    fig, axes = stacked_axes(fig, n)
    for i, ax in enumerate(axes):
        measured = np.rad2deg(record.angles[shown, i] - centre[:, i])
        if about_best:
            ax.plot(times, measured, ls="none", marker=".", ms=2.5, color=MEASUREMENT_COLOR,
                    label="measurement", zorder=2)
        else:
            ax.plot(times, measured, color=MEASUREMENT_COLOR, lw=1.2, label="measurement",
                    zorder=2)
        if bands is not None:
            degrees = np.rad2deg(bands[:, :, i] - centre[None, :, i])
            for k, p in enumerate(levels):
                low, high = np.nanquantile(degrees, [(1 - p) / 2, (1 + p) / 2], axis=0)
                alpha = 0.25 + 0.35 * (k + 1) / len(levels)
                # Under the measurement: the reader looks for the data inside them.
                ax.fill_between(times, low, high, color=to_rgba(BAND_COLOR, alpha), lw=0,
                                label=f"{100 * p:g}% band", zorder=1)
        if about_best:
            ax.axhline(0.0, color=SIMULATION_COLOR, lw=0.8, label="best fit", zorder=3)
        elif best is not None:
            if hasattr(best, "angles"):
                lo, hi = times[0], times[-1]
                in_window = (best.times >= lo) & (best.times <= hi)
                ax.plot(best.times[in_window], np.rad2deg(best.angles[in_window, i]),
                        color=SIMULATION_COLOR, lw=0.8, label="best fit", zorder=3)
            else:
                ax.plot(times, np.rad2deg(best[shown, i]), color=SIMULATION_COLOR, lw=0.8,
                        label="best fit", zorder=3)
        ax.set_ylabel(f"{link_label(i).split(' (')[0]} - best fit (deg)" if about_best
                      else link_label(i))
    axes[-1].set_xlabel("t (s)")
    if best is not None or bands is not None:
        figure_legend(fig, axes, ncols=2 + len(levels))
    return fig


def plot_fit(record, fitted, residuals, *, noise_sd=None, title=None, fig=None):
    """Does the fit match the data?  Each link's record with the fit, and the residuals beside it.

    Parameters
    ----------
    record : Record
        ``times`` shape (n_samples,), ``angles`` shape (n_samples, n_links), rad.
    fitted : ndarray, shape (n_samples, n_links)
        The fitted model's predicted angles (rad) on the record's grid.
    residuals : ndarray, shape (n_samples, n_links)
        Measurement minus fit (rad).
    noise_sd : float or ndarray, shape (n_links,), optional
        Noise sd (rad) of the fit; dashed lines at plus and minus twice it.
    title : str, optional
        Names the record, in the panel titles.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the 2 n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        n_links rows of two axes: left the measurement (grey, ``"measurement"``)
        and the fit (black, ``"fit"``) in degrees, right the residual in
        degrees; time in s on the bottom row.
    """
    n = record.n_links
    fitted = on_record_grid("fitted", fitted, record)
    residuals = on_record_grid("residuals", residuals, record)
    if noise_sd is not None:
        noise_sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (n,))
    if fig is None:
        fig = new_figure((10.0, 0.9 + 1.9 * n))
    if not fig.axes:
        axes = fig.subplots(n, 2, sharex=True, squeeze=False, width_ratios=(3, 2))
    elif len(fig.axes) == 2 * n:
        axes = np.array(fig.axes).reshape(n, 2)
    else:
        raise ValueError(f"fig holds {len(fig.axes)} axes, this plot needs {2 * n}: "
                         "pass an empty figure, one from the same plot, or none")
    t = record.times
    for i in range(n):
        left, right = axes[i]
        # Wide and light under the fit, so that the record shows wherever the fit leaves it.
        left.plot(t, np.rad2deg(record.angles[:, i]), color="0.72", lw=2.4,
                  label="measurement")
        left.plot(t, np.rad2deg(fitted[:, i]), color=SIMULATION_COLOR, lw=0.7, label="fit")
        left.set_ylabel(link_label(i))
        right.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        draw_residual_series(right, t, np.rad2deg(residuals[:, i]), lw=0.5)
        if noise_sd is not None:
            for sign in (1, -1):
                right.axhline(sign * 2 * np.rad2deg(noise_sd[i]), color="tab:red", ls="--",
                              lw=0.9, label=r"$\pm$2 noise sd" if sign > 0 else None)
        right.set_ylabel(rf"$\Delta\psi_{i + 1}$ (deg)")
    axes[-1, 0].set_xlabel("t (s)")
    axes[-1, 1].set_xlabel("t (s)")
    # The record's name goes in the panel titles: a suptitle would sit on the legend.
    prefix = f"{title}: " if title else ""
    axes[0, 0].set_title(f"{prefix}record and fit", fontsize=10)
    axes[0, 1].set_title(f"{prefix}residual = record - fit", fontsize=10)
    if not fig.legends:
        handles, labels = axes[0, 0].get_legend_handles_labels()
        more, more_labels = axes[0, 1].get_legend_handles_labels()
        fig.legend(handles + more[1:], labels + more_labels[1:], loc="outside upper center",
                   frameon=False, ncols=4)
    return fig


def plot_prediction(prediction, *, fig=None):
    """Does the model predict a record it was not fitted on?  The record, the prediction, its band.

    Parameters
    ----------
    prediction : Prediction
        Of :func:`bayespend.predict`: ``times`` shape (n_samples,),
        ``measured`` and ``predicted`` shape (n_samples, n_links), rad; its
        ``band`` (shape (2, n_samples, n_links)) shaded where there is one.
    fig : matplotlib.figure.Figure, optional
        Empty, or holding the 2 n_links axes of an earlier call.

    Returns
    -------
    matplotlib.figure.Figure
        As :func:`plot_fit`'s, the prediction labelled ``"fit"`` there; the
        band, ``"94% band"``, under the record on the left and about zero on
        the right (the band less the prediction).
    """
    from matplotlib.colors import to_rgba

    from ..data.record import Record

    record = Record(prediction.times, prediction.measured)
    n = record.n_links
    if fig is None:
        fig = new_figure((10.0, 0.9 + 1.9 * n))
    if prediction.band is not None and not fig.axes:
        # Drawn first, under the record, and so first in plot_fit's legend.
        axes = fig.subplots(n, 2, sharex=True, squeeze=False, width_ratios=(3, 2))
        label = f"{100 * prediction.band_level:g}% band"
        for i, (left, right) in enumerate(axes):
            low, high = np.rad2deg(prediction.band[:, :, i])
            left.fill_between(prediction.times, low, high, color=to_rgba(BAND_COLOR, 0.45),
                              lw=0, label=label, zorder=0)
            centre = np.rad2deg(prediction.predicted[:, i])
            right.fill_between(prediction.times, low - centre, high - centre,
                               color=to_rgba(BAND_COLOR, 0.45), lw=0, zorder=0)
    return plot_fit(record, prediction.predicted, prediction.residuals, title=prediction.name,
                    fig=fig)
