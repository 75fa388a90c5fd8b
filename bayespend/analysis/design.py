"""What to measure next: the expected posterior sd of chosen parameters after one more run.

A run folder's model (:class:`~bayespend.inference.saved_model.SavedModel`)
says how well its records determine each parameter.  For a candidate next
experiment (a drive, a duration, a sampling rate, a start, a noise level)
:func:`design` predicts the posterior after a joint fit of the run's records
with the new one, in the sampling space of the run (log for log-scale
parameters; docs/design.md §4.5):

- the current precision ``P0``: the inverse covariance of the run's
  structural parameters (mu and free extension coefficients), from its
  posterior draws where it was sampled, its Laplace covariance otherwise;
- the candidate's Fisher information ``F``: ``J^T J / sigma^2`` over the
  candidate's simulated trajectory at the run's optimum, from the batched
  finite-difference sensitivities of
  :func:`bayespend.inference.laplace.sensitivities`; the start state of the
  new record is a nuisance parameter where the fit would estimate it (a free
  swing: Schur complement with its prior), known where it is rest;
- the expected covariance ``(P0 + F)^-1``, and from it the expected sd of
  each target.

Candidates are ranked by the mean over the targets of ``log(expected sd /
current sd)``: the geometric mean shrinkage, lowest first.

The prediction is linear.  It fails where the trajectory is chaotic: the
sensitivities then grow as ``exp(lambda t)`` and the fit does not find the
linearised optimum.  The largest Lyapunov exponent along the candidate's
trajectory is read off the same sensitivities (the growth of the largest
singular value of the angles' sensitivity to the start state); a candidate
whose sensitivity grows by more than ``exp(CHAOTIC_GROWTH)`` over the record is
flagged, scored as a windowed fit would see it (windows of
``WINDOW_GROWTH / lambda`` seconds, each from an estimated state), and
ranked after every candidate that is not.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import write_json
from ..data.record import Record
from ..inference.experiment import Experiment
from ..inference.laplace import sensitivities
from ..inference.saved_model import SavedModel
from ..model.forcing import forcing_from_dict
from .candidate_runs import Candidate, base_experiment, planned_candidates, planned_noise

__all__ = ["CHAOTIC_GROWTH", "Design", "Score", "current_covariance", "design",
           "lyapunov_from_growth", "planned_record", "realised_sd", "score_candidate"]

#: A candidate whose start-state sensitivity grows by more than this factor
#: (as ``log``) over the record is too nonlinear for the linear prediction: a
#: start error of one noise sd (0.1 deg) grown tenfold is 1 deg.  Measured:
#: a triple pendulum's 100-s record whose sensitivity grew 93-fold (0.6 Hz,
#: q = 3, swings of 110 deg) gave a joint fit whose sd was half the
#: prediction; below tenfold, prediction and joint fit agree within 5 %
#: (benchmarks/bench_design.py).
CHAOTIC_GROWTH = math.log(10.0)

#: A chaotic candidate is scored as a fit in windows over which the
#: sensitivity grows by ``exp(WINDOW_GROWTH)`` (about 7), each window from an
#: estimated state: short enough to stay linear, long enough to carry information.
WINDOW_GROWTH = 2.0

#: Relative sd above which a parameter is not well determined (the
#: identifiability report's ``rel_sd`` threshold, bayespend.analysis.identifiability).
REL_SD_DETERMINED = 0.1

@dataclass(frozen=True)
class Score:
    """What one candidate is expected to give.

    Attributes
    ----------
    candidate : Candidate
    expected_sd : dict
        Target -> expected posterior sd after the joint fit (natural units).
    expected_rel_sd : dict
        Target -> the same as a relative sd (the sd of ``log x`` for a
        log-scale parameter).
    criterion : float
        Mean over the targets of ``log(expected sd / current sd)``; lower is better.
    lyapunov : float
        Largest Lyapunov exponent along the trajectory (1/s), from the
        start-state sensitivities.
    chaotic : bool
        The sensitivity grows more than :data:`CHAOTIC_GROWTH` over the record.
    window : float or None
        Window length (s) the score assumes (chaotic candidates), else None.
    """

    candidate: Candidate
    expected_sd: dict
    expected_rel_sd: dict
    criterion: float
    lyapunov: float
    chaotic: bool
    window: float | None = None

    def to_dict(self) -> dict:
        return {**self.candidate.to_dict(), "label": self.candidate.label,
                "expected_sd": dict(self.expected_sd),
                "expected_rel_sd": dict(self.expected_rel_sd), "criterion": float(self.criterion),
                "lyapunov": float(self.lyapunov), "chaotic": bool(self.chaotic),
                "window": self.window}

    @classmethod
    def from_dict(cls, data: dict) -> "Score":
        return cls(candidate=Candidate.from_dict(data), expected_sd=dict(data["expected_sd"]),
                   expected_rel_sd=dict(data["expected_rel_sd"]),
                   criterion=float(data["criterion"]), lyapunov=float(data["lyapunov"]),
                   chaotic=bool(data["chaotic"]), window=data.get("window"))


@dataclass
class Design:
    """The ranked candidates of :func:`design`.

    Attributes
    ----------
    targets : list of str
    targets_reason : str
        Why these targets (given, not well determined, least determined).
    current_sd, current_rel_sd : dict
        Target -> the run's posterior sd now (natural units; relative).
    current_from : str
        ``"posterior draws"`` or ``"Laplace covariance"``.
    noise_sd : list of float
        The planned noise sd per channel (rad).
    scores : list of Score
        Ranked: candidates that are not chaotic first, each group by criterion.
    repeat : Score or None
        The run's own experiment once more (same drive, duration, rate, start),
        where the run was of one record (and, for a free swing, its release
        is known): the baseline a design must beat.
    """

    targets: list
    targets_reason: str
    current_sd: dict
    current_rel_sd: dict
    current_from: str
    noise_sd: list
    scores: list
    repeat: Score | None = None
    model_source: str = ""
    settings: dict = field(default_factory=dict)

    @property
    def recommended(self) -> Score:
        """The best candidate (the first of :attr:`scores`)."""
        return self.scores[0]

    def to_dict(self) -> dict:
        best = self.recommended
        return {"targets": list(self.targets), "targets_reason": self.targets_reason,
                "current_sd": dict(self.current_sd), "current_rel_sd": dict(self.current_rel_sd),
                "current_from": self.current_from,
                "noise_sd": [float(s) for s in self.noise_sd],
                "recommended": {"forcing": best.candidate.forcing.to_dict(),
                                "duration": best.candidate.duration,
                                "rate": best.candidate.rate,
                                "start": best.to_dict()["start"], "label": best.candidate.label,
                                "expected_sd": dict(best.expected_sd),
                                "expected_rel_sd": dict(best.expected_rel_sd),
                                "criterion": best.criterion, "chaotic": best.chaotic},
                "repeat": None if self.repeat is None else self.repeat.to_dict(),
                "candidates": [s.to_dict() for s in self.scores],
                "model_source": self.model_source, "settings": dict(self.settings)}

    @classmethod
    def from_dict(cls, data: dict) -> "Design":
        return cls(targets=list(data["targets"]), targets_reason=data["targets_reason"],
                   current_sd=dict(data["current_sd"]), current_rel_sd=dict(data["current_rel_sd"]),
                   current_from=data["current_from"], noise_sd=list(data["noise_sd"]),
                   scores=[Score.from_dict(s) for s in data["candidates"]],
                   repeat=None if data.get("repeat") is None else Score.from_dict(data["repeat"]),
                   model_source=data.get("model_source", ""), settings=data.get("settings", {}))

    def save(self, path) -> Path:
        """Write :meth:`to_dict` as JSON (``design.json``), atomically."""
        path = Path(path)
        write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path) -> "Design":
        return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))


# -- the criterion ---------------------------------------------------------------------

def _natural_slope(prior, value):
    """d(natural)/d(sampled) of ``prior`` at the natural ``value``."""
    return float(value) if prior.log_scale else 1.0


def _relative(value, sd):
    """Relative sd: sd / |value| (for a log-scale parameter, the sd of its log to first order)."""
    return float(sd) / max(abs(float(value)), 1e-300)


def current_covariance(model: SavedModel) -> tuple:
    """The run's posterior covariance of its structural parameters in the sampling space.

    Returns
    -------
    names : tuple of str
        :attr:`SavedModel.structural_names`.
    covariance : ndarray, shape (d, d)
    source : str
        ``"posterior draws"`` (a sampled run with more draws than twice the
        parameters) or ``"Laplace covariance"``.
    """
    names = model.structural_names
    index = [model.names.index(n) for n in names]
    if model.draws is not None and model.draws.shape[0] > 2 * len(names):
        sampled = np.stack([model.priors[n].to_sampled(model.draws[:, i])
                            for n, i in zip(names, index)], axis=-1)
        return names, np.cov(sampled, rowvar=False).reshape(len(names), len(names)), \
            "posterior draws"
    return names, model.covariance[np.ix_(index, index)], "Laplace covariance"


def _planned_record(model, candidate, noise_sd, rng, values=None):
    """The candidate's record as the rig would give it: simulated at ``values``, plus noise.

    Returns the record and the simulated states (angles, rates) along it.
    """
    n = model.n_links
    times = np.arange(candidate.n_samples) / candidate.rate
    blank = Record(times=times, angles=np.zeros((times.size, n)), source=None)
    start = "rest" if candidate.start is None else np.asarray(candidate.start, dtype=float)
    lp = model.log_posterior([Experiment(blank, candidate.forcing, initial_state=start)],
                             noise_sd=noise_sd)
    theta = model.theta(lp, values=values)
    predictions, ok = lp.predict(theta[None, :])
    if not ok[0]:
        raise ValueError(f"the model's simulation of {candidate.label} failed")
    angles = predictions[0][0] + np.asarray(noise_sd) * rng.standard_normal((times.size, n))
    trajectory = lp.trajectories(theta)[0]
    return Record(times=times, angles=angles, source=None), trajectory


def planned_record(model: SavedModel, candidate: Candidate, *, values=None, noise_sd=None,
                   seed=None) -> Record:
    """A record of ``candidate`` as the model says the rig would measure it.

    For trying a design before running it: fit it jointly with the run's
    records (``model.log_posterior([..., Experiment(record, candidate.forcing)])``)
    and compare the sd with :attr:`Score.expected_sd`.

    Parameters
    ----------
    model : SavedModel
    candidate : Candidate
    values : dict, optional
        Name -> natural value of the rig simulated; the model's optimum by default.
    noise_sd : array_like, shape (n_links,), optional
        White noise sd per channel (rad); the run's own estimate by default.
    seed : int or numpy.random.Generator, optional

    Returns
    -------
    Record
        Shape (candidate.n_samples, n_links), from t = 0; no file.
    """
    noise_sd = planned_noise(model) if noise_sd is None else np.broadcast_to(
        np.asarray(noise_sd, dtype=float), (model.n_links,)).copy()
    values = None if values is None else {**model.values, **values}
    return _planned_record(model, candidate, noise_sd, np.random.default_rng(seed), values)[0]


def realised_sd(model: SavedModel, score: Score, experiments, *, values=None,
                seed=None) -> dict:
    """The sd a joint fit gives when ``score``'s candidate is run on a simulated rig.

    The check of a design before it is run: :func:`planned_record` of the
    candidate (at ``values``, the model's optimum by default), fitted with
    the run's own ``experiments`` from the optimum (in windows where the
    score assumed them); the Laplace sd of each target at the joint optimum.

    Parameters
    ----------
    model : SavedModel
    score : Score
        Of :func:`score_candidate` or :func:`design`.
    experiments : sequence of Experiment
        The records the model was fitted on.
    values : dict, optional
        Name -> natural value of the simulated rig.
    seed : int or numpy.random.Generator, optional
        Of the simulated record's noise.

    Returns
    -------
    dict
        Target -> sd (natural units), for the targets of ``score``.
    """
    from ..inference.fit import fit

    candidate = score.candidate
    record = planned_record(model, candidate, values=values, seed=seed)
    new = Experiment(record, candidate.forcing, name="planned",
                     initial_state="rest" if candidate.start is None else "estimate",
                     window=score.window,
                     window_states="estimate" if score.window is not None else "record")
    lp = model.log_posterior([*experiments, new])
    # From the optimum, Levenberg-Marquardt alone: the reference procedure's
    # Nelder-Mead polish moves the sd by far less than the design's own error.
    result = fit(lp, start={n: model.values[n] for n in lp.names if n in model.values},
                 continuation=False, final_nelder_mead=False)
    return {t: result.sd[t] for t in score.expected_sd}


def _information(model, record, candidate, trajectory, noise_sd, *, window=None):
    """Fisher information of the structural parameters, nuisance states marginalised.

    Returns the information (d, d) in the order of ``model.structural_names``
    and the start-state sensitivity's largest singular value along time, shape (n_samples,).
    """
    names = model.structural_names
    experiment = Experiment(record, candidate.forcing, initial_state="estimate", window=window,
                            window_states="estimate")
    lp = model.log_posterior([experiment], noise_sd=noise_sd)
    # The states at the true trajectory: a fit of the record would be there.
    angles, rates = trajectory
    starts = experiment.window_starts
    states = {}
    per_window = len(lp.state_names) // len(starts)
    for w, i in enumerate(starts):
        value = np.concatenate([angles[i], rates[i]])
        for name, v in zip(lp.state_names[w * per_window:(w + 1) * per_window], value):
            states[name] = v
    theta = model.theta(lp, values={**model.values, **states})
    index, (jacobian,) = sensitivities(lp, theta)
    white = (jacobian / np.asarray(noise_sd)[None, :, None]).reshape(-1, index.size)
    info = white.T @ white
    columns = [lp.names[i] for i in index]
    first_state = [columns.index(n) for n in lp.state_names[:per_window]]
    growth = np.linalg.svd(jacobian[:, :, first_state], compute_uv=False)[:, 0]
    structural = [columns.index(n) for n in names]
    known_start = candidate.start is None  # rest: the fit holds it
    nuisance = [columns.index(n) for k, n in enumerate(lp.state_names)
                if not (known_start and k < per_window)]
    reduced = info[np.ix_(structural, structural)]
    if nuisance:
        prior = np.array([1.0 / lp.priors[columns[j]].sampled_variance() for j in nuisance])
        block = info[np.ix_(nuisance, nuisance)] + np.diag(prior)
        cross = info[np.ix_(structural, nuisance)]
        reduced = reduced - cross @ np.linalg.solve(block, cross.T)
    return 0.5 * (reduced + reduced.T), growth


def lyapunov_from_growth(times, growth):
    """Largest Lyapunov exponent (1/s) and the log of the sensitivity's largest growth.

    The growth starts at 1 (the angles' sensitivity to the start angles is
    the identity at t = 0).  The exponent is the largest ``log(growth) / t``
    past a tenth of the record: a periodic response's sensitivity grows at
    most as a power of t (amplitude-dependent periods), a chaotic one's as
    ``exp(lambda t)`` until the finite difference saturates, which a slope
    fitted over the whole record would hide.
    """
    t = times - times[0]
    log_growth = np.log(np.maximum(growth, 1e-300))
    late = t >= 0.1 * t[-1]
    return float(np.max(log_growth[late] / t[late])), float(np.max(log_growth))


def score_candidate(model: SavedModel, candidate: Candidate, *, targets, noise_sd,
                    current=None, seed=0) -> Score:
    """The expected posterior sd of ``targets`` after adding ``candidate`` to the run's records.

    Parameters
    ----------
    model : SavedModel
    candidate : Candidate
    targets : sequence of str
        Among ``model.structural_names``.
    noise_sd : array_like, shape (n_links,)
        Planned noise sd per channel (rad).
    current : tuple, optional
        :func:`current_covariance` of ``model`` (computed once by :func:`design`).
    seed : int
        Of the planned record's noise (it moves only the states read off it).

    Returns
    -------
    Score
    """
    names, covariance, _ = current or current_covariance(model)
    precision = np.linalg.pinv(covariance, hermitian=True)
    rng = np.random.default_rng(seed)
    record, trajectory = _planned_record(model, candidate, noise_sd, rng)
    info, growth = _information(model, record, candidate, trajectory, noise_sd)
    lam, log_growth = lyapunov_from_growth(record.times, growth)
    chaotic = log_growth > CHAOTIC_GROWTH
    window = None
    if chaotic:
        window = float(np.clip(WINDOW_GROWTH / max(lam, 1e-12), 50.0 / candidate.rate,
                               candidate.duration))
        info, _ = _information(model, record, candidate, trajectory, noise_sd, window=window)
    expected = np.linalg.pinv(precision + info, hermitian=True)
    sd_now = np.sqrt(np.diag(covariance))
    sd_new = np.sqrt(np.clip(np.diag(expected), 0.0, None))
    index = [names.index(t) for t in targets]
    expected_sd, expected_rel = {}, {}
    for t, i in zip(targets, index):
        prior, value = model.priors[t], model.values[t]
        expected_sd[t] = sd_new[i] * abs(_natural_slope(prior, value))
        expected_rel[t] = _relative(value, expected_sd[t])
    criterion = float(np.mean([np.log(sd_new[i] / sd_now[i]) for i in index]))
    return Score(candidate=candidate, expected_sd=expected_sd, expected_rel_sd=expected_rel,
                 criterion=criterion, lyapunov=lam, chaotic=bool(chaotic), window=window)


def _score_task(payload):
    """One chunk of candidates on a Dask worker (a picklable, module-level function)."""
    model = SavedModel.from_dict(payload["model"])
    return [score_candidate(model, Candidate.from_dict(c), targets=payload["targets"],
                            noise_sd=payload["noise_sd"], seed=s).to_dict()
            for c, s in zip(payload["candidates"], payload["seeds"])]


# -- the study ---------------------------------------------------------------------------

def _default_targets(model, names, covariance):
    sd = np.sqrt(np.diag(covariance))
    rel = {n: _relative(model.values[n],
                        sd[i] * abs(_natural_slope(model.priors[n], model.values[n])))
           for i, n in enumerate(names)}
    loose = [n for n in names if rel[n] > REL_SD_DETERMINED]
    if loose:
        return loose, f"not well determined (relative sd above {REL_SD_DETERMINED:g})"
    least = sorted(names, key=lambda n: -rel[n])[:3]
    return least, "the three least determined (every parameter is well determined)"


def design(model: SavedModel, *, targets=None, candidates=None, space=None, forcing=None,
           starts=None, duration=None, rate=None, noise_sd=None, scheduler=None,
           n_workers=None, progress=False, seed=0) -> Design:
    """Rank candidate next experiments by the expected posterior sd of ``targets``.

    Parameters
    ----------
    model : SavedModel
        :func:`bayespend.load_model` of a fit or sample folder.
    targets : sequence of str, optional
        Parameters to pin down (among mu and the free extension
        coefficients); those not well determined by default.
    candidates : sequence of Candidate, optional
        The candidates; otherwise a grid of ``space`` on ``forcing`` from
        each of ``starts``.
    space : dict or str, optional
        Axes of the grid (:func:`~bayespend.analysis.candidate_runs.parse_space`);
        by default the run's drive frequency and amplitude from 0.5x to 2x
        (10 x 10), none for a free swing.
    forcing : str or dict, optional
        The forcing type (``"square"``, ``"sine"``, a registered one,
        ``"none"``) or a full ``to_dict``; the run's own by default.
    starts : sequence of array_like (2 n,), optional
        Start states (angles then rates, rad); rest for a driven run, and
        the run's own release scaled and per link for a free swing, by default.
    duration, rate : float, optional
        Of the new record; the run's first record's by default.
    noise_sd : array_like, shape (n_links,), optional
        Planned noise sd (rad); the run's own estimate by default.
    scheduler : str or distributed.Client, optional
        Score the candidates on this Dask cluster.
    n_workers : int, optional
        Or on a local Dask cluster of this many processes.  With neither,
        in this process.
    progress : bool
        A progress bar on stderr.
    seed : int
        The planned records' noise: candidate ``k`` uses ``[seed, k]``, so
        the result does not depend on the number of workers.

    Returns
    -------
    Design

    Raises
    ------
    ValueError
        On an unknown target, a space the forcing does not take, or no candidates.
    """
    names, covariance, current_from = current_covariance(model)
    if not names:
        raise ValueError("the model has no parameters to design for")
    if targets is None:
        targets, reason = _default_targets(model, names, covariance)
    else:
        targets = list(dict.fromkeys(targets))
        unknown = [t for t in targets if t not in names]
        if unknown:
            raise ValueError(f"unknown target(s) {', '.join(unknown)}; the model's parameters "
                             f"are {', '.join(names)}")
        reason = "given"
    noise_sd = planned_noise(model) if noise_sd is None else np.broadcast_to(
        np.asarray(noise_sd, dtype=float), (model.n_links,)).copy()
    if not (np.all(np.isfinite(noise_sd)) and np.all(noise_sd > 0)):
        raise ValueError(f"noise_sd must be positive, got {noise_sd!r}")
    base = base_experiment(model)
    repeat_candidate = None
    free_swing = base["forcing"].get("type") == "none"
    if len(model.fitted_on) == 1 and not (free_swing and base["start"] is None):
        repeat_candidate = Candidate(forcing_from_dict(base["forcing"]), base["duration"],
                                     base["rate"], base["start"])
    candidates = planned_candidates(model, base, candidates=candidates, space=space,
                                    forcing=forcing, starts=starts, duration=duration, rate=rate)
    current = (names, covariance, current_from)
    every = candidates + ([repeat_candidate] if repeat_candidate is not None else [])
    seeds = [[int(seed), k] for k in range(len(every))]
    if scheduler is None and n_workers is None:
        from tqdm import tqdm

        scores = [score_candidate(model, c, targets=targets, noise_sd=noise_sd,
                                  current=current, seed=s)
                  for c, s in tqdm(list(zip(every, seeds)), desc="design", unit="candidate",
                                   disable=not progress)]
    else:
        from .dask_tasks import map_tasks

        chunk = 10
        tasks = {f"{k:06d}": {"model": model.to_dict(), "targets": list(targets),
                              "noise_sd": noise_sd.tolist(),
                              "candidates": [c.to_dict() for c in every[k:k + chunk]],
                              "seeds": seeds[k:k + chunk]}
                 for k in range(0, len(every), chunk)}
        done = map_tasks(_score_task, tasks, scheduler=scheduler, n_workers=n_workers,
                         progress=progress, desc="design")
        scores = [Score.from_dict(s) for key in sorted(done.results)
                  for s in done.results[key]]
    repeat = scores.pop() if repeat_candidate is not None else None
    order = sorted(range(len(scores)), key=lambda k: (scores[k].chaotic, scores[k].criterion, k))
    sd_now = np.sqrt(np.diag(covariance))
    current_sd, current_rel = {}, {}
    for t in targets:
        i = names.index(t)
        slope = abs(_natural_slope(model.priors[t], model.values[t]))
        current_sd[t] = float(sd_now[i] * slope)
        current_rel[t] = _relative(model.values[t], current_sd[t])
    return Design(targets=list(targets), targets_reason=reason, current_sd=current_sd,
                  current_rel_sd=current_rel, current_from=current_from,
                  noise_sd=noise_sd.tolist(), scores=[scores[k] for k in order], repeat=repeat,
                  model_source=model.source,
                  settings={"seed": int(seed)})
