"""A start that is checked: the equation-error estimate, simulated, and refined where it fails.

The equation-error start (:mod:`bayespend.inference.start`) solves the
equations of motion averaged along the records.  It can explain those
equations well and still be far from the rig: where the links swing nearly
together, a coupling term looks like an inertia of link 1, and the scale of
every entry of the links beyond it is then weakly pinned.  (On 100 s of the
reference rig at 0.6 Hz and 0.2 deg the regression put every entry of links 2
and 3 at 0.02 of the truth, with an equation residual of 0.008; a fit from
there ended 72 noise floors above the record with B3, N12 and M2 on the
bounds of priors built around it.)

So the start is checked by simulating it, on short windows of the records
(multiple shooting), each window from the state read off the record at its
start: there a wrong mu shows as a misfit, without the phase drift or the
chaos that make a whole-record misfit rugged.  A Levenberg-Marquardt fit of
those windows, within bounds :data:`SEARCH_FACTOR` either side of the
estimate, refines it; the candidate with the lower windowed misfit is the
start.  :class:`StartSearch` says what was tried, how each candidate fared
against the records' noise floor and how far apart the candidates were.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..data.noise_floor import noise_floor
from ..model.parameters import PAPER_PARAMS, check_realisable, mass_matrix_definite, param_names
from ..model.priors import LogUniform
from .fit import fit
from .verdict import POOR_FIT_EXCESS
from .experiment import Experiment, record_states
from .likelihood import LogPosterior
from .smoothing import StillRecordError, still_reason
from .start import StartEstimate, StartWarning, positive_start, start_from_data

__all__ = ["SEARCH_FACTOR", "SEARCH_WINDOW", "StartSearch", "check_given_start", "equation_error_start",
           "search_start"]

#: Window of the search (s): a few swings of a laboratory pendulum at most,
#: short enough that a start-state error grows by under a decade at the
#: Lyapunov exponents of the chaotic rigs seen (up to about 2 1/s).
SEARCH_WINDOW = 1.0
#: Fewest samples a search window spans: fewer constrain mu too little.
MIN_SEARCH_SAMPLES = 20
#: Most windows a search fits (spread evenly over the records).
MAX_SEARCH_WINDOWS = 48
#: Fewest windows per record for a search: with fewer the record is its own window.
MIN_SEARCH_WINDOWS = 4
#: Residual rms over the noise floor on the search windows below which a
#: windowed fit is taken to follow the record; above it the windows are
#: halved (down to MIN_SEARCH_SAMPLES samples).  States read off the record
#: start each window with their own errors: the rig's own mu measured 1.4 on
#: 1-s windows of the reference record, 1.6 on 0.1-s windows of a turning
#: double pendulum (20 on its 1-s windows).
WINDOW_FOLLOWS = 2.0
#: Largest ratio of the whole-record fit's excess over the noise floor on the
#: search windows to the best candidate's there, for the whole-record fit to
#: be chosen: windows from states read off the record carry those states'
#: errors, so good fits differ there by a few per cent.
AGREEMENT = 1.5
#: The search's bounds on each free entry of mu: this factor either side of
#: the equation-error estimate (the 40-fold errors seen fit well inside).
SEARCH_FACTOR = 1000.0
#: Residual rms over the noise floor on the search windows within which a
#: start the user gave is kept as given: that of a poor fit, since a record
#: with an effect the model lacks leaves even the rig's own mu a few floors
#: above its windows (4 on the discrepancy tests' records), while starts a
#: decade off in one entry leave 10-80.
GIVEN_START_FOLLOWS = POOR_FIT_EXCESS
#: Whole-record residual rms, over the rms of the records' angles about their
#: means, from which a simulation has lost the record (its phase gone: about
#: 1.4 for an unrelated motion of the same spread).
LOST_SHARE = 0.5
#: The spread (rad) of a link that turns over: that of an angle uniform on the
#: circle, pi / sqrt(3).  Its unwrapped angle spreads without bound, and so
#: would the share's denominator.
TURNING_SPREAD = np.pi / np.sqrt(3.0)
#: Simulations a stage of a fit of the search takes at most.  Where the
#: windows follow the record, or the whole record from a start that follows
#: them, a few hundred do; windows too long for a chaotic record, or its
#: whole length, are no basin at all, and took the fit's own cap (20 000:
#: 120 of the 146 s a 30-s chaotic record at 400 Hz took) to say so.
SEARCH_EVALUATIONS = 3000
#: Moves of one entry of mu tried where the windowed fit stays above the
#: floor (a local minimum): a decade or two either way, half decades apart.
SCAN_FACTORS = 10.0 ** np.array([-2.0, -1.5, -1.0, -0.5, 0.5, 1.0, 1.5, 2.0])
#: Scans (each followed by Levenberg-Marquardt) at most.
SCAN_ROUNDS = 3


@dataclass(frozen=True)
class StartSearch:
    """What :func:`search_start` tried and what it chose.

    Attributes
    ----------
    estimate : StartEstimate
        The chosen start, in the form of the equation-error estimate (its
        ``mu`` the chosen one; ``scale_convention`` and ``fixed`` those of
        the regression), to give to :class:`~bayespend.LogPosterior` as
        ``start``.
    candidates : list of dict
        One per candidate, in the order tried: ``name``, ``mu`` (name ->
        value), ``window_F`` (rad^2 over the search windows) and
        ``window_excess`` (residual rms over the records' noise floor; 1 at
        the floor).
    chosen : str
        The ``name`` of the chosen candidate.
    window : float or None
        Search window (s); None where the records were too short for one.
    spread : float
        Largest ratio between the candidates' values of any entry of mu (1
        when they agree).
    n_simulations : int
    seconds : float
    """

    estimate: StartEstimate
    candidates: list = field(default_factory=list)
    chosen: str = "equation error"
    window: float | None = None
    spread: float = 1.0
    n_simulations: int = 0
    seconds: float = 0.0

    @property
    def needs_windows(self) -> bool:
        """bool : The records do not follow from one start: fit them in windows of :attr:`window`.

        The chosen start follows the search windows (within
        :data:`WINDOW_FOLLOWS` of their noise floor) but leaves the whole
        records more than :data:`bayespend.inference.verdict.POOR_FIT_EXCESS`
        times further above theirs: what a chaotic record does, where a
        start-state error grows along the record.  (A missing effect leaves
        the windows above their floor too.)  Or the whole-record fit's residual
        is :data:`LOST_SHARE` of the records' own spread or more, while the
        windows are far closer: one trajectory has lost the record, which
        a missing effect does not (a damping held at 2.5 times its value
        left 0.18; chaotic records 1.1-4.8), and the windows' excess is that of the
        states read off a coarse record (0.5-s windows of a 50-Hz chaotic
        record: 8 floors), which estimating them removes.
        """
        if self.window is None:
            return False
        chosen, = [c for c in self.candidates if c["name"] == self.chosen]
        # The whole-record fit: the best that one trajectory from the records' start does.
        lost = self.candidates[-1]["record_share"] >= LOST_SHARE
        return ((chosen["window_excess"] <= WINDOW_FOLLOWS or lost)
                and chosen["record_excess"] > POOR_FIT_EXCESS * chosen["window_excess"])

    @property
    def follows_whole_records(self) -> bool:
        """bool : The chosen start is the whole-record fit, and it follows the records.

        Its excess over the noise floor on the whole records is within
        :data:`AGREEMENT` of its excess on the search windows (where the
        states read off the record add their own errors): one trajectory
        per record will do.
        """
        if self.window is None or self.chosen != "whole-record fit":
            return False
        chosen = self.candidates[-1]
        return chosen["record_excess"] <= AGREEMENT * chosen["window_excess"]

    @property
    def mu(self) -> np.ndarray:
        """The chosen start, shape (n_params,)."""
        return self.estimate.mu

    def to_dict(self) -> dict:
        """JSON-serialisable summary (without the estimate, which holds it)."""
        return {"chosen": self.chosen, "window_s": self.window, "spread": float(self.spread),
                "n_simulations": int(self.n_simulations), "seconds": float(self.seconds),
                "candidates": [dict(c) for c in self.candidates]}


def _long_enough(experiments, window):
    """Whether windows of ``window`` s span :data:`MIN_SEARCH_SAMPLES` samples of every record."""
    return all(window >= MIN_SEARCH_SAMPLES * e.record.sample_interval for e in experiments)


def _search_window(experiments):
    """The search window (s), or None where a record is too short to hold enough of them."""
    window = SEARCH_WINDOW
    for e in experiments:
        if e.window is not None:
            window = min(window, e.window)
    shortest = min(e.record.duration for e in experiments)
    window = min(window, shortest / MIN_SEARCH_WINDOWS)
    return window if _long_enough(experiments, window) else None


def _windowed(experiments, window):
    """The experiments cut into search windows, each started from the record's state.

    Where the records hold more than :data:`MAX_SEARCH_WINDOWS` windows, that
    many spread evenly over them (in proportion to each record's length):
    every window is its own simulation at each evaluation, and a few dozen
    pin mu as well as thousands would at a fraction of the time.
    """
    count = sum(math.ceil(e.record.duration / window) for e in experiments)
    if count <= MAX_SEARCH_WINDOWS:
        return _windowed_whole(experiments, window)
    total = sum(e.record.duration for e in experiments)
    out = []
    for e in experiments:
        share = max(1, round(MAX_SEARCH_WINDOWS * e.record.duration / total))
        offsets = np.linspace(0.0, e.record.duration - window, share)
        t = e.record.times - e.record.times[0]
        indices = np.minimum(np.searchsorted(t, offsets - 1e-9 * window), t.size - 1)
        states, _ = record_states(e.record, indices, smoothed=e.smoothed)
        for index, state in zip(indices, states):
            piece = e.record.select(t[index], t[index] + window)
            if still_reason(piece.angles, piece.times) is not None:
                continue  # a swing come to rest: nothing to fit there (and fit refuses it)
            first = index == 0 and not (isinstance(e.initial_state, str)
                                        and e.initial_state in ("record", "estimate"))
            out.append(dataclasses.replace(
                e, record=piece, window=None, initial_state=e.initial_state if first else state,
                name=f"{e.name}@{e.record.times[index]:g}"))
    return out or _windowed_whole(experiments, window)


def _windowed_whole(experiments, window):
    """Each record cut into windows of ``window`` s from its start, every one simulated."""
    return [dataclasses.replace(
        e, window=window, window_states="record",
        initial_state="record" if isinstance(e.initial_state, str)
        and e.initial_state == "estimate" else e.initial_state) for e in experiments]


def _pooled_floor(experiments):
    """The rms noise floor of the records' channels (rad), measured once on the whole records."""
    floors = np.concatenate([noise_floor(e.record.angles, e.record.times) for e in experiments])
    return float(np.sqrt(np.mean(floors**2)))


def _excess(lp, F, floor):
    """Residual rms of ``F`` over ``lp``'s observations, over the pooled noise ``floor``."""
    rms = np.sqrt(F / lp.n_observations) if np.isfinite(F) else np.inf
    return float(rms / floor)


def equation_error_start(experiments) -> StartEstimate:
    """The equation-error start of the records, or the reference values for a triple it cannot give.

    :func:`bayespend.inference.start.start_from_data` on the records, unchecked;
    where it fails (a record too short, a wrong drive) a triple starts from
    the reference values with a :class:`~bayespend.inference.start.StartWarning`.

    Parameters
    ----------
    experiments : Experiment or list of Experiment

    Returns
    -------
    StartEstimate
        The reference values have no ``equation_residual``.

    Raises
    ------
    bayespend.inference.smoothing.StillRecordError
        A record that does not move.
    ValueError
        No start from the data for a chain other than the reference triple.
    """
    experiments = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    n = experiments[0].record.n_links
    try:
        with np.errstate(divide="ignore", invalid="ignore"):
            return start_from_data(experiments)
    except StillRecordError:
        raise  # nothing to identify: the reference values would not change that
    except ValueError as exc:
        if n != 3:
            raise ValueError(f"no start from the data: {exc}; check the forcing flags, or give "
                             "a start (--start)") from None
        # A rough record (short, a wrong drive) still has the reference rig to start from.
        warnings.warn(StartWarning(f"no start from the data ({exc}); starting from the "
                                   "reference values instead", reason=str(exc)), stacklevel=2)
        return _reference_estimate(n)


def _start_name(estimate):
    """What a start estimate is, for the search's report."""
    return "equation error" if estimate.equation_residual else "reference values"


def search_start(experiments, *, estimate=None, fixed=None, priors=None, extensions=None,
                 free_extensions=(), max_step=None, name=None) -> StartSearch:
    """A start for mu from the records, checked by simulation and refined where it fails.

    Parameters
    ----------
    experiments : Experiment or list of Experiment
        Records of one rig with their forcings.
    estimate : StartEstimate, optional
        The equation-error estimate, where it was made already
        (:attr:`bayespend.LogPosterior.start_estimate`); made here otherwise.
    fixed : dict, optional
        Name -> value held fixed, as the posterior will hold them (a fixed
        entry of mu replaces the free-swing scale convention).
    priors : dict, optional
        Name -> prior the user gave: the search stays within those of mu.
    extensions, free_extensions, max_step
        As for :class:`~bayespend.LogPosterior`: the search simulates the
        model that will be fitted.
    name : str, optional
        What ``estimate`` is, for the report (``"equation error"`` or
        ``"reference values"`` by default).

    Returns
    -------
    StartSearch
        Its ``estimate`` goes to :class:`~bayespend.LogPosterior` as ``start``.

    Raises
    ------
    bayespend.inference.smoothing.StillRecordError
        A record that does not move.
    ValueError
        No start from the data for a chain other than the reference triple.
    """
    began = time.perf_counter()
    experiments = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    n = experiments[0].record.n_links
    if estimate is None:
        estimate = equation_error_start(experiments)
    elif not isinstance(estimate, StartEstimate):
        raise TypeError(f"estimate must be a StartEstimate, got {type(estimate).__name__}")
    raw, name = estimate, name or _start_name(estimate)
    window = _search_window(experiments)
    if window is None:
        search = StartSearch(estimate=raw, chosen=name, seconds=time.perf_counter() - began)
        return dataclasses.replace(search, estimate=dataclasses.replace(
            raw, search=search.to_dict()))
    mu0 = _definite(positive_start(raw.mu, n), n)
    if not np.array_equal(mu0, positive_start(raw.mu, n)):
        raw = dataclasses.replace(raw, mu=mu0)
        name = f"{name} (couplings halved to a definite mass matrix)"
    fixed = dict(fixed or {})
    if not set(fixed) & set(param_names(n)):
        fixed = {**raw.fixed, **fixed}
    wide = {p: LogUniform(v / SEARCH_FACTOR, v * SEARCH_FACTOR)
            for p, v in zip(param_names(n), mu0) if p not in fixed}
    wide.update({p: prior for p, prior in (priors or {}).items() if p in wide})
    options = dict(start=raw, priors=wide, fixed=fixed, extensions=extensions,
                   free_extensions=free_extensions, max_step=max_step)
    windowed = LogPosterior(_windowed(experiments, window), **options)
    whole = LogPosterior(experiments, **options)
    floor = _pooled_floor(experiments)  # the windows' floor too: they are pieces of these records
    # The estimate as the posterior takes it: moved inside a prior the user narrowed.
    values = {p: windowed.defaults[p] for p in windowed.mu_names}
    first, n_simulations = dict(values), 0
    while True:
        refined = fit(windowed, start={k: v for k, v in values.items() if k in windowed.names},
                      continuation=False, final_nelder_mead=False,
                      max_evaluations=SEARCH_EVALUATIONS)
        values, n_simulations = refined.values, n_simulations + refined.n_evaluations
        # Windows too long for the record's divergence leave even the rig's own
        # mu far above the floor: shorter ones, from where this fit ended.
        shorter = window / 2
        if (_excess(windowed, refined.F, floor) <= WINDOW_FOLLOWS
                or not _long_enough(experiments, shorter)):
            break
        window, windowed = shorter, LogPosterior(_windowed(experiments, shorter), **options)
    for _ in range(SCAN_ROUNDS):
        # A local minimum even of short windows: the best one-entry move of a
        # coarse grid (one batch of simulations), then Levenberg-Marquardt.
        if _excess(windowed, refined.F, floor) <= WINDOW_FOLLOWS:
            break
        moved, n_scanned = _best_one_entry_move(windowed, values, refined.F)
        n_simulations += n_scanned
        if moved is None:
            break
        rescanned = fit(windowed, start=moved, continuation=False, final_nelder_mead=False,
                        max_evaluations=SEARCH_EVALUATIONS)
        n_simulations += rescanned.n_evaluations
        if not rescanned.F < refined.F:
            break
        refined, values = rescanned, rescanned.values
    candidates = [_candidate(name, first, windowed, whole, floor),
                  _candidate("windowed fit", values, windowed, whole, floor)]
    # The whole records from the better of the two: within the search's wide
    # bounds, so that default priors about the start hold its optimum.
    better = min(candidates, key=lambda c: c["window_F"])
    # From a start that follows the windows, one stage on the whole records
    # does; from one that does not, the continuation in time.
    final = fit(whole, start={k: v for k, v in better["values"].items() if k in whole.names},
                final_nelder_mead=False, continuation=better["window_excess"] > WINDOW_FOLLOWS,
                max_evaluations=SEARCH_EVALUATIONS)
    candidates.append(_candidate("whole-record fit", final.values, windowed, whole, floor))
    n_simulations += 2 + final.n_evaluations
    best = _chosen(candidates)
    mus = np.array([[c["mu"][p] for p in param_names(n)] for c in candidates])
    spread = float(np.max(mus.max(axis=0) / mus.min(axis=0)))
    chosen_mu = np.array([best["mu"][p] for p in param_names(n)])
    for c in candidates:
        del c["values"]
    search = StartSearch(estimate=raw, candidates=candidates, chosen=best["name"],
                         window=float(window), spread=spread, n_simulations=n_simulations,
                         seconds=time.perf_counter() - began)
    return dataclasses.replace(search, estimate=dataclasses.replace(raw, mu=chosen_mu,
                                                                    search=search.to_dict()))


def check_given_start(experiments, mu, *, fixed=None, priors=None, extensions=None,
                      free_extensions=(), max_step=None) -> StartSearch | None:
    """A start the user gave, simulated on the search's windows; searched from where it fails.

    A rough start is what a user has: 10 times off in an inertia is no
    pendulum at all, and one off by less can still start a fit in the wrong
    basin.  Where ``mu`` is a pendulum and follows the search windows of the
    records (within :data:`GIVEN_START_FOLLOWS` noise floors) it is kept as
    it is and None is returned; otherwise :func:`search_start` runs from it.

    Parameters
    ----------
    experiments : Experiment or list of Experiment
    mu : array_like, shape (n_params,)
    fixed, priors, extensions, free_extensions, max_step
        As for :func:`search_start`.

    Returns
    -------
    StartSearch or None
        The search from ``mu`` (its candidates name it "given start"), or
        None where ``mu`` follows the records.
    """
    experiments = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    n = experiments[0].record.n_links
    mu = np.asarray(mu, dtype=float)
    given = _given_estimate(mu, n)
    window = _search_window(experiments)
    if window is None:
        return None  # too short to check on windows: the fit from it is all there is
    if mass_matrix_definite(mu[None, :])[0]:
        windowed = LogPosterior(_windowed(experiments, window), start=mu, fixed=fixed,
                                extensions=extensions, free_extensions=free_extensions,
                                max_step=max_step)
        values = {p: windowed.defaults[p] for p in windowed.mu_names if p in windowed.names}
        F = float(windowed.sum_of_squares(windowed.to_theta(values)[None, :])[0])
        if _excess(windowed, F, _pooled_floor(experiments)) <= GIVEN_START_FOLLOWS:
            return None
    return search_start(experiments, estimate=given, fixed=fixed, priors=priors,
                        extensions=extensions, free_extensions=free_extensions,
                        max_step=max_step, name="given start")


def _best_one_entry_move(windowed, values, F):
    """The best of the grid of :data:`SCAN_FACTORS` moves of one free entry of mu, if it lowers ``F``.

    Every move is simulated in one batch (those no pendulum has are
    skipped): where one entry is off by a decade or more, the others
    adjusted to it make a local minimum that no local step leaves.

    Returns
    -------
    values : dict or None
        The free values after the best move; None where no move lowers F.
    n_simulations : int
    """
    lp = windowed
    base = lp.to_theta({k: v for k, v in values.items() if k in lp.names})
    points = []
    for p in lp.mu_names:
        if p not in lp.names:
            continue
        i = lp.names.index(p)
        low, high = lp.priors[p].sampled_bounds()
        for factor in SCAN_FACTORS:
            theta = base.copy()
            theta[i] = np.clip(theta[i] + np.log(factor), low, high)
            points.append(theta)
    points = np.array(points)
    points = points[mass_matrix_definite(lp.mu(points))]
    if not len(points):
        return None, 0
    scanned = lp.sum_of_squares(points)
    best = int(np.argmin(scanned))
    if not scanned[best] < F:
        return None, len(points)
    natural = lp.to_natural(points[best])
    return {name: float(natural[name]) for name in lp.names}, len(points)


def _definite(mu, n):
    """``mu`` with its couplings halved until the mass matrix is definite everywhere.

    A start no pendulum has cannot be simulated, so a local search from it
    cannot move; couplings larger than the inertias allow are what makes one.
    """
    mu = np.array(mu, dtype=float)
    couplings = slice(n, n + n * (n - 1) // 2)
    for _ in range(60):
        if mass_matrix_definite(mu[None, :])[0]:
            break
        mu[couplings] *= 0.5
    return mu


def _candidate(name, values, windowed, whole, floor):
    """A candidate's mu and its misfit on the search windows and on the whole records."""
    row = {"name": name, "values": dict(values)}
    for key, lp in (("window", windowed), ("record", whole)):
        theta = lp.to_theta({k: v for k, v in values.items() if k in lp.names})
        F = float(lp.sum_of_squares(theta[None, :])[0])
        row[f"{key}_F"], row[f"{key}_excess"] = F, _excess(lp, F, floor)
    spread = min(np.sqrt(np.mean(np.concatenate([
        (e.record.angles - e.record.angles.mean(axis=0)).ravel() for e in whole.experiments]) ** 2)),
        TURNING_SPREAD)
    row["record_share"] = float(np.sqrt(row["record_F"] / whole.n_observations) / spread
                                if np.isfinite(row["record_F"]) and spread > 0 else np.inf)
    row["mu"] = {p: float(values[p]) if p in values else float(whole.fixed.get(p, whole.defaults[p]))
                 for p in whole.mu_names}
    return row


def _chosen(candidates):
    """The whole-record fit where it still follows the windows, else the best on the windows.

    A whole-record optimum of a predictable record explains the windows as
    well as their own optimum (within :data:`AGREEMENT` of its excess over
    the floor) and pins mu better; one of a chaotic record, fitted through
    its divergence, does not.
    """
    on_windows = min(candidates, key=lambda c: c["window_F"])
    last = candidates[-1]
    if (np.isfinite(last["record_F"])
            and last["window_excess"] <= AGREEMENT * on_windows["window_excess"]):
        return last
    return on_windows


def _reference_estimate(n):
    """The reference values in the form of a start estimate (a triple only)."""
    return _given_estimate(PAPER_PARAMS, n)


def _given_estimate(mu, n):
    """A mu given by hand, in the form of a start estimate (no regression, no scale convention)."""
    mu = np.array(mu, dtype=float)
    return StartEstimate(mu=mu, names=param_names(n), extension_values={}, scale_convention=None,
                         fixed={}, equation_residual={}, realisable=check_realisable(mu),
                         rates_error=np.full(n, np.nan))
