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

The smoothed states come from :mod:`bayespend.inference.smoothing`
(:func:`bayespend.inference.smoothing.smoothed_states`: a Savitzky-Golay
filter whose window follows from the record itself).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear
from scipy.signal import oaconvolve

from ..data.record import Record
from ..model.extensions import get_effect, parse_extension_parameter
from ..model.forcing import Forcing, forcing_from_record, joint_torques_at
from ..model.parameters import Realisability, check_realisable, joint_to_generalized, param_names
from .smoothing import POLYORDER, WINDOW_GROWTH, StillRecordError, smooth_on_grid

__all__ = ["StartEstimate", "StartWarning", "bump_kernels", "positive_start", "start_from_data"]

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


#: An entry of a start from the data that comes out zero (the least-squares
#: bound: a damping the data cannot see) is put at this share of the largest
#: entry of its block (B, N, M or c), so that a log-scale prior can be
#: centred on it; the prior's factor of 10 either side still reaches zero's
#: neighbourhood.
ZERO_ENTRY_SHARE = 1e-3


def positive_start(mu, n_links):
    """``mu`` with its zero entries raised to :data:`ZERO_ENTRY_SHARE` of their block."""
    mu = np.array(mu, dtype=float)
    n_pairs = n_links * (n_links - 1) // 2
    edges = np.cumsum([0, n_links, n_pairs, n_links, n_links])
    for lo, hi in zip(edges[:-1], edges[1:]):
        block = mu[lo:hi]
        if block.size:
            top = block.max() if block.max() > 0 else mu[:n_links].max()
            mu[lo:hi] = np.maximum(block, ZERO_ENTRY_SHARE * top)
    return mu


# -- the regression -------------------------------------------------------------------------------

class StartWarning(UserWarning):
    """The start from the data could not be used; the fit starts elsewhere.

    Attributes
    ----------
    reason : str or None
        Why the records gave no start.
    """

    def __init__(self, message, reason=None):
        super().__init__(message)
        self.reason = reason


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
    search : dict or None
        Where a search checked and refined the start
        (:func:`bayespend.inference.start_search.search_start`): its
        :meth:`~bayespend.inference.start_search.StartSearch.to_dict`, the
        candidates and the one chosen; None for the regression alone.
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
    search: dict | None = None

    def search_summary(self) -> str | None:
        """One line on :attr:`search`: the candidates, their misfit over the floor, the one chosen."""
        search = self.search
        if search is None:
            return None
        if search["window_s"] is None:
            return f"start: {search['chosen']} (the records are too short to check it on windows)"
        tried = "; ".join(f"{c['name']} {c['window_excess']:.3g}x, {c['record_excess']:.3g}x"
                          for c in search["candidates"])
        return (f"start: {search['chosen']} (residual rms over the noise floor on "
                f"{search['window_s']:g}-s windows of the records, then on the whole records: "
                f"{tried}; the candidates differ by up to {search['spread']:.3g}x in an entry of "
                f"mu; {search['seconds']:.1f} s)")

    def to_dict(self) -> dict:
        """JSON-serialisable summary."""
        return {
            "search": self.search,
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
    window is the narrowest, growing by
    :data:`~bayespend.inference.smoothing.WINDOW_GROWTH` from the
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
    grid, states, info = smooth_on_grid(record, smoothing)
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
    (:func:`bayespend.inference.smoothing.smoothed_states`), each sample and
    link gives one equation linear in the unknowns, and the stacked
    equations are solved by bounded least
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
        :func:`bayespend.inference.smoothing.smoothed_states`.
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
    bayespend.inference.smoothing.StillRecordError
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
