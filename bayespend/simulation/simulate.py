"""Simulate the driven pendulum: a compiled fast path and a SciPy reference.

``backend="fast"`` integrates with fixed-step classical Runge-Kutta in compiled
code (:mod:`bayespend.simulation._scalar`), the step aligned to the output times, no
longer than ``max_step`` and split at every discontinuity of the forcing.
``backend="scipy"`` integrates with :func:`scipy.integrate.solve_ivp`
(DOP853, ``rtol=1e-12``), piece by piece between the same discontinuities,
with the right-hand side of :mod:`bayespend.model.parameters`, written independently
in NumPy.  The tests hold the fast path
to the reference.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numba
import numpy as np

from . import _grid, _lanes, _scalar, _terms
from ._terms import kernel_layout
from ..model.extensions import Extensions
from ..model.forcing import (
    Forcing,
    NoForcing,
    PeriodicDrive,
    SquareWave,
    breakpoints_at,
    joint_torques_at,
)
from ..model.parameters import (
    PAPER_PARAMS,
    check_physical,
    equations_of_motion,
    n_links_from_params,
)

__all__ = ["SimulationResult", "BatchSimulationResult", "simulate", "simulate_batch",
           "DEFAULT_MAX_STEP", "MAX_SAMPLES", "MAX_STEPS", "check_budget", "prepare_kernels"]

#: Default largest step of the fast path (s); see benchmarks/bench_simulate.py
#: for the accuracy it buys on the reference experiment.
DEFAULT_MAX_STEP = 0.01

#: Most output values (simulations x times x links) one call may ask for:
#: its angles and rates are then 320 MB.  More is refused, not swapped for.
MAX_SAMPLES = 20_000_000
#: Most integration steps one simulation may take (a minute or so of the fast
#: path): an extreme drive frequency or a long record is refused, not run for hours.
MAX_STEPS = 200_000_000

#: Environment variable of the rounding probe: a positive integer k moves every
#: finite, nonzero parameter the compiled kernels take (mu) by k ulp, up or
#: down as the value's own bits say.  (Not the initial state: the first output
#: sample is that state, exactly.)  The same input is always
#: moved the same way, so every path (scalar, lanes, per-simulation batch)
#: still sees the same numbers, while every result differs from an unprobed
#: run by rounding alone, as it does on another processor.  CI runs the fast
#: tier once with it (docs/design.md, "Rounding"): a test that flips under it
#: tests the last bits of a sum, not the method.
ROUNDING_PROBE_VARIABLE = "BAYESPEND_ROUNDING_PROBE"


def _rounding_probe_ulps() -> int:
    text = os.environ.get(ROUNDING_PROBE_VARIABLE, "").strip()
    if not text:
        return 0
    try:
        ulps = int(text)
    except ValueError:
        raise ValueError(f"{ROUNDING_PROBE_VARIABLE} must be a whole number of ulps, got {text!r}") from None
    if not 0 <= ulps <= 1000:
        raise ValueError(f"{ROUNDING_PROBE_VARIABLE} must be 0 to 1000 ulps, got {ulps}")
    return ulps


_PROBE_ULPS = _rounding_probe_ulps()
# Fibonacci hashing: the top bit of bits * 2^64/phi decides the direction, so
# neighbouring values move independently.
_PROBE_HASH = np.uint64(0x9E3779B97F4A7C15)


def probed(x, ulps=None):
    """``x`` moved by the rounding probe (:data:`ROUNDING_PROBE_VARIABLE`); ``x`` itself when it is off.

    Parameters
    ----------
    x : ndarray of float64
        Kernel inputs, any shape; C-contiguous.
    ulps : int, optional
        Ulps to move by; the environment's setting by default.

    Returns
    -------
    ndarray, same shape
        A new array when moved.  Zeros, infinities and NaN stay as they are.
    """
    ulps = _PROBE_ULPS if ulps is None else ulps
    if not ulps:
        return x
    x = np.ascontiguousarray(x, dtype=float)
    up = ((x.view(np.uint64) * _PROBE_HASH) >> np.uint64(63)).astype(bool)
    toward = np.where(up, np.inf, -np.inf)
    moved = x.copy()
    for _ in range(ulps):
        moved = np.nextafter(moved, toward)
    return np.where(np.isfinite(x) & (x != 0.0), moved, x)


_MESSAGES = {
    _grid.STATUS_OK: "The integration finished.",
    _grid.STATUS_NOT_POSITIVE_DEFINITE: "The mass matrix is not positive definite",
    _grid.STATUS_DIVERGED: "The solution diverged (non-finite angle or rate beyond "
                              f"{_grid.RATE_LIMIT:g} rad/s)",
}


@dataclass
class SimulationResult:
    """One simulated trajectory.

    Attributes
    ----------
    times : ndarray, shape (n_times,)
    angles : ndarray, shape (n_times, n_links)
        Link angles (rad); NaN from the failure on if the integration failed.
    rates : ndarray, shape (n_times, n_links)
        Angular rates (rad/s).
    status : int
        0 on success; 1 the mass matrix lost positive definiteness; 2 the
        solution diverged; -1 the SciPy integrator failed otherwise.
    message : str
    n_rhs : int
        Evaluations of the right-hand side.
    backend : str
    extensions : Extensions
    """

    times: np.ndarray
    angles: np.ndarray
    rates: np.ndarray
    status: int
    message: str
    n_rhs: int
    backend: str
    extensions: Extensions = field(repr=False, default=None)

    @property
    def success(self) -> bool:
        return self.status == 0

    @property
    def measured_angles(self) -> np.ndarray:
        """Angles as the sensors read them (``sensor_offset`` and ``sensor_gain``)."""
        return self.extensions.measure(self.angles)


@dataclass
class BatchSimulationResult:
    """Many trajectories on one time grid.

    Attributes
    ----------
    times : ndarray, shape (n_times,)
    angles, rates : ndarray, shape (n_sims, n_times, n_links)
    status : ndarray of int, shape (n_sims,)
    n_rhs : ndarray of int, shape (n_sims,)
    extensions : list of Extensions, length n_sims
    """

    times: np.ndarray
    angles: np.ndarray
    rates: np.ndarray
    status: np.ndarray
    n_rhs: np.ndarray
    extensions: list = field(repr=False, default=None)

    @property
    def success(self) -> np.ndarray:
        """Boolean mask of the trajectories that finished, shape (n_sims,)."""
        return self.status == 0

    @property
    def n_failed(self) -> int:
        return int(np.count_nonzero(self.status))

    @property
    def measured_angles(self) -> np.ndarray:
        """Angles as the sensors read them, shape (n_sims, n_times, n_links)."""
        if all(e is self.extensions[0] for e in self.extensions):
            return self.extensions[0].measure(self.angles)
        return np.stack([e.measure(a) for e, a in zip(self.extensions, self.angles)])


def _check_times(times, t0):
    # A writable copy: numba compiles a kernel once per argument type, and a
    # read-only array (a Record's times) is another type than a writable one.
    times = np.array(times, dtype=float)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {times.shape}")
    if not np.all(np.isfinite(times)):
        raise ValueError("times must be finite")
    if np.any(np.diff(times) <= 0):
        k = int(np.argmax(np.diff(times) <= 0))
        raise ValueError(f"times must be strictly increasing: times[{k + 1}] = {times[k + 1]!r} "
                         f"follows times[{k}] = {times[k]!r}")
    t0 = times[0] if t0 is None else float(t0)
    if t0 > times[0]:
        raise ValueError(f"t0 = {t0!r} is after the first output time {times[0]!r}")
    return times, t0


def _check_state(y0, n, leading=()):
    """Initial state (angles, rates) -> kernel state (angles, rates, lagged torque)."""
    if y0 is None:
        y0 = np.zeros(leading + (2 * n,))
    y0 = np.asarray(y0, dtype=float)
    if y0.shape[-1:] != (2 * n,) or y0.ndim not in (1, 1 + len(leading)):
        raise ValueError(f"y0 must hold {n} angles then {n} rates, shape (..., {2 * n}); "
                         f"got shape {y0.shape}")
    if not np.all(np.isfinite(y0)):
        raise ValueError("y0 must be finite")
    y0 = np.broadcast_to(y0, leading + (2 * n,))
    return np.concatenate([y0, np.zeros(leading + (1,))], axis=-1)


def _check_mu(mu, allow_negative_damping):
    mu = np.array(mu, dtype=float)  # writable, as _check_times says why
    if mu.ndim != 1:
        raise ValueError(f"mu must be 1-D, got shape {mu.shape}")
    n = n_links_from_params(mu)
    check_physical(mu, allow_negative_damping=allow_negative_damping)
    return mu, n


def _check_forcing(forcing, ext):
    forcing = NoForcing() if forcing is None else forcing
    if not isinstance(forcing, Forcing):
        raise TypeError(f"forcing must be a bayespend Forcing, got {type(forcing).__name__}")
    if ((ext.forcing_lag or ext.forcing_phase or ext.forcing_delay)
            and not isinstance(forcing, PeriodicDrive)):
        raise ValueError("forcing_lag, forcing_phase and forcing_delay act on a periodic drive "
                         f"(PeriodicDrive), not on {type(forcing).__name__}")
    if ext.forcing_lag and not forcing.compiled:
        # The lag's exact solution lives in the kernels' square and sine forms;
        # a sampled drive would run unlagged on the fast path.
        raise ValueError(f"forcing_lag acts on the square and sine drives, not on "
                         f"{type(forcing).__name__}, which the fast path samples")
    return forcing


def _phase_shift(forcing, ext):
    """Shift of the drive's phase (rad) by ``forcing_phase`` and ``forcing_delay``.

    A delay ``dt`` between the drive's clock and the angle channels' (the
    drive acts at ``t - dt`` of the record's time) is, for a periodic drive
    of frequency ``freq``, the phase shift ``-2 pi freq dt``.
    """
    shift = ext.forcing_phase
    if ext.forcing_delay:
        shift -= 2.0 * np.pi * forcing.freq * ext.forcing_delay
    return shift


def check_budget(forcing, n_times, n_links, t0, t_end, *, n_sims=1, max_step=None):
    """Refuse a simulation beyond :data:`MAX_SAMPLES` output values or :data:`MAX_STEPS` steps.

    Checked from the sizes alone, before anything is allocated or integrated.

    Parameters
    ----------
    forcing : Forcing or None
    n_times, n_links : int
        Output times and links of each simulation.
    t0, t_end : float
        Time span integrated (s).
    n_sims : int, keyword-only
    max_step : float, optional, keyword-only
        Largest step (s); :data:`DEFAULT_MAX_STEP` by default.

    Raises
    ------
    ValueError
        Too many values; too many steps (the span over the step, the output
        times and the square wave's jumps, which each end a step); or a sine
        drive whose period is shorter than two steps, which the fixed step
        cannot resolve.
    """
    max_step = _check_max_step(max_step)
    values = float(n_sims) * n_times * n_links
    if values > MAX_SAMPLES:
        raise ValueError(f"the simulation asks for {values:.3g} values ({n_sims} x {n_times} times "
                         f"x {n_links} links); at most {MAX_SAMPLES:.3g}: shorten it or sample "
                         "it more coarsely")
    span = float(t_end) - float(t0)
    steps = span / max_step + n_times
    if isinstance(forcing, SquareWave):
        steps += 2.0 * forcing.freq * span
    elif isinstance(forcing, PeriodicDrive) and forcing.freq * 2.0 * max_step > 1.0:
        raise ValueError(f"the drive's frequency {forcing.freq:g} Hz is beyond what a step of "
                         f"{max_step:g} s resolves (at most {0.5 / max_step:g} Hz)")
    if steps > MAX_STEPS:
        raise ValueError(f"the simulation would take {steps:.3g} integration steps over {span:g} s"
                         + (f" (the square drive at {forcing.freq:g} Hz jumps {2 * forcing.freq * span:.3g} "
                            "times)" if isinstance(forcing, SquareWave) else "")
                         + f"; at most {MAX_STEPS:.3g}")


def _check_max_step(max_step):
    max_step = DEFAULT_MAX_STEP if max_step is None else float(max_step)
    if not max_step > 0:
        raise ValueError(f"max_step must be positive, got {max_step!r}")
    return max_step


def _kernel_inputs(forcing, ext, n, t0, t_end, max_step):
    shift = _phase_shift(forcing, ext)
    form = forcing.kernel_form(n, t0, t_end, max_step=max_step, phase_shift=shift)
    fpar = np.array(form.params, dtype=float)
    breaks = np.array(breakpoints_at(forcing, t0, t_end, shift), dtype=float)
    # Writable copies, as _check_times says why (a forcing's tables are read-only).
    return (form.kind, fpar, np.array(form.table_times, dtype=float),
            np.array(form.table_torques, dtype=float), breaks)


def simulate(mu, forcing=None, times=None, *, y0=None, t0=None, extensions=None,
             backend="fast", max_step=None, rtol=1e-12, atol=1e-12,
             allow_negative_damping=False) -> SimulationResult:
    """Simulate the pendulum with parameters ``mu``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
        Parameters in the order of :func:`bayespend.param_names`; the number
        of links follows from the length (3, 7 or 12 entries for 1, 2, 3).
    forcing : Forcing, optional
        Drive torque; none (free swing) by default.
    times : array_like, shape (n_times,)
        Strictly increasing output times (s), uniform or not.
    y0 : array_like, shape (2 n,), optional
        Initial angles (rad) then rates (rad/s) at ``t0``; rest by default.
        The start effects of ``extensions`` (``start_angle_error``,
        ``start_rate_error``) are added to it.
    t0 : float, optional
        Time of the initial state; ``times[0]`` by default.
    extensions : dict or Extensions, optional
        Model extensions (see :mod:`bayespend.model.extensions`).
    backend : {"fast", "scipy"}
        Compiled fixed-step RK4, or the SciPy DOP853 reference.
    max_step : float, optional
        Largest step of the fast path (s); :data:`DEFAULT_MAX_STEP` by default.
    rtol, atol : float
        Tolerances of the SciPy reference.
    allow_negative_damping : bool
        Simulate a negative damping ``c_i`` (a rig that gains energy, as a
        test of divergence) rather than refuse it.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ValueError
        A ``mu`` no pendulum has (:func:`bayespend.model.parameters.unphysical_entries`:
        an entry not finite, an inertia ``B_i <= 0``, a damping ``c_i < 0``),
        named in one line; or other bad input.  A mass matrix that is not
        definite, or a solution that diverges, is a failed result (``status``).
    """
    if times is None:
        raise ValueError("times is required")
    mu, n = _check_mu(mu, allow_negative_damping)
    times, t0 = _check_times(times, t0)
    ext = Extensions.from_dict(extensions, n)
    forcing = _check_forcing(forcing, ext)
    state0 = _check_state(y0, n)
    state0[:2 * n] += ext.start_offset()
    check_budget(forcing, times.size, n, t0, times[-1], max_step=max_step)
    if backend == "fast":
        max_step = _check_max_step(max_step)
        kind, fpar, tab_t, tab_u, breaks = _kernel_inputs(forcing, ext, n, t0, times[-1], max_step)
        terms, codes, slots, coefs, pars, acts = kernel_layout([ext])
        angles = np.empty((times.size, n))
        rates = np.empty((times.size, n))
        status, n_rhs, t_fail = _scalar.integrate(
            probed(mu), n, terms, codes, slots, coefs[0], pars, acts, ext.forcing_lag, kind, fpar, tab_t, tab_u, breaks,
            times, t0, state0, max_step, angles, rates, *_scalar.scratch(n))
        message = _MESSAGES[status] + ("" if status == 0 else f" at t = {t_fail:.6g} s.")
        return SimulationResult(times, angles, rates, int(status), message, int(n_rhs),
                                "fast", ext)
    if backend == "scipy":
        return _simulate_scipy(mu, n, forcing, times, t0, state0, ext, rtol, atol)
    raise ValueError(f"backend must be 'fast' or 'scipy', got {backend!r}")


def simulate_batch(mus, forcing=None, times=None, *, y0=None, t0=None, extensions=None,
                   max_step=None, allow_negative_damping=False) -> BatchSimulationResult:
    """Simulate many parameter vectors at once, side by side in vectors and over the cores.

    The simulations take the steps of :func:`simulate`'s fast path.  With
    two or more of them they run :data:`~bayespend.simulation._lanes.LANES` at a time
    in the lanes of the batch kernel (:func:`bayespend.simulation._lanes.integrate_lanes`),
    in parallel over the cores, and differ from :func:`simulate`'s results
    by rounding alone (their sin and cos are computed apart from libm's):
    about 1e-15 rad after 100 s of the reference experiment.  They run one
    simulation per core through :func:`simulate`'s own kernel instead, with
    the same results as :func:`simulate`, when there is one simulation, or
    when a term is defined outside the package (a first-class function) or
    switches with the sign of a rate (Coulomb and Stribeck friction, a
    torque term with a sign or Stribeck factor), since the fast path
    sub-steps each simulation where that rate reverses, or has no lane form
    (no lane form in :data:`bayespend.simulation._terms.TERM_TABLE`).

    Parameters
    ----------
    mus : array_like, shape (n_sims, n_params)
    forcing : Forcing, optional
    times : array_like, shape (n_times,)
    y0 : array_like, shape (2 n,) or (n_sims, 2 n), optional
    t0 : float, optional
    extensions : dict, Extensions, or a sequence of n_sims of them, optional
        Shared extension coefficients, or one set per simulation.  Simulations
        whose drive phase differs (``forcing_phase``, ``forcing_delay``) run
        as separate batches, since a batch shares the drive's breakpoints.
    max_step : float, optional
    allow_negative_damping : bool
        As for :func:`simulate`.

    Returns
    -------
    BatchSimulationResult

    Raises
    ------
    ValueError
        As :func:`simulate`: a row of ``mus`` no pendulum has is named
        (``mus[3]: c1 = -0.5: ...``).  (:class:`bayespend.LogPosterior`
        gives such a point -inf without simulating it.)
    """
    if times is None:
        raise ValueError("times is required")
    mus = np.array(mus, dtype=float)  # writable and contiguous, as _check_times says why
    if mus.ndim != 2:
        raise ValueError(f"mus must have shape (n_sims, n_params), got {mus.shape}")
    n = n_links_from_params(mus[0])
    check_physical(mus, allow_negative_damping=allow_negative_damping, label="mus")
    k = mus.shape[0]
    times, t0 = _check_times(times, t0)
    if isinstance(extensions, (list, tuple)):
        if len(extensions) != k:
            raise ValueError(f"extensions: {len(extensions)} given for {k} simulations")
        exts = [Extensions.from_dict(e, n) for e in extensions]
    else:
        exts = [Extensions.from_dict(extensions, n)] * k
    forcing = _check_forcing(forcing, exts[0])
    distinct = {id(e): e for e in exts}  # a batch often shares one record: each checked once
    shift_of, offset_of = {}, {}
    for key, e in distinct.items():
        _check_forcing(forcing, e)
        shift_of[key], offset_of[key] = _phase_shift(forcing, e), e.start_offset()
    shifts = np.array([shift_of[id(e)] for e in exts])
    if np.any(shifts != shifts[0]):
        return _batch_by_phase(mus, forcing, times, y0, t0, exts, max_step, shifts)
    state0 = np.ascontiguousarray(_check_state(y0, n, (k,)))
    state0[:, :2 * n] += np.array([offset_of[id(e)] for e in exts])
    max_step = _check_max_step(max_step)
    check_budget(forcing, times.size, n, t0, times[-1], n_sims=k, max_step=max_step)
    kind, fpar, tab_t, tab_u, breaks = _kernel_inputs(forcing, exts[0], n, t0, times[-1], max_step)
    terms, codes, slots, coefs, pars, acts = kernel_layout(exts)
    lags = np.array([e.forcing_lag for e in exts])
    mus = probed(mus)
    angles = np.empty((k, times.size, n))
    rates = np.empty((k, times.size, n))
    status = np.empty(k, dtype=np.int64)
    n_rhs = np.empty(k, dtype=np.int64)
    args = (mus, n, codes, slots, coefs, pars, acts, lags, kind, fpar, tab_t, tab_u, breaks, times, t0, state0,
            max_step, angles, rates, status, n_rhs)
    if k == 1:
        # One simulation gains nothing from the thread pool, and waking it
        # leaves OpenMP threads spinning against the caller's next NumPy call.
        status[0], n_rhs[0], _ = _scalar.integrate(
            mus[0], n, terms, codes, slots, coefs[0], pars, acts, lags[0], kind, fpar, tab_t, tab_u, breaks,
            times, t0, state0[0], max_step, angles[0], rates[0], *_scalar.scratch(n))
    elif (terms is None and {int(codes[r]) for r in slots[:, 0]} <= _terms.LANE_CODES
          and not _terms.has_switches(codes, slots, pars, n, state0[0])):
        _integrate_lanes(args, k, n, coefs.shape[1])
    else:
        _integrate_each(args, k, terms)
    return BatchSimulationResult(times, angles, rates, status, n_rhs, exts)


#: Seconds after which prepare_kernels takes the scalar kernel's first call
#: for a compilation (a load from numba's cache takes well under one).
COMPILING_AFTER = 2.0
#: What the long commands say when the kernels are still compiling after 10 s.
COMPILING_NOTICE = "compiling the simulator (once per installation: about half a minute on two cores) ..."
#: What a helper process runs to compile (or load) the lanes kernel.
_LANES_COMMAND = "from bayespend.simulation.simulate import _prepare_lanes; _prepare_lanes()"


def _prepare_scalar():
    simulate(PAPER_PARAMS, SquareWave(2.0, 0.4, 0.0), np.arange(3) * 0.01)


def _prepare_lanes():
    simulate_batch(np.tile(PAPER_PARAMS, (2, 1)), SquareWave(2.0, 0.4, 0.0), np.arange(3) * 0.01)


def prepare_kernels(*, notice=None, after=10.0) -> float:
    """Compile the fast path's kernels, or load them from numba's cache, before any real work.

    The first simulation after an installation compiles them (half a
    minute to a minute on two cores, silent), the first in each later
    process loads them (a fraction of a second).  A long command does this
    first, so that what it says about its stages is about the stages.
    When the first kernel is still compiling after :data:`COMPILING_AFTER`
    seconds, the second compiles meanwhile in a helper process, on another
    core, and this process then loads it from numba's cache: 33 -> 18 s
    here, on two cores.

    Parameters
    ----------
    notice : callable, optional
        Called once, with no argument, if this is still running after
        ``after`` seconds: it is compiling.
    after : float

    Returns
    -------
    float
        Seconds taken.
    """
    timer = threading.Timer(after, notice) if notice is not None else None
    helper = []

    def compile_lanes_beside():
        # A plain interpreter, not multiprocessing: a spawned child would
        # import the caller's main script again.
        try:
            helper.append(subprocess.Popen([sys.executable, "-c", _LANES_COMMAND],
                                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                           stderr=subprocess.DEVNULL))
        except OSError:  # no interpreter to start (an embedded one): the lanes compile here
            pass

    beside = threading.Timer(COMPILING_AFTER, compile_lanes_beside) \
        if (os.cpu_count() or 1) > 1 else None
    for t in (timer, beside):
        if t is not None:
            t.daemon = True
            t.start()
    start = time.perf_counter()
    try:
        _prepare_scalar()
        if beside is not None:
            beside.cancel()
            beside.join()  # started or not, settled
        for process in helper:
            process.wait()  # its failure costs nothing: the lanes then compile here
        _prepare_lanes()
    finally:
        for t in (timer, beside):
            if t is not None:
                t.cancel()
        if beside is not None:
            beside.join()  # no helper started after this
        for process in helper:
            if process.poll() is None:  # interrupted: no orphan compiling on
                process.kill()
                process.wait()
    return time.perf_counter() - start


# Threads for the batch kernels (they release the GIL): process id -> (size, pool).
_THREAD_POOL = {}
_BATCH_THREADS = threading.local()


def set_batch_threads(count):
    """Let this thread's :func:`simulate_batch` calls use at most ``count`` cores.

    The default is numba's thread count (the cores).  A worker that shares
    the cores with others (a Dask task of :mod:`bayespend.analysis.dask_tasks`) sets 1.
    """
    if int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    _BATCH_THREADS.count = int(count)


def _pool(count):
    """A pool of at least ``count`` threads, made in this process (a fork inherits no threads)."""
    size, pool = _THREAD_POOL.get(os.getpid(), (0, None))
    if size < count:
        pool = ThreadPoolExecutor(max_workers=count, thread_name_prefix="bayespend-batch")
        _THREAD_POOL.clear()
        _THREAD_POOL[os.getpid()] = (count, pool)
    return pool


def _split_over_cores(k, unit, run):
    """``run(lo, hi)`` over ``range(k)``, one contiguous range of whole units per core.

    The first range runs in the calling thread, the others in the pool.
    """
    chunks = -(-k // unit)
    workers = min(chunks, getattr(_BATCH_THREADS, "count", numba.config.NUMBA_NUM_THREADS))
    bounds = [min(k, unit * (chunks * i // workers)) for i in range(workers + 1)]
    others = [_pool(workers - 1).submit(run, lo, hi)
              for lo, hi in zip(bounds[1:-1], bounds[2:])] if workers > 1 else []
    run(bounds[0], bounds[1])
    for future in others:
        future.result()


def _integrate_lanes(args, k, n, n_terms):
    """:func:`bayespend.simulation._lanes.integrate_lanes` on ``args``, whole chunks of lanes to a core.

    ``args`` are the kernel's arguments after ``lo, hi`` and before its scratch.
    """
    def run(lo, hi):
        _lanes.integrate_lanes(lo, hi, *args, _lanes.lane_scratch(n, n_terms), np.empty(n))

    _split_over_cores(k, _lanes.LANES, run)


def _integrate_each(args, k, terms):
    """:func:`bayespend.simulation._scalar.integrate` on each simulation of ``args`` (those of the lanes).

    One compiled kernel serves one simulation and a batch: a parallel
    kernel around it would be a second compilation of the whole right-hand
    side (18 s on a fresh install, and again for every tuple of terms
    defined outside the package).
    """
    (mus, n, codes, slots, coefs, pars, acts, lags, kind, fpar, tab_t, tab_u, breaks, times, t0, state0,
     max_step, angles, rates, status, n_rhs) = args

    def run(lo, hi):
        mats, vecs = _scalar.scratch(n)
        for i in range(lo, hi):
            status[i], n_rhs[i], _ = _scalar.integrate(
                mus[i], n, terms, codes, slots, coefs[i], pars, acts, lags[i], kind, fpar, tab_t, tab_u,
                breaks, times, t0, state0[i], max_step, angles[i], rates[i], mats, vecs)

    _split_over_cores(k, 1, run)


def _batch_by_phase(mus, forcing, times, y0, t0, exts, max_step, shifts):
    """:func:`simulate_batch` of simulations with different drive phases, one batch per phase."""
    k, n = mus.shape[0], exts[0].n_links
    y0 = None if y0 is None else np.broadcast_to(np.asarray(y0, dtype=float), (k, 2 * n))
    angles = np.empty((k, times.size, n))
    rates = np.empty_like(angles)
    status = np.empty(k, dtype=np.int64)
    n_rhs = np.empty(k, dtype=np.int64)
    for shift in np.unique(shifts):
        rows = np.flatnonzero(shifts == shift)
        # mus were checked by the caller: negative damping among them was allowed.
        run = simulate_batch(mus[rows], forcing, times, y0=None if y0 is None else y0[rows],
                             t0=t0, extensions=[exts[i] for i in rows], max_step=max_step,
                             allow_negative_damping=True)
        angles[rows], rates[rows], status[rows], n_rhs[rows] = (run.angles, run.rates, run.status,
                                                                run.n_rhs)
    return BatchSimulationResult(times, angles, rates, status, n_rhs, exts)


def _piece_torque(forcing, n, t_start, t_end, phase_shift):
    """Joint torques on one smooth piece ``[t_start, t_end]`` of the forcing."""
    if isinstance(forcing, SquareWave):
        # Constant on the piece; reading it at an end would hit the jump.
        level = joint_torques_at(forcing, 0.5 * (t_start + t_end), n, phase_shift)
        return lambda t: level
    return lambda t: joint_torques_at(forcing, t, n, phase_shift)


def _simulate_scipy(mu, n, forcing, times, t0, state0, ext, rtol, atol):
    from scipy.integrate import solve_ivp
    from scipy.linalg import cho_solve

    lag = ext.forcing_lag
    # The drive torque the extension terms see: the periodic drive's applied
    # torque, else the torque in joint 1 (as in the kernels).
    drive_joint = forcing.joint - 1 if isinstance(forcing, PeriodicDrive) else 0
    mass, forces = equations_of_motion(mu)
    term_forces = ext.force_function()

    def rhs(t, y, torque):
        psi, omega, u = y[:n], y[n:2 * n], y[2 * n]
        tau = torque(t)
        du = 0.0
        if lag > 0:
            du = (tau[drive_joint] - u) / lag
            tau = np.zeros(n)
            tau[drive_joint] = u
        extra_torques, link_forces = term_forces(t, psi, omega, tau[drive_joint])
        force = forces(psi, omega, tau + extra_torques) + link_forces
        # Cholesky, as in the fast path: a mass matrix that is not positive
        # definite is a failure, not something to solve through.  (A NaN
        # state is caught after the piece, so its check is not repeated here.)
        accel = cho_solve((np.linalg.cholesky(mass(psi)), True), force, check_finite=False)
        return np.concatenate([omega, accel, [du]])

    shift = _phase_shift(forcing, ext)
    edges = np.concatenate([[t0], breakpoints_at(forcing, t0, times[-1], shift),
                            [times[-1]]])
    angles = np.full((times.size, n), np.nan)
    rates = np.full((times.size, n), np.nan)
    y = state0.copy()
    n_rhs = 0
    status, message = 0, "The integration finished."
    for a, b in zip(edges[:-1], edges[1:]):
        inside = (times >= a) & (times <= b)
        # Evaluate at the piece's end too: its state starts the next piece.
        t_eval = np.union1d(times[inside], [b])
        torque = _piece_torque(forcing, n, a, b, shift)
        try:
            sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=rtol, atol=atol,
                            t_eval=t_eval, args=(torque,))
        except np.linalg.LinAlgError:
            status = 1
            message = f"{_MESSAGES[status]} on [{a:.6g}, {b:.6g}] s."
            break
        n_rhs += sol.nfev
        if sol.status != 0 or not np.all(np.isfinite(sol.y)):
            status, message = -1, f"solve_ivp failed on [{a:.6g}, {b:.6g}] s: {sol.message}"
            break
        keep = np.isin(t_eval, times[inside])
        angles[inside] = sol.y[:n, keep].T
        rates[inside] = sol.y[n:2 * n, keep].T
        y = sol.y[:, -1]
    return SimulationResult(times, angles, rates, status, message, n_rhs, "scipy", ext)
