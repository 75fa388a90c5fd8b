"""Calibration at scale: simulation-based calibration and the power of the diagnosis.

The package's claims rest on seeded spot checks; this module measures them
over thousands of fits and diagnoses:

- :func:`calibrate_posterior`: simulation-based calibration (Talts et al.
  2018, arXiv:1804.06788).  Datasets are drawn from a stated prior (the
  default, or :func:`narrow_priors` around the reference values); each is
  generated (:func:`~bayespend.simulation.synthetic.synthetic_record`), fitted,
  sampled, and the rank of each true value among near-independent posterior
  draws recorded.  Under a correct posterior the ranks are uniform:
  :class:`SBCResult` gives the rank histograms with the band uniform ranks
  fill, the coverage of central intervals and a chi-squared test.
- :func:`calibrate_diagnosis`: the power of :func:`~bayespend.analysis.discrepancy.diagnose`.
  For every effect and placement of the library and a grid of magnitudes,
  records with the effect hidden are diagnosed; :class:`PowerResult` gives
  the power against magnitude, the minimal detectable effect at 80 % power,
  and on clean records the false-alarm and wrong-name rates.

Both run on Dask distributed through :func:`map_tasks`, the package's one
engine for many independent tasks (no process pool of its own): a
``LocalCluster`` of one single-threaded process per core by default, or an
existing cluster by its scheduler address.  Every task carries its own seed,
derived from the base seed and the task's key (:func:`task_seed`), so the
numbers depend on the seeds, not on the number of workers or the order in
which tasks finish; every finished task is stored as one small JSON file
(:class:`TaskStore`), so a rerun after an interruption skips it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from ..model.parameters import PAPER_PARAMS, param_names
from .._io import write_json

__all__ = [
    "DEFAULT_MAGNITUDES",
    "MapResult",
    "PowerResult",
    "SBCResult",
    "TaskStore",
    "calibrate_diagnosis",
    "calibrate_posterior",
    "dask_client",
    "diagnosis_task",
    "map_tasks",
    "narrow_priors",
    "sbc_task",
    "task_seed",
]

#: The drive of the calibration records: the reference square drive at 0.6 Hz,
#: the frequency of the hidden-effect records of the tests.
DEFAULT_DRIVE = {"type": "square", "q": 2.0, "freq": 0.6, "phase": 0.163, "joint": 1}
#: Simulator step of the diagnosis study's records: finer than the fits use,
#: so that a fit does not see its own discretisation (as tests/test_discrepancy.py).
GENERATOR_STEP = 0.0025
#: Power at which the minimal detectable effect is read off.
POWER_LEVEL = 0.8

#: Part of every SBC task's inputs, so that a store written by older code
#: (version 1, commit 2e46fff) is not reused: there 6 of 100 narrow-prior
#: datasets ended their fit in a wrong basin (sigma 4-110 % high, its rank 0),
#: which made sigma's 90 % interval cover 81 %; the same datasets now fit to
#: their noise (tests/test_calibrate.py holds one).  Version 2: before fit's
#: cap on simulations counted those of the finite-difference Jacobians.
SBC_TASK_VERSION = 3
#: A hidden effect that a record of one drive frequency cannot tell from
#: another, which is then the diagnosis's candidate in its place: a clock
#: offset dt of the drive is its phase shift -2 pi freq dt exactly
#: (bayespend.analysis.discrepancy.candidate_parameters).  Naming the other counts as
#: naming it.
SAME_ON_ONE_DRIVE = {"forcing_delay": "forcing_phase"}
#: Part of every diagnosis task's inputs, so that a store written by older
#: code is not reused: version 1 returned no ``not_told_apart``; version 2
#: ranked a friction by its narrow secant alone and refitted it without
#: continuation.
DIAGNOSIS_TASK_VERSION = 3

#: Magnitude grids of the diagnosis study (low, high, count; geometric) for
#: :data:`REFERENCE_CONDITION`: four magnitudes, each twice the last, from a
#: third of the minimal detectable effect that a first pass (4 records a
#: magnitude, 20 s at 0.1 deg) found to about three times it, so that the
#: 80 % crossing lies inside.  Keys may also be one placement
#: (``"joint_stiffness[1]"``), which then has its own grid: gravity absorbs
#: most of a stiffness in joint 1.
DEFAULT_MAGNITUDES = {
    "coulomb_friction": (0.0035, 0.028, 4),   # N m
    "quadratic_drag": (0.0003, 0.0024, 4),    # kg m^2
    "joint_stiffness": (0.012, 0.096, 4),     # N m / rad
    "joint_stiffness[1]": (0.2, 1.6, 4),
    "stribeck_friction": (0.02, 0.16, 4),     # N m
    "torque_bias": (0.0007, 0.0056, 4),       # N m
    "forcing_lag": (0.0002, 0.0016, 4),       # s
    "forcing_phase": (0.0005, 0.004, 4),      # rad
    "forcing_delay": (0.00015, 0.0012, 4),    # s
    "sensor_offset": (0.0002, 0.0016, 4),     # rad
    "sensor_gain": (0.012, 0.096, 4),         # relative
}
#: (duration s, noise deg) the default grids are set for.  At another length
#: and noise they are scaled by (noise / 0.1) sqrt(20 / duration): a small
#: effect's signal-to-noise grows as its magnitude times sqrt(samples) over
#: the noise sd, so the detectable magnitude moves that way.
REFERENCE_CONDITION = (20.0, 0.1)


# =====================================================================================
# The engine: independent, seeded, stored tasks on Dask distributed
# =====================================================================================

def task_seed(base: int, key: str) -> int:
    """The seed of task ``key`` in a study seeded with ``base``.

    ``numpy.random.SeedSequence`` of the base seed and the sha256 of the key:
    a task's numbers depend on its key alone, so adding tasks to a study
    (another magnitude, another effect) changes none of the others, and no
    worker count or completion order enters.

    Returns
    -------
    int
        In [0, 2**64).
    """
    if isinstance(base, bool) or not isinstance(base, (int, np.integer)) or base < 0:
        raise ValueError(f"the base seed must be a non-negative integer, got {base!r}")
    words = np.frombuffer(hashlib.sha256(str(key).encode()).digest()[:16], dtype=np.uint32)
    state = np.random.SeedSequence([int(base), *(int(w) for w in words)]).generate_state(2)
    return int(state[0]) << 32 | int(state[1])


def _canonical(payload) -> str:
    return json.dumps(payload, sort_keys=True, separators=(",", ":"))


class TaskStore:
    """Finished tasks, one small JSON file each, in a folder.

    A file holds the task's key, its payload (the inputs), its result and
    how long it took; it is written atomically
    (:func:`bayespend._io.atomic_write`), so a kill leaves either the
    whole file or none.  A stored task is reused only for the same payload:
    a folder holding the same key with other inputs is refused.

    Parameters
    ----------
    folder : path-like
        Created if missing.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def path(self, key: str) -> Path:
        """The file of task ``key``: the key made file-safe, and a hash that keeps keys apart."""
        safe = re.sub(r"[^A-Za-z0-9._=@+-]+", "_", str(key))[:80]
        digest = hashlib.sha256(str(key).encode()).hexdigest()[:10]
        return self.folder / f"{safe}-{digest}.json"

    def load(self, key: str, payload) -> tuple[bool, object]:
        """``(True, result)`` when task ``key`` is stored with this payload, else ``(False, None)``.

        Raises
        ------
        ValueError
            The task is stored with another payload.
        """
        path = self.path(key)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            return False, None
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"{path}: unreadable task file ({exc}); remove it to rerun the task") from None
        if data.get("key") != key or _canonical(data.get("payload")) != _canonical(payload):
            raise ValueError(f"{path} holds task {data.get('key')!r} with other inputs than this "
                             "run's; use another output folder, or remove the stored tasks")
        return True, data["result"]

    def save(self, key: str, payload, result, *, seconds: float) -> Path:
        """Store a finished task."""
        path = self.path(key)
        write_json(path, {"key": key, "payload": payload, "result": result,
                          "seconds": float(seconds), "finished": time.time()})
        return path

    def __len__(self):
        return sum(1 for _ in self.folder.glob("*.json"))


