"""One record with its forcing and how its start is known, and the states read off it.

An :class:`Experiment` is what a posterior is built from: a record, the
forcing that drove it, the start state of each window of the likelihood
(``"rest"``, read off the record, estimated about the value read off, or
given numbers) and the window length.  Where a state is read off the
record, the record is smoothed once, when the experiment is made
(:func:`bayespend.inference.smoothing.smoothed_states`), and the smoothing is
kept with it (:attr:`Experiment.smoothed`): an experiment copied with
:func:`dataclasses.replace` (other windows, another forcing) reads its states
off the same smoothing, and a posterior built on it smooths nothing itself
(docs/design.md §3.2).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..data.record import Record
from ..model.forcing import Forcing, NoForcing
from .smoothing import SmoothedStates, smoothed_states

__all__ = ["Experiment", "STATE_PRIOR_SD", "record_states", "state_from_record"]

#: Prior sds of estimated states when the record is too short or too still to
#: be smoothed (:func:`bayespend.inference.smoothing.smoothed_states` refuses it).
STATE_PRIOR_SD = {"psi": 0.1, "omega": 1.0}


def record_states(record: Record, indices, *, smoothed=None) -> tuple[np.ndarray, np.ndarray]:
    """States (angles then rates) at samples ``indices`` read off a record, with their errors.

    From the smoothed record (:func:`bayespend.inference.smoothing.smoothed_states`: a
    Savitzky-Golay filter whose window follows from the sampling rate and
    the noise floor, so the rates do not depend on the sampling rate), the
    rates from the ``omega`` columns where present.  A record too short or
    too still to smooth falls back to a quadratic through 11 samples around
    each index, with the wide errors of :data:`STATE_PRIOR_SD`.

    Parameters
    ----------
    record : Record
    indices : array_like of int, shape (k,)
    smoothed : SmoothedStates or str, optional
        The record's smoothing, made beforehand (:attr:`Experiment.smoothed`),
        or why it cannot be smoothed; smoothed here by default.

    Returns
    -------
    states, errors : ndarray, shape (k, 2 n)
        Values (rad, rad/s) and the estimated sd of their errors.
    """
    indices = np.atleast_1d(np.asarray(indices, dtype=int))
    n = record.n_links
    if smoothed is None:
        smoothed = _smoothing(record)
    if not isinstance(smoothed, SmoothedStates):
        states = np.array([_quadratic_state(record, i) for i in indices])
        errors = np.tile([STATE_PRIOR_SD["psi"]] * n + [STATE_PRIOR_SD["omega"]] * n, (indices.size, 1))
        return states, errors
    if record.rates is not None:
        rates, rate_errors = record.rates[indices], np.broadcast_to(smoothed.noise_sd, (indices.size, n))
    else:
        rates, rate_errors = smoothed.rates[indices], smoothed.rates_error[indices]
    return (np.concatenate([smoothed.angles[indices], rates], axis=1),
            np.concatenate([smoothed.angles_error[indices], rate_errors], axis=1))


def _smoothing(record):
    """The record smoothed, or why it cannot be (too short or too still): a str."""
    try:
        return smoothed_states(record)
    except ValueError as exc:
        return str(exc)


def state_from_record(record: Record, index: int = 0) -> np.ndarray:
    """State (angles then rates) at sample ``index`` read off a record (:func:`record_states`).

    Returns
    -------
    ndarray, shape (2 n,)
    """
    return record_states(record, [index])[0][0]


def _quadratic_state(record, index, half_width=5):
    """A quadratic through ``2 half_width + 1`` samples about ``index`` (shifted inwards at the ends)."""
    width = 2 * half_width + 1
    if record.n_samples < 3:
        raise ValueError("need at least 3 samples to read a state")
    lo = max(0, min(index - half_width, record.n_samples - width))
    hi = min(record.n_samples, lo + width)
    t = record.times[lo:hi] - record.times[index]
    coeff = np.polynomial.polynomial.polyfit(t, record.angles[lo:hi], 2)
    rates = record.rates[index] if record.rates is not None else coeff[1]
    return np.concatenate([coeff[0], rates])


@dataclass
class Experiment:
    """One record with the forcing that drove it and how its start is known.

    Parameters
    ----------
    record : Record
    forcing : Forcing
        Use :class:`~bayespend.NoForcing` for a free swing.
    initial_state : {"auto", "rest", "record", "estimate"} or array_like, shape (2 n,)
        ``"auto"``: rest for a driven record, estimated for a free swing
        (which starts moving), with a normal prior about the state read off
        the record.
    name : str, optional
        Used in parameter names (``"<name>:psi1@0"``) and outputs.
    window : float, optional
        Window length (s) of the multiple-shooting likelihood; the whole
        record in one piece by default.
    window_states : {"record", "estimate"}
        Start states of the windows after the first.
    smoothed : SmoothedStates, optional
        The record smoothed beforehand
        (:func:`bayespend.inference.smoothing.smoothed_states`, with a window of
        one's own, say); made here where a state is read off the record, and
        made again where it is a smoothing of another record.

    Attributes
    ----------
    smoothed : SmoothedStates, str or None
        What the states read off the record come from: the record's
        smoothing; why it cannot be smoothed (states from a local quadratic,
        :func:`record_states`); None where no state is read off it.
    """

    record: Record
    forcing: Forcing = None
    initial_state: object = "auto"
    name: str = None
    window: float = None
    window_states: str = "record"
    smoothed: object = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        if not isinstance(self.record, Record):
            raise TypeError(f"record must be a bayespend Record, got {type(self.record).__name__}")
        self.forcing = NoForcing() if self.forcing is None else self.forcing
        if not isinstance(self.forcing, Forcing):
            raise TypeError(f"forcing must be a bayespend Forcing, got {type(self.forcing).__name__}")
        if isinstance(self.initial_state, str):
            if self.initial_state == "auto":
                # A free swing's start state, read off the smoothed record at its
                # edge, carries an error that one trajectory keeps to its end
                # (a synthetic swing: 4.6 noise floors at the rig's own mu):
                # estimated, about the value read off.
                self.initial_state = "estimate" if isinstance(self.forcing, NoForcing) else "rest"
            if self.initial_state not in ("rest", "record", "estimate"):
                raise ValueError(f"initial_state must be 'auto', 'rest', 'record', 'estimate' or "
                                 f"{2 * self.record.n_links} numbers, got {self.initial_state!r}")
        else:
            state = np.asarray(self.initial_state, dtype=float)
            if state.shape != (2 * self.record.n_links,) or not np.all(np.isfinite(state)):
                raise ValueError(f"initial_state must hold {2 * self.record.n_links} finite numbers "
                                 f"(angles then rates), got {self.initial_state!r}")
            self.initial_state = state
        if self.window_states not in ("record", "estimate"):
            raise ValueError(f"window_states must be 'record' or 'estimate', got {self.window_states!r}")
        if self.window is not None and not (self.window > 0 and np.isfinite(self.window)):
            raise ValueError(f"window must be a positive number of seconds, got {self.window!r}")
        self.name = self.name or "record"
        if not (self.smoothed is None or isinstance(self.smoothed, (SmoothedStates, str))):
            raise TypeError(f"smoothed must be the record's SmoothedStates, got "
                            f"{type(self.smoothed).__name__}")
        # Smoothed once: a copy (dataclasses.replace) keeps the smoothing unless
        # its record is another; a failure to smooth (quick) is tried again.
        if not (isinstance(self.smoothed, SmoothedStates) and self.smoothed.times is self.record.times):
            self.smoothed = None
        if self.smoothed is None and self.read_windows.size:
            self.smoothed = _smoothing(self.record)

    @property
    def window_modes(self) -> list:
        """How the start state of each window is known: ``"rest"``, ``"record"``, ``"estimate"`` or an array."""
        return [self.initial_state if w == 0 else self.window_states
                for w in range(len(self.window_starts))]

    @property
    def read_windows(self) -> np.ndarray:
        """Indices of the windows whose start state is read off the record, shape (k,)."""
        return np.array([w for w, mode in enumerate(self.window_modes)
                         if isinstance(mode, str) and mode != "rest"], dtype=int)

    def read_states(self) -> tuple[np.ndarray, np.ndarray]:
        """The start states of :attr:`read_windows` read off the record (:func:`record_states`).

        Returns
        -------
        states, errors : ndarray, shape (k, 2 n)
        """
        windows = self.read_windows
        if not windows.size:
            empty = np.empty((0, 2 * self.record.n_links))
            return empty, empty
        return record_states(self.record, self.window_starts[windows], smoothed=self.smoothed)

    @property
    def window_starts(self) -> np.ndarray:
        """Sample index at which each window starts, shape (n_windows,)."""
        t = self.record.times
        if self.window is None:
            return np.array([0])
        edges = np.arange(t[0], t[-1], self.window)
        starts = np.unique(np.searchsorted(t, edges))
        return starts[starts < t.size - 1]


def experiment_list(experiments) -> list[Experiment]:
    """One experiment or several, checked to be of one chain under distinct names."""
    experiments = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    if not experiments:
        raise ValueError("need at least one experiment")
    names = [e.name for e in experiments]
    if len(set(names)) != len(names):
        raise ValueError(f"experiment names must differ, got {names}")
    n = experiments[0].record.n_links
    for e in experiments:
        if e.record.n_links != n:
            raise ValueError(f"record {e.name} has {e.record.n_links} links, {names[0]} has {n}")
    return experiments
