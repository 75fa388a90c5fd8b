"""Ensemble MCMC of a log posterior with emcee: seeded, resumable, self-stopping.

:func:`sample` runs :class:`emcee.EnsembleSampler` on a caller's log posterior,
keeps every finished step in an HDF5 file (when asked), resumes from it, and
stops when the effective sample size asked for is reached (docs/design.md
§3.5): the ESS is estimated as ``n_walkers * kept steps / max(tau)`` once the
estimate of the integrated autocorrelation time ``tau`` is reliable (the chain
at least ``min_tau_multiple`` times ``tau`` long and ``tau`` no longer moving by
more than ``tau_rtol``), and confirmed by ArviZ's rank-normalised bulk ESS of
the kept draws before the run stops.  Without a target the rule is emcee's
documented "saving & monitoring progress" rule alone.  :func:`initial_walkers` draws the
starting ensemble from the Laplace approximation ``N(center, cov)`` inside the
support.  :func:`default_moves` are the emcee moves chosen by measurement
(``benchmarks/bench_moves.py``): differential evolution.

The log posterior is any object ``log_posterior`` with

- ``log_posterior(thetas)``: ``thetas`` of shape ``(k, n_dim)`` to an array
  ``(k,)`` of log probabilities (``-inf`` outside the support; a NaN is taken
  as ``-inf``);
- ``log_posterior.single(theta)``: ``theta`` of shape ``(n_dim,)`` to a float,
  used with a ``pool``; the object must then be picklable;
- ``log_posterior.n_dim`` (int) and ``log_posterior.names`` (``n_dim`` str).

Facts about emcee 3.1.6 this module relies on (read from its source):

- An :class:`emcee.EnsembleSampler` built on a fresh backend copies NumPy's
  *global* random state without advancing it, so two unseeded samplers built
  one after the other give the same chain.  :func:`sample` therefore always
  sets the sampler's generator itself, from ``seed`` (fresh OS entropy when
  ``seed`` is None).
- Every saved step stores the generator state after that step (emcee keeps
  it as attributes ``random_state_0..4``; :class:`ChainBackend` in datasets,
  two slots).  A resumed run restores it, so
  ``K`` steps, a stop (even a ``KeyboardInterrupt`` or a kill mid-step) and a
  resume to ``N`` steps in all give bit for bit the chain of one ``N`` step
  run with the same seed; ``seed`` is not used when resuming.
- emcee wraps the log-probability function in ``_FunctionWrapper``, which
  prints the parameters and a traceback to stdout on any exception
  (``KeyboardInterrupt`` included); :func:`sample` replaces
  ``sampler.log_prob_fn`` by its own wrapper, so Ctrl-C is quiet and other
  exceptions propagate with a note giving the parameters.
- :class:`emcee.backends.HDFBackend` opens and closes the file for every
  step and bumps the stored iteration count last, but a ``KeyboardInterrupt``
  inside that write can leave the generator state half rewritten (h5py
  replaces an attribute by creating, deleting and renaming; one Ctrl-C in 9
  left no ``random_state_0``, and emcee's silent ``set_state`` then failed on
  resume), an interrupt raised in one of h5py's weakref callbacks is printed
  and swallowed (the run goes on), and a kill while HDF5 allocates room (new
  chunks, rewritten attributes: about 4 kB of dead space per step) could
  leave a file whose chain no longer reads (1 in about 210 SIGKILLs).
  :class:`ChainBackend` therefore writes each step as one transaction into
  room allocated beforehand, with the iteration count written last, in
  place; :func:`sample` defers Ctrl-C to the end of the step (a signal
  handler sets a flag), then stops with the chain intact.  It also stores
  the moves (:func:`bayespend.sampling.moves.moves_to_dict`), which a resume restores.
- HDF5 locks the file while it is open: a reader in another process makes
  the writer's open fail with ``BlockingIOError``, and emcee's
  ``initialized`` then takes the file for a new one.  The backend used here
  waits for the lock (up to :data:`LOCK_TIMEOUT` s) instead.  Look at a
  running chain with :func:`read_chain` or ``emcee.backends.HDFBackend(path,
  read_only=True)`` (both open and close the file per call), and close any
  other handle promptly.  A second writer is refused at once: :func:`sample`
  holds :func:`writer_lock` on ``.NAME.lock`` beside the chain file.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import threading
import time
import warnings
from contextlib import ExitStack, contextmanager, nullcontext
from dataclasses import dataclass

import numpy as np

from .._io import atomic_write, remove_partial_files

__all__ = [
    "ChainBackend",
    "ChainLockedError",
    "ChainWriteError",
    "SampleResult",
    "ShortChainWarning",
    "default_moves",
    "describe_moves",
    "initial_walkers",
    "read_chain",
    "sample",
    "writer_lock",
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
        Description of the emcee moves used (see :func:`describe_moves`).
    interrupted : bool
        The run was stopped by ``KeyboardInterrupt``; every finished step is
        kept (on disk when ``backend_path`` is set: resume with
        ``resume=True``).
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
# Moves
# --------------------------------------------------------------------------


def default_moves():
    """The emcee moves :func:`sample` uses by default, chosen by measurement.

    Returns
    -------
    list of (emcee.moves.Move, float)
        ``[(DEMove(), 1.0)]``: differential evolution (ter Braak 2006,
        Nelson et al. 2013) with emcee's defaults (``gamma0 = 2.38 /
        sqrt(2 n_dim)``, ``sigma = 1e-5``); a fresh instance on every call.

    Notes
    -----
    Measured by ``benchmarks/bench_moves.py`` on a 2-core machine (emcee
    3.1.6, mean of 2 seeds, chains started from exact draws of the target,
    first 10 % dropped; tau = integrated autocorrelation time in steps, max
    and mean over parameters, range of max tau over the seeds in brackets;
    ESS = walkers * kept steps / max tau, per 1000 log-posterior evaluations
    and per second of wall time).

    12-D correlated Gaussian, covariance condition number 1e4, coordinate
    scales 1e-3..1e3, 48 walkers, 10 000 steps:

    ==============================  ======  ===============  ========  ==========  =====
    moves                           accept  max tau          mean tau  ESS/1e3 ev  ESS/s
    ==============================  ======  ===============  ========  ==========  =====
    StretchMove (emcee default)     0.383   143.4 [138-148]  133.4      7.0        1364
    DEMove                          0.256    40.6 [40-41]     38.9     24.6        4268
    DEMove 0.8 + DESnookerMove 0.2  0.206    51.5 [51-52]     48.3     19.4        1936
    StretchMove 0.5 + DEMove 0.5    0.320    61.0 [61-61]     58.1     16.4        2789
    WalkMove                        0.122    51.5 [51-52]     49.0     19.4         147
    KDEMove                         0.033    94.5 [93-96]     82.8     10.6         490
    ==============================  ======  ===============  ========  ==========  =====

    The same with 24 walkers (``--walkers 24``; KDEMove cannot run): max tau
    160.6 (stretch), 44.5 (DE), 59.1 (DE + snooker), 64.6 (stretch + DE).

    2-D banana ``x1 ~ N(0, 10**2)``, ``x2 + 0.03 (x1**2 - 100) ~ N(0, 1)``,
    32 walkers, 40 000 steps:

    ==============================  ======  ===============  ========  ==========  =====
    moves                           accept  max tau          mean tau  ESS/1e3 ev  ESS/s
    ==============================  ======  ===============  ========  ==========  =====
    StretchMove (emcee default)     0.530   212.6 [193-232]  201.5      4.7         674
    DEMove                          0.171   135.5 [115-156]  105.0      7.6         924
    DEMove 0.8 + DESnookerMove 0.2  0.143   139.5 [127-152]  109.9      7.2         610
    StretchMove 0.5 + DEMove 0.5    0.350   134.7 [124-146]  113.2      7.5        1000
    WalkMove                        0.213   157.3 [148-167]  132.0      6.4          58
    KDEMove                         0.296    35.7 [31-40]     26.4     28.4         851
    ==============================  ======  ===============  ========  ==========  =====

    The pendulum posterior (12 log-parameters, strongly correlated, close to
    Gaussian near the mode) is like the first target, and one evaluation is
    a 100 s simulation (milliseconds), so what counts is ESS per evaluation,
    not the moves' own overhead (which ESS/s on these microsecond targets
    shows).  DEMove needs 3.5 times fewer evaluations than the stretch move
    for the same ESS there, and 1.3 times fewer than DE + 20 % snooker (the
    mix emcee's documentation suggests); on the banana DE, DE + snooker and
    stretch + DE tie within the seed-to-seed spread, all 1.6 times better
    than stretch.  KDEMove wins the 2-D banana but is second worst in 12-D
    with 48 walkers and fails with 24.  Not measured: multimodal targets,
    where snooker updates are reported to help.
    """
    from emcee.moves import DEMove

    return [(DEMove(), 1.0)]


_MOVE_PARAMS = {
    "StretchMove": ("a",),
    "WalkMove": ("s",),
    "DEMove": ("sigma", "gamma0"),
    "DESnookerMove": ("gammas",),
    "KDEMove": ("bw_method",),
    "LaplaceMove": ("df",),
}


def _normalise_moves(moves):
    """``moves`` as emcee accepts them, to a list of (move, weight) pairs."""
    from emcee.moves import Move

    if moves is None:
        return default_moves()
    if isinstance(moves, Move):
        return [(moves, 1.0)]
    pairs = []
    for item in moves:
        if isinstance(item, Move):
            pairs.append((item, 1.0))
        else:
            try:
                move, weight = item
            except (TypeError, ValueError):
                raise ValueError(f"moves: each entry must be an emcee Move or (Move, weight), got {item!r}") from None
            if not isinstance(move, Move):
                raise ValueError(f"moves: {move!r} is not an emcee Move")
            weight = float(weight)
            if not (np.isfinite(weight) and weight > 0):
                raise ValueError(f"moves: weight of {type(move).__name__} must be positive, got {weight}")
            pairs.append((move, weight))
    if not pairs:
        raise ValueError("moves: empty list of moves")
    return pairs


def describe_moves(moves) -> str:
    """One line describing a move schedule.

    Parameters
    ----------
    moves : emcee Move, list of Move, list of (Move, weight), or None
        As :class:`emcee.EnsembleSampler` accepts them; None means
        :func:`default_moves`.

    Returns
    -------
    str
        For example ``"DEMove(sigma=1e-05, gamma0=None) x0.8 + DESnookerMove(gammas=1.7) x0.2"``
        (weights normalised to sum 1).
    """
    pairs = _normalise_moves(moves)
    total = sum(w for _, w in pairs)
    parts = []
    for move, weight in pairs:
        name = type(move).__name__
        params = ", ".join(f"{p}={getattr(move, p, None)!r}" for p in _MOVE_PARAMS.get(name, ()))
        parts.append(f"{name}({params}) x{weight / total:.3g}")
    return " + ".join(parts)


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
            _add_note(exc, f"in log_posterior(thetas) with thetas of shape {thetas.shape}, "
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
            _add_note(exc, f"in log_posterior.single(theta) at theta = {np.array2string(theta, precision=6)}")
            raise
        return -np.inf if math.isnan(value) else value


def _add_note(exc, note):
    if hasattr(exc, "add_note"):  # Python >= 3.11
        exc.add_note(note)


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
# Autocorrelation and the stopping rule
# --------------------------------------------------------------------------


def _tau(chain):
    """emcee's integrated autocorrelation time (tol=0), NaN where not estimable.

    ``chain`` has shape (n_steps, n_walkers, n_dim).
    """
    from emcee.autocorr import integrated_time

    n_dim = chain.shape[2]
    if chain.shape[0] < 2:
        return np.full(n_dim, np.nan)
    with np.errstate(all="ignore"):
        tau = np.asarray(integrated_time(chain, tol=0, quiet=True), dtype=float)
    tau[~np.isfinite(tau)] = np.nan
    return tau


def _ess_estimate(n_walkers, n_total, tau):
    """``n_walkers * (n_total - burn) / max(tau)``, burn = 2 max(tau) as :attr:`SampleResult.burn_in`."""
    if not np.all(np.isfinite(tau)):
        return 0.0
    top = float(np.max(tau))
    burn = min(math.ceil(2.0 * top), n_total // 2)
    return n_walkers * (n_total - burn) / top


def _rule(n_total, tau, tau_prev, min_tau_multiple, tau_rtol):
    """(holds, long_enough, stable, rel_change) of the reliability rule."""
    if tau_prev is None or not (np.all(np.isfinite(tau)) and np.all(np.isfinite(tau_prev))):
        return False, False, False, np.nan
    rel = float(np.max(np.abs(tau - tau_prev) / tau))
    long_enough = n_total >= min_tau_multiple * float(np.max(tau))
    stable = rel < tau_rtol
    return long_enough and stable, long_enough, stable, rel


def _fmt_tau(tau, multiple):
    """``"50 * max tau = 50 * 2.6 = 131 steps"``."""
    if not np.all(np.isfinite(tau)):
        return f"{multiple:g} * max tau (max tau unknown: NaN)"
    top = float(np.max(tau))
    return f"{multiple:g} * max tau = {multiple:g} * {top:.3g} = {multiple * top:.4g} steps"


# --------------------------------------------------------------------------
# Backend: the chain file, its writer lock, and Ctrl-C between steps
# --------------------------------------------------------------------------


LOCK_TIMEOUT = 60.0
"""Seconds to keep retrying when another process holds HDF5's lock on the chain file."""

#: Value of the ``format`` attribute of a chain file written by :class:`ChainBackend`.
CHAIN_FORMAT = "bayespend-chain-1"
#: Steps a new chain file has room for; the room doubles when it is full.
_FIRST_CAPACITY = 64


class ChainLockedError(ValueError):
    """Another process is writing the chain (or the run folder) already."""


class ChainWriteError(OSError):
    """The chain file could not be written: a full disk, a read-only or unwritable folder.

    Every step the file counted before the fault is kept in it, so a resume
    continues the chain once the file can be written again.

    Attributes
    ----------
    path : str
        The chain file.
    steps : int or None
        Finished steps kept in it (None: not known, the file could not be read).
    reason : str
        What the system said, e.g. ``"No space left on device"``.
    """

    def __init__(self, path, steps, reason, errno=None):
        kept = "its finished steps" if steps is None else f"its {steps} finished steps"
        super().__init__(f"cannot write the chain {path}: {reason}; {kept} are kept")
        self.path, self.steps, self.reason, self.errno = path, steps, reason, errno


def _write_failure(path, steps, exc):
    """:class:`ChainWriteError` from what a write of the chain raised (from h5py or the OS)."""
    found = re.search(r"errno = (\d+), error message = '([^']*)'", str(exc))
    if found:  # HDF5 puts the system's error in the middle of its message
        code, reason = int(found[1]), found[2]
    elif isinstance(exc, OSError) and exc.strerror:
        code, reason = exc.errno, exc.strerror
    else:
        code, reason = None, (str(exc).splitlines() or [type(exc).__name__])[0]
    return ChainWriteError(path, steps, reason, code)


@contextmanager
def writer_lock(path, *, what):
    """Hold an exclusive lock on ``path`` (created, and removed on exit), or refuse at once.

    An advisory ``flock`` lock: the kernel drops it when the process dies, so
    a killed writer never leaves a folder locked (the stale file is reused).

    Parameters
    ----------
    path : path-like
        The lock file; its folder must exist.
    what : str
        What the lock guards, for the message (e.g. ``"the chain data/run/chain.h5"``).

    Raises
    ------
    ChainLockedError
        Another process holds the lock; the message gives its pid.
    """
    import fcntl

    path = os.fspath(path)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ChainLockedError(f"{what} is being written by another process (pid {holder}); "
                                   "wait for it to finish or stop it") from None
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed the file as we locked it: lock the new one
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        # Removed while still held, so that no one locks the old file meanwhile.
        os.unlink(path)
        os.close(fd)


class _DeferredInterrupt:
    """Ctrl-C during :func:`sample`: a flag acted on between steps, never inside a write.

    The first SIGINT sets :attr:`pending` (the run ends once the current step
    is stored); a second one outside a write raises ``KeyboardInterrupt`` at
    once, dropping the half-done step.  Raising from the handler at any other
    moment could cut a write in half, or land in a weakref callback of h5py,
    where Python prints and swallows it and the run goes on.
    """

    def __init__(self):
        self.pending = False
        self.writing = 0
        self._saved = None

    def install(self):
        # Only the main thread gets signals; SIG_IGN (a background job) stays.
        if threading.current_thread() is not threading.main_thread():
            return
        current = signal.getsignal(signal.SIGINT)
        if current in (signal.SIG_IGN, None):
            return
        self._saved = current
        signal.signal(signal.SIGINT, self._handle)

    def restore(self):
        if self._saved is not None:
            signal.signal(signal.SIGINT, self._saved)
            self._saved = None

    def _handle(self, signum, frame):
        if self.pending and not self.writing:
            raise KeyboardInterrupt
        self.pending = True

    @contextmanager
    def write(self):
        self.writing += 1
        try:
            yield
        finally:
            self.writing -= 1


def _hdf_backend_base():
    from emcee.backends import HDFBackend

    return HDFBackend


class ChainBackend(_hdf_backend_base()):
    """emcee's HDFBackend, made safe against interrupts, kills and a second writer.

    Each step is one transaction: the step's chain, log_prob, acceptance and
    generator state are written into room allocated beforehand (no HDF5
    structure changes, only raw data), flushed, and only then is the stored
    ``iteration`` bumped, in place.  A kill at any moment leaves either the
    old or the new iteration count, and all it counts is on disk.  The
    generator state is kept in two slots (after an odd and after an even
    step), so the state of the last counted step is never overwritten.  When
    the room is full, a file twice the size is written beside it and renamed
    over it.  Readable by :class:`emcee.backends.HDFBackend` too (``chain``,
    ``log_prob``, ``iteration``); files in emcee's own format (older runs) are
    read, not resumed.

    Parameters
    ----------
    filename : path-like
    moves : list of dict or None, keyword-only
        :func:`bayespend.sampling.moves.moves_to_dict` of the moves, stored by
        :meth:`reset` (None: not storable).
    read_only : bool, keyword-only
    interrupts : _DeferredInterrupt, optional, keyword-only
        Ctrl-C is deferred while it writes.
    """

    def __init__(self, filename, *, moves=None, read_only=False, interrupts=None):
        super().__init__(os.fspath(filename), name="mcmc", read_only=read_only)
        self.moves = moves
        self.interrupts = interrupts

    def open(self, mode="r"):
        # HDF5 locks the file while it is open: a reader in another process
        # makes an open fail with BlockingIOError; wait for it instead.
        deadline = time.monotonic() + LOCK_TIMEOUT
        delay = 0.01
        while True:
            try:
                return super().open(mode)
            except BlockingIOError as exc:
                if time.monotonic() > deadline:
                    _add_note(exc, f"{self.filename} stayed locked by another process for {LOCK_TIMEOUT:g} s")
                    raise
                time.sleep(delay)
                delay = min(0.5, 2 * delay)

    def _write_block(self):
        return self.interrupts.write() if self.interrupts is not None else nullcontext()

    @property
    def own_format(self) -> bool:
        """bool : The file is in :data:`CHAIN_FORMAT` (not emcee's own)."""
        with self.open() as f:
            return f[self.name].attrs.get("format") == CHAIN_FORMAT

    @property
    def stored_moves(self):
        """list of dict or None : The moves stored with the chain."""
        with self.open() as f:
            text = f[self.name].attrs.get("moves")
        return None if text is None else json.loads(text)

    def reset(self, nwalkers, ndim):
        """Start an empty chain (the file is replaced whole, atomically)."""
        empty = {"chain": np.empty((0, nwalkers, ndim)), "log_prob": np.empty((0, nwalkers)),
                 "accepted_steps": np.empty((0, nwalkers), dtype=np.uint8)}
        self._replace_file(int(nwalkers), int(ndim), _FIRST_CAPACITY, empty, None, self.moves)

    def _replace_file(self, n_walkers, n_dim, capacity, rows, states, moves):
        """Write a complete chain file beside the old one, then rename it over it.

        The file is built in memory and written with plain writes: a full
        disk then fails here, with the old file intact, and never inside
        HDF5, where a failed write leaves the file's state broken (a later
        open of it crashed the process) and its room sparse (the room's
        blocks are all written now, so that no step needs a new one).

        Raises
        ------
        ChainWriteError
            The file cannot be written; the old one is kept.
        """
        import emcee
        import h5py

        n = rows["chain"].shape[0]
        with h5py.File(self.filename, "w", driver="core", backing_store=False) as f:
            g = f.create_group(self.name)
            g.attrs.update({"version": emcee.__version__, "nwalkers": n_walkers, "ndim": n_dim,
                            "has_blobs": False, "format": CHAIN_FORMAT,
                            "moves": json.dumps(moves)})
            shapes = {"chain": (n_walkers, n_dim), "log_prob": (n_walkers,),
                      "accepted_steps": (n_walkers,)}
            for name, shape in shapes.items():
                data = g.create_dataset(name, (capacity, *shape), dtype=rows[name].dtype)
                data[:n] = rows[name]
                data[capacity - 1] = 0  # allocates the whole (contiguous) room now
            g.create_dataset("random_state_key", data=np.zeros((2, 624), dtype=np.uint32))
            g.create_dataset("random_state_pos", data=np.zeros((2, 2), dtype=np.int64))
            g.create_dataset("random_state_gauss", data=np.zeros(2))
            if states is not None:
                for name in ("random_state_key", "random_state_pos", "random_state_gauss"):
                    g[name][...] = states[name]
            g.attrs["iteration"] = np.int64(n)
            f.flush()
            image = f.id.get_file_image()
        try:
            # atomic_write: the file gets the umask's mode, as every file written does.
            with self._write_block(), atomic_write(self.filename) as temporary:
                temporary.write_bytes(image)
        except OSError as exc:
            raise _write_failure(self.filename, n, exc) from None

    def grow(self, ngrow, blobs):
        """Room is made step by step in :meth:`save_step`; blobs are not stored."""
        if blobs is not None:
            raise ValueError("ChainBackend does not store blobs: the log posterior must return floats")

    def save_step(self, state, accepted):
        """Store one step as one transaction (see the class docstring).

        Raises
        ------
        ChainWriteError
            The step cannot be written (the disk is full, the folder read-only
            or no longer writable); the steps counted before it are kept.
        """
        if state.blobs is not None:
            raise ValueError("ChainBackend does not store blobs: the log posterior must return floats")
        iteration = None
        try:
            with self._write_block():
                with self.open() as f:
                    g = f[self.name]
                    iteration, capacity = int(g.attrs["iteration"]), g["chain"].shape[0]
                    n_walkers, n_dim = int(g.attrs["nwalkers"]), int(g.attrs["ndim"])
                if state.coords.shape != (n_walkers, n_dim) or np.shape(accepted) != (n_walkers,):
                    raise ValueError(f"save_step: a step of shape {state.coords.shape} for a chain "
                                     f"of (n_walkers, n_dim) = {(n_walkers, n_dim)}")
                if iteration >= capacity:
                    self._regrow(2 * capacity)
                _, key, pos, has_gauss, cached = state.random_state
                slot = (iteration + 1) % 2
                with self.open("a") as f:
                    g = f[self.name]
                    # Held open until the flush, which then raises any failed write:
                    # a dataset closed unflushed reports it where Python only prints it.
                    data = {name: g[name] for name in ("chain", "log_prob", "accepted_steps",
                                                       "random_state_key", "random_state_pos",
                                                       "random_state_gauss")}
                    data["chain"][iteration] = state.coords
                    data["log_prob"][iteration] = state.log_prob
                    data["accepted_steps"][iteration] = np.asarray(accepted, dtype=np.uint8)
                    data["random_state_key"][slot] = key
                    data["random_state_pos"][slot] = (pos, has_gauss)
                    data["random_state_gauss"][slot] = cached
                    # Everything the step holds reaches the file before the count
                    # that makes it part of the chain.
                    f.flush()
                    g.attrs.modify("iteration", np.int64(iteration + 1))
        except (BlockingIOError, ChainWriteError):
            raise
        except (OSError, RuntimeError) as exc:
            raise _write_failure(self.filename, iteration, exc) from None

    def _regrow(self, capacity):
        with self.open() as f:
            g = f[self.name]
            n = int(g.attrs["iteration"])
            rows = {name: g[name][:n] for name in ("chain", "log_prob", "accepted_steps")}
            states = {name: g[name][...] for name in ("random_state_key", "random_state_pos",
                                                      "random_state_gauss")}
            moves = json.loads(g.attrs["moves"])
            n_walkers, n_dim = int(g.attrs["nwalkers"]), int(g.attrs["ndim"])
        self._replace_file(n_walkers, n_dim, capacity, rows, states, moves)

    @property
    def accepted(self):
        """ndarray, shape (n_walkers,) : Accepted proposals of each walker over the stored steps."""
        with self.open() as f:
            g = f[self.name]
            if g.attrs.get("format") != CHAIN_FORMAT:
                return g["accepted"][...]
            n = int(g.attrs["iteration"])
            return g["accepted_steps"][:n].sum(axis=0, dtype=float)

    @property
    def random_state(self):
        """tuple or None : The generator state after the last stored step (None before any)."""
        with self.open() as f:
            g = f[self.name]
            if g.attrs.get("format") != CHAIN_FORMAT:
                state = [v for k, v in sorted(g.attrs.items()) if k.startswith("random_state_")]
                return tuple(state) if len(state) == 5 else None
            n = int(g.attrs["iteration"])
            if n == 0:
                return None
            slot = n % 2
            pos, has_gauss = (int(v) for v in g["random_state_pos"][slot])
            return ("MT19937", g["random_state_key"][slot], pos, has_gauss,
                    float(g["random_state_gauss"][slot]))


def _stored_iterations(backend):
    if not backend.initialized:
        return 0
    return int(backend.iteration)


def read_chain(path):
    """The chain stored in an HDF5 file of :func:`sample`, checked to be readable.

    Parameters
    ----------
    path : path-like
        A chain file (this package's format or emcee's).

    Returns
    -------
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
    log_prob : ndarray, shape (n_steps, n_walkers)
    acceptance_fraction : ndarray, shape (n_walkers,)
        NaN without steps.

    Raises
    ------
    ValueError
        The file is missing, not a chain file, or damaged.
    """
    import h5py

    path = os.fspath(path)
    try:
        if not h5py.is_hdf5(path):
            raise ValueError(f"{path} is not an HDF5 file")
        backend = ChainBackend(path, read_only=True)
        with backend.open() as f:
            if backend.name not in f:
                raise ValueError(f"{path} holds no chain")
        n = int(backend.iteration)
        n_walkers, n_dim = (int(s) for s in backend.shape)
        if n == 0:
            return np.empty((0, n_walkers, n_dim)), np.empty((0, n_walkers)), np.full(n_walkers, np.nan)
        chain, log_prob = np.array(backend.get_chain()), np.array(backend.get_log_prob())
        accepted = np.asarray(backend.accepted, dtype=float)
    except (OSError, KeyError, AttributeError, TypeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is damaged and cannot be read ({type(exc).__name__}: {exc})") from None
    if chain.shape != (n, n_walkers, n_dim) or log_prob.shape != (n, n_walkers):
        raise ValueError(f"{path} is damaged: it says {n} steps but holds {chain.shape[0]}")
    return chain, log_prob, accepted / n


def _open_backend(backend_path, resume, n_walkers, n_dim, moves, interrupts):
    """The chain file's backend and whether to continue from its last step."""
    import h5py

    path = os.fspath(backend_path)
    if os.path.exists(path) and not h5py.is_hdf5(path):
        raise ValueError(f"backend_path {path!r} exists and is not an HDF5 file; refusing to overwrite it")
    backend = ChainBackend(path, moves=moves, interrupts=interrupts)
    if os.path.exists(path):
        try:  # emcee's ``initialized`` would take an unreadable file for a new one
            with backend.open():
                pass
            if resume and backend.initialized and _stored_iterations(backend) > 0:
                read_chain(path)
                backend.random_state, backend.stored_moves
        except BlockingIOError:
            raise
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(f"backend_path {path!r} is damaged and cannot be read ({exc}); "
                             "a kill during a write by an older version can do this. "
                             "Move it away to start over") from exc
    if resume and backend.initialized:
        shape = tuple(int(s) for s in backend.shape)
        wanted = (shape[0] if n_walkers is None else n_walkers, n_dim)
        if shape != wanted:
            raise ValueError(f"resume: the backend {path!r} holds (n_walkers, n_dim) = {shape}, "
                             f"but this run has {wanted}")
        if _stored_iterations(backend) > 0:
            if not backend.own_format:
                raise ValueError(f"resume: {path!r} was written in emcee's own format (by an older "
                                 "bayespend): it can be read but not continued; start over")
            return backend, True
    if n_walkers is None:
        raise ValueError(f"initial is None but there is nothing to resume in {path!r}"
                         if resume else "initial is None: give starting walkers (or resume=True)")
    backend.reset(n_walkers, n_dim)  # start over (before the sampler checks the shape)
    return backend, False


def _resume_moves(backend, moves):
    """The moves of a resumed chain: the stored ones, or the given ones if they are the same."""
    from .moves import MoveStorageError, moves_from_dict, moves_to_dict

    stored = backend.stored_moves
    if moves is None:
        if stored is None:
            raise ValueError(f"resume: the moves of {backend.filename} were not stored with it; "
                             "give them (moves=...)")
        return moves_from_dict(stored)
    pairs = _normalise_moves(moves)
    if stored is not None:
        try:
            given = moves_to_dict(pairs)
        except MoveStorageError:
            given = None
        if given != stored:
            raise ValueError(f"resume: the moves given ({describe_moves(pairs)}) differ from the "
                             f"chain's ({describe_moves(moves_from_dict(stored))}); leave moves=None "
                             "to continue with the chain's")
    return pairs


# --------------------------------------------------------------------------
# Sampling
# --------------------------------------------------------------------------


def _sampler_random_state(seed):
    """Legacy RandomState tuple seeded from ``seed`` (OS entropy when None)."""
    bitgen = np.random.MT19937(np.random.SeedSequence(seed))
    return np.random.RandomState(bitgen).get_state()


def sample(log_posterior, initial, *, n_steps=None, max_steps=20000, target_ess=DEFAULT_TARGET_ESS,
           min_tau_multiple=DEFAULT_TAU_MULTIPLE, tau_rtol=DEFAULT_TAU_RTOL, check_interval=25,
           moves=None, backend_path=None, resume=False, seed=None, pool=None, progress=True):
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
        :func:`default_moves`.  Stored with the chain; when resuming, None
        continues with the stored moves, and moves given must equal them.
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
    ChainLockedError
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

    interrupts = _DeferredInterrupt()
    with ExitStack() as stack:
        interrupts.install()
        stack.callback(interrupts.restore)
        if backend_path is not None:
            backend_path = os.fspath(backend_path)
            stack.enter_context(writer_lock(_lock_path(backend_path), what=f"the chain {backend_path}"))
            remove_partial_files(backend_path)
            backend, resuming = _open_backend(backend_path, resume, n_walkers, n_dim,
                                              _storable_moves(moves), interrupts)
            n_walkers = int(backend.shape[0])
        else:
            if n_walkers is None:
                raise ValueError("initial is None: give starting walkers (or resume=True with backend_path)")
            backend, resuming = emcee.backends.Backend(), False
        if resuming:
            _check_walker_count(n_walkers, n_dim, "sample")
            pairs = _resume_moves(backend, moves)
        else:
            pairs = _normalise_moves(moves)
        return _run(log_posterior, initial, backend, resuming, pairs, interrupts, n_walkers=n_walkers,
                    n_dim=n_dim, names=names, n_steps=n_steps, max_steps=max_steps, target_ess=target_ess,
                    min_tau_multiple=min_tau_multiple, tau_rtol=tau_rtol, check_interval=check_interval,
                    backend_path=backend_path, seed=seed, pool=pool, progress=progress)


def _lock_path(backend_path):
    directory, base = os.path.split(os.path.abspath(backend_path))
    return os.path.join(directory, f".{base}.lock")


def _storable_moves(moves):
    """:func:`bayespend.sampling.moves.moves_to_dict` of ``moves``, None where they cannot be stored."""
    from .moves import MoveStorageError, moves_to_dict

    try:
        return moves_to_dict(_normalise_moves(moves))
    except MoveStorageError:
        return None


def _run(log_posterior, initial, backend, resuming, pairs, interrupts, *, n_walkers, n_dim, names,
         n_steps, max_steps, target_ess, min_tau_multiple, tau_rtol, check_interval, backend_path,
         seed, pool, progress):
    """The sampling loop of :func:`sample`, on a backend opened (and locked) there."""
    import emcee
    from emcee.state import State

    moves_text = describe_moves(pairs)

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

    start_iteration = _stored_iterations(backend)
    to_run = max(0, (max_steps if n_steps is None else n_steps) - start_iteration)

    tau_prev = None
    if resuming and n_steps is None and start_iteration >= 2:
        tau_prev = _tau(sampler.get_chain())

    interrupted = False
    converged_in_loop = False
    confirmed_ess = None
    generator = None
    bar = _ProgressBar(progress, target_ess if n_steps is None else None,
                       to_run, start_iteration)
    try:
        if resuming:
            # == run_mcmc(None, ...): the last stored step, with the generator
            # state stored with it (emcee's sample() restores it from the State).
            start = sampler.get_last_sample()
            sampler.random_state = start.random_state  # emcee's setter fails silently: check it took
            if not _same_state(sampler.random_state, start.random_state):
                raise ValueError(f"resume: the generator state stored in {backend_path} cannot be "
                                 "restored; the chain cannot be continued bit for bit")
        else:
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
            start = State(initial, log_prob=lp0, random_state=state)
        if to_run > 0 and not interrupts.pending:
            generator = sampler.sample(start, iterations=to_run, progress=False,
                                       skip_initial_state_check=resuming)
            done = 0
            for _ in generator:
                done += 1
                bar.step()
                if interrupts.pending:
                    break
                if n_steps is None and done % check_interval == 0:
                    n_total = start_iteration + done
                    chain_now = sampler.get_chain()
                    tau = _tau(chain_now)
                    reliable = _rule(n_total, tau, tau_prev, min_tau_multiple, tau_rtol)[0]
                    tau_prev = tau
                    if target_ess is None:
                        if reliable:
                            converged_in_loop = True
                            break
                        continue
                    estimate = _ess_estimate(n_walkers, n_total, tau)
                    bar.ess(estimate)
                    if reliable and estimate >= target_ess:
                        confirmed_ess = _bulk_ess(chain_now, tau)
                        bar.ess(float(np.min(confirmed_ess)))
                        if np.min(confirmed_ess) >= target_ess:
                            converged_in_loop = True
                            break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if generator is not None:
            generator.close()
        bar.close()

    # ---- collect what is stored
    n_total = _stored_iterations(backend)
    if n_total > 0:
        chain = np.array(sampler.get_chain())
        log_prob = np.array(sampler.get_log_prob())
        acceptance = np.asarray(backend.accepted, dtype=float) / n_total
    else:
        chain = np.empty((0, n_walkers, n_dim))
        log_prob = np.empty((0, n_walkers))
        acceptance = np.full(n_walkers, np.nan)
    tau = _tau(chain)
    if n_total - check_interval >= 2:
        tau_before = _tau(chain[: n_total - check_interval])
    else:
        tau_before = None
    holds, long_enough, stable, rel = _rule(n_total, tau, tau_before, min_tau_multiple, tau_rtol)
    # A Ctrl-C after the last step (while the chain was read back) counts too.
    interrupted = interrupted or interrupts.pending
    # With n_steps None only the in-loop checks count: at the cap it is False.
    converged = bool(holds) and not interrupted and (n_steps is not None or converged_in_loop)

    rule_text = (f"{n_total} steps vs {_fmt_tau(tau, min_tau_multiple)}"
                 + ("" if np.isnan(rel) else f", tau changed by {rel:.3g} (rtol {tau_rtol:g}) "
                    f"over the last {check_interval} steps"))
    if target_ess is not None and n_steps is None:
        rule_text = (f"ESS estimate {_ess_estimate(n_walkers, n_total, tau):.0f} "
                     f"(n_walkers * kept steps / max tau) vs target {target_ess:g}"
                     + ("" if confirmed_ess is None else
                        f", ArviZ ess_bulk {np.min(confirmed_ess):.0f}-{np.max(confirmed_ess):.0f}")
                     + "; tau reliable: " + rule_text)
    if interrupted:
        where = (f"all on disk in {backend_path}: resume with resume=True" if backend_path is not None
                 else "in memory only")
        stop_reason = f"interrupted by KeyboardInterrupt after {n_total} finished steps ({where})"
    elif n_steps is not None:
        if n_total == start_iteration:
            ran = f"ran no step: the chain held {n_total} steps already, n_steps = {n_steps}"
        elif start_iteration:
            ran = (f"ran {n_total - start_iteration} steps after the {start_iteration} stored, to "
                   f"the requested n_steps = {n_steps}")
        else:
            ran = f"ran the requested n_steps = {n_steps}"
        stop_reason = (f"{ran} ({n_total} in the chain); stopping rule "
                       f"{'held' if converged else 'did not hold'}: {rule_text}")
    elif converged_in_loop:
        stop_reason = (f"reached the target ESS: {rule_text}" if target_ess is not None
                       else f"converged: {rule_text}")
    else:
        stop_reason = (f"hit the step cap max_steps = {max_steps} without converging: {rule_text}")

    if n_total > 0 and not (np.all(np.isfinite(tau)) and n_total >= min_tau_multiple * np.max(tau)):
        warnings.warn(f"the chain has {n_total} steps, fewer than {_fmt_tau(tau, min_tau_multiple)}: "
                      "estimates from it are unreliable; run longer", ShortChainWarning, stacklevel=3)

    return SampleResult(chain=chain, log_prob=log_prob, acceptance_fraction=acceptance, tau=tau,
                        names=names, n_steps=int(n_total), converged=converged, stop_reason=stop_reason,
                        backend_path=backend_path, moves=moves_text, interrupted=interrupted)


def _bulk_ess(chain, tau):
    """ArviZ's bulk ESS of each parameter over the kept steps (burn-in of 2 max tau dropped)."""
    from .posterior import ess_bulk

    burn = min(math.ceil(2.0 * float(np.max(tau))), chain.shape[0] // 2)
    return ess_bulk(chain[burn:])


class _ProgressBar:
    """tqdm on stderr: the ESS reached against the target, or steps against the cap."""

    def __init__(self, enabled, target_ess, to_run, start_iteration):
        self._bar = None
        self._by_ess = target_ess is not None
        if not enabled:
            return
        from tqdm.auto import tqdm

        if self._by_ess:
            self._bar = tqdm(total=int(target_ess), desc="ESS", unit="", dynamic_ncols=True,
                             bar_format="{desc} {n:.0f}/{total} |{bar}| {elapsed}<{remaining}, {postfix}")
        else:
            self._bar = tqdm(total=int(to_run), desc="steps", dynamic_ncols=True)
        self._steps = start_iteration

    def step(self):
        if self._bar is None:
            return
        self._steps += 1
        if self._by_ess:
            self._bar.set_postfix_str(f"step {self._steps}", refresh=False)
        else:
            self._bar.update(1)

    def ess(self, value):
        if self._bar is not None and self._by_ess:
            self._bar.n = min(float(value), self._bar.total)
            self._bar.refresh()

    def close(self):
        if self._bar is not None:
            self._bar.close()


def _same_state(a, b):
    return a[0] == b[0] and np.array_equal(a[1], b[1]) and all(x == y for x, y in zip(a[2:], b[2:]))