@dataclass
class MapResult:
    """What :func:`map_tasks` did.

    Attributes
    ----------
    results : dict
        Key -> result, in the order of the tasks.
    ran, reused : list of str
        Keys of the tasks run now, and of those read from the store.
    seconds : dict
        Key -> time the task took in its worker (stored tasks included).
    """

    results: dict
    ran: list = field(default_factory=list)
    reused: list = field(default_factory=list)
    seconds: dict = field(default_factory=dict)


def _timed(func, payload):
    """Run one task in a worker; its result and the seconds it took."""
    from ..simulation.simulate import set_batch_threads

    # One thread per task: the worker processes share the cores already.
    set_batch_threads(1)
    clock = time.perf_counter()
    with warnings.catch_warnings():
        # Short-chain and convergence warnings of single tasks are recorded in
        # their results; thousands of them on the workers' stderr say nothing.
        warnings.simplefilter("ignore")
        result = func(payload)
    return result, time.perf_counter() - clock


@contextmanager
def dask_client(scheduler=None, *, n_workers=None):
    """A Dask client: on an existing cluster, or on a new ``LocalCluster``.

    Parameters
    ----------
    scheduler : str, distributed.Client, distributed cluster, or None
        A scheduler address (``"tcp://host:8786"``), a client (used as it is,
        not closed), a cluster object, or None for a ``LocalCluster`` of
        ``n_workers`` processes with one thread each: the compiled simulator
        holds the GIL, so threads in one process would run one at a time.
        Tasks of :func:`map_tasks` run numba single-threaded (its thread
        pool would compete with the other workers for the cores).
    n_workers : int, optional
        Workers of the local cluster; every core by default.

    Yields
    ------
    distributed.Client
    """
    import logging

    from distributed import Client, LocalCluster

    if isinstance(scheduler, Client):
        yield scheduler
        return
    if scheduler is not None:
        with Client(scheduler) as client:
            yield client
        return
    n_workers = (os.cpu_count() or 1) if n_workers is None else int(n_workers)
    if n_workers < 1:
        raise ValueError(f"n_workers must be a positive integer, got {n_workers!r}")
    with LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


