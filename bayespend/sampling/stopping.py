"""When the sampler stops: the autocorrelation time, when it is reliable, and the ESS it gives.

:func:`bayespend.sampling.sample.sample` stops when the effective sample
size asked for is reached (docs/design.md §3.5): the ESS is estimated as
``n_walkers * kept steps / max(tau)`` (:func:`ess_estimate`) once the
estimate of the integrated autocorrelation time ``tau`` (:func:`chain_tau`)
is reliable (:func:`tau_reliability`: the chain at least
``min_tau_multiple`` times ``tau`` long and ``tau`` no longer moving by more
than ``tau_rtol``), and confirmed by ArviZ's rank-normalised bulk ESS of the
kept draws (:func:`kept_bulk_ess`) before the run stops.  Without a target
the rule is emcee's documented "saving & monitoring progress" rule alone.
:class:`StoppingCheck` applies the rule every ``check_interval`` steps of a
run.

Its own module because the rule is a statistical decision about a chain,
apart from how the chain is run and stored; ArviZ is met (through
:mod:`bayespend.sampling.posterior`) only when an ESS is confirmed.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["StoppingCheck", "chain_tau", "ess_estimate", "format_tau_multiple", "kept_bulk_ess",
           "tau_reliability"]


def chain_tau(chain):
    """emcee's integrated autocorrelation time (tol=0), NaN where not estimable.

    Parameters
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)

    Returns
    -------
    ndarray, shape (n_dim,)
        In steps; NaN for every parameter with fewer than 2 steps.
    """
    from emcee.autocorr import integrated_time

    n_dim = chain.shape[2]
    if chain.shape[0] < 2:
        return np.full(n_dim, np.nan)
    with np.errstate(all="ignore"):
        tau = np.asarray(integrated_time(chain, tol=0, quiet=True), dtype=float)
    tau[~np.isfinite(tau)] = np.nan
    return tau


def ess_estimate(n_walkers, n_total, tau):
    """``n_walkers * (n_total - burn) / max(tau)``, burn = 2 max(tau) as ``SampleResult.burn_in``.

    Parameters
    ----------
    n_walkers, n_total : int
        Walkers, and steps in the chain.
    tau : ndarray, shape (n_dim,)

    Returns
    -------
    float
        0 when tau is unknown (NaN).
    """
    if not np.all(np.isfinite(tau)):
        return 0.0
    top = float(np.max(tau))
    burn = min(math.ceil(2.0 * top), n_total // 2)
    return n_walkers * (n_total - burn) / top


def tau_reliability(n_total, tau, tau_prev, min_tau_multiple, tau_rtol):
    """(holds, long_enough, stable, rel_change) of the reliability rule.

    Parameters
    ----------
    n_total : int
        Steps in the chain.
    tau, tau_prev : ndarray, shape (n_dim,)
        tau now and at the previous check (``tau_prev`` None: no previous check).
    min_tau_multiple, tau_rtol : float
        The chain is long enough at ``n_total >= min_tau_multiple * max(tau)``,
        tau stable at ``max(|tau - tau_prev| / tau) < tau_rtol``.

    Returns
    -------
    holds, long_enough, stable : bool
        All False, and ``rel_change`` NaN, without a finite tau and tau_prev.
    rel_change : float
    """
    if tau_prev is None or not (np.all(np.isfinite(tau)) and np.all(np.isfinite(tau_prev))):
        return False, False, False, np.nan
    rel = float(np.max(np.abs(tau - tau_prev) / tau))
    long_enough = n_total >= min_tau_multiple * float(np.max(tau))
    stable = rel < tau_rtol
    return long_enough and stable, long_enough, stable, rel


def format_tau_multiple(tau, multiple):
    """``"50 * max tau = 50 * 2.6 = 131 steps"``.

    Parameters
    ----------
    tau : ndarray, shape (n_dim,)
    multiple : float

    Returns
    -------
    str
    """
    if not np.all(np.isfinite(tau)):
        return f"{multiple:g} * max tau (max tau unknown: NaN)"
    top = float(np.max(tau))
    return f"{multiple:g} * max tau = {multiple:g} * {top:.3g} = {multiple * top:.4g} steps"


def kept_bulk_ess(chain, tau):
    """ArviZ's bulk ESS of each parameter over the kept steps (burn-in of 2 max tau dropped).

    Parameters
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
    tau : ndarray, shape (n_dim,)
        Finite.

    Returns
    -------
    ndarray, shape (n_dim,)
    """
    from .posterior import ess_bulk

    burn = min(math.ceil(2.0 * float(np.max(tau))), chain.shape[0] // 2)
    return ess_bulk(chain[burn:])


class StoppingCheck:
    """The stopping rule checked during a run: is tau reliable, and the target ESS reached?

    Parameters
    ----------
    n_walkers : int
    target_ess : float or None
        Stop once the ESS estimate and ArviZ's confirmation reach it; None:
        stop as soon as tau is reliable.
    min_tau_multiple, tau_rtol : float
        Of :func:`tau_reliability`.
    tau_prev : ndarray or None
        tau at the previous check (of the stored chain, when resuming).
    on_ess : callable, optional
        Called with each ESS estimate and each confirmed ESS (a progress bar).

    Attributes
    ----------
    converged : bool
        The rule held at a check: the run is to stop.
    confirmed_ess : ndarray or None
        ArviZ's bulk ESS of each parameter at the last check whose estimate
        reached the target.
    """

    def __init__(self, n_walkers, target_ess, min_tau_multiple, tau_rtol, tau_prev=None, on_ess=None):
        self.n_walkers = n_walkers
        self.target_ess = target_ess
        self.min_tau_multiple = min_tau_multiple
        self.tau_rtol = tau_rtol
        self.tau_prev = tau_prev
        self.on_ess = on_ess
        self.converged = False
        self.confirmed_ess = None

    def _report(self, value):
        if self.on_ess is not None:
            self.on_ess(value)

    def holds(self, n_total, chain):
        """Check the rule on the chain so far; True when the run is to stop.

        Parameters
        ----------
        n_total : int
            Steps in ``chain``.
        chain : ndarray, shape (n_total, n_walkers, n_dim)

        Returns
        -------
        bool
        """
        tau = chain_tau(chain)
        reliable = tau_reliability(n_total, tau, self.tau_prev, self.min_tau_multiple, self.tau_rtol)[0]
        self.tau_prev = tau
        if self.target_ess is None:
            if reliable:
                self.converged = True
            return self.converged
        estimate = ess_estimate(self.n_walkers, n_total, tau)
        self._report(estimate)
        if reliable and estimate >= self.target_ess:
            self.confirmed_ess = kept_bulk_ess(chain, tau)
            self._report(float(np.min(self.confirmed_ess)))
            if np.min(self.confirmed_ess) >= self.target_ess:
                self.converged = True
        return self.converged
