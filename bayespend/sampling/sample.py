"""Ensemble MCMC of a log posterior with emcee: seeded, resumable, self-stopping.

:func:`sample` runs :class:`emcee.EnsembleSampler` on a caller's log posterior,
keeps every finished step in an HDF5 file (when asked: the chain file of
:mod:`bayespend.sampling.chain_file`), resumes from it, and stops when the
effective sample size asked for is reached (docs/design.md §3.5; the rule is
:mod:`bayespend.sampling.stopping`): the ESS is estimated as
``n_walkers * kept steps / max(tau)`` once the estimate of the integrated
autocorrelation time ``tau`` is reliable (the chain at least
``min_tau_multiple`` times ``tau`` long and ``tau`` no longer moving by more
than ``tau_rtol``), and confirmed by ArviZ's rank-normalised bulk ESS of the
kept draws before the run stops.  Without a target the rule is emcee's
documented "saving & monitoring progress" rule alone.  :func:`initial_walkers`
draws the starting ensemble from the Laplace approximation ``N(center, cov)``
inside the support.  The moves default to
:func:`bayespend.sampling.moves.default_moves`, chosen by measurement
(``benchmarks/bench_moves.py``): differential evolution.  :class:`SampleResult`
is what a run gives back.

The log posterior is any object ``log_posterior`` with

- ``log_posterior(thetas)``: ``thetas`` of shape ``(k, n_dim)`` to an array
  ``(k,)`` of log probabilities (``-inf`` outside the support; a NaN is taken
  as ``-inf``);
- ``log_posterior.single(theta)``: ``theta`` of shape ``(n_dim,)`` to a float,
  used with a ``pool``; the object must then be picklable;
- ``log_posterior.n_dim`` (int) and ``log_posterior.names`` (``n_dim`` str).

Facts about emcee 3.1.6 this module relies on (read from its source; those
about the chain file, its lock and Ctrl-C during a write are in
:mod:`bayespend.sampling.chain_file`):

- An :class:`emcee.EnsembleSampler` built on a fresh backend copies NumPy's
  *global* random state without advancing it, so two unseeded samplers built
  one after the other give the same chain.  :func:`sample` therefore always
  sets the sampler's generator itself, from ``seed`` (fresh OS entropy when
  ``seed`` is None).
- Every saved step stores the generator state after that step (emcee keeps
  it as attributes ``random_state_0..4``;
  :class:`~bayespend.sampling.chain_file.ChainBackend` in datasets, two
  slots).  A resumed run restores it, so
  ``K`` steps, a stop (even a ``KeyboardInterrupt`` or a kill mid-step) and a
  resume to ``N`` steps in all give bit for bit the chain of one ``N`` step
  run with the same seed; ``seed`` is not used when resuming.
- emcee wraps the log-probability function in ``_FunctionWrapper``, which
  prints the parameters and a traceback to stdout on any exception
  (``KeyboardInterrupt`` included); :func:`sample` replaces
  ``sampler.log_prob_fn`` by its own wrapper, so Ctrl-C is quiet and other
  exceptions propagate with a note giving the parameters.
"""

from __future__ import annotations

import math
import os
import warnings
from contextlib import ExitStack
from dataclasses import dataclass, field

import numpy as np

from .._io import remove_partial_files
from .chain_file import (
    DeferredInterrupt,
    add_note,
    lock_path,
    open_backend,
    resume_moves,
    stored_iterations,
    writer_lock,
)
from .moves import describe_moves, normalise_moves
from .progress import ProgressBar
from .stopping import StoppingCheck, chain_tau, ess_estimate, format_tau_multiple, tau_reliability

__all__ = [
    "SampleResult",
    "ShortChainWarning",
    "initial_walkers",
    "sample",
]

#: Default ESS the sampler stops at: enough for 5 %-quantiles and sds to
#: about 2 % (the Monte Carlo error of a mean is sd / sqrt(ESS)).
DEFAULT_TARGET_ESS = 1000
#: Default reliability of a tau estimate: a chain of 20 tau.  emcee advises 50
#: tau for one chain; its estimator averages the autocorrelation over all
#: walkers, so with tens of walkers 20 tau already pins tau to about 10 %
#: (tests/test_sample.py measures it), and 50 tau of 52 walkers would be an
#: ESS near 2,600, far past what is asked.
DEFAULT_TAU_MULTIPLE = 20
DEFAULT_TAU_RTOL = 0.1


