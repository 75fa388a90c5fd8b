"""Simulation-based calibration of the fit-then-sample pipeline (Talts et al. 2018).

The package's claims about its posteriors rest on seeded spot checks;
:func:`calibrate_posterior` measures them over many datasets
(arXiv:1804.06788).  Datasets are drawn from a stated prior (the default, or
:func:`narrow_priors` around the reference values); each is generated
(:func:`~bayespend.simulation.synthetic.synthetic_record`), fitted, sampled,
and the rank of each true value among near-independent posterior draws
recorded (:func:`sbc_task`).  Under a correct posterior the ranks are
uniform: :class:`SBCResult` gives the rank histograms with the band uniform
ranks fill, the coverage of central intervals and a chi-squared test.

The datasets run as tasks of :func:`bayespend.analysis.dask_tasks.map_tasks`
(seeded, stored, resumable).  Its own module: calibrating the posterior is
one study, the power of the diagnosis
(:mod:`bayespend.analysis.diagnosis_power`) another.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats

from ..model.parameters import PAPER_PARAMS, param_names
from .._io import write_json
from .calibration_records import DEFAULT_DRIVE, record_forcing, record_times
from .dask_tasks import TaskStore, map_tasks, task_seed

__all__ = [
    "SBCResult",
    "calibrate_posterior",
    "narrow_priors",
    "sbc_task",
]

#: Part of every SBC task's inputs, so that a store written by older code
#: (version 1, commit 2e46fff) is not reused: there 6 of 100 narrow-prior
#: datasets ended their fit in a wrong basin (sigma 4-110 % high, its rank 0),
#: which made sigma's 90 % interval cover 81 %; the same datasets now fit to
#: their noise (tests/test_calibrate.py holds one).  Version 2: before fit's
#: cap on simulations counted those of the finite-difference Jacobians.
SBC_TASK_VERSION = 3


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
    from ..inference.experiment import Experiment
    from ..inference.likelihood import LogPosterior
    from ..model.parameters import mass_matrix_definite
    from ..model.priors import prior_from_dict
    from ..simulation.synthetic import synthetic_record
    from ..sampling.workflow import sample_from_fit

    rng = np.random.default_rng(payload["seed"])
    priors = {name: prior_from_dict(spec) for name, spec in payload["priors"].items()}
    n_links = 3
    mu_names = param_names(n_links)
    forcing = record_forcing(payload["forcing"])
    times = record_times(payload["duration"], payload["dt"])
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
        Base seed; dataset ``i`` uses
        :func:`~bayespend.analysis.dask_tasks.task_seed` of ``(seed, "sbc-i")``.
    out : path-like, optional
        Folder: ``tasks/`` (one file per dataset, reused on a rerun).
    scheduler, n_workers, progress, stored_only
        As :func:`~bayespend.analysis.dask_tasks.map_tasks` takes them;
        ``stored_only`` ranks the datasets finished so far in ``out`` and runs
        nothing.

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
    record_forcing(drive)  # refuses a bad drive before any work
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

