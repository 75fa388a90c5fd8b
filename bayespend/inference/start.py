"""A start for mu from the data alone: equation-error (inverse-dynamics) regression.

The equations of motion (docs/design.md §1.1) ::

    M(psi) psi'' + N(psi) psi'^2 + C psi' + p(psi) = f_e(t) + g_extra

are linear in ``mu = [B_i, N_ij (i < j), M_i, c_j]`` and in the coefficient
of every joint or link extension whose term is a coefficient times a known
function of the state (docs/design.md §4).  Averaged with a smooth window
``w`` around a time ``t_k``, each link's equation stays linear ::

    sum_p A[k, i, p] mu_p = (w * generalised drive force)_i (t_k)

and integration by parts moves every time derivative onto the window
(``w * psi'' = w'' * psi``): the regressors need the angles and smoothed
rates, never a differentiated-twice acceleration, and the terms linear in
the angles carry no smoothing bias at all.  :func:`start_from_data` solves
the stacked equations of one or more records by bounded least squares
(every entry non-negative), iteratively reweighted, and checks the result
with :func:`bayespend.model.parameters.check_realisable`.  (This is the
modulating-function form of equation-error regression; with pointwise
accelerations from the same smoother the inertias of the reference
experiment at 100 Hz and 0.1 deg noise came out 30-40 % low, the noise in
the accelerations biasing least squares towards zero.)

The smoother (:func:`smoothed_states`) is a Savitzky-Golay filter of degree
:data:`POLYORDER` whose window follows from the record itself (the sampling
step and the noise floor): the window that minimises Stein's unbiased risk
estimate of the smoothed signal, see :func:`smoothed_states`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import lsq_linear
from scipy.signal import oaconvolve, savgol_coeffs

from ..data.record import Record
from ..model.extensions import get_effect, parse_extension_parameter
from ..model.forcing import Forcing, forcing_from_record, joint_torques_at
from ..model.parameters import Realisability, check_realisable, joint_to_generalized, param_names
from ..data.noise_floor import noise_floor

__all__ = ["POLYORDER", "SmoothedStates", "StartEstimate", "StillRecordError", "bump_kernels",
           "smoothed_states", "start_from_data", "still_reason"]

#: Degree of the local polynomials of the smoother.  Degree 4 fits angles,
#: rates and accelerations with a bias of order h^6, h^4 and h^4 in the
#: half-width h; higher degrees need wider windows for the same noise.
POLYORDER = 4
#: Ratio of successive candidate windows of the automatic choice: the risk is
#: flat near its minimum (within 10 % over a factor 1.25 on the reference
#: experiment), so a finer grid gains nothing.
WINDOW_GROWTH = 1.25
#: A record moves when some angle spans more than this many noise sds.
MOVES_BY = 10.0
#: Averaged equations per averaging window: neighbouring windows overlap
#: and share their errors, so denser rows add time, not information.
ROWS_PER_WINDOW = 8
#: Largest noise-to-signal ratio of the averaged acceleration columns of the
#: regression (see ``_averaging_half_width``).  On the reference experiment
#: at 0.1 deg noise, 100 Hz and 1 kHz, ratios of 0.02, 0.007 and 0.003 left
#: the inertias 3, 1 and 0.3 % low.
AVERAGING_NOISE_RATIO = 0.003
#: Rows needed per unknown of the regression.
ROWS_PER_UNKNOWN = 10
#: Reweighting passes after the first, unweighted solve.
REWEIGHT_PASSES = 2
#: Largest equation-error residual (rms over the rms of the inertial and
#: centripetal forces, :attr:`StartEstimate.equation_residual`) of a start
#: that is used: beyond it the regression leaves more unexplained than the
#: inertia itself.  Right models measured 0.002-0.08 (synthetic rigs, the
#: real free swings); a square drive claimed for a record driven otherwise,
#: 6-12.
MAX_EQUATION_RESIDUAL = 0.5
#: Relative tolerance on the sampling intervals for a record to count as uniform
#: (as in :mod:`bayespend.data.record`).
UNIFORM_RTOL = 1e-6


class StillRecordError(ValueError):
    """A record whose angles do not move beyond their noise: there is nothing to identify.

    Attributes
    ----------
    index : int or None
        Which of the records given it is (0-based), when known.
    """

    def __init__(self, message, *, index=None):
        super().__init__(message)
        self.index = index


def still_reason(angles, times) -> str | None:
    """Why a record shows no motion to learn anything from; None when it moves.

    A record moves when some angle spans more than :data:`MOVES_BY` times its
    noise floor (:func:`bayespend.data.noise_floor.noise_floor`).  White noise alone
    spans about 6 sds over 300 samples and 9 over 10^5, so a record of
    noise (or of constants) is told apart from a swing before any fit.

    Parameters
    ----------
    angles : ndarray, shape (n_samples, n_links)
        Angles (rad).
    times : ndarray, shape (n_samples,)

    Returns
    -------
    str or None
        One sentence naming the widest channel, its span and its noise sd.
    """
    span = np.ptp(angles, axis=0)
    if np.all(span == 0):
        return ("every angle is constant over the record: there is no motion to fit (and no "
                "noise to estimate)")
    sigma = noise_floor(angles, times)
    if np.any(span > MOVES_BY * sigma):
        return None
    k = int(np.argmax(span / sigma))
    return (f"the record does not move: no angle spans more than {MOVES_BY:g} times its noise "
            f"sd (the widest, psi{k + 1}, spans {np.degrees(span[k]):.3g} deg, "
            f"{span[k] / sigma[k]:.2g} times its noise sd of {np.degrees(sigma[k]):.3g} deg)")


# -- the smoother ---------------------------------------------------------------------------------

def _window_weights(m, deriv, dt):
    """Savitzky-Golay weights of a window of ``m`` samples, for every position in it.

    Returns
    -------
    ndarray, shape (m, m)
        Row ``k`` gives the ``deriv``-th time derivative at sample ``k`` of
        the window of the degree-:data:`POLYORDER` least-squares polynomial
        through its ``m`` samples.  The middle row is the interior filter,
        the others serve the first and last half-window of a record.
    """
    half = m // 2
    u = (np.arange(m) - half) / half  # in [-1, 1]: a well-conditioned Vandermonde matrix
    powers = np.arange(POLYORDER + 1)
    fit = np.linalg.pinv(u[:, None] ** powers)  # (p + 1, m): samples -> coefficients
    factor = np.array([np.prod(np.arange(q - deriv + 1, q + 1)) if q >= deriv else 0.0
                       for q in powers])
    derivative = factor * u[:, None] ** np.maximum(powers - deriv, 0)
    return derivative @ fit / (half * dt) ** deriv


def _savgol(y, m, deriv, dt):
    """Savitzky-Golay filter of ``y`` (shape (n, L)) and its noise gain per sample, shape (n,).

    The interior by FFT convolution (its cost does not grow with the
    window), the first and last half-windows from the polynomial fitted to
    the first and last window (SciPy's ``mode="interp"``).
    """
    half = m // 2
    weights = _window_weights(m, deriv, dt)
    kernel = savgol_coeffs(m, POLYORDER, deriv=deriv, delta=dt)
    out = np.empty_like(y)
    out[half:y.shape[0] - half] = oaconvolve(y, kernel[:, None], mode="valid", axes=0)
    out[:half] = weights[:half] @ y[:m]
    out[y.shape[0] - half:] = weights[half + 1:] @ y[-m:]
    gain = np.full(y.shape[0], np.linalg.norm(kernel))
    norms = np.linalg.norm(weights, axis=1)
    gain[:half], gain[y.shape[0] - half:] = norms[:half], norms[half + 1:]
    return out, gain


def _odd(m):
    return int(m) | 1


def _choose_window(y, sigma, dt):
    """Window (samples, odd) minimising the summed relative SURE of the smoothed ``y``.

    For a linear smoother ``S`` and white noise of known sd sigma,
    ``mean((y - S y)^2) - sigma^2 + 2 sigma^2 S_kk`` is an unbiased estimate
    of the mean squared error of ``S y`` (Stein), ``S_kk`` the middle weight.
    Each channel's estimate is divided by its ``sigma^2`` and the sum taken,
    so every channel counts alike.  Candidates grow by :data:`WINDOW_GROWTH`
    from the smallest window of the degree, up to a third of the record; the
    search stops two candidates after the risk has started to rise.

    Raises
    ------
    ValueError
        No window has a finite risk: the record holds values far beyond any
        motion (a spike of 1e300 overflows every sum of squares).
    """
    n = y.shape[0]
    scale = np.where(sigma > 0, sigma, 1.0) ** 2
    best, best_risk, rising = None, np.inf, 0
    m = _odd(POLYORDER + 3)
    while m <= n // 3 and rising < 2:
        half = m // 2
        kernel = savgol_coeffs(m, POLYORDER)
        smooth = oaconvolve(y, kernel[:, None], mode="valid", axes=0)
        residual = np.mean((y[half:n - half] - smooth) ** 2, axis=0)
        risk = residual - sigma**2 + 2 * sigma**2 * kernel[half]
        total = float(np.sum(risk / scale))
        if total < best_risk:
            best, best_risk, rising = m, total, 0
        else:
            rising += 1
        m = max(m + 2, _odd(round(m * WINDOW_GROWTH)))
    if best is None:
        raise ValueError(f"no smoothing window has a finite error: the record holds values far "
                         f"beyond any motion (the largest |value| is {np.max(np.abs(y)):.3g})")
    return best


def _bias_exponent(deriv):
    # Leading bias of the degree-4 fit in the half-width h: h^6 for the value
    # (degree 4 fits are exact to degree 5 at the middle), h^4 for the first
    # and second derivatives.
    return {0: 6, 1: 4, 2: 4}[deriv]


def _smoothed_with_error(y, sigma, m, deriv, dt):
    """Filtered ``y`` and the sd of its error, both shape (n, L).

    The error combines the noise (sigma times the filter's noise gain, the
    exact sd for white noise) and the bias, estimated from the same filter
    at twice the window: with a bias ``b(h) ~ h^k`` the two differ by
    ``(2^k - 1) b(h)``.  The exponent ``k`` is measured from a third window
    (four times), ``k = log2(rms(d2) / rms(d1))`` over the record, kept
    within [1, the asymptotic exponent]: a window near the signal's own time
    scales is out of the asymptotic regime, where the bias grows slower than
    ``h^k`` and the ratio with the asymptotic ``k`` would understate it.
    Per sample, the bias term is the larger of the record's rms bias and the
    local one.
    """
    n = y.shape[0]
    value, gain = _savgol(y, m, deriv, dt)
    wider = [m]
    for _ in range(2):
        wider.append(min(_odd(2 * wider[-1] - 1), _odd(n - 2 if n % 2 else n - 1)))
    noise = sigma * gain[:, None]
    if wider[1] == m:  # a record too short to compare windows: the noise term alone
        return value, noise
    double, _ = _savgol(y, wider[1], deriv, dt)
    d1 = value - double
    k = _bias_exponent(deriv)
    if wider[2] > wider[1]:
        quadruple, _ = _savgol(y, wider[2], deriv, dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.sqrt(np.mean((double - quadruple) ** 2, axis=0) / np.mean(d1**2, axis=0))
        k = np.clip(np.nan_to_num(np.log2(ratio), nan=k), 1.0, k)
    bias = np.abs(d1) / (2.0**k - 1.0)
    bias_rms = np.sqrt(np.mean(bias**2, axis=0))
    return value, np.sqrt(noise**2 + np.maximum(bias, bias_rms) ** 2)


@dataclass(frozen=True)
class SmoothedStates:
    """Angles, rates and accelerations read off a record, with their errors.

    Attributes
    ----------
    times : ndarray, shape (n_samples,)
        The record's sample times (s).
    angles, rates, accelerations : ndarray, shape (n_samples, n_links)
        Smoothed states (rad, rad/s, rad/s^2).
    angles_error, rates_error, accelerations_error : ndarray, shape (n_samples, n_links)
        Estimated sd of the error of each (noise and smoothing bias).
    noise_sd : ndarray, shape (n_links,)
        Noise floor of the smoothed channels: of the angles, or of the rates
        when the record has ``omega`` columns (rad or rad/s).
    window : float
        Length of the smoothing window of the rates and accelerations (s).
    angles_window : float
        Length of the window of the angles (s); the same unless the rates
        were measured.
    valid : ndarray of bool, shape (n_samples,)
        Samples at least half a window from either end, where the smoother
        is centred (nearer the ends it extrapolates a polynomial: more noise
        and bias, though the errors above account for both).
    rates_measured : bool
        The rates came from the record's ``omega`` columns.
    """

    times: np.ndarray
    angles: np.ndarray
    rates: np.ndarray
    accelerations: np.ndarray
    angles_error: np.ndarray
    rates_error: np.ndarray
    accelerations_error: np.ndarray
    noise_sd: np.ndarray
    window: float
    angles_window: float
    valid: np.ndarray
    rates_measured: bool


def _uniform_grid(times):
    steps = np.diff(times)
    if np.all(np.abs(steps - steps[0]) <= UNIFORM_RTOL * steps[0]):
        return times, False
    dt = float(np.median(steps))
    return times[0] + dt * np.arange(int(np.floor((times[-1] - times[0]) / dt)) + 1), True


def _smooth_on_grid(record, smoothing):
    """The smoothing of :func:`smoothed_states` on a uniform grid.

    Returns
    -------
    grid : ndarray, shape (n_grid,)
    states : dict
        ``angles, rates, accelerations`` and their ``*_error``, shape (n_grid, n_links).
    info : dict
        ``noise_sd``, ``m`` (window of the differentiated signal, samples),
        ``m_angles``, ``dt``, ``rates_measured``.
    """
    if not isinstance(record, Record):
        raise TypeError(f"record must be a bayespend Record, got {type(record).__name__}")
    n_min = 4 * _odd(POLYORDER + 3)
    if record.times.size < n_min:
        raise ValueError(f"too few samples to smooth: {record.times.size}; need at least {n_min}")
    grid, resampled = _uniform_grid(record.times)
    dt = float(grid[1] - grid[0])

    def on_grid(values):
        return CubicSpline(record.times, values, axis=0)(grid) if resampled else np.asarray(values)

    angles = on_grid(record.angles)
    still = still_reason(angles, grid)
    if still is not None:
        raise StillRecordError(still)
    sigma_angles = noise_floor(angles, grid)
    measured = record.rates is not None
    signal = on_grid(record.rates) if measured else angles
    sigma = noise_floor(signal, grid) if measured else sigma_angles

    def window_of(y, s):
        if smoothing is None:
            return _choose_window(y, s, dt)
        m = _odd(round(smoothing / dt))
        if not POLYORDER + 2 <= m <= grid.size // 3:
            raise ValueError(f"smoothing = {smoothing!r} s is {m} samples; it must span "
                             f"{POLYORDER + 2} to {grid.size // 3} samples of this record")
        return m

    m = window_of(signal, sigma)
    m_angles = window_of(angles, sigma_angles) if measured else m
    states = {}
    states["angles"], states["angles_error"] = _smoothed_with_error(angles, sigma_angles,
                                                                    m_angles, 0, dt)
    if measured:
        derivs = (("rates", 0), ("accelerations", 1))
    else:
        derivs = (("rates", 1), ("accelerations", 2))
    for name, deriv in derivs:
        states[name], states[name + "_error"] = _smoothed_with_error(signal, sigma, m, deriv, dt)
    info = {"noise_sd": sigma, "m": m, "m_angles": m_angles, "dt": dt, "rates_measured": measured,
            "raw_angles": angles, "noise_sd_angles": sigma_angles}
    return grid, states, info


def smoothed_states(record, *, smoothing=None) -> SmoothedStates:
    """Angles, rates and accelerations of a record, smoothed, with error estimates.

    Rule: a Savitzky-Golay filter of degree :data:`POLYORDER` (local
    least-squares polynomials on a sliding window) on a uniform grid.  Its
    window is the one that minimises Stein's unbiased risk estimate (SURE)
    of the smoothed signal, ``mean((y - S y)^2) - sigma^2 + 2 sigma^2 S_kk``,
    with sigma the noise floor of the record
    (:func:`bayespend.data.noise_floor.noise_floor`, from its fourth differences),
    summed over the channels in units of their sigma^2: the window follows
    from the sampling step and the noise, and narrows as either falls.  One
    window serves every channel and derivative.  The minimum of the angle
    risk is also near that of the accelerations, the hardest quantity for
    the regression (on the reference experiment at 100 Hz and 1 kHz, 0.1 deg
    noise, within one candidate step); a record sampled faster at the same
    noise per sample has a lower noise density, so a narrower window and
    smaller errors, not different rates.

    Without ``omega`` columns the angles are smoothed and differentiated
    once and twice.  With them, the rates are smoothed and differentiated
    for the accelerations (their own noise floor and window), and the angles
    are smoothed with a window of their own.  A non-uniform record is first
    interpolated (cubic spline) onto a uniform grid at its median step, and
    the results are interpolated back to its times.

    Parameters
    ----------
    record : Record
    smoothing : float, optional
        Window length (s) instead of the automatic choice.

    Returns
    -------
    SmoothedStates

    Raises
    ------
    StillRecordError
        A record that does not move (:func:`still_reason`).
    ValueError
        Too few samples (fewer than four of the smallest windows), or a
        ``smoothing`` window out of range.
    """
    grid, states, info = _smooth_on_grid(record, smoothing)
    times = record.times
    if grid is not times:
        states = {name: (CubicSpline(grid, value, axis=0) if name in
                         ("angles", "rates", "accelerations")
                         else _linear(grid, value))(times)
                  for name, value in states.items()}
    half_angles = info["m_angles"] // 2 * info["dt"]
    half = max(info["m"] // 2 * info["dt"], half_angles)
    valid = (times >= times[0] + half) & (times <= times[-1] - half)
    return SmoothedStates(times=times, noise_sd=info["noise_sd"],
                          window=info["m"] * info["dt"],
                          angles_window=info["m_angles"] * info["dt"],
                          valid=valid, rates_measured=info["rates_measured"], **states)


def _linear(grid, values):
    return lambda t: np.stack([np.interp(t, grid, column) for column in values.T], axis=-1)


# -- the regression -------------------------------------------------------------------------------

@dataclass(frozen=True)
class StartEstimate:
    """A start for mu from the data alone.

    Attributes
    ----------
    mu : ndarray, shape (n_params,)
    names : list of str
        Names of the entries of ``mu`` (:func:`bayespend.param_names`).
    extension_values : dict
        Extension parameter name (``"coulomb_friction[2]"``) -> coefficient.
    scale_convention : str or None
        How the scale of a free swing was fixed (``"B1 = 1 (free swing)"``);
        None when a drive or torque column fixes it.
    fixed : dict
        Name -> value of what the convention fixed (hold it fixed in a fit);
        empty when driven.
    equation_residual : dict
        ``"total"`` and ``"link1".."linkN"``: rms of the error of the
        averaged equations over the rms of their inertial and centripetal
        force (the ``B`` and ``N`` terms) in the same rows (all links, or
        link i), unweighted.
    realisable : Realisability
        :func:`bayespend.model.parameters.check_realisable` of ``mu``.
    rates_error : ndarray, shape (n_links,)
        Estimated sd of the smoothed rates (rad/s), the rms over the window
        centres used, pooled over the records.
    window : list of float
        Smoothing window of each record (s).
    n_rows : int
        Equations used (samples times links).
    """

    mu: np.ndarray
    names: list
    extension_values: dict
    scale_convention: str | None
    fixed: dict
    equation_residual: dict
    realisable: Realisability
    rates_error: np.ndarray
    window: list = field(default_factory=list)
    n_rows: int = 0

    def to_dict(self) -> dict:
        """JSON-serialisable summary."""
        return {
            "mu": dict(zip(self.names, map(float, self.mu))),
            "extension_values": {k: float(v) for k, v in self.extension_values.items()},
            "scale_convention": self.scale_convention,
            "fixed": {k: float(v) for k, v in self.fixed.items()},
            "equation_residual": {k: float(v) for k, v in self.equation_residual.items()},
            "realisable": bool(self.realisable.realisable),
            "realisable_message": self.realisable.message,
            "rates_error": [float(v) for v in self.rates_error],
            "window_s": [float(v) for v in self.window],
            "n_rows": int(self.n_rows),
        }


def _pairs(records, forcings):
    """(record, forcing) pairs from the accepted argument forms."""
    if isinstance(records, Record) or hasattr(records, "record"):
        records = [records]
    records = list(records)
    if not records:
        raise ValueError("no records given")
    if forcings is None or isinstance(forcings, Forcing):
        forcings = [forcings] * len(records)
    forcings = list(forcings)
    if len(forcings) != len(records):
        raise ValueError(f"{len(records)} record(s) but {len(forcings)} forcing(s)")
    pairs = []
    for k, (item, forcing) in enumerate(zip(records, forcings)):
        if hasattr(item, "record") and hasattr(item, "forcing"):  # an Experiment
            item, forcing = item.record, forcing if forcing is not None else item.forcing
        if not isinstance(item, Record):
            raise TypeError(f"records[{k}] must be a Record or an Experiment, "
                            f"got {type(item).__name__}")
        if forcing is None:
            forcing = forcing_from_record(item)
            if forcing is None:
                raise ValueError(f"records[{k}] does not say what drove it: give its forcing "
                                 "(NoForcing() for a free swing)")
        if not isinstance(forcing, Forcing):
            raise TypeError(f"forcings[{k}] must be a bayespend Forcing, "
                            f"got {type(forcing).__name__}")
        pairs.append((item, forcing))
    n_links = {record.n_links for record, _ in pairs}
    if len(n_links) > 1:
        raise ValueError(f"the records have different numbers of links: {sorted(n_links)}")
    return pairs


def _extension_columns(extensions, n):
    """(name, effect, 0-based index) of every extension parameter asked for."""
    out = []
    for name in extensions:
        effect_name, index = parse_extension_parameter(name, n)
        effect = get_effect(effect_name)
        if effect.placed_on not in ("joint", "link"):
            raise ValueError(f"{name}: only joint and link extensions enter the equations "
                             f"linearly; {effect_name} acts on the {effect.placed_on}")
        out.append((name, effect, index))
    return out


def bump_kernels(half, dt):
    """A smooth window and its first two derivatives, sampled: shapes (2 half + 1,) each.

    ``w(s) = (1 - (s / H)^2)^4`` on ``|s| < H = half * dt``, scaled so that
    its samples sum to 1 / dt (unit integral).  It vanishes at the ends with
    its first three derivatives, so integrating by parts leaves no boundary
    terms: ``sum_k w(t - t_k) x''(t_k) dt = sum_k w''(t - t_k) x(t_k) dt``.

    The derivatives are the central differences of the sampled ``w`` (its
    support stays ``|s| <= H``): summation by parts then holds exactly on
    the samples, with ``x''`` and ``x'`` read as the central differences of
    ``x`` -- an error of order ``dt^2`` times the fourth or third derivative
    of the signal, whatever the window.  The derivatives of ``w`` in closed
    form, sampled, satisfy it only up to quadrature error, which on a window
    of a few samples is no approximation at all: at 9 samples the sampled
    ``w''`` sums to 65 times ``w''``'s scale instead of zero, a column
    proportional to the angle itself that the regression took for gravity
    (the real single pendulum at 1 kHz came out with M1 / B1 70 times too
    large).
    """
    s = np.arange(-half, half + 1) * dt
    w = np.pad((1 - (s / (half * dt)) ** 2) ** 4, 1)  # one zero beyond each end
    w1 = (w[2:] - w[:-2]) / (2 * dt)
    w2 = (w[2:] - 2 * w[1:-1] + w[:-2]) / dt**2
    w = w[1:-1]
    norm = np.sum(w) * dt
    # Times dt: the kernels then act as integrals on the samples.
    return w / norm * dt, w1 / norm * dt, w2 / norm * dt


def _filtered_regressors(psi_raw, psi, omega, t, drive, tau, ext_columns, kernels, centers):
    """The equations of motion averaged with a smooth window around each centre.

    The identity ``w * x'' = w'' * x`` (and ``w * x' = w' * x``) moves every
    time derivative onto the window, so no acceleration is needed:

    - ``B_i``: ``w'' * psi_i`` on the raw angles (exact: no smoothing bias);
    - ``N_ij``, row i: ``w' * (cos(d) psi_j') + w * (sin(d) psi_i' psi_j')``,
      row j: ``w' * (cos(d) psi_i') - w * (sin(d) psi_i' psi_j')``,
      ``d = psi_i - psi_j``; this is ``N_ij`` times the window average of
      ``cos(d) psi_j'' + sin(d) psi_j'^2`` (and of row j's terms), rewritten
      with ``d/dt (cos(d) psi_j') = cos(d) psi_j'' - sin(d) (psi_i' - psi_j') psi_j'``;
    - ``M_i``: ``w * sin(psi_i)``; ``c_j``: ``w' *`` the relative angle of joint j;
    - extensions: ``w *`` their terms; the right-hand side ``w *`` the drive.

    Parameters
    ----------
    psi_raw, psi, omega : ndarray, shape (n_grid, n)
        Measured and smoothed angles, smoothed rates, on a uniform grid.
    t, drive : ndarray, shape (n_grid,)
        Times; the drive torque in the drive joint (what extension terms see).
    tau : ndarray, shape (n_grid, n)
        Joint torques of the drive.
    kernels : tuple of 3 ndarray, shape (2 half + 1,)
        :func:`bump_kernels`.
    centers : ndarray of int, shape (K,)
        Grid indices of the window centres, at least ``half`` from the ends.

    Returns
    -------
    A : ndarray, shape (K, n, n_params + n_ext)
        ``A[k, i, p]``: coefficient of unknown p in the averaged equation of link i.
    b : ndarray, shape (K, n)
        The averaged generalised drive force.
    inertial : ndarray, shape (K, n, n + n_pairs)
        The ``B`` and ``N`` columns: ``inertial @ [B, N]`` is the averaged
        inertial and centripetal force, the scale of the equation error.
    """
    n = psi.shape[1]
    half = kernels[0].size // 2
    starts = centers - half

    def average(series, order):
        # Window sums at the centres only: cheaper than filtering the whole grid.
        windows = np.lib.stride_tricks.sliding_window_view(series, 2 * half + 1, axis=0)[starts]
        return windows @ kernels[order][::-1]  # a convolution: kernel reversed

    K = centers.size
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    n_mu = 3 * n + len(pairs)
    A = np.zeros((K, n, n_mu + len(ext_columns)))
    A[:, np.arange(n), np.arange(n)] = average(psi_raw, 2)
    A[:, np.arange(n), n + len(pairs) + np.arange(n)] = average(np.sin(psi), 0)
    for p, (i, j) in enumerate(pairs):
        d = psi[:, i] - psi[:, j]
        momentum = average(np.cos(d)[:, None] * omega[:, [j, i]], 1)
        centripetal = average(np.sin(d) * omega[:, i] * omega[:, j], 0)
        A[:, i, n + p] = momentum[:, 0] + centripetal
        A[:, j, n + p] = momentum[:, 1] - centripetal
    relative = average(np.diff(psi_raw, axis=1, prepend=0.0), 1)
    for j in range(n):
        # c_j: the joint torque -c_j w_j moved to the left-hand side.
        unit = np.zeros((K, n))
        unit[:, j] = relative[:, j]
        A[:, :, 2 * n + len(pairs) + j] = joint_to_generalized(unit)
    for q, (_, effect, index) in enumerate(ext_columns):
        coef = np.zeros(n)
        coef[index] = 1.0
        term = np.broadcast_to(np.asarray(effect.numpy_term(t, psi, omega, coef, effect.settings,
                                                            drive[:, None]), dtype=float),
                               psi.shape)
        force = joint_to_generalized(term) if effect.placed_on == "joint" else term
        A[:, :, n_mu + q] = -average(force, 0)
    b = joint_to_generalized(average(tau, 0))
    return A, b, A[:, :, :n + len(pairs)]


def _averaging_half_width(angles, sigma, start, dt):
    """Half-width (samples) of the averaging window of the regression.

    The ``B_i`` columns ``w'' * psi_i`` carry the most noise, ``sigma_i
    ||w''||``, which falls like ``H^-2.5`` as the window widens while their
    signal falls only once the window spans the swings.  Noise in a
    regressor biases least squares towards zero by about its squared ratio
    to the signal, amplified by the near-collinearity of ``B psi''`` and
    ``M sin(psi)`` (a pendulum swings near ``psi'' = -(M / B) psi``): the
    window is the narrowest, growing by :data:`WINDOW_GROWTH` from the
    smoother's, whose noise-to-signal ratio is at most
    :data:`AVERAGING_NOISE_RATIO` in every channel, else the one with the
    smallest ratio (at most an eighth of the record).
    """
    n = angles.shape[0]
    best, best_ratio = None, np.inf
    half = max(POLYORDER, start)
    while 2 * half + 1 <= n // 8:
        w2 = bump_kernels(half, dt)[2]
        averaged = oaconvolve(angles, w2[:, None], mode="valid", axes=0)
        signal = np.sqrt(np.mean(averaged**2, axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = float(np.nanmax(np.where(signal > 0, sigma * np.linalg.norm(w2) / signal, 0.0)))
        if ratio <= AVERAGING_NOISE_RATIO:
            return half
        if ratio < best_ratio:
            best, best_ratio = half, ratio
        half = max(half + 1, round(half * WINDOW_GROWTH))
    if best is None:
        raise ValueError(f"too few samples: {n} samples hold no averaging window of the "
                         f"regression ({2 * max(POLYORDER, start) + 1} samples, an eighth "
                         "of the record at most)")
    return best


def _record_rows(record, forcing, ext_columns, smoothing):
    """Averaged equations of one record: regressors, right-hand side, scales, rate errors."""
    n = record.n_links
    grid, states, info = _smooth_on_grid(record, smoothing)
    dt = info["dt"]
    half = _averaging_half_width(info["raw_angles"], info["noise_sd_angles"], info["m"] // 2, dt)
    # Centres away from the ends by the window and by the half-window where
    # the smoothed rates come from an extrapolated polynomial.
    margin = half + max(info["m"], info["m_angles"]) // 2
    centers = np.arange(margin, grid.size - margin, max(1, (2 * half + 1) // ROWS_PER_WINDOW))
    if centers.size == 0:
        raise ValueError(f"too few samples: {record.times.size} samples hold no full window "
                         f"of {2 * margin + 1} samples")
    tau = joint_torques_at(forcing, grid, n)
    drive_joint = getattr(forcing, "joint", 1) - 1
    A, b, inertial = _filtered_regressors(info["raw_angles"], states["angles"], states["rates"],
                                          grid, tau[:, drive_joint], tau, ext_columns,
                                          bump_kernels(half, dt), centers)
    return {"A": A, "b": b, "inertial": inertial, "driven": bool(np.any(tau != 0)),
            "rates_error": states["rates_error"][centers], "window": info["m"] * dt}


def start_from_data(records, forcings=None, *, extensions=(), smoothing=None,
                    require_realisable=True) -> StartEstimate:
    """A start for mu (and extension coefficients) from records alone.

    Equation-error regression: the states of every record are read off it
    (:func:`smoothed_states`), each sample and link gives one equation linear
    in the unknowns, and the stacked equations are solved by bounded least
    squares (:func:`scipy.optimize.lsq_linear`, every entry of mu >= 0; the
    extension coefficients >= 0 where their effect is ``non_negative``).

    Rows: the equations averaged with a smooth window around centres
    spaced :data:`ROWS_PER_WINDOW` per window, away from the ends of each
    record (see the module docstring; the window is chosen by
    ``_averaging_half_width`` from the noise floor and the sampling step).
    Weights: a first solve with equal weights, then :data:`REWEIGHT_PASSES`
    solves with each (record, link) block of equations weighted by the
    inverse rms of its residual, so that a noisier or badly modelled link or
    record does not dominate.

    Scale: a drive (a forcing with non-zero torque, or a record's torque
    columns) fixes the scale of mu.  When every record is a free swing the
    equations are homogeneous: mu is known up to a common factor, and it is
    scaled so that ``B1 = 1`` exactly (reported in ``scale_convention`` and
    ``fixed``; a fit should hold it fixed).

    Parameters
    ----------
    records : Record, Experiment, or sequence of them
        Records of one rig; they share mu.
    forcings : Forcing or sequence of Forcing, optional
        The drive of each record (one for all, or one per record).  By
        default an Experiment's own forcing, else the record's torque columns
        or its metadata (:func:`bayespend.forcing_from_record`).
    extensions : sequence of str
        Extension parameters to estimate as well, e.g.
        ``["coulomb_friction[2]"]``; joint and link effects only (the others
        do not enter the equations linearly).
    smoothing : float, optional
        Smoothing window (s) instead of the automatic choice of
        :func:`smoothed_states`.
    require_realisable : bool
        Raise when the solution is not physically realisable, or explains
        the motion no better than an equation-error residual of
        :data:`MAX_EQUATION_RESIDUAL` (a wrong forcing, mostly); otherwise
        return it with the failed check in ``realisable``.

    Returns
    -------
    StartEstimate

    Raises
    ------
    StillRecordError
        A record that does not move (its ``index`` says which).
    ValueError
        Too few samples or equations, an extension
        that is not linear in its coefficient, or (with
        ``require_realisable``) a solution that is not realisable, naming the
        failed check, or that leaves the equations unexplained.
    """
    pairs = _pairs(records, forcings)
    n = pairs[0][0].n_links
    names = param_names(n)
    ext_columns = _extension_columns(extensions, n)
    blocks = []
    for k, (record, forcing) in enumerate(pairs):
        try:
            blocks.append(_record_rows(record, forcing, ext_columns, smoothing))
        except StillRecordError as exc:
            raise StillRecordError(str(exc), index=k) from None
    n_unknowns = len(names) + len(ext_columns)
    n_rows = sum(block["b"].size for block in blocks)
    if n_rows < ROWS_PER_UNKNOWN * n_unknowns:
        raise ValueError(f"too few samples: {n_rows} equations after dropping the ends, need "
                         f"{ROWS_PER_UNKNOWN * n_unknowns} for {n_unknowns} unknowns")
    driven = any(block["driven"] for block in blocks)

    # (record, link) blocks of rows: A (rows, unknowns), b (rows,)
    A = np.concatenate([block["A"].transpose(1, 0, 2).reshape(-1, n_unknowns) for block in blocks])
    b = np.concatenate([block["b"].T.ravel() for block in blocks])
    n_inertial = n + n * (n - 1) // 2
    inertial = np.concatenate([block["inertial"].transpose(1, 0, 2).reshape(-1, n_inertial)
                               for block in blocks])
    group = np.concatenate([np.repeat(np.arange(n) + n * r, block["b"].shape[0])
                            for r, block in enumerate(blocks)])
    link = group % n

    lower = np.array([0.0] * len(names)
                     + [0.0 if effect.non_negative else -np.inf for _, effect, _ in ext_columns])
    free = np.ones(n_unknowns, dtype=bool)
    fixed = {}
    if not driven:
        # Homogeneous: move B1 = 1 to the right-hand side.
        fixed = {names[0]: 1.0}
        free[0] = False
        b = b - A[:, 0]
    weights = np.ones(b.size)
    x = np.zeros(n_unknowns)
    x[~free] = 1.0
    for _ in range(1 + REWEIGHT_PASSES):
        Aw = A[:, free] * weights[:, None]
        # Unit columns: the entries of mu differ by orders of magnitude.
        norms = np.linalg.norm(Aw, axis=0)
        norms[norms == 0] = 1.0
        solution = lsq_linear(Aw / norms, b * weights, bounds=(lower[free] * norms, np.inf),
                              method="bvls")
        x[free] = solution.x / norms
        residual = A[:, free] @ x[free] - b
        scale = np.sqrt(np.bincount(group, residual**2) / np.bincount(group))
        weights = 1.0 / np.where(scale > 0, scale, 1.0)[group]

    mu = x[:len(names)]
    residual = A @ x - np.concatenate([block["b"].T.ravel() for block in blocks])
    inertia = inertial @ mu[:inertial.shape[1]]
    with np.errstate(divide="ignore", invalid="ignore"):  # no inertia at all: inf
        per_link = {f"link{i + 1}": float(np.sqrt(np.sum(residual[link == i] ** 2)
                                                  / np.sum(inertia[link == i] ** 2)))
                    for i in range(n)}
        total = float(np.sqrt(np.sum(residual**2) / np.sum(inertia**2)))
    equation_residual = {"total": total, **per_link}
    realisable = check_realisable(mu)
    if require_realisable and not realisable.realisable:
        raise ValueError(f"the regression's mu is not realisable: {realisable.message}; "
                         f"equation residual {equation_residual['total']:.2g}")
    if require_realisable and not total <= MAX_EQUATION_RESIDUAL:
        raise ValueError(f"the regression does not explain the motion: its equation residual "
                         f"is {total:.3g} times the inertial forces (at most "
                         f"{MAX_EQUATION_RESIDUAL:g} for a model that holds)")
    rates_error = np.sqrt(np.mean(np.concatenate([block["rates_error"] for block in blocks]) ** 2,
                                  axis=0))
    return StartEstimate(
        mu=mu, names=names,
        extension_values={name: float(v) for (name, _, _), v in zip(ext_columns, x[len(names):])},
        scale_convention=None if driven else f"{names[0]} = 1 (free swing: mu is known up to "
                                             "a common factor)",
        fixed=fixed, equation_residual=equation_residual, realisable=realisable,
        rates_error=rates_error, window=[block["window"] for block in blocks], n_rows=n_rows)
