"""The estimation pipeline end to end: optimum -> Laplace -> emcee -> InferenceData.

Thin glue over :mod:`bayespend.inference.fit`, :mod:`bayespend.sampling.sample` and
:mod:`bayespend.sampling.posterior`, shared by the CLI, the benchmarks and the examples.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np

from .. import __version__
from ..inference.fit import FitResult, fit
from ..inference.likelihood import LogPosterior
from .moves import LaplaceMove
from .sample import SampleResult, initial_walkers, sample

__all__ = ["CLIMB_MARGIN", "NOT_A_POSTERIOR", "check_sample_options", "climb_above_fit",
           "default_walkers", "laplace_moves", "sample_from_fit", "inference_data"]


def default_walkers(n_dim: int) -> int:
    """Walkers for an ``n_dim`` problem: 4 per dimension, even, at least 16.

    More than emcee's minimum of ``2 n_dim`` because the differential-evolution
    moves draw their proposals from the other walkers.
    """
    return max(16, 4 * n_dim + (4 * n_dim) % 2)


def check_sample_options(log_posterior: LogPosterior, *, n_walkers=None, n_steps=None,
                         max_steps=20000):
    """Refuse sampler options before any work is done (a fit can take minutes).

    Parameters
    ----------
    log_posterior : LogPosterior
    n_walkers, n_steps : int, optional
    max_steps : int

    Raises
    ------
    ValueError
        A count that is not a positive integer, or fewer walkers than
        ``2 * n_dim`` (emcee's ensemble moves need at least that many).
    """
    for name, value in (("n_walkers", n_walkers), ("n_steps", n_steps), ("max_steps", max_steps)):
        if value is None and name != "max_steps":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if n_walkers is not None and n_walkers < 2 * log_posterior.n_dim:
        raise ValueError(f"{n_walkers} walkers are fewer than 2 * {log_posterior.n_dim} parameters: "
                         "emcee's ensemble moves need at least twice as many walkers as parameters")


def laplace_moves(fit_result: FitResult):
    """Differential evolution mixed half and half with proposals from the Laplace approximation.

    Measured on the synthetic reference record (benchmarks/bench_sample.py):
    see the closing numbers there; DEMove alone is the default without an
    optimum (:func:`bayespend.sampling.moves.default_moves`).
    """
    from emcee.moves import DEMove

    return [(DEMove(), 0.5), (LaplaceMove(fit_result.theta, fit_result.covariance), 0.5)]


def sample_from_fit(log_posterior: LogPosterior, fit_result: FitResult, *,
                    n_walkers=None, seed=None, moves=None, restarts=1, **options) -> SampleResult:
    """Start emcee at the optimum, walkers drawn from the Laplace covariance.

    Walkers that climb more than :data:`CLIMB_MARGIN` above the fit's
    optimum show that it was not the mode (a wrong basin, a fit stopped
    short): the chain stops there, the posterior is refitted from the best
    draw (:func:`bayespend.inference.fit.fit` without its continuation) and a
    new chain starts from the refit, up to ``restarts`` times.  The last
    chain runs to its end; where it climbs too it is returned unconverged,
    its stop reason beginning with :data:`NOT_A_POSTERIOR`: no chain that is
    still climbing is called a posterior.

    Parameters
    ----------
    log_posterior : LogPosterior
    fit_result : FitResult
        The optimum (also when resuming: it defines the default moves).
    n_walkers : int, optional
        :func:`default_walkers` by default.
    seed : int, optional
        Seeds the walker draws, the sampler and those of every restart.
    moves : emcee moves, optional
        :func:`laplace_moves` of the fit (of each refit) by default.
    restarts : int
        Refits and new chains at most, when the walkers climb.
    **options
        Passed to :func:`bayespend.sampling.sample.sample` (``n_steps``, ``max_steps``,
        ``backend_path``, ``resume``, ``pool``, ``progress`` ...); a restart
        writes its chain over the abandoned one in ``backend_path``.

    Returns
    -------
    SampleResult
        Its ``restarts`` say, for each abandoned chain, where it stopped,
        how far it rose and the refit (``"fit"``: :meth:`FitResult.to_dict`,
        the optimum the returned chain started from is the last of them).
    """
    check_sample_options(log_posterior, n_walkers=n_walkers, n_steps=options.get("n_steps"),
                         max_steps=options.get("max_steps", 20000))
    if isinstance(restarts, bool) or not isinstance(restarts, (int, np.integer)) or restarts < 0:
        raise ValueError(f"restarts must be a non-negative integer, got {restarts!r}")
    n_walkers = default_walkers(log_posterior.n_dim) if n_walkers is None else int(n_walkers)
    if list(fit_result.names) != list(log_posterior.names):
        raise ValueError("the fit result belongs to another parameter set: "
                         f"{fit_result.names} != {log_posterior.names}")
    rng = np.random.default_rng(seed)
    progress = options.get("progress", True)
    abandoned = []
    while True:
        at_fit = float(log_posterior(fit_result.theta[None, :])[0])
        initial = initial_walkers(fit_result.theta, fit_result.covariance, n_walkers,
                                  log_posterior, seed=rng.integers(2**32))
        chain_seed = seed if not abandoned else int(rng.integers(2**32))
        # The last chain runs to its end: a climb is then said, not cut short
        # (a poor fit stopped at its cap leaves chains that climb for ever).
        last = len(abandoned) == restarts
        samples = sample(log_posterior, initial, seed=chain_seed,
                         moves=laplace_moves(fit_result) if moves is None else moves,
                         stop_above=(at_fit + CLIMB_MARGIN if np.isfinite(at_fit) and not last
                                     else None),
                         **options)
        if samples.rose_above is None or len(abandoned) == restarts:
            break
        fit_result, restart = _refit_from_best_draw(log_posterior, samples, at_fit,
                                                    progress=progress)
        abandoned.append(restart)
        options = {**options, "resume": False}  # the abandoned chain is no part of the new one
    if abandoned:
        first = abandoned[0]
        samples = dataclasses.replace(samples, restarts=abandoned, stop_reason=(
            f"a new chain from a refit ({len(abandoned)} chain(s) abandoned: the first rose "
            f"{first['rise']:.3g} above its fit's optimum after {first['steps']} steps); "
            f"{samples.stop_reason}"))
    climbed = climb_above_fit(log_posterior, fit_result, samples)
    if climbed is None:
        return samples
    return dataclasses.replace(samples, converged=False, stop_reason=f"{climbed}; {samples.stop_reason}")


def _refit_from_best_draw(log_posterior, samples, at_fit, *, progress):
    """The fit from the chain's best draw, and the record of the chain it replaces."""
    step, walker = np.unravel_index(np.nanargmax(samples.log_prob), samples.log_prob.shape)
    best = samples.chain[step, walker]
    rise = float(samples.log_prob[step, walker]) - at_fit
    if progress:
        print(f"sample: after {samples.n_steps} steps a walker rose {rise:.3g} above the fit's "
              "optimum: it was not the mode; refitting from the best draw and starting a new chain",
              file=sys.stderr, flush=True)
    values = log_posterior.to_natural(best)
    refit = fit(log_posterior, {name: values[name] for name in log_posterior.names},
                continuation=False, progress=progress)
    return refit, {"steps": int(samples.n_steps), "rise": rise,
                   "best_log_posterior": float(samples.log_prob[step, walker]),
                   "fit_log_posterior": at_fit, "fit": refit.to_dict()}


#: How the stop reason of a chain that climbed above its fit begins.
NOT_A_POSTERIOR = "not a posterior"
#: Log-posterior units a draw may rise above the fit's optimum before the
#: optimum is called wrong: at the mode the draws lie below it (by a
#: chi-square over two in the free parameters), and the fit's last stage
#: stops within hundredths of a unit of its optimum.
CLIMB_MARGIN = 5.0


def climb_above_fit(log_posterior: LogPosterior, fit_result: FitResult,
                    samples: SampleResult) -> str | None:
    """Why the chain says the fit was not at the mode, or None.

    The walkers start about the fit's optimum; a draw more than
    :data:`CLIMB_MARGIN` above it shows a better point the fit missed (a
    wrong basin, a fit stopped short), and a posterior from that chain
    would be the walkers' climb, not the posterior.

    Returns
    -------
    str or None
        One clause for ``stop_reason``, with how far the best draw rose and
        what to do.
    """
    if samples.n_steps == 0:
        return None
    at_fit = float(log_posterior(fit_result.theta[None, :])[0])
    best = float(np.nanmax(samples.log_prob))
    if not np.isfinite(at_fit) or best <= at_fit + CLIMB_MARGIN:
        return None
    refits = (f" after {len(samples.restarts)} refit{'s' if len(samples.restarts) > 1 else ''}"
              if samples.restarts else "")
    return (f"{NOT_A_POSTERIOR}: the walkers climbed {best - at_fit:.3g} above the fit's optimum "
            f"(log posterior {at_fit:.6g}){refits}, so the fit was not at the mode; refit from "
            "the best draw (bayespend fit --start) and sample again")


def inference_data(log_posterior: LogPosterior, samples: SampleResult, *, burn=None, thin=None,
                   loglik_draws=200, attrs=None):
    """The run as ArviZ InferenceData, with the pointwise log-likelihood.

    The posterior holds every kept draw; the pointwise log-likelihood (one
    value per time sample and record) is evaluated on at most about
    ``loglik_draws`` of them, evenly spread: 200 draws of a 10 000-sample
    record are already 16 MB.

    Parameters
    ----------
    log_posterior : LogPosterior
    samples : SampleResult
    burn, thin : int, optional
        Defaults from the autocorrelation time (``samples.burn_in``, ``samples.thin``).
    loglik_draws : int
    attrs : dict, optional
        Extra attributes to store.

    Returns
    -------
    arviz.InferenceData
    """
    from .posterior import to_inference_data

    burn = samples.burn_in if burn is None else int(burn)
    thin = samples.thin if thin is None else int(thin)
    n_walkers = samples.chain.shape[1]
    n_draws = samples.chain[burn::thin].shape[0]
    loglik_thin = max(1, int(np.ceil(n_draws * n_walkers / loglik_draws)))
    subset = samples.chain[burn::thin][::loglik_thin]
    pointwise = log_posterior.log_likelihood_pointwise(subset.reshape(-1, subset.shape[-1]))
    log_likelihood = {name: values.reshape(subset.shape[0], n_walkers, -1).transpose(1, 0, 2)
                      for name, values in pointwise.items()}
    observed = {e.name: e.record.angles for e in log_posterior.experiments}
    times = {e.name: e.record.times for e in log_posterior.experiments}
    info = {"bayespend_version": __version__, "n_steps": int(samples.n_steps),
            "converged": bool(samples.converged), "stop_reason": samples.stop_reason,
            "moves": samples.moves, "noise": log_posterior.noise, "ar1": log_posterior.ar1,
            "fixed": dict(log_posterior.fixed)}
    info.update(attrs or {})
    return to_inference_data(samples.chain, samples.log_prob, names=list(log_posterior.names),
                             burn=burn, thin=thin, acceptance_fraction=samples.acceptance_fraction,
                             log_scale=log_posterior.log_scale, log_likelihood=log_likelihood,
                             log_likelihood_thin=loglik_thin, observed=observed, observed_times=times, attrs=info)
