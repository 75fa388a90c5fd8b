"""The form of a missing joint torque, outside the extension library: sparse regression.

When the discrepancy path (:func:`bayespend.discrepancy.diagnose`) ends above
the noise floor, the torque the fitted model still misses is estimated in
equation error, as :mod:`bayespend.start` regresses mu: the states are read
off the records by :func:`bayespend.start.smoothed_states` (Savitzky-Golay
angles, rates and accelerations, window by Stein's risk), and at every
sample the fitted model's equations of motion leave a residual generalised
force ::

    Q_res = f_e + g_extra - (M(psi) psi'' + N(psi) psi'^2 + C psi' + p(psi)) .

Its joint torques are regressed on a library of functions of the state and
the drive (:func:`basis_library`), each placed in each joint: rates,
``rate |rate|``, sign and Stribeck terms of the joint rates, sin and cos of
absolute and relative angles with harmonics up to :data:`MAX_HARMONIC`, a
constant, the drive, products with the drive, and pairwise products of the
first harmonics and the rates.  Re-tuning the fitted parameters (mu and the
free extension coefficients, which enter the equations linearly) is free:
every library column is orthogonalised against theirs, and a column the
model already holds (``sin(psi1)`` in joint 1 is ``M1``) drops out.

Terms are selected by sequential thresholded least squares, the SINDy
algorithm (S. L. Brunton, J. L. Proctor and J. N. Kutz, "Discovering
governing equations from data by sparse identification of nonlinear
dynamical systems", PNAS 113, 3932-3937, 2016), with a small ridge as in
its STRidge form (S. H. Rudy et al., Sci. Adv. 3, e1602614, 2017): solve,
zero the coefficients below a threshold, solve again on the rest, until the
set stops changing.  The threshold is the share of the residual torque's
norm a (unit-norm) column must carry; it is chosen on a grid by BIC with the
number of independent rows (one per smoothing window and link), the
information criterion of Mangan et al. (Proc. R. Soc. A 473, 20170009,
2017).  What survives is only proposed: each term is registered as a
``torque_term`` extension (:func:`bayespend.extensions.register_torque_term`)
and refitted in the simulator, and kept only when its gain there is decisive.

A ``forcing_lag`` of the fitted model is followed sample by sample (the
exact response to a drive held over each sample); channel effects are undone
on the recorded angles before smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from .data import Record
from .extensions import (BasisFactor, Extensions, get_effect, is_torque_term,
                         parse_extension_parameter, register_torque_term)
from .forcing import PeriodicDrive
from .model import joint_to_generalized, unpack_params
from .start import bump_kernels, smoothed_states

__all__ = ["MAX_HARMONIC", "TorqueProposal", "basis_library", "propose_torque_terms",
           "residual_torques"]

#: Highest harmonic of the sin and cos terms of the library.
MAX_HARMONIC = 6
#: A library column keeps less than this share of its norm once made
#: orthogonal to the fitted model's own columns: the model holds it already.
MIN_NEW_SHARE = 0.05
#: Ridge of the thresholded solves, relative to the unit column norms:
#: steadies the first solve on a collinear library, biases no kept term.
RIDGE = 1e-6
#: Thresholds tried: shares of the residual torque's norm, from large to small.
THRESHOLDS = np.geomspace(0.5, 0.005, 25)
#: Rows per averaging window: neighbouring rows share their errors, so
#: denser rows add time, not information.
ROWS_PER_WINDOW = 8
#: Half-width of the averaging window, in smoothing windows.
AVERAGING_WINDOWS = 3.0
#: Refinement of the grid on which terms holding the drive are averaged.
DRIVE_REFINE = 16


@dataclass(frozen=True)
class TorqueProposal:
    """A term of the missing joint torque proposed by the sparse regression.

    Attributes
    ----------
    joint : int
        1-based joint where it acts.
    factors : tuple of BasisFactor
        The basis function is their product.
    coefficient : float
        Equation-error estimate (N m per unit of the function).
    share : float
        Share of the residual torque's norm (weighted, orthogonal to the
        model) that it carries.
    parameter : str
        Its extension parameter, ``"torque_term_sin6_psi3_psi2[3]"``
        (registered).
    """

    joint: int
    factors: tuple
    coefficient: float
    share: float
    parameter: str

    @property
    def formula_in_joint(self) -> str:
        """``"joint 3: -0.021 sin(6 (psi3 - psi2))"``."""
        return (f"joint {self.joint}: {self.coefficient:.3g} "
                + " * ".join(f.formula for f in self.factors))

    def to_dict(self) -> dict:
        return {"joint": self.joint, "parameter": self.parameter,
                "formula": self.formula_in_joint, "coefficient": float(self.coefficient),
                "share": float(self.share)}


def basis_library(n_links: int, *, driven: bool) -> list[tuple]:
    """The candidate functions, each a tuple of one or two :class:`BasisFactor`.

    Parameters
    ----------
    n_links : int
    driven : bool
        Whether the drive and its products belong in the library.

    Returns
    -------
    list of tuple
    """
    n = n_links
    joints = [(j, j - 1) for j in range(1, n + 1)]
    angles = joints + [(a, 0) for a in range(2, n + 1)] + [(a, b) for a in range(3, n + 1)
                                                         for b in range(1, a - 1)]
    rates = [BasisFactor(kind, a, b) for a, b in joints
             for kind in ("rate", "rate_abs", "sign", "stribeck")]
    rates += [BasisFactor(kind, a, 0) for a in range(2, n + 1) for kind in ("rate", "rate_abs")]
    waves = [BasisFactor(kind, a, b, h) for a, b in angles for h in range(1, MAX_HARMONIC + 1)
             for kind in ("sin", "cos")]
    first = [f for f in waves if f.harmonic == 1] + [BasisFactor("rate", a, b) for a, b in joints]
    single = [(BasisFactor("const"),)] + [(f,) for f in rates + waves]
    products = [pair for pair in combinations(first, 2)]
    if driven:
        drive = BasisFactor("drive")
        single.append((drive,))
        products += [(drive, f) for f in first]
    return single + products


def _current_extensions(model, values):
    """The extension coefficients of ``model`` at the fitted ``values``."""
    n = model.n_links
    coefficients = {name: np.array(value, dtype=float)
                    for name, value in model.extensions.coefficients.items()}
    for name in model.extension_names:
        effect, index = parse_extension_parameter(name, n)
        if index is None:
            coefficients[effect] = float(values[name])
        else:
            coefficients[effect][index] = float(values[name])
    # Settings the user chose; torque terms registered since the model was built are new.
    settings = {name: value for name, value in model.extensions.settings.items()
                if not is_torque_term(name)}
    return Extensions.from_dict(coefficients, n, settings=settings)


def _true_angles(ext, angles):
    """Angles before the channel effects of ``ext`` (offset after gain, undone in reverse)."""
    return (np.asarray(angles) - ext.sensor_offset) / (1.0 + ext.sensor_gain)


def _drive_torques(forcing, ext, times, n):
    """Joint torques of the drive as the fitted model applies it, shape (T, n)."""
    if not isinstance(forcing, PeriodicDrive):
        return np.asarray(forcing.joint_torques(times, n), dtype=float)
    shift = ext.forcing_phase - 2.0 * np.pi * forcing.freq * ext.forcing_delay
    tau = np.asarray(forcing.joint_torques(times, n, phase_shift=shift), dtype=float)
    if ext.forcing_lag > 0:
        # T u' = f - u over each sample with f held: the exact step.
        decay = np.exp(-np.diff(times, prepend=times[0]) / ext.forcing_lag)
        j = forcing.joint - 1
        command, u = tau[:, j].copy(), 0.0
        for k in range(times.size):
            u = command[k] + (u - command[k]) * decay[k]
            tau[k, j] = u
    return tau


def residual_torques(model, result, experiment):
    """Window-averaged equation error of the fitted model on one record, and its columns.

    Every term of the equations of motion is averaged with a smooth window
    around each row's centre and the time derivatives moved onto the window
    (``w * psi'' = w'' * psi``, as in :mod:`bayespend.start`): no
    differentiated acceleration, and the drive's switches are averaged alike
    on both sides.

    Parameters
    ----------
    model : LogPosterior
    result : FitResult
        Its optimum.
    experiment : Experiment
        One of ``model.experiments``.

    Returns
    -------
    dict
        ``residual`` (K, n): the averaged generalised force the model misses
        at the K row centres; ``retune`` (K, n, p): the averaged columns of
        the free fitted parameters (mu, joint and link extensions);
        ``average``: ``average(values)`` the same window average of any
        series of shape (T, ...) at the centres; ``angles``, ``rates``
        (T, n) smoothed states and ``drive`` (T,) the applied drive on the
        record's samples; ``n_windows``: independent windows spanned.
    """
    n = model.n_links
    values = result.values
    ext = _current_extensions(model, values)
    record = experiment.record
    raw = _true_angles(ext, record.angles)
    states = smoothed_states(Record(times=record.times, angles=raw))
    t, psi, omega = states.times, states.angles, states.rates
    dt = float(np.median(np.diff(t)))
    half = max(4, int(round(AVERAGING_WINDOWS * states.window / dt)))
    kernels = bump_kernels(half, dt)
    valid = np.flatnonzero(states.valid)
    centers = np.arange(valid[0] + half, valid[-1] - half + 1,
                        max(1, (2 * half + 1) // ROWS_PER_WINDOW))
    if centers.size < 10:
        raise ValueError(f"record {experiment.name} is too short for the equation error: "
                         f"{centers.size} averaging windows of {2 * half + 1} samples")

    def average(series, order=0):
        series = np.asarray(series, dtype=float)
        windows = np.lib.stride_tricks.sliding_window_view(series, 2 * half + 1, axis=0)
        return windows[centers - half] @ kernels[order][::-1]  # a convolution: kernel reversed

    # A square drive jumps between samples: summed on the samples its average
    # errs by a sample's share of the jump (0.03 N m at 100 Hz); on a grid
    # DRIVE_REFINE times finer, with the other factor interpolated, it does not.
    fine_t = t[0] + np.arange((t.size - 1) * DRIVE_REFINE + 1) * (dt / DRIVE_REFINE)
    fine_kernel = bump_kernels(half * DRIVE_REFINE, dt / DRIVE_REFINE)[0][::-1]
    fine_tau = _drive_torques(experiment.forcing, ext, fine_t, n)
    fine_drive = fine_tau[:, getattr(experiment.forcing, "joint", 1) - 1]

    def average_with_drive(series):
        """Window average of ``drive(t) * series(t)``, ``series`` shape (T, ...) on the samples."""
        series = np.asarray(series, dtype=float)
        flat = series.reshape(t.size, -1)
        out = np.empty((centers.size, flat.shape[1]))
        span = np.arange(-half * DRIVE_REFINE, half * DRIVE_REFINE + 1)
        for q in range(flat.shape[1]):
            product = fine_drive * np.interp(fine_t, t, flat[:, q])
            out[:, q] = product[centers[:, None] * DRIVE_REFINE + span] @ fine_kernel
        return out.reshape((centers.size,) + series.shape[1:])

    mu = model.mu(result.theta)
    B, N, M, c = unpack_params(mu)
    tau = _drive_torques(experiment.forcing, ext, t, n)
    drive = tau[:, getattr(experiment.forcing, "joint", 1) - 1]
    applied = np.zeros_like(psi)
    for e in ext.active_terms():
        force = np.broadcast_to(e.numpy_term(t, psi, omega, ext.coefficients[e.name],
                                             ext.settings[e.name], drive[:, None]), psi.shape)
        applied = applied + (joint_to_generalized(force) if e.placed_on == "joint" else force)

    # Averaged columns of mu: the model's force is columns @ mu.
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    K = centers.size
    A = np.zeros((K, n, len(model.mu_names)))
    A[:, np.arange(n), np.arange(n)] = average(raw, 2)
    for p, (i, j) in enumerate(pairs):
        d = psi[:, i] - psi[:, j]
        momentum = average(np.cos(d)[:, None] * omega[:, [j, i]], 1)
        centripetal = average(np.sin(d) * omega[:, i] * omega[:, j])
        A[:, i, n + p] = momentum[:, 0] + centripetal
        A[:, j, n + p] = momentum[:, 1] - centripetal
    A[:, np.arange(n), n + len(pairs) + np.arange(n)] = average(np.sin(psi))
    relative = average(np.diff(raw, axis=1, prepend=0.0), 1)
    for j in range(n):
        unit = np.zeros((K, n))
        unit[:, j] = relative[:, j]
        A[:, :, 2 * n + len(pairs) + j] = joint_to_generalized(unit)
    drive_unit = np.zeros(n)
    drive_unit[getattr(experiment.forcing, "joint", 1) - 1] = 1.0
    if isinstance(experiment.forcing, PeriodicDrive):
        averaged_drive = average_with_drive(np.broadcast_to(joint_to_generalized(drive_unit),
                                                            psi.shape))
    else:  # a tabulated torque is continuous: the samples suffice
        averaged_drive = average(joint_to_generalized(tau))
    residual = A @ mu - average(applied) - averaged_drive

    columns = [A[:, :, model.mu_names.index(name)] for name in model.names
               if name in model.mu_names]
    for name in model.extension_names:
        effect_name, index = parse_extension_parameter(name, n)
        effect = get_effect(effect_name)
        if effect.placed_on not in ("joint", "link"):
            continue  # drive and channel effects do not enter linearly
        coef = np.zeros(n)
        coef[index] = 1.0
        force = np.broadcast_to(effect.numpy_term(t, psi, omega, coef, ext.settings[effect_name],
                                                  drive[:, None]), psi.shape)
        columns.append(-average(joint_to_generalized(force) if effect.placed_on == "joint"
                                else force))
    retune = np.stack(columns, axis=-1) if columns else np.zeros((K, n, 0))
    return {"residual": residual, "retune": retune, "average": average,
            "average_with_drive": average_with_drive, "angles": psi,
            "rates": omega, "drive": drive,
            "n_windows": (t[centers[-1]] - t[centers[0]]) / (2 * half * dt) + 1}


def _thresholded(X, y, threshold, gram, xty):
    """Sequentially thresholded ridge least squares on unit-norm columns (SINDy, STRidge)."""
    active = np.ones(X.shape[1], dtype=bool)
    coef = np.zeros(X.shape[1])
    scale = float(np.linalg.norm(y))
    for _ in range(20):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        sub = gram[np.ix_(idx, idx)] + RIDGE * np.eye(idx.size)
        coef[:] = 0.0
        coef[idx] = np.linalg.solve(sub, xty[idx])
        keep = np.abs(coef) >= threshold * scale
        if np.array_equal(keep, active):
            break
        active = keep
    coef[~active] = 0.0
    return coef


def propose_torque_terms(model, result, *, max_terms=4) -> list[TorqueProposal]:
    """Joint torque terms outside the library that the fitted model misses.

    Parameters
    ----------
    model : LogPosterior
        The current model (the end of the discrepancy path).
    result : FitResult
        Its optimum.
    max_terms : int
        Most terms proposed, the largest shares first.

    Returns
    -------
    list of TorqueProposal
        Empty when the equation error holds no term above the chosen
        threshold.  Each proposal's extension is registered.
    """
    n = model.n_links
    parts = [residual_torques(model, result, e) for e in model.experiments]
    driven = any(np.any(p["drive"] != 0) for p in parts)
    library = basis_library(n, driven=driven)
    ys, retunes, blocks, n_windows = [], [], [], 0.0
    for p in parts:
        psi, omega = p["angles"], p["rates"]
        with_drive = np.array([any(f.kind == "drive" for f in factors) for factors in library])
        values = np.stack([np.prod([f.values(psi, omega, 1.0) for f in factors], axis=0)
                           for factors in library], axis=-1)  # (T, n_library), drive set to 1
        averaged = np.empty((p["residual"].shape[0], len(library)))
        averaged[:, ~with_drive] = p["average"](values[:, ~with_drive])
        if with_drive.any():
            averaged[:, with_drive] = p["average_with_drive"](values[:, with_drive])
        # Basis k in joint j as a generalised force: (K, n, n_library, n_joints).
        block = np.zeros((averaged.shape[0], n, len(library), n))
        for j in range(n):
            block[:, j, :, j] += averaged
            if j > 0:
                block[:, j - 1, :, j] -= averaged
        ys.append(p["residual"])
        retunes.append(p["retune"])
        blocks.append(block)
        n_windows += p["n_windows"]
    y = np.concatenate(ys)  # (R, n)
    R = np.concatenate(retunes)  # (R, n, p)
    G = np.concatenate(blocks).reshape(y.shape[0], n, -1)  # (R, n, n_library * n)

    # Each link's equation weighted by the inverse rms of its residual once
    # the model's own parameters are re-tuned: links differ in inertia and noise.
    def flat(a):
        return a.reshape(-1, a.shape[-1]) if a.ndim == 3 else a.reshape(-1)

    Rf, yf = flat(R), flat(y)
    q = np.linalg.qr(Rf)[0] if Rf.shape[1] else np.zeros((yf.size, 0))
    y_perp = yf - q @ (q.T @ yf)
    weights = 1.0 / np.sqrt(np.mean(y_perp.reshape(-1, n) ** 2, axis=0))
    weights = np.tile(weights, y.shape[0])
    Rw = Rf * weights[:, None]
    q = np.linalg.qr(Rw)[0] if Rw.shape[1] else np.zeros((yf.size, 0))
    yw = yf * weights
    yw = yw - q @ (q.T @ yw)
    Gw = flat(G) * weights[:, None]
    norms0 = np.linalg.norm(Gw, axis=0)
    Gw = Gw - q @ (q.T @ Gw)
    norms = np.linalg.norm(Gw, axis=0)
    usable = norms > MIN_NEW_SHARE * np.maximum(norms0, 1e-300)
    X = Gw[:, usable] / norms[usable]
    gram, xty = X.T @ X, X.T @ yw

    n_eff = max(n_windows * n, 2.0)
    total = float(yw @ yw)
    best, best_bic = np.zeros(X.shape[1]), n_eff * np.log(total / n_eff)
    for threshold in THRESHOLDS:
        coef = _thresholded(X, yw, threshold, gram, xty)
        k = int(np.count_nonzero(coef))
        if k == 0 or k > n_eff / 10:
            continue
        rss = float(np.sum((yw - X @ coef) ** 2))
        bic = n_eff * np.log(rss / n_eff) + k * np.log(n_eff)
        if bic < best_bic:
            best, best_bic = coef, bic

    index = np.flatnonzero(usable)
    proposals = []
    for k in np.argsort(-np.abs(best))[:max_terms]:
        if best[k] == 0:
            break
        column = index[k]
        factors, joint = library[column // n], column % n + 1
        effect = register_torque_term(factors)
        proposals.append(TorqueProposal(
            joint=joint, factors=factors, coefficient=float(best[k] / norms[column]),
            share=float(abs(best[k]) / np.sqrt(total)), parameter=f"{effect.name}[{joint}]"))
    return proposals
