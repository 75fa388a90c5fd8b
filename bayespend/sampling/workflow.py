"""The estimation pipeline end to end: optimum -> Laplace -> emcee -> InferenceData.

Thin glue over :mod:`bayespend.inference.fit`, :mod:`bayespend.sampling.sample` and
:mod:`bayespend.sampling.posterior`, shared by the CLI, the benchmarks and the examples.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import __version__
from ..inference.fit import FitResult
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
                    n_walkers=None, seed=None, moves=None, **options) -> SampleResult:
    """Start emcee at the optimum, walkers drawn from the Laplace covariance.

    Parameters
    ----------
    log_posterior : LogPosterior
    fit_result : FitResult
        The optimum (also when resuming: it defines the default moves).
    n_walkers : int, optional
        :func:`default_walkers` by default.
    seed : int, optional
        Seeds both the walker draw and the sampler.
    moves : emcee moves, optional
        :func:`laplace_moves` by default.
    **options
        Passed to :func:`bayespend.sampling.sample.sample` (``n_steps``, ``max_steps``,
        ``backend_path``, ``resume``, ``pool``, ``progress`` ...).

    Returns
    -------
    SampleResult
    """
    check_sample_options(log_posterior, n_walkers=n_walkers, n_steps=options.get("n_steps"),
                         max_steps=options.get("max_steps", 20000))
    n_walkers = default_walkers(log_posterior.n_dim) if n_walkers is None else int(n_walkers)
    if list(fit_result.names) != list(log_posterior.names):
        raise ValueError("the fit result belongs to another parameter set: "
                         f"{fit_result.names} != {log_posterior.names}")
    rng = np.random.default_rng(seed)
    initial = initial_walkers(fit_result.theta, fit_result.covariance, n_walkers,
                              log_posterior, seed=rng.integers(2**32))
    moves = laplace_moves(fit_result) if moves is None else moves
    samples = sample(log_posterior, initial, seed=seed, moves=moves, **options)
    climbed = climb_above_fit(log_posterior, fit_result, samples)
    if climbed is None:
        return samples
    return dataclasses.replace(samples, converged=False, stop_reason=f"{climbed}; {samples.stop_reason}")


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
    return (f"{NOT_A_POSTERIOR}: the walkers climbed {best - at_fit:.3g} above the fit's optimum "
            f"(log posterior {at_fit:.6g}), so the fit was not at the mode; refit from the best "
            "draw (bayespend fit --start) and sample again")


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