def map_tasks(func, tasks, *, scheduler=None, store=None, progress=True, n_workers=None,
              desc="tasks", stored_only=False) -> MapResult:
    """Run ``func`` on every task on Dask distributed, skipping those already stored.

    Parameters
    ----------
    func : callable
        ``func(payload) -> result``, picklable (a module-level function);
        with a ``store`` the payloads and results must be JSON-serialisable.
        Each task should carry its own seed (:func:`task_seed`) so that its
        result does not depend on where or when it runs.
    tasks : mapping of str to object
        Task key -> payload.
    scheduler : str, distributed.Client, cluster or None
        Where to run (see :func:`dask_client`); a new ``LocalCluster`` on
        every core by default.  No cluster is started when every task is
        stored.
    store : TaskStore or path-like, optional
        Where finished tasks are kept; each result is written as soon as it
        arrives, so an interrupted run loses only the tasks in flight.
    progress : bool
        A tqdm progress bar on stderr.
    n_workers : int, optional
        Workers of the local cluster.
    desc : str
        Label of the progress bar.
    stored_only : bool
        Run nothing: return the tasks found in ``store`` (the finished part
        of a study still running, or stopped).

    Returns
    -------
    MapResult
        With ``stored_only``, ``results`` holds the stored tasks only.

    Raises
    ------
    Exception
        The first task that failed, after the others were cancelled (the
        finished ones are stored).
    """
    from tqdm import tqdm

    tasks = dict(tasks)
    if store is not None and not isinstance(store, TaskStore):
        store = TaskStore(store)
    results, seconds, reused = {}, {}, []
    if store is not None:
        for key, payload in tasks.items():
            found, result = store.load(key, payload)
            if found:
                results[key] = result
                reused.append(key)
    if stored_only:
        if store is None:
            raise ValueError("stored_only needs a store")
        return MapResult(results=results, reused=reused)
    todo = [key for key in tasks if key not in results]
    ran = []
    bar = tqdm(total=len(tasks), initial=len(reused), desc=desc, unit="task",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        if todo:
            from distributed import as_completed

            with dask_client(scheduler, n_workers=n_workers) as client:
                futures = {client.submit(_timed, func, tasks[key], pure=False): key for key in todo}
                try:
                    for future in as_completed(futures):
                        key = futures[future]
                        result, took = future.result()
                        if store is not None:
                            store.save(key, tasks[key], result, seconds=took)
                        results[key] = result
                        seconds[key] = took
                        ran.append(key)
                        bar.update(1)
                finally:
                    pending = [f for f in futures if not f.done()]
                    if pending:
                        client.cancel(pending)
    finally:
        bar.close()
    return MapResult(results={key: results[key] for key in tasks}, ran=ran, reused=reused,
                     seconds=seconds)


# =====================================================================================
# Simulation-based calibration
# =====================================================================================

def narrow_priors(*, width=0.05, noise_deg=0.1, noise_width=0.2, n_links=3, center=None) -> dict:
    """Log-normal priors around the reference values: a feasible prior for SBC.

    Datasets drawn from the default priors (a factor of 10 either side of the
    reference values) are mostly other machines -- chaotic, or barely moving
    -- whose fits need far more than an SBC can afford; a prior a few per
    cent wide keeps every dataset a rig like the reference one.

    Parameters
    ----------
    width : float
        Sd of log mu (0.05: 5 %).
    noise_deg : float
        Median of the noise sd (degrees).
    noise_width : float
        Sd of log sigma.
    n_links : int
    center : array_like, shape (n_params,), optional
        Medians of mu; the reference values for three links.

    Returns
    -------
    dict
        Name -> :class:`~bayespend.model.priors.LogNormal`, for ``mu`` and ``sigma``.
    """
    from ..model.priors import LogNormal

    center = PAPER_PARAMS if center is None else np.asarray(center, dtype=float)
    priors = {name: LogNormal(float(v), float(width))
              for name, v in zip(param_names(n_links), center)}
    priors["sigma"] = LogNormal(float(np.deg2rad(noise_deg)), float(noise_width))
    return priors


def _default_sbc_priors(n_links=3) -> dict:
    from ..inference.likelihood import default_priors
    from ..inference.noise import SIGMA_PRIOR

    return {**default_priors(n_links), "sigma": SIGMA_PRIOR}


def _forcing(spec):
    from ..model.forcing import forcing_from_dict

    return forcing_from_dict(spec)


def _times(duration, dt):
    return np.arange(int(round(duration / dt)) + 1) * dt


def sbc_task(payload: dict) -> dict:
    """One SBC dataset: draw the truth from the prior, generate, fit, sample, rank.

    Parameters
    ----------
    payload : dict
        ``seed``, ``priors`` (name -> ``Prior.to_dict()``, for every entry of
        mu and ``sigma``), ``forcing`` (``Forcing.to_dict()``), ``duration``,
        ``dt``, ``target_ess``, ``max_steps``, ``n_draws``.

    Returns
    -------
    dict
        ``truth`` (name -> value), ``rank`` (name -> number of the
        ``n_draws`` thinned draws below the truth), ``cdf`` (name -> share
        of all kept draws below it), and how the run went (``n_steps``,
        ``tau_max``, ``thin``, ``converged``, ``fit_F``, ``redraws``); or
        ``error`` when the dataset could not be fitted or sampled.
    """
    from ..inference.fit import fit
    from ..inference.likelihood import Experiment, LogPosterior
    from ..model.parameters import mass_matrix_definite
    from ..model.priors import prior_from_dict
    from ..simulation.synthetic import synthetic_record
    from ..sampling.workflow import sample_from_fit

    rng = np.random.default_rng(payload["seed"])
    priors = {name: prior_from_dict(spec) for name, spec in payload["priors"].items()}
    n_links = 3
    mu_names = param_names(n_links)
    forcing = _forcing(payload["forcing"])
    times = _times(payload["duration"], payload["dt"])
    record = None
    for redraws in range(100):
        truth = {name: float(priors[name].sample(1, rng=rng)[0]) for name in mu_names + ["sigma"]}
        mu = np.array([truth[name] for name in mu_names])
        noise_seed = int(rng.integers(2**32))
        # The posterior is -inf where the mass matrix is not definite or the
        # simulation fails: the prior drawn from is the one truncated there.
        if not mass_matrix_definite(mu[None, :])[0]:
            continue
        try:
            # The same simulator (and step) as the likelihood: SBC checks the
            # inference given the model, not the model's discretisation.
            record = synthetic_record(mu, forcing, times, noise_sd=truth["sigma"], seed=noise_seed)
        except RuntimeError:
            continue
        break
    if record is None:
        return {"error": "no draw of the prior gave a simulable rig in 100 tries"}
    sampler_seed = int(rng.integers(2**32))
    lp = LogPosterior(Experiment(record, forcing), priors=priors, start=PAPER_PARAMS)
    base = {"truth": truth, "redraws": redraws}
    try:
        # Levenberg-Marquardt with continuation: the optimum only places the
        # walkers, the sampler does the rest; the final Nelder-Mead would
        # double the cost of a short record for nothing the chain needs.
        start = {name: float(getattr(priors[name], "median", lp.defaults[name]))
                 for name in mu_names}
        start = {k: v for k, v in start.items() if priors[k].contains(v)}
        result = fit(lp, start, final_nelder_mead=False)
        samples = sample_from_fit(lp, result, seed=sampler_seed, target_ess=payload["target_ess"],
                                  max_steps=payload["max_steps"], progress=False)
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        return {**base, "error": f"{type(exc).__name__}: {exc}"}
    n_draws = int(payload["n_draws"])
    tau = float(np.nanmax(samples.tau)) if np.any(np.isfinite(samples.tau)) else np.nan
    burn = samples.burn_in
    kept = samples.chain[burn:]
    # Draws a whole autocorrelation time apart (and across walkers) are near
    # independent; correlated draws would pile ranks at the ends.
    thin = max(1, math.ceil(tau)) if np.isfinite(tau) else 1
    while thin > 1 and kept[::thin].shape[0] * kept.shape[1] < n_draws:
        thin -= 1
    thinned = kept[::thin].reshape(-1, kept.shape[-1])
    if thinned.shape[0] < n_draws:
        return {**base, "error": f"only {thinned.shape[0]} draws for {n_draws} ranks"}
    chosen = thinned[rng.choice(thinned.shape[0], size=n_draws, replace=False)]
    natural = lp.to_natural(chosen)
    every = lp.to_natural(kept.reshape(-1, kept.shape[-1]))
    names = [name for name in lp.names if name in truth]
    return {**base,
            "rank": {name: int(np.sum(natural[name] < truth[name])) for name in names},
            "cdf": {name: float(np.mean(every[name] < truth[name])) for name in names},
            "n_steps": int(samples.n_steps), "tau_max": tau, "thin": int(thin),
            "converged": bool(samples.converged), "fit_F": float(result.F),
            "fit_sigma_deg": float(np.rad2deg(result.sigma[0]))}


def _bins(n_draws, n_bins):
    """Rank values 0..n_draws split into ``n_bins`` consecutive groups; their probabilities."""
    groups = np.array_split(np.arange(n_draws + 1), n_bins)
    edges = np.array([g[0] for g in groups] + [n_draws + 1])
    return edges, np.array([g.size for g in groups], dtype=float) / (n_draws + 1)


@dataclass
class SBCResult:
    """Ranks of the true values among posterior draws, over many datasets.

    Attributes
    ----------
    names : list of str
        The parameters ranked (every entry of mu and the noise sd).
    ranks : ndarray of int, shape (n_datasets, n_params)
        Number of the ``n_draws`` thinned posterior draws below the truth.
    cdf : ndarray, shape (n_datasets, n_params)
        Share of all kept draws below the truth (its posterior quantile).
    n_draws : int
    settings : dict
        What was run: priors, drive, record length and step, sampler target, seed.
    runs : list of dict
        Per dataset: ``n_steps``, ``tau_max``, ``thin``, ``converged``, ``seconds``.
    failures : list of dict
        Datasets that could not be fitted or sampled: their key and error.
        They are left out of the ranks, which biases them if frequent.
    """

    names: list
    ranks: np.ndarray
    cdf: np.ndarray
    n_draws: int
    settings: dict
    runs: list = field(default_factory=list)
    failures: list = field(default_factory=list)

    @property
    def n_datasets(self) -> int:
        """Datasets ranked."""
        return int(self.ranks.shape[0])

    def default_bins(self) -> int:
        """Bins of the histograms: about 10 datasets a bin (Talts et al. advise N/B >= 20
        for small studies; 10 keeps detail at 100 datasets), at most 20, at least 2."""
        return int(np.clip(self.n_datasets // 10, 2, 20))

    def histograms(self, n_bins=None):
        """Rank counts per bin.

        Returns
        -------
        counts : ndarray of int, shape (n_params, n_bins)
        edges : ndarray of int, shape (n_bins + 1,)
            Bin ``b`` holds ranks ``edges[b] <= r < edges[b + 1]``.
        """
        n_bins = self.default_bins() if n_bins is None else int(n_bins)
        edges, _ = _bins(self.n_draws, n_bins)
        counts = np.stack([np.histogram(self.ranks[:, k], bins=edges)[0]
                           for k in range(len(self.names))])
        return counts, edges

    def band(self, n_bins=None, prob=0.99):
        """The band uniform ranks fill: every bin of a histogram inside it with ``prob``.

        Binomial quantiles of each bin's count at level ``(1 - prob) / (2 B)``
        each side (Bonferroni over the ``B`` bins): a histogram of uniform
        ranks lies wholly inside with probability at least ``prob``.  (The
        per-bin band drawn by Talts et al. is narrower; with 13 parameters
        of 10 bins, uniform ranks leave it somewhere 3 times in 4.)

        Returns
        -------
        low, high : ndarray of int, shape (n_bins,)
        """
        n_bins = self.default_bins() if n_bins is None else int(n_bins)
        _, p = _bins(self.n_draws, n_bins)
        alpha = (1.0 - prob) / (2 * n_bins)
        low = stats.binom.ppf(alpha, self.n_datasets, p).astype(int)
        high = stats.binom.isf(alpha, self.n_datasets, p).astype(int)
        return low, high

    def within_band(self, n_bins=None, prob=0.99) -> dict:
        """Name -> whether every bin of its rank histogram lies inside :meth:`band`."""
        counts, _ = self.histograms(n_bins)
        low, high = self.band(n_bins, prob)
        return {name: bool(np.all((c >= low) & (c <= high))) for name, c in zip(self.names, counts)}

    def chi2(self, n_bins=None) -> dict:
        """Name -> ``{"statistic", "p_value"}`` of a chi-squared test of uniform ranks."""
        counts, _ = self.histograms(n_bins)
        _, p = _bins(self.n_draws, counts.shape[1])
        out = {}
        for name, c in zip(self.names, counts):
            statistic, p_value = stats.chisquare(c, self.n_datasets * p)
            out[name] = {"statistic": float(statistic), "p_value": float(p_value)}
        return out

    def coverage(self, prob) -> dict:
        """Name -> share of datasets whose truth lies in the central ``prob`` posterior interval."""
        low, high = 0.5 - prob / 2, 0.5 + prob / 2
        inside = (self.cdf >= low) & (self.cdf <= high)
        return {name: float(v) for name, v in zip(self.names, inside.mean(axis=0))}

    def summary(self, n_bins=None) -> dict:
        """The calibration numbers: per parameter and pooled."""
        n_bins = self.default_bins() if n_bins is None else int(n_bins)
        within = self.within_band(n_bins)
        chi2 = self.chi2(n_bins)
        cov50, cov90 = self.coverage(0.5), self.coverage(0.9)
        low, high = self.band(n_bins)
        return {
            "n_datasets": self.n_datasets, "n_failed": len(self.failures),
            "n_draws": self.n_draws, "n_bins": n_bins,
            "band_99": {"low": low.tolist(), "high": high.tolist()},
            "all_within_band": all(within.values()),
            "coverage_50_range": [min(cov50.values()), max(cov50.values())],
            "coverage_90_range": [min(cov90.values()), max(cov90.values())],
            "coverage_90_pooled": float(np.mean(list(cov90.values()))),
            "parameters": {name: {"within_band": within[name], "chi2": chi2[name]["statistic"],
                                  "p_value": chi2[name]["p_value"], "coverage_50": cov50[name],
                                  "coverage_90": cov90[name]} for name in self.names},
        }

    def to_dict(self) -> dict:
        """The contents of ``sbc.json``: the ranks, the settings and :meth:`summary`."""
        return {"names": list(self.names), "n_draws": int(self.n_draws),
                "ranks": self.ranks.tolist(), "cdf": self.cdf.tolist(),
                "settings": self.settings, "runs": self.runs, "failures": self.failures,
                "summary": self.summary()}

    def save(self, path):
        """Write :meth:`to_dict` as JSON (atomically)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> "SBCResult":
        """Read what :meth:`save` wrote."""
        data = json.loads(Path(path).read_text())
        return cls(names=data["names"], ranks=np.array(data["ranks"], dtype=int).reshape(-1, len(data["names"])),
                   cdf=np.array(data["cdf"], dtype=float).reshape(-1, len(data["names"])),
                   n_draws=data["n_draws"], settings=data["settings"], runs=data["runs"],
                   failures=data["failures"])


def calibrate_posterior(*, n_datasets=100, priors=None, duration=10.0, dt=0.01, drive=None,
                        target_ess=200.0, max_steps=3000, n_draws=99, seed=0, out=None,
                        scheduler=None, n_workers=None, progress=True,
                        stored_only=False) -> SBCResult:
    """Simulation-based calibration of the fit-then-sample pipeline.

    Parameters
    ----------
    n_datasets : int
    priors : dict or "default", optional
        Name -> :class:`~bayespend.model.priors.Prior` for every entry of mu and
        ``sigma`` (shared noise): the prior the truths are drawn from and the
        posterior uses.  :func:`narrow_priors` by default; ``"default"``:
        the package's default priors (costly: see :func:`narrow_priors`).
    duration, dt : float
        Record length and sampling interval (s).
    drive : dict, optional
        ``Forcing.to_dict()`` of the drive; the reference square drive at 0.6 Hz.
    target_ess, max_steps
        Of :func:`bayespend.sampling.sample.sample`, per dataset.
    n_draws : int
        Thinned draws each truth is ranked among (ranks 0..n_draws).
    seed : int
        Base seed; dataset ``i`` uses :func:`task_seed` of ``(seed, "sbc-i")``.
    out : path-like, optional
        Folder: ``tasks/`` (one file per dataset, reused on a rerun).
    scheduler, n_workers, progress, stored_only
        As :func:`map_tasks` takes them; ``stored_only`` ranks the datasets
        finished so far in ``out`` and runs nothing.

    Returns
    -------
    SBCResult
    """
    if int(n_datasets) != n_datasets or n_datasets < 1:
        raise ValueError(f"n_datasets must be a positive integer, got {n_datasets!r}")
    if int(n_draws) != n_draws or n_draws < 1:
        raise ValueError(f"n_draws must be a positive integer, got {n_draws!r}")
    for name, value in (("duration", duration), ("dt", dt), ("target_ess", target_ess)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be positive, got {value!r}")
    if priors is None:
        priors = narrow_priors()
    elif isinstance(priors, str):
        if priors != "default":
            raise ValueError(f"priors must be a dict of priors or 'default', got {priors!r}")
        priors = _default_sbc_priors()
    names = param_names(3) + ["sigma"]
    missing = [name for name in names if name not in priors]
    if missing:
        raise ValueError(f"priors needs every parameter drawn: missing {', '.join(missing)}")
    drive = dict(DEFAULT_DRIVE if drive is None else drive)
    _forcing(drive)  # refuses a bad drive before any work
    common = {"priors": {name: priors[name].to_dict() for name in names}, "forcing": drive,
              "duration": float(duration), "dt": float(dt), "target_ess": float(target_ess),
              "max_steps": int(max_steps), "n_draws": int(n_draws), "version": SBC_TASK_VERSION}
    tasks = {f"sbc-{i}": {**common, "seed": task_seed(seed, f"sbc-{i}")} for i in range(int(n_datasets))}
    store = None if out is None else TaskStore(Path(out) / "tasks")
    done = map_tasks(sbc_task, tasks, scheduler=scheduler, store=store, progress=progress,
                     n_workers=n_workers, desc="sbc", stored_only=stored_only)
    ranks, cdf, runs, failures = [], [], [], []
    for key, result in done.results.items():
        if "error" in result:
            failures.append({"key": key, "error": result["error"]})
            continue
        ranks.append([result["rank"][name] for name in names])
        cdf.append([result["cdf"][name] for name in names])
        runs.append({"key": key, **{k: result[k] for k in ("n_steps", "tau_max", "thin", "converged")},
                     "seconds": done.seconds.get(key)})
    settings = {**{k: v for k, v in common.items()}, "n_datasets": int(n_datasets), "seed": int(seed),
                "ran": len(done.ran), "reused": len(done.reused)}
    return SBCResult(names=names, ranks=np.array(ranks, dtype=int).reshape(-1, len(names)),
                     cdf=np.array(cdf, dtype=float).reshape(-1, len(names)),
                     n_draws=int(n_draws), settings=settings, runs=runs, failures=failures)


# =====================================================================================
# The power of the diagnosis
# =====================================================================================

def magnitude_grid(parameter: str, magnitudes=None, *, duration=REFERENCE_CONDITION[0],
                   noise_deg=REFERENCE_CONDITION[1]) -> list[float]:
    """Magnitudes tried for one extension coefficient (``"coulomb_friction[2]"``).

    ``magnitudes`` maps an effect or one placement to a list of values or to
    ``(low, high, count)`` (geometric), used as given.  :data:`DEFAULT_MAGNITUDES`
    fills the rest, scaled from :data:`REFERENCE_CONDITION` to ``duration``
    (s) and ``noise_deg``; an effect in neither gets a decade of multiples
    of its score-test step.
    """
    from ..model.extensions import get_effect

    effect = parameter.split("[")[0]
    given = magnitudes or {}
    scale = 1.0
    if parameter in given:
        spec = given[parameter]
    elif effect in given:
        spec = given[effect]  # the user's grid for the effect replaces a default placement grid
    else:
        spec = DEFAULT_MAGNITUDES.get(parameter, DEFAULT_MAGNITUDES.get(effect))
        scale = (noise_deg / REFERENCE_CONDITION[1]) * math.sqrt(REFERENCE_CONDITION[0] / duration)
    if spec is None:
        step = get_effect(effect).secant_step
        spec = (step / 2, 10 * step, 5)
    if isinstance(spec, tuple) and len(spec) == 3 and float(spec[2]).is_integer():
        low, high, count = spec
        values = np.geomspace(low, high, int(count))
    else:
        values = np.atleast_1d(np.asarray(spec, dtype=float))
    if not np.all(np.isfinite(values) & (values > 0)):
        raise ValueError(f"magnitudes of {parameter} must be positive, got {spec!r}")
    return [float(f"{v:.4g}") for v in scale * values]


def diagnosis_task(payload: dict) -> dict:
    """One record of the power study: hide an effect (or none), diagnose, say what was named.

    Parameters
    ----------
    payload : dict
        ``seed``, ``parameter`` (``"coulomb_friction[2]"``, or None for a
        clean record), ``magnitude``, ``duration``, ``dt``, ``noise_deg``,
        ``forcing``, ``candidates`` (None: every one).

    Returns
    -------
    dict
        ``value`` hidden (signed), ``detected`` (the baseline shows a
        discrepancy), ``named`` (the parameter named, or None),
        ``not_told_apart`` (the named cause's alternatives that trail it by
        under :data:`~bayespend.analysis.discrepancy.DECISIVE_BIC`: the record cannot
        tell them from it, as ``forcing_phase`` and ``forcing_delay`` on one
        periodic drive), ``unexplained``, and the hidden parameter's place in
        the ranking (``truth_rank``, 1-based, or None) and its
        ``truth_delta_bic``.
    """
    from .discrepancy import DECISIVE_BIC, diagnose
    from ..model.extensions import get_effect, parse_extension_parameter
    from ..inference.likelihood import Experiment, LogPosterior
    from ..simulation.synthetic import synthetic_record

    rng = np.random.default_rng(payload["seed"])
    forcing = _forcing(payload["forcing"])
    times = _times(payload["duration"], payload["dt"])
    parameter = payload["parameter"]
    extensions, value = {}, 0.0
    if parameter is not None:
        effect, index = parse_extension_parameter(parameter, 3)
        value = float(payload["magnitude"])
        if not get_effect(effect).non_negative:
            value *= float(rng.choice([-1.0, 1.0]))  # either sign, as a real rig may have it
        extensions = {effect: value if index is None
                      else [value if i == index else 0.0 for i in range(3)]}
    record = synthetic_record(PAPER_PARAMS, forcing, times, noise_sd=np.deg2rad(payload["noise_deg"]),
                              seed=int(rng.integers(2**32)), extensions=extensions,
                              max_step=GENERATOR_STEP)
    lp = LogPosterior(Experiment(record, forcing), start=PAPER_PARAMS)
    try:
        d = diagnose(lp, start=PAPER_PARAMS, candidates=payload.get("candidates"),
                     seed=int(rng.integers(2**32)))
    except (RuntimeError, ValueError, np.linalg.LinAlgError) as exc:
        return {"value": value, "error": f"{type(exc).__name__}: {exc}"}
    named = d.named_cause
    ranking = [c.parameter for c in d.ranked]
    truth = next((c for c in d.ranked if c.parameter == parameter), None)
    return {"value": value, "detected": bool(d.discrepancy_detected),
            "named": None if named is None else next(iter(named["parameters"]), named["effect"]),
            "not_told_apart": [] if named is None else
            [other for other, behind in named["alternatives"].items() if behind < DECISIVE_BIC],
            "unexplained": bool(d.unexplained),
            "truth_rank": None if truth is None else ranking.index(parameter) + 1,
            "truth_delta_bic": None if truth is None or truth.delta_bic is None
            else float(truth.delta_bic)}


def _crossing(magnitudes, power, level):
    """Smallest magnitude at which the power curve reaches ``level``, linear in log magnitude.

    None when it never does; the lowest magnitude when it already does there.
    """
    magnitudes, power = np.asarray(magnitudes, float), np.asarray(power, float)
    above = np.flatnonzero(power >= level)
    if above.size == 0:
        return None
    k = above[0]
    if k == 0:
        return float(magnitudes[0])
    x0, x1 = np.log(magnitudes[k - 1]), np.log(magnitudes[k])
    y0, y1 = power[k - 1], power[k]
    return float(np.exp(x0 + (level - y0) / (y1 - y0) * (x1 - x0)))


def _wilson(k, n, z=1.96):
    """95 % Wilson interval of a rate of ``k`` in ``n``."""
    if n == 0:
        return [None, None]
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [max(0.0, centre - half), min(1.0, centre + half)]


@dataclass
class PowerResult:
    """The power of the diagnosis, per record length, noise, effect and placement.

    Attributes
    ----------
    cells : list of dict
        One per (duration, noise_deg, parameter, magnitude): ``n``,
        ``named_right`` (the hidden parameter named), ``named_equivalent``
        (another named, with the hidden one among the alternatives the record
        cannot tell from it, or its stand-in of :data:`SAME_ON_ONE_DRIVE`),
        ``named_wrong`` (another named, the hidden one
        decisively worse or not a rival), ``detected`` (a discrepancy seen),
        ``power`` (right or equivalent), ``exact_power`` (right), the other
        rates, and ``errors``.
    clean : list of dict
        One per (duration, noise_deg): ``n``, ``false_alarms`` (a
        discrepancy seen), ``wrong_names`` (a cause named), rates with 95 %
        Wilson intervals, ``errors``.
    settings : dict
    """

    cells: list
    clean: list
    settings: dict

    def curves(self) -> list[dict]:
        """Power curves: one per (duration, noise_deg, parameter), magnitudes ascending.

        Each has ``magnitudes``, ``power`` (the hidden parameter named),
        ``detection`` (a discrepancy seen), ``n`` and ``mde`` / ``mde_detect``:
        the magnitude at :data:`POWER_LEVEL` of each, interpolated linearly in
        log magnitude, None when the grid never reaches it.
        """
        groups = {}
        for cell in self.cells:
            groups.setdefault((cell["duration"], cell["noise_deg"], cell["parameter"]), []).append(cell)
        out = []
        for (duration, noise, parameter), cells in groups.items():
            cells = sorted(cells, key=lambda c: c["magnitude"])
            magnitudes = [c["magnitude"] for c in cells]
            power = [c["power"] for c in cells]
            detection = [c["detection_rate"] for c in cells]
            out.append({"duration": duration, "noise_deg": noise, "parameter": parameter,
                        "effect": parameter.split("[")[0], "magnitudes": magnitudes,
                        "power": power, "detection": detection, "n": [c["n"] for c in cells],
                        "exact_power": [c["exact_power"] for c in cells],
                        "wrong_name_rate": [c["wrong_name_rate"] for c in cells],
                        "mde": _crossing(magnitudes, power, POWER_LEVEL),
                        "mde_detect": _crossing(magnitudes, detection, POWER_LEVEL)})
        return out

    def to_dict(self) -> dict:
        """The contents of ``power.json``."""
        return {"settings": self.settings, "clean": self.clean, "curves": self.curves(),
                "cells": self.cells}

    def save(self, path):
        """Write :meth:`to_dict` as JSON (atomically)."""
        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path) -> "PowerResult":
        """Read what :meth:`save` wrote."""
        data = json.loads(Path(path).read_text())
        return cls(cells=data["cells"], clean=data["clean"], settings=data["settings"])

    @classmethod
    def from_results(cls, results: dict, cells_of: dict, settings: dict) -> "PowerResult":
        """Tally the diagnosis tasks' results into cells.

        Parameters
        ----------
        results : dict
            Task key -> what :func:`diagnosis_task` returned.
        cells_of : dict
            Task key -> ``(duration, noise_deg, parameter, magnitude)``;
            ``parameter`` None for a clean record.
        settings : dict
        """
        tallies = {}
        for key, result in results.items():
            cell = cells_of[key]
            t = tallies.setdefault(cell, {"n": 0, "named_right": 0, "named_equivalent": 0,
                                          "named_wrong": 0, "detected": 0, "errors": 0})
            if "error" in result:
                t["errors"] += 1
                continue
            t["n"] += 1
            t["detected"] += int(result["detected"])
            if result["named"] is not None:
                if result["named"] == cell[2]:
                    t["named_right"] += 1
                elif (cell[2] in result["not_told_apart"]
                      or result["named"] == SAME_ON_ONE_DRIVE.get(cell[2])):
                    t["named_equivalent"] += 1
                else:
                    t["named_wrong"] += 1
        cells, clean = [], []
        for (duration, noise, parameter, magnitude), t in tallies.items():
            n = max(t["n"], 1)
            if parameter is None:
                clean.append({"duration": duration, "noise_deg": noise, "n": t["n"],
                              "false_alarms": t["detected"], "wrong_names": t["named_wrong"],
                              "false_alarm_rate": t["detected"] / n,
                              "false_alarm_interval": _wilson(t["detected"], t["n"]),
                              "wrong_name_rate": t["named_wrong"] / n,
                              "wrong_name_interval": _wilson(t["named_wrong"], t["n"]),
                              "errors": t["errors"]})
            else:
                cells.append({"duration": duration, "noise_deg": noise, "parameter": parameter,
                              "magnitude": magnitude, **t,
                              "power": (t["named_right"] + t["named_equivalent"]) / n,
                              "exact_power": t["named_right"] / n,
                              "detection_rate": t["detected"] / n,
                              "wrong_name_rate": t["named_wrong"] / n})
        return cls(cells=cells, clean=clean, settings=settings)

    def mde_table(self) -> list[str]:
        """Minimal detectable effects as Markdown table rows, one per parameter."""
        curves = self.curves()
        configs = sorted({(c["duration"], c["noise_deg"]) for c in curves})
        lines = ["| coefficient | " + " | ".join(f"{d:g} s, {n:g} deg" for d, n in configs) + " |",
                 "|---" * (len(configs) + 1) + "|"]
        by = {(c["parameter"], c["duration"], c["noise_deg"]): c for c in curves}
        for parameter in dict.fromkeys(c["parameter"] for c in curves):
            row = []
            for d, n in configs:
                c = by.get((parameter, d, n))
                if c is None:
                    row.append("")
                elif c["mde"] is None:
                    row.append(f"> {max(c['magnitudes']):.3g}")
                elif c["power"][0] >= POWER_LEVEL:  # found at the grid's lowest magnitude
                    row.append(f"≤ {min(c['magnitudes']):.3g}")
                else:
                    row.append(f"{c['mde']:.3g}")
            lines.append(f"| {parameter} | " + " | ".join(row) + " |")
        return lines


def calibrate_diagnosis(*, effects=None, placements=None, magnitudes=None, durations=(20.0,),
                        noise_degs=(0.1,), n_datasets=20, n_clean=100, dt=0.01, drive=None,
                        candidates=None, seed=0, out=None, scheduler=None, n_workers=None,
                        progress=True, stored_only=False) -> PowerResult:
    """The power of the diagnosis against effect size, and its false alarms.

    Every record is the reference rig under ``drive`` (the reference square
    drive at 0.6 Hz by default), generated at a finer step than the fits use,
    with white noise; the diagnosis starts at the reference values.

    Parameters
    ----------
    effects : sequence of str, optional
        Extensions to hide; every registered one but the start errors by
        default (the records start at rest).
    placements : sequence of str, optional
        Coefficients to hide (``"coulomb_friction[2]"``); every placement of
        ``effects`` by default.
    magnitudes : dict, optional
        Effect or coefficient -> list of magnitudes or ``(low, high, count)``
        (see :func:`magnitude_grid`), used at every length and noise; the
        default grids are scaled to each.  A signed effect is hidden with
        either sign at random.
    durations : sequence of float
        Record lengths (s).
    noise_degs : sequence of float
        Noise sds (degrees).
    n_datasets : int
        Records per (duration, noise, coefficient, magnitude).
    n_clean : int
        Clean records per (duration, noise).
    dt : float
        Sampling interval (s).
    drive : dict, optional
        ``Forcing.to_dict()`` of the drive.
    candidates : sequence of str, optional
        The diagnosis's candidates; every one by default.
    seed : int
        Base seed; a task's seed comes from its key, which names the
        duration, noise, coefficient, magnitude and dataset, so a grid can
        grow without changing the tasks already run.
    out : path-like, optional
        Folder: ``tasks/`` (one file per record, reused on a rerun).
    scheduler, n_workers, progress, stored_only
        As :func:`map_tasks` takes them; ``stored_only`` counts the records
        finished so far in ``out`` and runs nothing.

    Returns
    -------
    PowerResult
    """
    from ..model.extensions import EXTENSION_NAMES, extension_parameters, get_effect

    for name, value in (("n_datasets", n_datasets), ("n_clean", n_clean)):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    # The study's records start at rest, a start known exactly: no start errors.
    effects = ([name for name in EXTENSION_NAMES if get_effect(name).placed_on != "start"]
               if effects is None else list(effects))
    for effect in effects:
        get_effect(effect)
    drive = dict(DEFAULT_DRIVE if drive is None else drive)
    _forcing(drive)
    parameters = extension_parameters(3, effects) if placements is None else list(placements)
    durations = [float(d) for d in np.atleast_1d(durations)]
    noise_degs = [float(n) for n in np.atleast_1d(noise_degs)]
    if not all(d > 0 for d in durations) or not all(n > 0 for n in noise_degs):
        raise ValueError("durations and noise levels must be positive")
    candidates = None if candidates is None else list(candidates)
    tasks, cells_of, grids_of = {}, {}, {}
    for duration in durations:
        for noise in noise_degs:
            common = {"duration": duration, "dt": float(dt), "noise_deg": noise, "forcing": drive,
                      "candidates": candidates, "version": DIAGNOSIS_TASK_VERSION}
            prefix = f"T{duration:g}-n{noise:g}"
            grids = {parameter: magnitude_grid(parameter, magnitudes, duration=duration,
                                               noise_deg=noise) for parameter in parameters}
            grids_of[prefix] = grids
            for i in range(int(n_clean)):
                key = f"{prefix}-clean-{i}"
                tasks[key] = {**common, "parameter": None, "magnitude": 0.0,
                              "seed": task_seed(seed, key)}
                cells_of[key] = (duration, noise, None, 0.0)
            for parameter, grid in grids.items():
                for magnitude in grid:
                    for i in range(int(n_datasets)):
                        key = f"{prefix}-{parameter}@{magnitude:g}-{i}"
                        tasks[key] = {**common, "parameter": parameter, "magnitude": magnitude,
                                      "seed": task_seed(seed, key)}
                        cells_of[key] = (duration, noise, parameter, magnitude)
    store = None if out is None else TaskStore(Path(out) / "tasks")
    done = map_tasks(diagnosis_task, tasks, scheduler=scheduler, store=store, progress=progress,
                     n_workers=n_workers, desc="diagnosis", stored_only=stored_only)
    settings = {"effects": effects, "parameters": parameters, "magnitudes": grids_of,
                "durations": durations, "noise_degs": noise_degs, "n_datasets": int(n_datasets),
                "n_clean": int(n_clean), "dt": float(dt), "drive": drive, "candidates": candidates,
                "generator_step": GENERATOR_STEP, "seed": int(seed), "power_level": POWER_LEVEL,
                "ran": len(done.ran), "reused": len(done.reused),
                "task_seconds_mean": (float(np.mean(list(done.seconds.values())))
                                      if done.seconds else None)}
    return PowerResult.from_results(done.results, cells_of, settings)
