"""Plots.  Each function takes an optional figure, returns the figure, never shows it."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_record"]


def _figure(fig, n_rows, *, height=1.8):
    import matplotlib

    if fig is None:
        if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
            # Files are what bayespend makes: never need a display.
            import matplotlib.pyplot as plt

            plt.switch_backend("agg")
        from matplotlib.figure import Figure

        fig = Figure(figsize=(8, 0.6 + height * n_rows), layout="constrained")
    axes = fig.axes if len(fig.axes) == n_rows else fig.subplots(n_rows, 1, sharex=True,
                                                                 squeeze=False)[:, 0]
    return fig, list(axes)


def plot_record(record, *, simulation=None, t_window=None, fig=None):
    """Link angles over time, in the style of the reference figures.

    The measurement is drawn in grey, a simulation (if given) in black over it.

    Parameters
    ----------
    record : Record
    simulation : SimulationResult, optional
        A simulation on the record's time grid (or any grid).
    t_window : (float, float), optional
        Time range to show (s).
    fig : matplotlib.figure.Figure, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    n = record.n_links
    fig, axes = _figure(fig, n)
    lo, hi = t_window if t_window is not None else (record.times[0], record.times[-1])
    shown = (record.times >= lo) & (record.times <= hi)
    for i, ax in enumerate(axes):
        ax.plot(record.times[shown], np.rad2deg(record.angles[shown, i]), color="0.6", lw=1.2,
                label="measurement")
        if simulation is not None:
            sim_shown = (simulation.times >= lo) & (simulation.times <= hi)
            ax.plot(simulation.times[sim_shown], np.rad2deg(simulation.angles[sim_shown, i]),
                    color="k", lw=0.8, label="simulation")
        ax.set_ylabel(rf"$\psi_{i + 1}$ (deg)")
    axes[-1].set_xlabel("t (s)")
    if simulation is not None:
        axes[0].legend(loc="upper right", frameon=False, ncols=2)
    return fig
