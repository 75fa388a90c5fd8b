"""Periodic or chaotic: Poincaré sections, Lyapunov exponents, bifurcation sweeps.

Once its transient has died out, a periodically driven pendulum responds
periodically, quasi-periodically or chaotically.  The tools here tell these
apart on the fast simulator (:func:`bayespend.simulate`):

- :func:`poincare_section` samples the state once per drive period
  (stroboscopically).  A period-k response repeats every k samples and shows
  k distinct points; a chaotic one shows a cloud.
- :func:`lyapunov_exponent` estimates the largest Lyapunov exponent by
  Benettin's two-trajectory method: negative on a stable periodic response,
  positive on a chaotic one.
- :func:`bifurcation_sweep` runs both over a range of drive frequencies.

The figures are in :mod:`bayespend.report.chaos_plots`:
:func:`~bayespend.report.chaos_plots.plot_bifurcation` draws the diagram of a sweep,
:func:`~bayespend.report.chaos_plots.plot_reference_response` a simulation over a
measurement in the style of the reference study's figures.

States are compared on the full state, angles (rad) and rates (rad/s) alike,
with angle differences wrapped to (-pi, pi]: a link that went once around is
back where it was.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.extensions import Extensions
from ..model.forcing import PeriodicDrive, SineWave, SquareWave
from ..model.parameters import n_links_from_params
from .simulate import simulate

__all__ = [
    "MAX_PERIOD",
    "POINT_TOL",
    "LyapunovResult",
    "PoincareSection",
    "SweepPoint",
    "bifurcation_sweep",
    "lyapunov_exponent",
    "poincare_section",
]

#: Two section points closer than this in every state coordinate (rad, rad/s)
#: are one point.  The fast simulator's error and what is left of the
#: transient after 200 s of the reference study (about 4e-5) are far below
#: it; the spread of a chaotic section (tenths of a radian) far above.
POINT_TOL = 1e-3

#: Longest period (in drive periods) called periodic.  The reference study
#: sees 40 to 80 drive periods; a period-8 response then repeats at least
#: five times, enough to tell repetition from a chance return, whereas
#: a long period is hard to tell from quasi-periodicity or chaos.
MAX_PERIOD = 8


def _wrap(angles):
    """Angles wrapped to (-pi, pi]."""
    return np.pi - np.mod(np.pi - angles, 2 * np.pi)


def _state_difference(a, b, n):
    """``a - b`` for states (angles then rates), the angle part wrapped."""
    d = np.asarray(a, dtype=float) - b
    d[..., :n] = _wrap(d[..., :n])
    return d


def _check_count(name, value, *, minimum=1):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _check_time(name, value):
    if isinstance(value, bool) or not np.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0 (s), got {value!r}")
    return float(value)


def _check_tol(tol):
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be positive, got {tol!r}")
    return float(tol)


def _drive_frequency(forcing, what):
    if not isinstance(forcing, PeriodicDrive):
        raise ValueError(f"{what} needs a periodic drive (SquareWave or SineWave) to sample "
                         f"once per period, got {type(forcing).__name__}")
    return forcing.freq


def _succeeded(result, what):
    if not result.success:
        raise RuntimeError(f"{what}: the simulation failed: {result.message}")
    return result


# --------------------------------------------------------------------------- Poincaré section

@dataclass
class PoincareSection:
    """The state sampled once per drive period.

    Attributes
    ----------
    times : ndarray, shape (n_points,)
        Sample times ``t_transient + k / freq`` (s).
    points : ndarray, shape (n_points, 2 n)
        Angles wrapped to (-pi, pi] (rad), then rates (rad/s).
    freq : float
        Drive frequency (Hz).
    """

    times: np.ndarray
    points: np.ndarray
    freq: float

    @property
    def n_links(self) -> int:
        return self.points.shape[1] // 2

    @property
    def angles(self) -> np.ndarray:
        """Wrapped angles (rad), shape (n_points, n)."""
        return self.points[:, :self.n_links]

    @property
    def rates(self) -> np.ndarray:
        """Rates (rad/s), shape (n_points, n)."""
        return self.points[:, self.n_links:]

    def n_distinct(self, *, tol: float = POINT_TOL) -> int:
        """Number of distinct points.

        In time order, each point joins the first distinct point within
        ``tol`` of it in every coordinate, or else is a new one (leader
        clustering).  A group then spans at most ``2 tol``, so a slow drift
        counts as many points instead of chaining into one.

        Parameters
        ----------
        tol : float
            Tolerance (rad and rad/s).

        Returns
        -------
        int
        """
        tol = _check_tol(tol)
        leaders = self.points[:1]
        for point in self.points[1:]:
            gap = np.max(np.abs(_state_difference(leaders, point, self.n_links)), axis=1)
            if not np.any(gap <= tol):
                leaders = np.vstack([leaders, point])
        return leaders.shape[0]

    def period(self, *, tol: float = POINT_TOL, max_period: int = MAX_PERIOD) -> int | None:
        """Smallest k such that the section repeats every k drive periods.

        Repeating means every point lies within ``tol`` (in every coordinate)
        of the first point of its class, ``points[i]`` of ``points[i % k]``;
        it then has at most k distinct points (:meth:`n_distinct`).  Only
        periods the section shows at least twice (``2 k <= n_points``) count.

        Parameters
        ----------
        tol : float
            Tolerance (rad and rad/s).
        max_period : int
            Longest period looked for (see :data:`MAX_PERIOD`).

        Returns
        -------
        int or None
            The period in drive periods, or None if the section does not
            repeat with a period up to ``max_period``.
        """
        tol, max_period = _check_tol(tol), _check_count("max_period", max_period)
        m, n = self.points.shape[0], self.n_links
        for k in range(1, min(max_period, m // 2) + 1):
            first = self.points[np.arange(m) % k]
            if np.max(np.abs(_state_difference(self.points, first, n))) <= tol:
                return k
        return None

    def is_periodic(self, *, tol: float = POINT_TOL, max_period: int = MAX_PERIOD) -> bool:
        """Whether the section repeats with a period of at most ``max_period`` drive periods.

        A period-k response has at most k distinct points (:meth:`n_distinct`).
        """
        return self.period(tol=tol, max_period=max_period) is not None


def poincare_section(mu, forcing, *, t_transient, n_periods, y0=None, extensions=None,
                     max_step=None) -> PoincareSection:
    """Sample a driven pendulum's state once per drive period, after a transient.

    One simulation from ``y0`` at ``t = 0``, output at
    ``t_transient + k / freq`` for ``k = 0 .. n_periods - 1``.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    forcing : SquareWave or SineWave
        The periodic drive; its frequency sets the sampling.
    t_transient : float
        Time of the first sample (s).
    n_periods : int
        Number of samples (drive periods), at least 1.
    y0 : array_like, shape (2 n,), optional
        Initial angles then rates at t = 0; rest by default.
    extensions : dict or Extensions, optional
    max_step : float, optional
        Largest step of the fast simulator (s).

    Returns
    -------
    PoincareSection
        ``points`` of shape (n_periods, 2 n).

    Raises
    ------
    ValueError
        If the forcing is not periodic or an option is out of range.
    RuntimeError
        If the simulation fails.
    """
    freq = _drive_frequency(forcing, "poincare_section")
    t_transient = _check_time("t_transient", t_transient)
    n_periods = _check_count("n_periods", n_periods)
    times = t_transient + np.arange(n_periods) / freq
    result = _succeeded(simulate(mu, forcing, times, y0=y0, t0=0.0, extensions=extensions,
                                 max_step=max_step), f"poincare_section at {freq:g} Hz")
    return PoincareSection(times, np.hstack([_wrap(result.angles), result.rates]), freq)


# --------------------------------------------------------------------------- Lyapunov exponent

@dataclass
class LyapunovResult:
    """Largest Lyapunov exponent by Benettin's method.

    Attributes
    ----------
    exponent : float
        The estimate (1/s): the last entry of ``running``.
    times : ndarray, shape (n_intervals,)
        Ends of the renormalisation intervals (s).
    running : ndarray, shape (n_intervals,)
        The estimate from the intervals up to each time (1/s), for a
        convergence plot.
    log_growth : ndarray, shape (n_intervals,)
        ``log(d / d0)`` over each interval.
    interval : float
        Length of a renormalisation interval (s).
    d0 : float
        Size of the perturbation after each renormalisation.
    """

    exponent: float
    times: np.ndarray
    running: np.ndarray
    log_growth: np.ndarray
    interval: float
    d0: float


def lyapunov_exponent(mu, forcing, *, t_transient, n_periods, d0=1e-8, y0=None,
                      extensions=None, max_step=None, renormalisations=1,
                      period=None) -> LyapunovResult:
    """Largest Lyapunov exponent by Benettin's two-trajectory method.

    The reference trajectory runs from ``y0`` at t = 0 to ``t_transient``.
    A second one starts ``d0`` away from it along ``(1, ..., 1) / sqrt(2 n)``
    (any direction with a component along the most unstable one gives the
    largest exponent; a fixed one needs no seed).  After every interval of
    ``period / renormalisations`` the separation ``d`` (Euclidean, on the
    full state, angle differences wrapped) is recorded and the second
    trajectory is put back at distance ``d0`` along it.  The exponent is the
    mean of ``log(d / d0)`` per second.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    forcing : Forcing or None
        A periodic drive, or any forcing (None: free swing) with ``period``.
    t_transient : float
        Time the estimate starts (s).
    n_periods : int
        Drive periods (or ``period`` lengths) the estimate runs over.
    d0 : float
        Size of the perturbation, in (0, 1e-3]: it must stay in the linear
        regime over one interval.
    y0 : array_like, shape (2 n,), optional
        Initial angles then rates at t = 0; rest by default.
    extensions : dict or Extensions, optional
        Not ``forcing_lag``: its lagged torque is a state that restarts of
        the simulator do not carry over.
    max_step : float, optional
        Largest step of the fast simulator (s).
    renormalisations : int
        Renormalisations per period.
    period : float, optional
        Length of a period (s) for a forcing that has none; a periodic
        drive uses its own (giving both is an error).

    Returns
    -------
    LyapunovResult
        ``running`` etc. of shape (n_periods * renormalisations,).

    Raises
    ------
    ValueError
        If an option is out of range.
    RuntimeError
        If a simulation fails.
    """
    n = n_links_from_params(mu)
    ext = Extensions.from_dict(extensions, n)
    if ext.forcing_lag:
        raise ValueError("lyapunov_exponent cannot use forcing_lag: restarting the simulator "
                         "at each renormalisation would reset its lagged torque")
    if isinstance(forcing, PeriodicDrive):
        if period is not None:
            raise ValueError(f"period is set by the drive ({1 / forcing.freq:g} s); "
                             f"do not give period={period!r} as well")
        period = 1.0 / forcing.freq
    elif period is None:
        raise ValueError(f"a forcing without a period ({type(forcing).__name__}) needs period=")
    elif not (np.isfinite(period) and period > 0):
        raise ValueError(f"period must be positive (s), got {period!r}")
    if not (np.isfinite(d0) and 0 < d0 <= 1e-3):
        raise ValueError(f"d0 must be in (0, 1e-3], got {d0!r}")
    t_transient = _check_time("t_transient", t_transient)
    n_intervals = _check_count("n_periods", n_periods) * _check_count("renormalisations",
                                                                       renormalisations)
    interval = float(period) / renormalisations

    def advance(state, t_start, t_end, what):
        # One trajectory per call: simulate_batch would run the two in
        # parallel, but waking its thread pool costs more than the short
        # integration (measured 7 ms against 0.26 ms per period).
        r = _succeeded(simulate(mu, forcing, [t_end], y0=state, t0=t_start, extensions=ext,
                                max_step=max_step), f"lyapunov_exponent ({what})")
        return np.concatenate([r.angles[0], r.rates[0]])

    reference = advance(y0, 0.0, t_transient, "transient")
    direction = np.full(2 * n, 1.0 / np.sqrt(2 * n))
    log_growth = np.empty(n_intervals)
    for k in range(n_intervals):
        t_start, t_end = t_transient + k * interval, t_transient + (k + 1) * interval
        perturbed = advance(reference + d0 * direction, t_start, t_end, "perturbed")
        reference = advance(reference, t_start, t_end, "reference")
        separation = _state_difference(perturbed, reference, n)
        d = float(np.linalg.norm(separation))
        if not d > 0:
            raise RuntimeError(f"lyapunov_exponent: the trajectories coincide at t = {t_end:g} s; "
                               f"d0 = {d0:g} is below the rounding of the state")
        log_growth[k] = np.log(d / d0)
        direction = separation / d
    times = t_transient + interval * np.arange(1, n_intervals + 1)
    running = np.cumsum(log_growth) / (times - t_transient)
    return LyapunovResult(float(running[-1]), times, running, log_growth, interval, float(d0))


# --------------------------------------------------------------------------- sweep

@dataclass
class SweepPoint:
    """Poincaré section and Lyapunov exponent at one drive frequency.

    Attributes
    ----------
    freq : float
        Drive frequency (Hz).
    lyapunov : float
        Largest Lyapunov exponent (1/s).
    poincare_points : int
        Distinct points of the section.
    periodic : bool
        Whether the section repeats with a period of at most ``max_period``.
    period : int or None
        That period in drive periods.
    section_angles : ndarray, shape (n_periods, n)
        The section's wrapped angles (rad), for the diagram.
    """

    freq: float
    lyapunov: float
    poincare_points: int
    periodic: bool
    period: int | None
    section_angles: np.ndarray

    def to_dict(self) -> dict:
        """``freq``, ``lyapunov`` (1/s), ``poincare_points``, ``periodic`` as JSON types."""
        return {"freq": self.freq, "lyapunov": self.lyapunov,
                "poincare_points": self.poincare_points, "periodic": self.periodic}


def bifurcation_sweep(mu, *, q, freqs, phase, t_transient, n_periods, y0=None,
                      extensions=None, max_step=None, drive="square", joint=1,
                      tol=POINT_TOL, max_period=MAX_PERIOD, progress=True) -> list[SweepPoint]:
    """Poincaré section and Lyapunov exponent over a range of drive frequencies.

    Each frequency is a new run from ``y0`` at t = 0, with the section and
    the exponent both taken over the ``n_periods`` drive periods after
    ``t_transient``.  The frequencies run one after the other: the batch
    simulator shares one forcing per batch, and within a frequency two
    trajectories are too few to pay for its thread pool.

    Parameters
    ----------
    mu : array_like, shape (n_params,)
    q : float
        Drive amplitude (N m).
    freqs : array_like, shape (n_freqs,)
        Drive frequencies (Hz), positive.
    phase : float
        Initial phase of the drive (rad).
    t_transient : float
        Start of the section and the estimate (s).
    n_periods : int
        Drive periods after the transient.
    y0 : array_like, shape (2 n,), optional
        Initial state at t = 0; rest by default.
    extensions : dict or Extensions, optional
        As in :func:`lyapunov_exponent` (no ``forcing_lag``).
    max_step : float, optional
    drive : {"square", "sine"}
    joint : int
        The driven joint (1-based).
    tol, max_period
        As in :meth:`PoincareSection.period`.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    list of SweepPoint
        One per frequency, in the order of ``freqs``.
    """
    from tqdm import tqdm

    kinds = {"square": SquareWave, "sine": SineWave}
    if drive not in kinds:
        raise ValueError(f"drive must be 'square' or 'sine', got {drive!r}")
    freqs = np.asarray(freqs, dtype=float)
    if freqs.ndim != 1 or freqs.size == 0:
        raise ValueError(f"freqs must be a non-empty 1-D array, got shape {freqs.shape}")
    if not np.all(np.isfinite(freqs) & (freqs > 0)):
        raise ValueError(f"freqs must be finite and positive, got {freqs!r}")
    tol, max_period = _check_tol(tol), _check_count("max_period", max_period)
    sweep = []
    for freq in tqdm(freqs, desc="sweep", unit="freq", disable=not progress):
        forcing = kinds[drive](q, float(freq), phase, joint=joint)
        section = poincare_section(mu, forcing, t_transient=t_transient, n_periods=n_periods,
                                   y0=y0, extensions=extensions, max_step=max_step)
        lyap = lyapunov_exponent(mu, forcing, t_transient=t_transient, n_periods=n_periods,
                                 y0=y0, extensions=extensions, max_step=max_step)
        period = section.period(tol=tol, max_period=max_period)
        sweep.append(SweepPoint(float(freq), lyap.exponent, section.n_distinct(tol=tol),
                                period is not None, period, section.angles))
    return sweep
