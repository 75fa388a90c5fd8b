"""One trajectory or windows: how long a record stays predictable (docs/design.md §3.4).

A simulation started from a state known to within ``e0`` drifts from the
rig by about ``e0 exp(lambda t)``, lambda the largest Lyapunov exponent.  On
a chaotic record the squared-deviation criterion over the whole record is
then a rugged landscape without a useful optimum, and the windowed
(multiple-shooting) likelihood restarts the simulation at window boundaries
from states read off the record.  :func:`choose_window` decides between the
two from the data: a first fit of the record's start, the exponent of that
model along the record (Benettin's method, :func:`bayespend.simulation.chaos.lyapunov_exponent`),
and windows short enough that an error in a window's start state grows by
at most :data:`ALLOWED_GROWTH`, read off how long the first fit predicts the
record.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..model.forcing import PeriodicDrive
from .fit import MIN_WINDOW_SAMPLES, WITHIN_WINDOW_HALVINGS, fit

__all__ = ["ALLOWED_GROWTH", "LONGEST_ESTIMATED_WINDOWS", "MAX_ESTIMATED_STATES", "WindowChoice",
           "choose_window", "in_windows"]

#: Largest growth of a start-state error allowed within one window: the
#: error stays within a decade, so a window's misfit is not dominated by the
#: amplified error of its start.
ALLOWED_GROWTH = 10.0
#: Length of the record's start fitted first (s): long enough to hold a few
#: swings of a laboratory pendulum, short enough to stay predictable at the
#: exponents of the chaotic rigs seen (up to about 2 1/s: a growth of 50).
FIRST_FIT_SECONDS = 2.0
#: Windows of the first fit (s): short enough for a chaotic record (longer
#: where a coarse record needs it to span the fit's ``MIN_WINDOW_SAMPLES``).
FIRST_WINDOW = 0.5
#: Renormalisation interval of the exponent along a free swing (s).
RENORMALISATION = 0.25
#: Shortest window chosen: this many samples, so each window still constrains mu.
MIN_CHOSEN_SAMPLES = 20
#: Most windows' start states :func:`in_windows` estimates.  A state read
#: off the record carries the smoothing's error, which the window's
#: divergence amplifies: sigma-hat 1.7-2x the noise on the chaotic driven
#: records of bench_nostart.  Estimated, each window costs ``2 n`` more
#: parameters; their Jacobian columns share simulations
#: (:func:`bayespend.inference.laplace.difference_groups`) and a large fit
#: steps on the sparse Jacobian, but the Laplace covariance is dense (d^2
#: numbers in fit.json) and so are its sensitivities (samples x d).
MAX_ESTIMATED_STATES = 600
#: Longest window of estimated states, in windows of the start search (where
#: states read off the record follow within 2 floors).  The fit grows every
#: such window by halves from its first sixteenth (:func:`bayespend.inference.fit.fit`'s
#: continuation, :data:`~bayespend.inference.fit.WITHIN_WINDOW_HALVINGS`), so
#: its first stage starts no longer than where the states read off follow.
#: Simulated whole from those states at once, windows 8 times the search's
#: lost two 30-s chaotic records (1e5 rad^2 in a window at a good mu).
LONGEST_ESTIMATED_WINDOWS = 2.0 ** WITHIN_WINDOW_HALVINGS


@dataclass
class WindowChoice:
    """What :func:`choose_window` chose and why.

    Attributes
    ----------
    window : float or None
        Window length (s); None for one trajectory over the whole record.
    lyapunov : float
        Largest Lyapunov exponent of the first fit along the record (1/s).
    reason : str
        One sentence, for the user.
    """

    window: float | None
    lyapunov: float
    reason: str

    def to_dict(self) -> dict:
        return {"window": self.window, "lyapunov": float(self.lyapunov), "reason": self.reason}


def in_windows(experiments, window, *, longest=None):
    """The experiments cut into windows, their start states estimated where affordable.

    Each window after the first starts from a state estimated with the rest
    (normal priors about the state read off the record), in windows of
    ``window`` s or, where those would hold more than
    :data:`MAX_ESTIMATED_STATES` states, the shortest longer ones that do
    not, up to ``longest``.  Beyond that, windows of ``window`` s from the
    states read off the record.  (The fit grows windows of estimated
    states from a sixteenth of their length, where the states read off the
    record follow: :data:`LONGEST_ESTIMATED_WINDOWS`.)

    Parameters
    ----------
    experiments : list of Experiment
    window : float
        Window length (s).
    longest : float, optional
        Longest window (s) with estimated states, ``window`` by default.
        A window shortened because the error of a state read off the record
        grew too much within it has no such error once that state is estimated.

    Returns
    -------
    experiments : list of Experiment
    estimated : bool
        Whether the windows' states are estimated.
    """
    def states(cut):
        return sum(2 * e.record.n_links * (len(e.window_starts) - 1) for e in cut)

    longest = window if longest is None else max(window, longest)
    total = sum(2 * e.record.n_links * e.record.duration for e in experiments)
    length = max(window, total / MAX_ESTIMATED_STATES)
    while length <= longest:
        cut = [dataclasses.replace(e, window=length, window_states="estimate") for e in experiments]
        if states(cut) <= MAX_ESTIMATED_STATES:
            return cut, True
        length *= 1.05  # the last, partial window can put the count one over
    return [dataclasses.replace(e, window=window) for e in experiments], False


def choose_window(log_posterior) -> WindowChoice:
    """Choose between one trajectory and windows for the records of ``log_posterior``.

    1. Fit the first :data:`FIRST_FIT_SECONDS` of the records in windows of
       :data:`FIRST_WINDOW` s (predictable even on a chaotic record), or of
       the fewest samples :func:`bayespend.inference.fit.check_fittable` allows.
    2. Predict the whole first record with that fit as one trajectory from
       its start; the *horizon* is the first time the prediction error (rms
       over channels) exceeds :data:`ALLOWED_GROWTH` times the first fit's
       residual rms.  No horizon within the record: one trajectory.
       Otherwise windows of the horizon's length.
    3. Say the largest Lyapunov exponent of the fitted model along the
       record, ``ln(ALLOWED_GROWTH) / horizon`` being what the data show.

    Parameters
    ----------
    log_posterior : LogPosterior
        Built without windows; its first record decides (records of one rig
        share the dynamics).

    Returns
    -------
    WindowChoice
    """
    from ..simulation.chaos import lyapunov_exponent

    lp = log_posterior
    experiment = lp.experiments[0]
    record = experiment.record
    duration = float(record.times[-1] - record.times[0])
    first = lp.restricted(min(FIRST_FIT_SECONDS, duration))
    # A first look: start states read off the record, not estimated (2 s of a
    # coarse record hold too few samples for them as well).
    first = first.derive(experiments=[
        dataclasses.replace(e, window=max(FIRST_WINDOW, MIN_WINDOW_SAMPLES * e.record.sample_interval),
                            initial_state="record" if isinstance(e.initial_state, str)
                            and e.initial_state == "estimate" else e.initial_state)
        for e in first.experiments])
    result = fit(first, final_nelder_mead=False)
    base = float(np.sqrt(np.mean(np.concatenate([r.ravel() for r in first.residuals(result.theta)])
                                 ** 2)))
    values = {k: v for k, v in result.values.items() if k in lp.names}
    theta = lp.to_theta(values)
    error = np.sqrt(np.mean(lp.residuals(theta)[0] ** 2, axis=1))
    beyond = np.flatnonzero(~(error <= ALLOWED_GROWTH * base))  # NaN (a failed run) counts
    forcing = experiment.forcing
    periodic = isinstance(forcing, PeriodicDrive)
    period = 1.0 / forcing.freq if periodic else RENORMALISATION
    angles, rates = lp.trajectories(theta)[0]
    try:
        exponent = lyapunov_exponent(first.mu(result.theta), forcing if periodic else None,
                                     t_transient=0.0, n_periods=max(1, int(duration / period)),
                                     y0=np.concatenate([angles[0], rates[0]]),
                                     period=None if periodic else period,
                                     max_step=lp.max_step).exponent
    except (RuntimeError, ValueError):
        exponent = math.nan
    said = f"largest Lyapunov exponent of the first fit {exponent:.3g} 1/s"
    if beyond.size == 0:
        return WindowChoice(None, exponent,
                            f"the first fit predicts the whole {duration:g} s record within "
                            f"{ALLOWED_GROWTH:g}x its residual ({said}): one trajectory")
    dt = float(np.median(np.diff(record.times)))
    horizon = float(record.times[beyond[0]] - record.times[0])
    window = min(duration, max(MIN_CHOSEN_SAMPLES * dt, horizon))
    return WindowChoice(window, exponent,
                        f"the first fit's prediction leaves the record by {ALLOWED_GROWTH:g}x its "
                        f"residual after {horizon:.3g} s ({said}): windows of {window:.3g} s")