class ShortChainWarning(UserWarning):
    """The finished chain is shorter than the rule's multiple of tau (or tau is unknown)."""


# --------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------


@dataclass
class SampleResult:
    """What :func:`sample` did.

    Attributes
    ----------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
        Every step kept in the backend (previous runs included when resumed).
    log_prob : ndarray, shape (n_steps, n_walkers)
        Log posterior of each stored walker position.
    acceptance_fraction : ndarray, shape (n_walkers,)
        Fraction of proposals accepted per walker over all stored steps
        (NaN when no step was stored).
    tau : ndarray, shape (n_dim,)
        Integrated autocorrelation time of each parameter in steps: emcee's
        estimate ``integrated_time(chain, tol=0)``; NaN where it cannot be
        estimated (fewer than 2 steps, or a walker that never moved).
    names : list of str
        Parameter names, length ``n_dim``.
    n_steps : int
        Number of stored steps, ``chain.shape[0]``.
    converged : bool
        The stopping rule held at the end (False if the run stopped at the
        step cap, was interrupted, or ran a given ``n_steps`` that was not
        enough).
    stop_reason : str
        Human-readable reason for stopping.
    backend_path : str or None
        The HDF5 file holding the chain, None for the in-memory backend.
    moves : str
        Description of the emcee moves used (see :func:`bayespend.sampling.moves.describe_moves`).
    interrupted : bool
        The run was stopped by ``KeyboardInterrupt``; every finished step is
        kept (on disk when ``backend_path`` is set: resume with
        ``resume=True``).
    rose_above : float or None
        The ``stop_above`` level a walker rose past, stopping the run; None
        when none did.
    restarts : list of dict
        Chains abandoned before this one because their walkers climbed
        above the fit they started from, and the refits that followed
        (:func:`bayespend.sampling.workflow.sample_from_fit`); empty when the
        first chain was kept.
    """

    chain: np.ndarray
    log_prob: np.ndarray
    acceptance_fraction: np.ndarray
    tau: np.ndarray
    names: list
    n_steps: int
    converged: bool
    stop_reason: str
    backend_path: str | None
    moves: str
    interrupted: bool = False
    rose_above: float | None = None
    restarts: list = field(default_factory=list)

    @property
    def n_walkers(self) -> int:
        """int : Number of walkers."""
        return int(self.chain.shape[1])

    @property
    def n_dim(self) -> int:
        """int : Number of parameters."""
        return int(self.chain.shape[2])

    @property
    def burn_in(self) -> int:
        """int : Steps to discard: ``ceil(2 * max(tau))``, at most ``n_steps // 2``.

        Half the chain when tau is unknown (NaN).
        """
        cap = self.n_steps // 2
        if self.tau.size == 0 or not np.all(np.isfinite(self.tau)):
            return cap
        return int(min(math.ceil(2.0 * float(np.max(self.tau))), cap))

    @property
    def thin(self) -> int:
        """int : Thinning step ``max(1, int(0.5 * min(tau)))``; 1 when tau is unknown."""
        if self.tau.size == 0 or not np.all(np.isfinite(self.tau)):
            return 1
        return max(1, int(0.5 * float(np.min(self.tau))))

    def flat_samples(self, *, burn=None, thin=None) -> np.ndarray:
        """Pooled draws after burn-in and thinning.

        Parameters
        ----------
        burn : int, optional
            Steps to drop from the start (default :attr:`burn_in`),
            ``0 <= burn <= n_steps``.
        thin : int, optional
            Keep every ``thin``-th step (default :attr:`thin`), ``thin >= 1``.

        Returns
        -------
        ndarray, shape (n, n_dim)
            ``chain[burn::thin]`` flattened step by step (all walkers of one
            step, then the next), as ``emcee``'s ``get_chain(flat=True)``;
            ``n = n_walkers * len(range(burn, n_steps, thin))``.
        """
        burn = self.burn_in if burn is None else burn
        thin = self.thin if thin is None else thin
        if int(burn) != burn or not 0 <= burn <= self.n_steps:
            raise ValueError(f"flat_samples: burn must be an integer in [0, {self.n_steps}], got {burn!r}")
        if int(thin) != thin or thin < 1:
            raise ValueError(f"flat_samples: thin must be an integer >= 1, got {thin!r}")
        kept = self.chain[int(burn)::int(thin)]
        return kept.reshape(-1, self.chain.shape[2])


