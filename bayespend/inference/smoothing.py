"""States read off a record: the Savitzky-Golay smoother, and whether a record moves at all.

The smoother (:func:`smoothed_states`) is a Savitzky-Golay filter of degree
:data:`POLYORDER` whose window follows from the record itself (the sampling
step and the noise floor): the window that minimises Stein's unbiased risk
estimate of the smoothed signal, see :func:`smoothed_states`.  Its angles,
rates and accelerations, with their errors, serve the equation-error
regression of :mod:`bayespend.inference.start` and the states a likelihood
reads off a record (:mod:`bayespend.inference.likelihood`); a record that
does not move beyond its noise (:func:`still_reason`) is refused here first.

Its own module because it is signal processing of one record, apart from
the regression that uses it: it knows nothing of the equations of motion.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.signal import oaconvolve, savgol_coeffs

from ..data.record import Record
from ..data.noise_floor import noise_floor

__all__ = ["POLYORDER", "SmoothedStates", "StillRecordError", "smooth_on_grid",
           "smoothed_states", "still_reason"]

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
#: Relative tolerance on the sampling intervals for a record to count as uniform
#: (as in :meth:`bayespend.data.record.Record.is_uniform`).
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

    def prefix(self, record) -> "SmoothedStates":
        """This smoothing on ``record``, a record cut from the start of the one smoothed.

        The first ``record.n_samples`` samples, smoothed with the whole
        record about them: a shorter piece reads the states the whole
        record reads at the same times.
        """
        return self.taken(record, np.arange(record.n_samples))

    def taken(self, record, indices) -> "SmoothedStates":
        """This smoothing on ``record``, the samples ``indices`` of the one smoothed.

        Smoothed with the whole record about them (:meth:`prefix`), whatever
        the gaps between them.
        """
        keep = np.asarray(indices, dtype=int)
        if (keep.size != record.n_samples or (keep.size and keep[-1] >= self.times.size)
                or not np.array_equal(record.times, self.times[keep])):
            raise ValueError("the record is not made of samples of the one smoothed")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        cut = {name: value[keep] for name, value in fields.items()
               if isinstance(value, np.ndarray) and value.ndim and value.shape[0] == self.times.size}
        return dataclasses.replace(self, **{**cut, "times": record.times})


def _uniform_grid(times):
    steps = np.diff(times)
    if np.all(np.abs(steps - steps[0]) <= UNIFORM_RTOL * steps[0]):
        return times, False
    dt = float(np.median(steps))
    return times[0] + dt * np.arange(int(np.floor((times[-1] - times[0]) / dt)) + 1), True


def smooth_on_grid(record, smoothing):
    """The smoothing of :func:`smoothed_states` on a uniform grid.

    The equation-error regression (:mod:`bayespend.inference.start`) works
    on this grid itself; :func:`smoothed_states` interpolates back to the
    record's times.

    Parameters
    ----------
    record : Record
    smoothing : float or None
        Window length (s) instead of the automatic choice.

    Returns
    -------
    grid : ndarray, shape (n_grid,)
        The record's own times when uniform, else a uniform grid at its
        median step.
    states : dict
        ``angles, rates, accelerations`` and their ``*_error``, shape (n_grid, n_links).
    info : dict
        ``noise_sd``, ``m`` (window of the differentiated signal, samples),
        ``m_angles``, ``dt``, ``rates_measured``, ``raw_angles`` (the
        unsmoothed angles on the grid) and ``noise_sd_angles`` (their noise floor).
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
    grid, states, info = smooth_on_grid(record, smoothing)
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
