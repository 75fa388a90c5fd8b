"""Does the design's prediction hold?  Generated base runs, simulated next runs, joint fits.

:func:`base_run_family` draws base runs across the space a design meets
(2 and 3 links; square, sine and free swings; lengths, rates, noise levels,
drive frequencies and amplitudes, release angles), each from its own seed.
:func:`validate_base_run` fits one, designs its next run over the default
space, and then runs what the design says on the simulated rig: the
recommended candidate, the base experiment once more, and candidates drawn
at random from the same space, each fitted jointly with the base record
(:func:`bayespend.analysis.design.realised_sd`).  :func:`summarise` gives
the rates the design is held to (docs/design.md §4.5): the realised sd within
a factor 1.5 of the expected one, the recommended run better than a repeat
and than the median random run.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..data.record import write_record
from ..data.record_reader import read_record
from ..inference.experiment import Experiment
from ..inference.fit import fit
from ..inference.likelihood import LogPosterior
from ..inference.saved_model import SavedModel
from ..model.forcing import NoForcing, forcing_from_dict
from ..model.parameters import PAPER_PARAMS, param_names
from ..simulation.synthetic import synthetic_record
from .design import design, realised_sd

__all__ = ["BaseRun", "CONFUSABLE", "REALISED_FACTOR", "base_run_family", "summarise",
           "validate_base_run", "validate_discrimination", "validate_family"]

#: The realised sd must be within this factor of the expected one.
REALISED_FACTOR = 1.5

#: A double pendulum of the reference rig's first two links (realisable).
DOUBLE_PARAMS = np.asarray(PAPER_PARAMS)[[0, 1, 3, 6, 7, 9, 10]]


@dataclass(frozen=True)
class BaseRun:
    """One generated base experiment: the rig, its drive or release, the record's form.

    Attributes
    ----------
    mu : tuple of float
        The rig (the reference triple, or its first two links).
    forcing : dict
        A forcing's ``to_dict``; ``{"type": "none"}`` for a free swing.
    start : tuple of float or None
        Release angles then rates (rad, rad/s) of a free swing.
    duration, rate, noise_deg : float
    seed : int
        Of the base record's noise, the design's planned records and the
        simulated next runs.
    """

    mu: tuple
    forcing: dict
    start: tuple | None
    duration: float
    rate: float
    noise_deg: float
    seed: int

    @property
    def n_links(self) -> int:
        return 3 if len(self.mu) == 12 else 2

    @property
    def label(self) -> str:
        f = self.forcing
        what = ("free swing from " + "/".join(f"{np.rad2deg(a):.0f}"
                                              for a in self.start[:self.n_links]) + " deg"
                if f["type"] == "none" else f"{f['type']} q={f['q']:.2g} {f['freq']:.2g} Hz")
        return (f"{self.n_links} links, {what}, {self.duration:g} s at {self.rate:g} Hz, "
                f"{self.noise_deg:g} deg")


def base_run_family(n, *, seed, durations=(30.0, 60.0, 100.0)) -> list:
    """``n`` base runs, the ``k``-th drawn from ``[seed, k]`` alone.

    Links 2 or 3; a square drive, a sine drive or a free swing in turn;
    frequency 0.3-0.9 Hz; amplitude 0.5-2 N m (3 links) or 0.3-1.2 (2
    links, whose inertia is smaller); release angles 10-45 deg per link;
    one of ``durations`` (s) at 50, 100 or 200 Hz (no record above 12,000
    samples); noise 0.05, 0.1 or 0.2 deg.

    Returns
    -------
    list of BaseRun
    """
    runs = []
    kinds = ("square", "sine", "none")
    for k in range(int(n)):
        rng = np.random.default_rng([int(seed), k])
        n_links = (3, 2)[k % 2]
        kind = kinds[(k // 2) % 3]
        mu = np.asarray(PAPER_PARAMS) if n_links == 3 else DOUBLE_PARAMS
        duration = float(rng.choice(list(durations)))
        rates = [r for r in (50.0, 100.0, 200.0) if duration * r <= 12_000]
        rate = float(rng.choice(rates))
        start = None
        if kind == "none":
            forcing = {"type": "none"}
            angles = np.deg2rad(rng.uniform(10.0, 45.0, n_links)) * rng.choice([-1, 1], n_links)
            start = tuple(np.concatenate([angles, np.zeros(n_links)]).tolist())
        else:
            top = 2.0 if n_links == 3 else 1.2
            forcing = {"type": kind, "q": float(rng.uniform(0.25 * top, top)),
                       "freq": float(rng.uniform(0.3, 0.9)), "phase": 0.0, "joint": 1}
        runs.append(BaseRun(mu=tuple(map(float, mu)), forcing=forcing, start=start,
                            duration=duration, rate=rate,
                            noise_deg=float(rng.choice([0.05, 0.1, 0.2])),
                            seed=int(rng.integers(2 ** 31))))
    return runs


def _geometric_mean(sd: dict, targets) -> float:
    return float(np.exp(np.mean([np.log(sd[t]) for t in targets])))


def validate_base_run(base: BaseRun, *, folder, n_random=5, targets=None) -> dict:
    """Fit ``base``, design its next run, and run the design on the simulated rig.

    Parameters
    ----------
    base : BaseRun
    folder : path-like
        Where the base record is written (a design reads a free swing's
        release off its record file).
    n_random : int
        Candidates drawn at random from the design's space and run.
    targets : sequence of str, optional
        The design's targets; its default (those not well determined, else
        the three least determined) otherwise.

    Returns
    -------
    dict
        ``label``, ``targets``, ``current``, ``recommended`` (label,
        ``expected`` and ``realised`` sd per target), ``repeat`` and
        ``random`` (the same), and the seconds of the fit and the design.
    """
    forcing = forcing_from_dict(base.forcing)
    mu = np.asarray(base.mu)
    times = np.arange(int(round(base.duration * base.rate)) + 1) / base.rate
    record = synthetic_record(mu, forcing, times, y0=base.start,
                              noise_sd=np.deg2rad(base.noise_deg), seed=[base.seed, 0])
    path = Path(folder) / f"base_{base.seed}.csv"
    write_record(path, record)
    experiment = Experiment(read_record(path), forcing, name="base")
    names = param_names(base.n_links)
    # A free swing cannot tell the scale of mu: its B1 is held, as a start
    # from the data holds it (docs/design.md §1.4).
    fixed = {"B1": float(mu[0])} if isinstance(forcing, NoForcing) else None
    lp = LogPosterior([experiment], start=mu, fixed=fixed)
    clock = time.perf_counter()
    result = fit(lp, start={n: float(v) for n, v in zip(names, mu) if n in lp.names})
    model = SavedModel.from_posterior(lp, result)
    fit_seconds = time.perf_counter() - clock
    clock = time.perf_counter()
    planned = design(model, targets=targets, seed=base.seed)
    design_seconds = time.perf_counter() - clock
    rng = np.random.default_rng([base.seed, 1])
    truth = dict(zip(names, map(float, mu)))

    def run(score, k):
        realised = realised_sd(model, score, [experiment], values=truth, seed=[base.seed, 2, k])
        return {"label": score.candidate.label, "chaotic": score.chaotic,
                "expected": dict(score.expected_sd), "realised": realised}

    picks = rng.choice(len(planned.scores), size=min(n_random, len(planned.scores)),
                       replace=False)
    return {"label": base.label, "base": asdict(base), "targets": list(planned.targets),
            "targets_reason": planned.targets_reason, "current": dict(planned.current_sd),
            "n_candidates": len(planned.scores),
            "n_chaotic": int(sum(s.chaotic for s in planned.scores)),
            "recommended": run(planned.recommended, 0),
            "repeat": run(planned.repeat, 1),
            "random": [run(planned.scores[int(k)], 2 + i) for i, k in enumerate(picks)],
            "fit_seconds": fit_seconds, "design_seconds": design_seconds}


def summarise(results) -> dict:
    """The rates of :func:`validate_base_run`'s results that the design is held to.

    Returns
    -------
    dict
        ``within_factor``: the share of (base run, target) pairs whose
        realised sd under the recommended run is within
        :data:`REALISED_FACTOR` of the expected one; ``beats_repeat``: the
        share of base runs whose recommended run leaves a lower geometric-mean
        sd over the targets than a repeat of the base experiment;
        ``beats_random_median``: the same against the median of the random
        runs; ``n``: the base runs.
    """
    within, repeat, random = [], [], []
    for r in results:
        targets = r["targets"]
        best = r["recommended"]
        within += [1 / REALISED_FACTOR <= best["realised"][t] / best["expected"][t]
                   <= REALISED_FACTOR for t in targets]
        mine = _geometric_mean(best["realised"], targets)
        repeat.append(mine < _geometric_mean(r["repeat"]["realised"], targets))
        others = [_geometric_mean(x["realised"], targets) for x in r["random"]]
        random.append(mine <= float(np.median(others)) if others else math.nan)
    return {"n": len(results), "within_factor": float(np.mean(within)),
            "beats_repeat": float(np.mean(repeat)), "beats_random_median": float(np.mean(random))}


def _validate_task(payload):
    """One base run on a Dask worker (a picklable, module-level function)."""
    folder = Path(payload["folder"])
    folder.mkdir(parents=True, exist_ok=True)
    return validate_base_run(BaseRun(**{**payload["base"], "mu": tuple(payload["base"]["mu"]),
                                        "start": None if payload["base"]["start"] is None
                                        else tuple(payload["base"]["start"])}),
                             folder=folder, n_random=payload["n_random"])


def validate_family(n, *, seed, folder, n_random=5, durations=(30.0, 60.0, 100.0),
                    scheduler=None, n_workers=None, progress=True) -> list:
    """:func:`validate_base_run` on each of :func:`base_run_family`'s ``n`` runs, on Dask.

    Each finished base run is kept in ``folder/tasks`` (JSON), so an
    interrupted study loses only the runs in flight and a rerun continues.

    Parameters
    ----------
    n, seed : int
        Of :func:`base_run_family`.
    durations : sequence of float
        Of :func:`base_run_family`.
    folder : path-like
        The base records and the finished tasks.
    n_random : int
    scheduler, n_workers :
        Of :func:`bayespend.analysis.dask_tasks.map_tasks`.
    progress : bool

    Returns
    -------
    list of dict
        :func:`validate_base_run`'s results, in the family's order.
    """
    from .dask_tasks import map_tasks

    folder = Path(folder)
    tasks = {f"design-{seed}-{k:03d}": {"base": asdict(base), "n_random": int(n_random),
                                        "folder": str(folder / "records")}
             for k, base in enumerate(base_run_family(n, seed=seed, durations=durations))}
    done = map_tasks(_validate_task, tasks, scheduler=scheduler, n_workers=n_workers,
                     store=folder / "tasks", progress=progress, desc="design validation")
    return [done.results[key] for key in tasks]


#: Pairs of causes a short record cannot tell apart at small magnitudes, for
#: :func:`validate_discrimination`: (hidden effect, its placement index, the
#: rival hypothesis, the starting magnitude).  A drive's delay and its phase
#: shift are the same at one frequency and differ at others.
CONFUSABLE = (
    ("coulomb_friction", 1, "quadratic_drag[2]", 0.004),
    ("coulomb_friction", 1, "none", 0.004),
    ("quadratic_drag", 1, "none", 0.004),
    ("forcing_delay", None, "forcing_phase", 0.05),
    ("torque_bias", 1, "none", 0.004),
)


def validate_discrimination(seed, *, n_halvings=10) -> dict:
    """One seeded case of the discrimination: a hidden effect, a rival, a designed run.

    A 10-s record at 50 Hz of the double pendulum under a square drive hides
    one effect of :data:`CONFUSABLE` (chosen by ``seed``), halved from its
    starting magnitude until the record's own delta BIC between it and its
    rival is below 10.  :func:`bayespend.analysis.discrimination.discriminate`
    ranks 20-s candidates over the drive's frequency and amplitude; the
    recommended one is simulated with the hidden effect and fresh noise, and
    both hypotheses are fitted jointly on both records.

    Returns
    -------
    dict
        ``effect``, ``rival``, ``magnitude``, ``base_delta_bic`` (``confusable``:
        below 10 in size, as the case needs),
        ``recommended`` (label), ``expected_delta_bic`` (A true), and
        ``delta_bic``: the realised BIC of the rival minus that of the truth.
    """
    from ..model.extensions import get_effect
    from .discrimination import discriminate, fit_hypothesis

    rng = np.random.default_rng([int(seed), 7])
    effect, index, rival, magnitude = CONFUSABLE[int(seed) % len(CONFUSABLE)]
    forcing = forcing_from_dict({"type": "square", "q": float(rng.uniform(0.4, 1.0)),
                                 "freq": float(rng.uniform(0.35, 0.7)), "phase": 0.0})
    times = np.arange(501) / 50.0
    noise = np.deg2rad(0.1)
    names = param_names(2)
    truth_name = effect if index is None else f"{effect}[{index + 1}]"
    per = get_effect(effect).per_placement

    def hidden(m):
        return {effect: [m if i == index else 0.0 for i in range(2)] if per else m}

    for _ in range(n_halvings):
        record = synthetic_record(DOUBLE_PARAMS, forcing, times, noise_sd=noise,
                                  seed=[int(seed), 0], extensions=hidden(magnitude),
                                  max_step=0.005)
        experiment = Experiment(record, forcing, name="base")
        lp = LogPosterior([experiment], start=DOUBLE_PARAMS)
        result = fit(lp, start=dict(zip(names, map(float, DOUBLE_PARAMS))),
                     continuation=False)
        model = SavedModel.from_posterior(lp, result)
        rival_names = () if rival == "none" else (rival,)
        bic_truth = fit_hypothesis(model, [experiment], (truth_name,))[1]
        bic_rival = fit_hypothesis(model, [experiment], rival_names)[1]
        if abs(bic_rival - bic_truth) < 10.0:
            break
        magnitude /= 2.0
    plan = discriminate(model, [experiment], truth_name, rival, duration=20.0,
                        space={"freq": np.linspace(0.2, 1.0, 9),
                               "q": np.linspace(0.3, 1.5, 5)})
    best = plan.recommended
    new_times = np.arange(best.candidate.n_samples) / best.candidate.rate
    record = synthetic_record(DOUBLE_PARAMS, best.candidate.forcing, new_times, noise_sd=noise,
                              seed=[int(seed), 1], extensions=hidden(magnitude), max_step=0.005)
    both = [experiment, Experiment(record, best.candidate.forcing, name="designed")]
    joint_truth = fit_hypothesis(model, both, (truth_name,))[1]
    joint_rival = fit_hypothesis(model, both, rival_names)[1]
    return {"seed": int(seed), "effect": truth_name, "rival": rival, "magnitude": magnitude,
            "base_delta_bic": bic_rival - bic_truth,
            "confusable": bool(abs(bic_rival - bic_truth) < 10.0),
            "recommended": best.candidate.label,
            "expected_delta_bic": best.delta_bic[0], "criterion": best.criterion,
            "delta_bic": joint_rival - joint_truth}