# --------------------------------------------------------------------------
# Log-posterior wrappers (module level: picklable for a pool)
# --------------------------------------------------------------------------


class _Vectorised:
    """``log_posterior(thetas)`` checked for shape, NaN taken as -inf."""

    def __init__(self, log_posterior):
        self.log_posterior = log_posterior

    def __call__(self, thetas):
        thetas = np.asarray(thetas, dtype=float)
        try:
            out = np.asarray(self.log_posterior(thetas), dtype=float)
        except Exception as exc:  # KeyboardInterrupt passes untouched
            add_note(exc, f"in log_posterior(thetas) with thetas of shape {thetas.shape}, "
                          f"first row {np.array2string(thetas[0], precision=6)}")
            raise
        if out.shape != (thetas.shape[0],):
            out = out.reshape(-1)
            if out.shape != (thetas.shape[0],):
                raise ValueError(f"log_posterior returned shape {out.shape} for {thetas.shape[0]} points; "
                                 f"expected ({thetas.shape[0]},)")
        return np.where(np.isnan(out), -np.inf, out)


class _Single:
    """``log_posterior.single(theta)`` as a float, NaN taken as -inf."""

    def __init__(self, log_posterior):
        self.log_posterior = log_posterior

    def __call__(self, theta):
        theta = np.asarray(theta, dtype=float)
        try:
            value = float(self.log_posterior.single(theta))
        except Exception as exc:
            add_note(exc, f"in log_posterior.single(theta) at theta = {np.array2string(theta, precision=6)}")
            raise
        return -np.inf if math.isnan(value) else value


def _n_dim_and_names(log_posterior):
    try:
        n_dim = log_posterior.n_dim
    except AttributeError:
        raise ValueError("log_posterior has no attribute n_dim") from None
    if int(n_dim) != n_dim or n_dim < 1:
        raise ValueError(f"log_posterior.n_dim must be a positive integer, got {n_dim!r}")
    n_dim = int(n_dim)
    names = list(getattr(log_posterior, "names", [f"theta_{i}" for i in range(n_dim)]))
    if len(names) != n_dim:
        raise ValueError(f"log_posterior.names has {len(names)} names for n_dim = {n_dim}")
    return n_dim, names


def _check_walker_count(n_walkers, n_dim, where):
    if n_walkers < 2 * n_dim:
        raise ValueError(f"{where}: n_walkers = {n_walkers} is fewer than 2 * n_dim = {2 * n_dim}; "
                         "emcee's ensemble moves need at least twice as many walkers as parameters")


def _positive_int(value, name, *, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


# --------------------------------------------------------------------------
# Initial ensemble
# --------------------------------------------------------------------------


def initial_walkers(center, cov, n_walkers, log_posterior, *, seed=None, max_tries=100):
    """Starting walkers drawn from ``N(center, cov)`` inside the support.

    Parameters
    ----------
    center : array_like, shape (n_dim,)
        Mean of the draws, e.g. the posterior mode.
    cov : array_like, shape (n_dim, n_dim)
        Covariance of the draws, e.g. the Laplace approximation (inverse
        Hessian of ``-log_posterior`` at the mode); symmetric positive
        semi-definite.  (A singular ``cov`` gives walkers in a subspace,
        which :func:`sample` then refuses.)
    n_walkers : int
        Number of walkers, at least ``2 * n_dim``.
    log_posterior : callable
        Vectorised, ``(k, n_dim) -> (k,)``, with attribute ``n_dim``.
    seed : int or None, keyword-only
        Seed of the draws (``numpy.random.default_rng(seed)``).
    max_tries : int, keyword-only
        Rounds of drawing (the first included) before giving up on walkers
        whose log posterior is ``-inf``.

    Returns
    -------
    ndarray, shape (n_walkers, n_dim)
        Positions, every one with a finite log posterior.

    Raises
    ------
    ValueError
        Shapes that do not fit ``log_posterior.n_dim``, non-finite entries, a
        ``cov`` that is not symmetric positive semi-definite, ``n_walkers <
        2 * n_dim``, or walkers still at ``-inf`` after ``max_tries`` rounds.
    """
    n_dim, _ = _n_dim_and_names(log_posterior)
    center = np.asarray(center, dtype=float)
    cov = np.asarray(cov, dtype=float)
    if center.shape != (n_dim,):
        raise ValueError(f"initial_walkers: center has shape {center.shape}; expected (n_dim,) = ({n_dim},)")
    if cov.shape != (n_dim, n_dim):
        raise ValueError(f"initial_walkers: cov has shape {cov.shape}; expected (n_dim, n_dim) = ({n_dim}, {n_dim})")
    if not np.all(np.isfinite(center)):
        raise ValueError("initial_walkers: center has non-finite entries")
    if not np.all(np.isfinite(cov)):
        raise ValueError("initial_walkers: cov has non-finite entries")
    n_walkers = _positive_int(n_walkers, "initial_walkers: n_walkers")
    _check_walker_count(n_walkers, n_dim, "initial_walkers")
    max_tries = _positive_int(max_tries, "initial_walkers: max_tries")
    scale = float(np.max(np.abs(cov))) if cov.size else 0.0
    if not np.allclose(cov, cov.T, rtol=1e-8, atol=1e-12 * scale):
        raise ValueError("initial_walkers: cov is not symmetric")
    eigval, eigvec = np.linalg.eigh(0.5 * (cov + cov.T))
    if eigval.max() <= 0 and eigval.min() >= 0:
        raise ValueError("initial_walkers: cov is zero: all walkers would start at center")
    if eigval.min() < -1e-10 * max(eigval.max(), 0.0) or eigval.max() <= 0:
        raise ValueError(f"initial_walkers: cov is not positive semi-definite (eigenvalues from "
                         f"{eigval.min():.3g} to {eigval.max():.3g})")
    root = eigvec * np.sqrt(np.clip(eigval, 0.0, None))  # cov = root @ root.T

    rng = np.random.default_rng(seed)
    lp = _Vectorised(log_posterior)

    def draw(k):
        return center + rng.standard_normal((k, n_dim)) @ root.T

    walkers = draw(n_walkers)
    bad = ~np.isfinite(lp(walkers))
    for _ in range(max_tries - 1):
        if not bad.any():
            break
        walkers[bad] = draw(int(bad.sum()))
        bad[bad] = ~np.isfinite(lp(walkers[bad]))
    if bad.any():
        at_center = float(lp(center[None, :])[0])
        hint = (" (the log posterior is -inf at center itself)" if not np.isfinite(at_center)
                else "; the support is too small for N(center, cov): shrink cov or move center")
        raise ValueError(f"initial_walkers: {int(bad.sum())} of {n_walkers} walkers still have log_posterior "
                         f"= -inf after {max_tries} rounds of drawing from N(center, cov){hint}")
    return walkers


# --------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------


def _sampler_random_state(seed):
    """Legacy RandomState tuple seeded from ``seed`` (OS entropy when None)."""
    bitgen = np.random.MT19937(np.random.SeedSequence(seed))
    return np.random.RandomState(bitgen).get_state()


def sample(log_posterior, initial, *, n_steps=None, max_steps=20000, target_ess=DEFAULT_TARGET_ESS,
           min_tau_multiple=DEFAULT_TAU_MULTIPLE, tau_rtol=DEFAULT_TAU_RTOL, check_interval=25,
           moves=None, backend_path=None, resume=False, seed=None, pool=None, progress=True,
           stop_above=None):
    """Sample a log posterior with emcee's ensemble sampler.

    Parameters
    ----------
    log_posterior : object
        ``log_posterior(thetas)`` with ``thetas`` of shape (k, n_dim) returns
        shape (k,) (NaN taken as -inf); attributes ``n_dim``, ``names`` and,
        for a ``pool``, ``single(theta)`` with ``theta`` of shape (n_dim,).
    initial : array_like, shape (n_walkers, n_dim), or None
        Starting positions (see :func:`initial_walkers`), all with finite log
        posterior and linearly independent.  Ignored (may be None) when
        resuming from a backend with stored steps.
    n_steps : int or None, keyword-only
        Steps the chain is to hold in all: a resume runs only the steps the
        stored chain lacks (none when it holds as many already), so the
        command of an interrupted run, repeated with ``resume=True``, ends
        where the uninterrupted run would have.  None: run until the
        stopping rule holds or the chain has ``max_steps`` steps.
    max_steps : int, keyword-only
        Cap on the total chain length (stored steps included) when
        ``n_steps`` is None.
    target_ess : float or None, keyword-only
        Stop once every parameter's ESS reaches this: estimated as
        ``n_walkers * (n_total - burn) / max(tau)`` (``burn = 2 max(tau)``)
        while tau is reliable, then confirmed by ArviZ's ``ess_bulk`` of the
        kept draws (the run goes on when the check falls short).  None: stop
        as soon as tau is reliable.
    min_tau_multiple : float, keyword-only
        tau is reliable when ``n_total_steps >= min_tau_multiple * max(tau)``
        ...
    tau_rtol : float, keyword-only
        ... and ``max(|tau - tau_prev| / tau) < tau_rtol``, ``tau_prev`` being
        the estimate ``check_interval`` steps earlier.
    check_interval : int, keyword-only
        Steps between evaluations of the rule when ``n_steps`` is None.
    moves : emcee moves, optional, keyword-only
        As :class:`emcee.EnsembleSampler` takes them; default
        :func:`bayespend.sampling.moves.default_moves`.  Stored with the
        chain; when resuming, None continues with the stored moves, and moves
        given must equal them.
    backend_path : str or path-like, optional, keyword-only
        HDF5 file (:class:`emcee.backends.HDFBackend`) holding every finished
        step.  Without it the chain is kept in memory only.
    resume : bool, keyword-only
        Continue the chain stored in ``backend_path`` from its last step
        (stored steps kept unchanged; generator state restored from the file,
        so ``seed`` is not used).  If the file holds no steps, start from
        ``initial``.  With ``resume=False`` an existing chain in the file is
        deleted and the run starts over.
    seed : int or None, keyword-only
        Seed of the sampler's generator; the same seed gives the same chain
        bit for bit.  None: fresh OS entropy.
    pool : object with ``map``, optional, keyword-only
        E.g. :class:`multiprocessing.pool.Pool`; then ``log_posterior.single``
        is mapped over the walkers (``vectorize=False``) and
        ``log_posterior`` must be picklable.  None: one vectorised call per
        half-ensemble.
    progress : bool, keyword-only
        Show a progress bar on stderr: the ESS reached against the target
        (steps against ``n_steps`` or ``max_steps`` without a target).
    stop_above : float, optional, keyword-only
        Stop after the first step at which a walker's log posterior exceeds
        this (``rose_above`` is then set and the chain is not converged):
        walkers that climb above the optimum they started from are
        leaving a wrong basin, not sampling a posterior.

    Returns
    -------
    SampleResult
        Chain, log probabilities, acceptance, tau and why it stopped.  On
        ``KeyboardInterrupt`` the steps finished so far, with
        ``interrupted=True`` and ``stop_reason`` starting "interrupted".

    Raises
    ------
    ValueError
        Bad shapes or options, ``n_walkers < 2 * n_dim``, initial walkers
        with log posterior -inf or not linearly independent, ``resume`` into
        a file whose (n_walkers, n_dim) differ, ``initial`` None with
        nothing to resume, or moves that differ from the resumed chain's.
    bayespend.sampling.chain_file.ChainLockedError
        Another process is writing ``backend_path``.

    Warns
    -----
    ShortChainWarning
        The finished chain is shorter than ``min_tau_multiple`` max(tau), or
        tau is unknown.
    """
    import emcee

    n_dim, names = _n_dim_and_names(log_posterior)
    n_steps = _positive_int(n_steps, "n_steps", allow_none=True)
    max_steps = _positive_int(max_steps, "max_steps")
    check_interval = _positive_int(check_interval, "check_interval")
    if not (np.isfinite(min_tau_multiple) and min_tau_multiple > 0):
        raise ValueError(f"min_tau_multiple must be positive, got {min_tau_multiple!r}")
    if not (np.isfinite(tau_rtol) and tau_rtol > 0):
        raise ValueError(f"tau_rtol must be positive, got {tau_rtol!r}")
    if target_ess is not None and not (np.isfinite(target_ess) and target_ess > 0):
        raise ValueError(f"target_ess must be positive or None, got {target_ess!r}")
    if resume and backend_path is None:
        raise ValueError("resume=True needs backend_path (the in-memory backend cannot be resumed)")
    if pool is not None and not hasattr(pool, "map"):
        raise ValueError(f"pool must have a map method, got {pool!r}")
    if pool is not None and not callable(getattr(log_posterior, "single", None)):
        raise ValueError("a pool needs log_posterior.single(theta)")

    n_walkers = None
    if initial is not None:
        initial = np.array(initial, dtype=float)
        if initial.ndim != 2 or initial.shape[1] != n_dim:
            raise ValueError(f"initial has shape {initial.shape}; expected (n_walkers, n_dim) with n_dim = {n_dim}")
        n_walkers = initial.shape[0]
        _check_walker_count(n_walkers, n_dim, "sample")
        if not np.all(np.isfinite(initial)):
            raise ValueError("initial has non-finite entries")

    interrupts = DeferredInterrupt()
    with ExitStack() as stack:
        interrupts.install()
        stack.callback(interrupts.restore)
        if backend_path is not None:
            backend_path = os.fspath(backend_path)
            stack.enter_context(writer_lock(lock_path(backend_path), what=f"the chain {backend_path}"))
            remove_partial_files(backend_path)
            backend, resuming = open_backend(backend_path, resume, n_walkers, n_dim,
                                             _storable_moves(moves), interrupts)
            n_walkers = int(backend.shape[0])
        else:
            if n_walkers is None:
                raise ValueError("initial is None: give starting walkers (or resume=True with backend_path)")
            backend, resuming = emcee.backends.Backend(), False
        if resuming:
            _check_walker_count(n_walkers, n_dim, "sample")
            pairs = resume_moves(backend, moves)
        else:
            pairs = normalise_moves(moves)
        return _run(log_posterior, initial, backend, resuming, pairs, interrupts, n_walkers=n_walkers,
                    n_dim=n_dim, names=names, n_steps=n_steps, max_steps=max_steps, target_ess=target_ess,
                    min_tau_multiple=min_tau_multiple, tau_rtol=tau_rtol, check_interval=check_interval,
                    backend_path=backend_path, seed=seed, pool=pool, progress=progress,
                    stop_above=None if stop_above is None else float(stop_above))


def _storable_moves(moves):
    """:func:`bayespend.sampling.moves.moves_to_dict` of ``moves``, None where they cannot be stored."""
    from .moves import MoveStorageError, moves_to_dict

    try:
        return moves_to_dict(normalise_moves(moves))
    except MoveStorageError:
        return None


def _run(log_posterior, initial, backend, resuming, pairs, interrupts, *, n_walkers, n_dim, names,
         n_steps, max_steps, target_ess, min_tau_multiple, tau_rtol, check_interval, backend_path,
         seed, pool, progress, stop_above):
    """The sampling loop of :func:`sample`, on a backend opened (and locked) there."""
    moves_text = describe_moves(pairs)
    sampler, fn = _make_sampler(log_posterior, pairs, backend, n_walkers, n_dim, pool)

    start_iteration = stored_iterations(backend)
    to_run = max(0, (max_steps if n_steps is None else n_steps) - start_iteration)

    tau_prev = None
    if resuming and n_steps is None and start_iteration >= 2:
        tau_prev = chain_tau(sampler.get_chain())

    interrupted = rose = False
    generator = None
    bar = ProgressBar(progress, target_ess if n_steps is None else None,
                      to_run, start_iteration)
    check = StoppingCheck(n_walkers, target_ess, min_tau_multiple, tau_rtol, tau_prev, on_ess=bar.ess)
    try:
        start = _start_state(sampler, fn, initial, resuming, seed=seed, pool=pool, backend_path=backend_path)
        if to_run > 0 and not interrupts.pending:
            generator = sampler.sample(start, iterations=to_run, progress=False,
                                       skip_initial_state_check=resuming)
            rose = _advance(generator, sampler, bar, interrupts, check if n_steps is None else None,
                            check_interval=check_interval, start_iteration=start_iteration,
                            stop_above=stop_above)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if generator is not None:
            generator.close()
        bar.close()

    n_total, chain, log_prob, acceptance = _stored_steps(sampler, backend, n_walkers, n_dim)
    tau, holds, rel = _final_rule(chain, n_total, check_interval, min_tau_multiple, tau_rtol)
    # A Ctrl-C after the last step (while the chain was read back) counts too.
    interrupted = interrupted or interrupts.pending
    # With n_steps None only the in-loop checks count: at the cap it is False.
    converged = (bool(holds) and not interrupted and not rose
                 and (n_steps is not None or check.converged))

    rule_text = _rule_text(n_total, tau, rel, n_walkers=n_walkers, n_steps=n_steps, target_ess=target_ess,
                           confirmed_ess=check.confirmed_ess, min_tau_multiple=min_tau_multiple,
                           tau_rtol=tau_rtol, check_interval=check_interval)
    stop_reason = _stop_reason(rule_text, interrupted=interrupted, converged=converged,
                               converged_in_loop=check.converged, n_total=n_total,
                               start_iteration=start_iteration, n_steps=n_steps, max_steps=max_steps,
                               target_ess=target_ess, backend_path=backend_path)
    if rose:
        stop_reason = (f"stopped after {n_total} steps: a walker rose to log posterior "
                       f"{np.nanmax(log_prob):.6g}, above stop_above = {stop_above:.6g}; {stop_reason}")

    if n_total > 0 and not rose and not (np.all(np.isfinite(tau)) and n_total >= min_tau_multiple * np.max(tau)):
        warnings.warn(f"the chain has {n_total} steps, fewer than {format_tau_multiple(tau, min_tau_multiple)}: "
                      "estimates from it are unreliable; run longer", ShortChainWarning, stacklevel=3)

    return SampleResult(chain=chain, log_prob=log_prob, acceptance_fraction=acceptance, tau=tau,
                        names=names, n_steps=int(n_total), converged=converged, stop_reason=stop_reason,
                        backend_path=backend_path, moves=moves_text, interrupted=interrupted,
                        rose_above=stop_above if rose else None)


def _make_sampler(log_posterior, pairs, backend, n_walkers, n_dim, pool):
    """The emcee sampler on ``backend``, and the wrapped log posterior it calls."""
    import emcee

    if pool is None:
        fn = _Vectorised(log_posterior)
        sampler = emcee.EnsembleSampler(n_walkers, n_dim, fn, moves=pairs, backend=backend, vectorize=True)
    else:
        fn = _Single(log_posterior)
        sampler = emcee.EnsembleSampler(n_walkers, n_dim, fn, moves=pairs, backend=backend, vectorize=False,
                                        pool=pool)

    # emcee wraps the function in _FunctionWrapper, whose bare ``except:``
    # prints the parameters and a traceback to stdout on any exception,
    # KeyboardInterrupt included.  It only exists to pass ``args``/``kwargs``,
    # which are not used here; emcee 3.1.6 calls ``sampler.log_prob_fn`` only
    # in ``compute_log_prob``, so our (picklable) wrapper replaces it.
    sampler.log_prob_fn = fn
    return sampler, fn


def _start_state(sampler, fn, initial, resuming, *, seed, pool, backend_path):
    """The state the run starts from, with the sampler's generator set to go on from it.

    Resuming: the last stored step, with the generator state stored with it.
    Otherwise ``initial`` with its log posterior (all finite) and a generator
    seeded from ``seed``.
    """
    from emcee.state import State

    if resuming:
        # == run_mcmc(None, ...): the last stored step, with the generator
        # state stored with it (emcee's sample() restores it from the State).
        start = sampler.get_last_sample()
        sampler.random_state = start.random_state  # emcee's setter fails silently: check it took
        if not _same_state(sampler.random_state, start.random_state):
            raise ValueError(f"resume: the generator state stored in {backend_path} cannot be "
                             "restored; the chain cannot be continued bit for bit")
        return start
    state = _sampler_random_state(seed)
    sampler.random_state = state  # emcee's setter fails silently: check it took
    if not _same_state(sampler.random_state, state):
        raise RuntimeError("could not set the sampler's random state")
    if pool is None:
        lp0 = fn(initial)
    else:
        lp0 = np.array(list(pool.map(fn, initial)), dtype=float)
    bad = np.flatnonzero(~np.isfinite(lp0))
    if bad.size:
        raise ValueError(f"initial: walkers {bad[:10].tolist()}{'...' if bad.size > 10 else ''} have "
                         f"log_posterior {lp0[bad[0]]}; start inside the support (initial_walkers)")
    return State(initial, log_prob=lp0, random_state=state)


def _advance(generator, sampler, bar, interrupts, check, *, check_interval, start_iteration,
             stop_above):
    """Take the steps of ``generator`` until they run out, Ctrl-C is pending or the rule holds.

    ``check`` (a :class:`~bayespend.sampling.stopping.StoppingCheck`, None
    when a fixed ``n_steps`` is run) is asked every ``check_interval`` steps.

    Returns
    -------
    bool
        A walker rose above ``stop_above`` (None: no such limit).
    """
    done = 0
    for state in generator:
        done += 1
        bar.step()
        if interrupts.pending:
            break
        if stop_above is not None and np.nanmax(state.log_prob) > stop_above:
            return True
        if check is not None and done % check_interval == 0:
            if check.holds(start_iteration + done, sampler.get_chain()):
                break
    return False


def _stored_steps(sampler, backend, n_walkers, n_dim):
    """(n_total, chain, log_prob, acceptance) of every step the backend holds."""
    n_total = stored_iterations(backend)
    if n_total > 0:
        chain = np.array(sampler.get_chain())
        log_prob = np.array(sampler.get_log_prob())
        acceptance = np.asarray(backend.accepted, dtype=float) / n_total
    else:
        chain = np.empty((0, n_walkers, n_dim))
        log_prob = np.empty((0, n_walkers))
        acceptance = np.full(n_walkers, np.nan)
    return n_total, chain, log_prob, acceptance


def _final_rule(chain, n_total, check_interval, min_tau_multiple, tau_rtol):
    """(tau, holds, rel_change) of the reliability rule on the finished chain.

    tau is compared with its estimate ``check_interval`` steps before the end.
    """
    tau = chain_tau(chain)
    if n_total - check_interval >= 2:
        tau_before = chain_tau(chain[: n_total - check_interval])
    else:
        tau_before = None
    holds, _, _, rel = tau_reliability(n_total, tau, tau_before, min_tau_multiple, tau_rtol)
    return tau, holds, rel


def _rule_text(n_total, tau, rel, *, n_walkers, n_steps, target_ess, confirmed_ess, min_tau_multiple,
               tau_rtol, check_interval):
    """The state of the stopping rule at the end, in words, for the stop reason."""
    rule_text = (f"{n_total} steps vs {format_tau_multiple(tau, min_tau_multiple)}"
                 + ("" if np.isnan(rel) else f", tau changed by {rel:.3g} (rtol {tau_rtol:g}) "
                    f"over the last {check_interval} steps"))
    if target_ess is not None and n_steps is None:
        rule_text = (f"ESS estimate {ess_estimate(n_walkers, n_total, tau):.0f} "
                     f"(n_walkers * kept steps / max tau) vs target {target_ess:g}"
                     + ("" if confirmed_ess is None else
                        f", ArviZ ess_bulk {np.min(confirmed_ess):.0f}-{np.max(confirmed_ess):.0f}")
                     + "; tau reliable: " + rule_text)
    return rule_text


def _stop_reason(rule_text, *, interrupted, converged, converged_in_loop, n_total, start_iteration,
                 n_steps, max_steps, target_ess, backend_path):
    """:attr:`SampleResult.stop_reason`: why the run stopped, with ``rule_text``."""
    if interrupted:
        where = (f"all on disk in {backend_path}: resume with resume=True" if backend_path is not None
                 else "in memory only")
        return f"interrupted by KeyboardInterrupt after {n_total} finished steps ({where})"
    if n_steps is not None:
        if n_total == start_iteration:
            ran = f"ran no step: the chain held {n_total} steps already, n_steps = {n_steps}"
        elif start_iteration:
            ran = (f"ran {n_total - start_iteration} steps after the {start_iteration} stored, to "
                   f"the requested n_steps = {n_steps}")
        else:
            ran = f"ran the requested n_steps = {n_steps}"
        return (f"{ran} ({n_total} in the chain); stopping rule "
                f"{'held' if converged else 'did not hold'}: {rule_text}")
    if converged_in_loop:
        return (f"reached the target ESS: {rule_text}" if target_ess is not None
                else f"converged: {rule_text}")
    return f"hit the step cap max_steps = {max_steps} without converging: {rule_text}"


def _same_state(a, b):
    return a[0] == b[0] and np.array_equal(a[1], b[1]) and all(x == y for x, y in zip(a[2:], b[2:]))
