"""The optimum of F(mu) and the Laplace approximation there.

The reference identification minimised ``F(mu)`` with Nelder-Mead over the
whole record.  From a rough start that fails more often than not: over
100 s the simulated and measured swings drift out of phase and ``F`` is a
rugged landscape (measured on the synthetic reference record, 25 % off in
every parameter: Nelder-Mead ended at F/(N sigma^2) of 270-650 in 2 of 3
starts even with the continuation below, at 30 000-50 000 evaluations).
:func:`fit` therefore works by continuation in time: it fits the first
second, then 2, 5, 10, 20, 50, ... seconds, each stage started from the
last, with a local least-squares solver (``scipy.optimize.least_squares``,
Levenberg-Marquardt, the result held inside the prior bounds) at every stage, and ends
with the reference procedure, Nelder-Mead on ``F`` over the full records
(``scipy.optimize.minimize(method="Nelder-Mead")``), from that optimum.
``method="nelder-mead"`` uses Nelder-Mead at every stage instead.

At the optimum the noise parameters are estimated from the residuals and the
Laplace approximation of the posterior is formed in the sampling space
(:mod:`bayespend.inference.laplace`: Gauss-Newton curvature from simulator
sensitivities, the noise parameters' exact curvature, the priors' variance).
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares, minimize, minimize_scalar
from scipy.sparse import coo_matrix, issparse

from .laplace import difference_groups, laplace_covariance, structural_index
from .likelihood import LogPosterior
from ..model.parameters import n_links_from_params, params_to_dict
from ..simulation.simulate import check_budget
from .smoothing import still_reason

__all__ = ["FAILED", "FitResult", "UnfittableError", "check_fittable", "fit"]

#: How the message of a failed fit begins (``FitResult.message``).
FAILED = "the fit failed"
#: Horizons (s) of the continuation; the last stage is always the whole record.
HORIZONS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1000.0)
#: Windows whose start states are estimated grow instead, all at once, by
#: halves up to their length (:meth:`LogPosterior.within_windows`): a window
#: simulated whole from the state read off its start can lose the record on a
#: chaotic one (1e5 rad^2 in one window at a good mu), its first part follows.
#: At most this many halvings ...
WITHIN_WINDOW_HALVINGS = 4
#: ... and no stage of windows shorter than this many samples (their states
#: must be fixed by the samples, not by the prior).
WITHIN_WINDOW_SAMPLES = 20


@dataclass
class FitResult:
    """The optimum of F and the Laplace approximation there.

    Attributes
    ----------
    mu : ndarray, shape (n_params,)
    values : dict
        Every parameter (``mu``, noise, estimated states, fixed ones) by name.
    theta : ndarray, shape (n_dim,)
        The optimum in the sampling space of ``log_posterior``.
    F : float
        Sum of squared deviations over all channels, samples and records (rad^2).
    sigma : ndarray, shape (n_links,)
        Noise sd per channel at the optimum (all equal for shared noise).
    covariance : ndarray, shape (n_dim, n_dim)
        Laplace covariance in the sampling space (log for log-scale parameters).
    names : list of str
    log_scale : ndarray of bool, shape (n_dim,)
    n_evaluations : int
        Simulations run, all stages and starts together.
    converged : bool
        The final Nelder-Mead stage met its tolerances.
    message : str
    stages : list of dict
        Per stage: ``horizon`` (s), ``F``, ``n_evaluations``, ``method``.
    starts : list of dict
        Per start (multi-start): ``F`` and ``mu``.
    """

    mu: np.ndarray
    values: dict
    theta: np.ndarray
    F: float
    sigma: np.ndarray
    covariance: np.ndarray
    names: list
    log_scale: np.ndarray
    n_evaluations: int
    converged: bool
    message: str
    stages: list = field(default_factory=list)
    starts: list = field(default_factory=list)

    @property
    def sd(self) -> dict:
        """Laplace posterior sd of each free parameter in natural units (delta method)."""
        sd = np.sqrt(np.diag(self.covariance))
        return {name: float(self.values[name] * s if log else s)
                for name, s, log in zip(self.names, sd, self.log_scale)}

    def to_dict(self) -> dict:
        """JSON-serialisable form, the content of ``fit.json``."""
        return {
            "mu": params_to_dict(self.mu),
            "F": float(self.F),
            "sigma": float(self.sigma[0]) if np.all(self.sigma == self.sigma[0])
            else [float(s) for s in self.sigma],
            "n_evaluations": int(self.n_evaluations),
            "converged": bool(self.converged),
            "message": self.message,
            "values": {k: float(v) for k, v in self.values.items()},
            "sd": self.sd,
            "names": list(self.names),
            "theta": [float(v) for v in self.theta],
            "log_scale": [bool(v) for v in self.log_scale],
            "covariance": np.asarray(self.covariance).tolist(),
            "stages": self.stages,
            "starts": self.starts,
        }

    def save(self, path):
        """Write :meth:`to_dict` as JSON."""
        with open(path, "w") as handle:
            json.dump(self.to_dict(), handle, indent=2)

    @classmethod
    def load(cls, path) -> "FitResult":
        """Read a result written by :meth:`save`."""
        with open(path) as handle:
            return cls.from_dict(json.load(handle))

    @classmethod
    def from_dict(cls, data) -> "FitResult":
        """The result of :meth:`to_dict`."""
        sigma = np.atleast_1d(np.asarray(data["sigma"], dtype=float))
        n_links = n_links_from_params(np.zeros(len(data["mu"])))
        return cls(mu=np.array(list(data["mu"].values())), values=data["values"],
                   theta=np.array(data["theta"]), F=data["F"],
                   sigma=np.broadcast_to(sigma, (n_links,)).copy(),
                   covariance=np.array(data["covariance"]), names=data["names"],
                   log_scale=np.array(data["log_scale"], dtype=bool),
                   n_evaluations=data["n_evaluations"], converged=data["converged"],
                   message=data["message"], stages=data["stages"], starts=data["starts"])


#: How far the optimiser may go on an unbounded side of a prior: this many of
#: the prior's sds in the sampling space from its mean.  Far beyond any
#: posterior mass, but finite: on the short first stretches of a fit a
#: parameter they do not pin ran off until exp(z) underflowed (a log-normal
#: c2 reached 0.0 in 3 of 100 SBC fits, which then failed).
SEARCH_SDS = 40.0


def _bounds(log_posterior, index):
    """Where the optimiser searches the entries ``index`` of theta, in the sampling space.

    Returns ``(lo, hi)``, each of shape (len(index),): the prior's support,
    with an unbounded side cut at :data:`SEARCH_SDS` sds from the prior's mean.
    """
    lo, hi = np.empty(len(index)), np.empty(len(index))
    for k, i in enumerate(index):
        prior = log_posterior.priors[log_posterior.names[i]]
        lo[k], hi[k] = prior.sampled_bounds()
        if np.isfinite(lo[k]) and np.isfinite(hi[k]):
            continue
        centre = float(prior.to_sampled(prior.mean))
        reach = SEARCH_SDS * float(np.sqrt(prior.sampled_variance()))
        if np.isfinite(centre) and np.isfinite(reach):
            lo[k] = max(lo[k], centre - reach)
            hi[k] = min(hi[k], centre + reach)
    return lo, hi


def inside_bounds(z, lo, hi, margin=1e-9):
    """``z`` moved inside ``[lo, hi]`` by ``margin`` of the width, elementwise.

    A solver started exactly on a bound of the prior would leave the support
    with its first step.  An unbounded side stays unbounded (its margin is
    not a fraction of an infinite width, which would be NaN); a finite side
    opposite an infinite one gets the margin in absolute terms.
    """
    width = hi - lo
    pad = margin * np.where(np.isfinite(width), width, 1.0)
    return np.clip(z, lo + pad, hi - pad)


def _noise_estimate(lp, theta):
    """Noise parameters at their conditional optimum given the residuals at ``theta``.

    The sd is the rms of the residuals (whitened by the AR(1) correlation, if
    any), per channel or shared; ``ar1`` maximises the likelihood with the sd
    profiled out, within its prior's bounds.
    """
    residuals = lp.residuals(theta)
    times = [e.record.times for e in lp.experiments]
    noise = lp.noise_model

    def whitened(rho):
        """Innovations scaled to the marginal sd, and the log of their scales summed."""
        ar1 = None if rho is None else np.array([rho])
        parts, log_scale = [], 0.0
        for r, t in zip(residuals, times):
            z, log_s = noise.whiten(r[None], t, ar1)
            parts.append(z[0])
            log_scale += r.shape[1] * float(np.sum(log_s))
        return np.concatenate(parts), log_scale

    def sds(z):
        if noise.kind == "known":
            return noise.known_sd
        s = (np.full(z.shape[1], np.sqrt(np.mean(z**2))) if noise.kind == "shared"
             else np.sqrt(np.mean(z**2, axis=0)))
        for i, name in enumerate(noise.names[:len(s)] if noise.kind == "per_channel" else []):
            s[i] = lp.fixed.get(name, s[i])
        return np.full(z.shape[1], lp.fixed["sigma"]) if "sigma" in lp.fixed else s

    def minus_loglik(rho):
        z, log_scale = whitened(rho)
        s = sds(z)
        return 0.5 * np.sum((z / s) ** 2) + z.shape[0] * np.sum(np.log(s)) + log_scale

    values = {}
    rho = None
    if noise.ar1:
        if "ar1" in lp.fixed:
            rho = lp.fixed["ar1"]
        else:
            # The search stays within the prior and below 1 (no stationary process there).
            low, high = lp.priors["ar1"].bounds()
            low, high = max(0.0, low), min(high, 1.0 - 1e-9)
            rho = float(minimize_scalar(minus_loglik, bounds=(low, high), method="bounded",
                                        options={"xatol": 1e-7}).x)
            values["ar1"] = rho
    s = sds(whitened(rho)[0])
    if noise.kind == "shared":
        values["sigma"] = float(s[0])
    elif noise.kind == "per_channel":
        values.update({f"sigma{i + 1}": float(v) for i, v in enumerate(s)})
    return {k: v for k, v in values.items() if k not in lp.fixed}


#: Nelder-Mead stops when its simplex's misfits agree within this many units
#: of the profile log-likelihood -(N / 2) log F (F * 2e-3 / N in F; a fixed
#: 1e-12 asked for 5e-8 units on the reference record) ...
NM_LOG_LIKELIHOOD_TOLERANCE = 1e-3
#: ... and its points within this in the sampled coordinates (0.001 % for a
#: log-scale parameter).  On the 100-s reference record the optimum is that
#: of 1e-7 within 0.002 sd in every parameter, after 1 690 simulations, not
#: 2 076; at 1e-4 the simplex stopped 0.2 sd short in a flat valley.
NM_XATOL = 1e-5
#: A Nelder-Mead stage that follows a converged least-squares one works in
#: coordinates whitened by the least-squares covariance, u = L^-1 (z - z0)
#: with L L^T = inv(J^T J) F / (N - p): there F is nearly isotropic, however
#: correlated the parameters (0.99 and more on a record of seconds), and the
#: simplex starts at NM_STEP_SDS standard errors along each axis and stops
#: within NM_XATOL_SD of one.  From steps of 5 % in z (hundreds of standard
#: errors) the simplex spent thousands of simulations shrinking back to where
#: it started, and in a flat correlated valley a small simplex is not a
#: converged one.
NM_STEP_SDS = 10.0
NM_XATOL_SD = 0.01
#: The simplex's steps without that covariance (sampled coordinates: 5 % of a
#: log-scale parameter), and the largest step along any axis with it.
#: SciPy's default 5 % of log(x) is no step at all where log(x) is near 0.
NM_MAX_STEP = 0.05
#: Most parameters the final Nelder-Mead stage polishes.  A simplex needs
#: about d simulations a shrink and stalls in dozens of dimensions, where the
#: least-squares optimum stands as the fit (windows' estimated start states:
#: 2 n a window).
NM_MAX_DIMENSIONS = 40


def least_squares_whitening(res):
    """Cholesky factor L (p, p) of the Gauss-Newton covariance of a ``least_squares`` solution.

    ``L L^T = inv(J^T J) F / (N - p)``, from the solver's Jacobian at its
    solution; None where that covariance does not exist (a singular or
    non-finite Jacobian, no more residuals than parameters).

    Parameters
    ----------
    res : scipy.optimize.OptimizeResult
        Of ``scipy.optimize.least_squares``: its ``jac`` (N, p) and ``cost``.

    Returns
    -------
    ndarray, shape (p, p), lower triangular, or None
    """
    n_res, n_free = res.jac.shape
    if issparse(res.jac):
        jac = res.jac.tocsr()
        finite, normal = np.all(np.isfinite(jac.data)), (jac.T @ jac).toarray()
    else:
        jac = np.asarray(res.jac, dtype=float)
        finite = np.all(np.isfinite(jac))
        normal = jac.T @ jac if finite else None
    if n_res <= n_free or not finite:
        return None
    try:
        with np.errstate(all="ignore"):
            cov = np.linalg.inv(normal) * (2.0 * res.cost / (n_res - n_free))
        factor = np.linalg.cholesky(0.5 * (cov + cov.T))
    except np.linalg.LinAlgError:
        return None
    return factor if np.all(np.isfinite(factor)) else None


#: Relative step of the least-squares stages' finite-difference Jacobian
#: (SciPy's ``diff_step``): the misfit's curvature over it is far below its
#: slope, and the simulations' rounding (1e-10 rad over 10 s) far below the
#: change of the angles it makes.
JACOBIAN_STEP = 1e-5
#: Largest Levenberg-Marquardt problem, in ``N p^2`` (residuals times
#: parameters squared: the flops of MINPACK's dense QR a step, about a
#: second here; at 5.6e9, 50 s of a chaotic record in 1-s windows, a fit ran
#: 15 minutes without ending).  Windows' estimated start states make p large and their Jacobian
#: sparse; beyond this the trust-region solver works on the sparse matrix
#: (LSMR inner solves), whose cost grows with its non-zeros, N (12 + 2 n).
DENSE_LM_LIMIT = 1e9


class TimeLimitReached(Exception):
    """A deadline passed: a fit stopped between two batches of simulations, or was not begun."""


def _jacobian_structure(lp, index):
    """Which columns of the residuals' Jacobian share a simulation, and the rows of each.

    Parameters that move disjoint samples (windows' start states) share one
    (:func:`~bayespend.inference.laplace.difference_groups`); each column is
    read from its own rows of the residual vector only.

    Returns
    -------
    groups : list of ndarray of int
    rows_of : list of slice
        Rows of each column in the residual vector (the records' angles, flattened in turn).
    local : bool
        Whether any column has rows of its own (the Jacobian is sparse).
    """
    groups, spans = difference_groups(lp, index)
    offsets = np.cumsum([0] + [e.record.angles.size for e in lp.experiments])
    n = lp.n_links
    rows_of = [slice(None) if span is None else
               slice(offsets[span[0]] + span[1] * n, offsets[span[0]] + span[2] * n)
               for span in spans]
    return groups, rows_of, any(span is not None for span in spans)


def _stage(lp, values, method, max_evaluations, *, whitening=None, deadline=None):
    """One local optimisation of F on ``lp``.

    ``whitening`` (shape (p, p) over the sampled coordinates, or None): the
    factor L of a least-squares covariance, for a Nelder-Mead stage to work in
    ``u = L^-1 (z - z0)`` (NM_STEP_SDS).  Past ``deadline`` (a
    :func:`time.monotonic` time) it raises :class:`TimeLimitReached`.

    Returns
    -------
    values, F, evaluations, converged, whitening
        ``whitening``: that factor from a converged least-squares stage, else None.
    """
    theta = lp.to_theta({k: v for k, v in values.items() if k in lp.names_all})
    index = structural_index(lp)
    lo, hi = _bounds(lp, index)
    z0 = inside_bounds(theta[index], lo, hi)
    count = [0]
    failure = np.concatenate([np.full(e.record.angles.size, 10.0) for e in lp.experiments])
    groups, rows_of, local = _jacobian_structure(lp, index)

    def point(z):
        p = theta.copy()
        p[index] = z
        return p

    def residual_vectors(zs):
        """Residual vectors at the rows of ``zs`` (shape (k, p)): shape (k, n_res), one batch.

        Levenberg-Marquardt has no bounds and may pass through the prior's
        edge on its way (a barrier there traps it); only where exp
        overflows or the simulation fails is the misfit made large, so the
        solver backs off.
        """
        if deadline is not None and time.monotonic() > deadline:
            raise TimeLimitReached("the time limit was reached during a fit")
        thetas = np.repeat(theta[None, :], len(zs), axis=0)
        thetas[:, index] = zs
        out = np.tile(failure, (len(zs), 1))
        with np.errstate(over="ignore"):
            finite = np.all(np.isfinite(lp.mu(thetas)), axis=1)
        rows = np.flatnonzero(finite)
        if rows.size:
            count[0] += rows.size
            predictions, ok = lp.predict(thetas[rows])
            good = rows[ok]
            if good.size:
                out[good] = np.concatenate([(e.record.angles - p[ok]).reshape(good.size, -1)
                                            for e, p in zip(lp.experiments, predictions)], axis=1)
        return out

    def residual_vector(z):
        return residual_vectors(np.asarray(z, dtype=float)[None, :])[0]

    def jacobian_columns(z, bounded=False):
        """Each column's rows and values, shape (k,) each: ``(column, rows, values)``."""
        # Forward differences with SciPy's steps for diff_step (relative to
        # |z|; backward where a bounded step would leave the box).  The point
        # and its shifted copies run as one batch, side by side in the
        # kernel's lanes: one path for all of them.  (SciPy's own loop would
        # take f(z) from a batch of one, the scalar kernel, whose rounding
        # differs from the lanes': over a chaotic record, divided by the
        # step, that is noise in J.)
        sign = np.where(z >= 0, 1.0, -1.0)
        h = JACOBIAN_STEP * sign * np.abs(z)
        h = np.where((z + h) - z == 0, np.sqrt(np.finfo(float).eps) * sign
                     * np.maximum(1.0, np.abs(z)), h)
        if bounded:
            h = np.where((z + h > hi) & (z - h >= lo), -h, h)
        shifted = np.repeat(z[None, :], len(groups), axis=0)
        for g, members in enumerate(groups):
            shifted[g, members] += h[members]
        r = residual_vectors(np.vstack([z, shifted]))
        for g, members in enumerate(groups):
            for k in members:
                rows = rows_of[k]
                yield k, rows, (r[g + 1, rows] - r[0, rows]) / ((z[k] + h[k]) - z[k])

    def jacobian(z, bounded=False):
        J = np.zeros((failure.size, z.size))
        for k, rows, values in jacobian_columns(z, bounded):
            J[rows, k] = values
        return J

    def sparse_jacobian(z):
        parts = [(np.arange(failure.size)[rows], np.full(values.size, k), values)
                 for k, rows, values in jacobian_columns(z)]
        rows, columns, values = (np.concatenate(part) for part in zip(*parts))
        return coo_matrix((values, (rows, columns)), shape=(failure.size, z.size)).tocsr()

    # SciPy's max_nfev leaves out the simulations of the finite-difference
    # Jacobian, one per group and the point, per iteration: the cap is on simulations.
    solver_evaluations = max(1, int(max_evaluations) // (len(groups) + 1))
    if method == "least-squares":
        # Levenberg-Marquardt: on the reference record it needed about 60
        # simulations for the whole continuation where the bounded
        # trust-region solver needed 3 000-14 000.  The result is put back
        # inside the prior bounds.
        if local and failure.size * z0.size ** 2 > DENSE_LM_LIMIT:
            # Many windows' states: the trust-region solver on the sparse Jacobian.
            res = least_squares(residual_vector, z0, jac=sparse_jacobian, method="trf",
                                tr_solver="lsmr", x_scale="jac", max_nfev=solver_evaluations)
        else:
            res = least_squares(residual_vector, z0, jac=jacobian, method="lm",
                                max_nfev=solver_evaluations)
        z = np.clip(res.x, lo, hi)
        r = residual_vector(z)
        F, converged = float(np.sum(r * r)), res.status > 0
        whitening = least_squares_whitening(res) if converged else None
    elif method == "bounded-least-squares":
        # The trust-region reflective solver keeps every step inside the
        # prior bounds: for a start next to a bound that LM would step past.
        res = least_squares(residual_vector, z0, jac=lambda z: jacobian(z, bounded=True),
                            method="trf", bounds=(lo, hi), max_nfev=solver_evaluations)
        r = residual_vector(res.x)
        z, F, converged = res.x, float(np.sum(r * r)), res.status > 0
        whitening = least_squares_whitening(res) if converged else None
    else:
        def objective(z):
            if np.any(z < lo) or np.any(z > hi):
                return np.inf
            r = residual_vector(z)
            return float(np.sum(r * r))

        if whitening is None:
            scale, steps, xatol = np.eye(z0.size), np.full(z0.size, NM_MAX_STEP), NM_XATOL
        else:
            # Column i of L is one standard error along axis i of u; no step
            # of the first simplex beyond NM_MAX_STEP in any coordinate.
            scale, xatol = whitening, NM_XATOL_SD
            steps = np.minimum(NM_STEP_SDS, NM_MAX_STEP / np.max(np.abs(whitening), axis=0))

        def objective_u(u):
            return objective(z0 + scale @ u)

        simplex = np.vstack([np.zeros(z0.size), np.diag(steps)])
        F0 = objective(z0)
        fatol = 2.0 * NM_LOG_LIKELIHOOD_TOLERANCE * F0 / failure.size if np.isfinite(F0) else 0.0
        res = minimize(objective_u, np.zeros(z0.size), method="Nelder-Mead",
                       options={"maxfev": max_evaluations, "xatol": xatol, "fatol": fatol,
                                "adaptive": True, "initial_simplex": simplex})
        z, F, converged, whitening = z0 + scale @ res.x, float(res.fun), bool(res.success), None
    out = dict(values)
    out.update({k: float(v) for k, v in lp.to_natural(point(z)).items()})
    return out, float(F), count[0], converged, whitening


class _Progress:
    """The stage lines of :func:`fit` on stderr (nothing when off)."""

    def __init__(self, on, n_stages, n_starts):
        self.on, self.n_stages, self.n_starts = bool(on), n_stages, n_starts
        self.count = 0
        self.clock = self.start = time.perf_counter()

    def stage(self, start_index, stage, *, final):
        if not self.on:
            return
        self.count += 1
        now = time.perf_counter()
        where = ("the whole records" if final else f"the first {stage['horizon']:g} s"
                 + (" of every window" if stage["within_windows"] else ""))
        which = (f" (start {start_index + 1}/{self.n_starts})"
                 if self.n_starts > 1 and start_index is not None else "")
        step = (self.count - 1) % self.n_stages + 1
        print(f"fit: stage {step}/{self.n_stages}{which}, {where}, {stage['method']}: "
              f"F = {stage['F']:.4g} rad^2, {stage['n_evaluations']} simulations, "
              f"{now - self.clock:.1f} s", file=sys.stderr, flush=True)
        self.clock = now

    def note(self, line):
        if self.on and line:
            print(f"fit: {line}", file=sys.stderr, flush=True)

    def done(self, n_simulations):
        if self.on:
            print(f"fit: Laplace covariance ({n_simulations} simulations); "
                  f"{time.perf_counter() - self.start:.1f} s in all", file=sys.stderr, flush=True)


#: Residuals a fit needs per free parameter: fewer, and least squares either
#: cannot start (fewer residuals than parameters) or ends on the priors' bounds.
MIN_RESIDUALS_PER_PARAMETER = 5
#: Samples a multiple-shooting window must span: shorter windows are each
#: simulated afresh at every evaluation, so a fit of them would run for hours.
MIN_WINDOW_SAMPLES = 10


class UnfittableError(ValueError):
    """A posterior :func:`check_fittable` refuses.

    Attributes
    ----------
    rule : {"fixed", "short", "window", "budget", "still"}
    experiment : int or None
        Which experiment (0-based), for the rules of one record.
    """

    def __init__(self, message, *, rule, experiment=None):
        super().__init__(message)
        self.rule, self.experiment = rule, experiment


def _horizons(lp, continuation):
    """The continuation's stages: horizons (s, the last ``inf``: the whole records), and
    whether they cut every window (``True``) or the records (``False``).

    Where some window's start state is estimated, every window grows at once
    (:data:`WITHIN_WINDOW_HALVINGS`); otherwise the records do (:data:`HORIZONS`).
    """
    if not continuation:
        return [np.inf], False
    estimated = [e for e in lp.experiments if e.window is not None
                 and e.window_states == "estimate" and len(e.window_starts) > 1]
    if estimated:
        window = min(e.window for e in estimated)
        shortest = max(WITHIN_WINDOW_SAMPLES * max(e.record.sample_interval for e in estimated),
                       window / 2 ** WITHIN_WINDOW_HALVINGS)
        return [window / 2 ** j for j in range(WITHIN_WINDOW_HALVINGS, 0, -1)
                if window / 2 ** j >= shortest * (1 - 1e-9)] + [np.inf], True
    duration = min(e.record.duration for e in lp.experiments)
    return [h for h in HORIZONS if h < 0.8 * duration] + [np.inf], False


def _stage_posterior(lp, horizon, within):
    """The posterior of one stage of :func:`_horizons`."""
    if horizon == np.inf:
        return lp
    return lp.within_windows(horizon) if within else lp.restricted(horizon)


def check_fittable(log_posterior: LogPosterior) -> None:
    """Refuse a posterior that no fit could learn from; the checks :func:`fit` makes first.

    Raises
    ------
    UnfittableError
        Its ``rule`` in brackets: every model parameter held fixed ("fixed";
        only the noise free: its estimate needs no search, sqrt(F / N) at the
        fixed values); fewer than :data:`MIN_RESIDUALS_PER_PARAMETER` angle
        samples per free parameter ("short"); a window shorter than
        :data:`MIN_WINDOW_SAMPLES` samples ("window"); a record the budget of
        :func:`bayespend.simulation.simulate.check_budget` refuses ("budget");
        a record that does not move beyond its noise ("still",
        :func:`bayespend.inference.smoothing.still_reason`: a fit of one under
        a drive said "converged" with every parameter on a prior bound).  A
        record is named by its file (``record NAME`` when not read from one).
    """
    lp = log_posterior
    if not set(lp.names) - set(lp.noise_names):
        raise UnfittableError("every model parameter is fixed, so there is nothing to fit: the noise "
                              "sd is then sqrt(F / N) at the fixed values (LogPosterior.sum_of_squares); "
                              "free at least one parameter", rule="fixed")
    names = [Path(e.record.source).name if e.record.source else f"record {e.name}" for e in lp.experiments]
    needed = MIN_RESIDUALS_PER_PARAMETER * lp.n_dim
    if lp.n_observations < needed:
        rows = ", ".join(f"{name}: {e.record.n_samples}" for e, name in zip(lp.experiments, names))
        raise UnfittableError(f"the records are too short to fit: {lp.n_observations} angle "
                              f"samples ({rows} rows) for {lp.n_dim} free parameters; need at "
                              f"least {needed} ({MIN_RESIDUALS_PER_PARAMETER} per parameter)", rule="short")
    for k, (e, name) in enumerate(zip(lp.experiments, names)):
        dt = e.record.sample_interval
        # Within rounding: 0.1 s spans 10 samples at 100 Hz, where dt is 0.01 + 9e-18.
        if e.window is not None and e.window * (1 + 1e-9) < MIN_WINDOW_SAMPLES * dt:
            raise UnfittableError(f"a window of {e.window:g} s spans {e.window / dt:.3g} samples of {name} "
                                  f"(one every {dt:g} s); it must span at least {MIN_WINDOW_SAMPLES} "
                                  f"({MIN_WINDOW_SAMPLES * dt:g} s)", rule="window", experiment=k)
        try:
            check_budget(e.forcing, e.record.n_samples, lp.n_links, e.record.times[0],
                         e.record.times[-1], max_step=lp.max_step)
        except ValueError as exc:
            raise UnfittableError(f"{name}: {exc}", rule="budget", experiment=k) from None
        if (still := still_reason(e.record.angles, e.record.times)) is not None:
            raise UnfittableError(f"{name}: {still}: there is nothing to identify", rule="still",
                                  experiment=k)


def fit(log_posterior: LogPosterior, start=None, *, method="least-squares", n_starts=1,
        spread=0.25, seed=None, max_evaluations=20000, final_nelder_mead=True,
        continuation=True, progress=False, deadline=None) -> FitResult:
    """Minimise F from a rough start; estimate the noise; Laplace covariance at the optimum.

    Parameters
    ----------
    log_posterior : LogPosterior
        The records, noise model, priors and fixed parameters.
    start : dict or array_like, optional
        Rough ``mu`` (array of ``n_params``) or natural values by name;
        ``log_posterior``'s defaults otherwise.  Must lie inside the prior.
    method : {"least-squares", "bounded-least-squares", "nelder-mead"}
        Local solver of the continuation stages: Levenberg-Marquardt (its
        end put back inside the prior bounds), the trust-region reflective
        solver within the bounds, or the reference procedure.
    n_starts : int
        Further starts are drawn log-uniformly within ``spread`` of ``start``;
        the lowest F wins.
    spread : float
        Relative spread of the extra starts.
    seed : int or numpy.random.Generator, optional
    max_evaluations : int
        Cap on simulations per stage, those of finite-difference Jacobians
        included.
    final_nelder_mead : bool
        End with the reference procedure on the full records (where at most
        :data:`NM_MAX_DIMENSIONS` parameters change the simulation).
    continuation : bool
        Fit growing stretches of the records first (of every window, where
        windows' start states are estimated: :meth:`LogPosterior.within_windows`);
        off, only the full records (for a start already near the optimum,
        such as a refit).
    progress : bool
        One line on stderr per stage (its stretch of the records, F, the
        simulations and seconds it took), so that a long fit shows it is moving.
    deadline : float, optional
        A :func:`time.monotonic` time: past it the fit stops at its next
        batch of simulations and raises :class:`TimeLimitReached` (a long
        refit of a diagnosis ran for minutes past ``--max-time``).

    Returns
    -------
    FitResult
    """
    lp = log_posterior
    if method not in ("least-squares", "bounded-least-squares", "nelder-mead"):
        raise ValueError("method must be 'least-squares', 'bounded-least-squares' or "
                         f"'nelder-mead', got {method!r}")
    if int(n_starts) != n_starts or n_starts < 1:
        raise ValueError(f"n_starts must be a positive integer, got {n_starts!r}")
    check_fittable(lp)
    if start is None:
        start = {}
    elif not isinstance(start, dict):
        start = params_to_dict(np.asarray(start, dtype=float))
    lp.to_theta(start)  # rejects a start outside the prior, naming the parameter
    base = {name: lp.defaults[name] for name in lp.names_all if name not in lp.fixed}
    base.update(start)
    rng = np.random.default_rng(seed)
    starts = [base]
    for _ in range(int(n_starts) - 1):
        other = dict(base)
        for name in lp.mu_names:
            if name in other:
                other[name] = base[name] * np.exp(rng.uniform(-1, 1) * np.log1p(spread))
        starts.append(other)

    duration = min(e.record.duration for e in lp.experiments)
    horizons, within = _horizons(lp, continuation)
    best = None
    total = 0
    summaries = []
    polish = (final_nelder_mead and method != "nelder-mead"
              and structural_index(lp).size <= NM_MAX_DIMENSIONS)
    say = _Progress(progress, len(horizons) + polish, len(starts))
    if lp.start_estimate is not None:
        say.note(lp.start_estimate.search_summary())
    for k, values in enumerate(starts):
        stages = []
        for horizon in horizons:
            values, F, n_eval, converged, whitening = _stage(
                _stage_posterior(lp, horizon, within), values, method, max_evaluations,
                deadline=deadline)
            total += n_eval
            stages.append({"horizon": float(min(horizon, duration)), "F": F, "n_evaluations": n_eval,
                           "method": method, "within_windows": within and horizon != np.inf})
            say.stage(k, stages[-1], final=horizon == np.inf)
        summaries.append({"F": F, "mu": {k: values[k] for k in lp.mu_names if k in values}})
        if best is None or F < best[1]:
            best = (values, F, stages, converged, whitening)
    values, F, stages, converged, whitening = best
    if polish:
        values, F, n_eval, converged, _ = _stage(lp, values, "nelder-mead", max_evaluations,
                                                 whitening=whitening, deadline=deadline)
        total += n_eval
        stages.append({"horizon": float(duration), "F": F, "n_evaluations": n_eval,
                       "method": "nelder-mead", "within_windows": False})
        say.stage(None, stages[-1], final=True)
    # Put back inside the prior, a point LM left past a bound can fit worse
    # than the start (on 5 s of the real triple pendulum, c2 and c3 on their
    # lower bounds: a refit that dropped a term of 5e-6 N m lost 240 BIC
    # units).  A fit never ends worse than its start.  (Checked on the whole
    # records only: within the continuation a worse stage may still lead on
    # to a better basin.)
    theta_start = lp.to_theta({k: v for k, v in starts[0].items() if k in lp.names})
    predictions, ok = lp.predict(theta_start[None, :])
    F_start = (float(sum(np.sum((e.record.angles - p[0]) ** 2)
                         for e, p in zip(lp.experiments, predictions))) if ok[0] else np.inf)
    if F_start < F:
        values, F = dict(starts[0]), F_start
    theta = lp.to_theta({k: v for k, v in values.items() if k in lp.names})
    noise = _noise_estimate(lp, theta)
    failure = None
    for name, value in noise.items():
        low, high = lp.priors[name].bounds()
        if not low <= value <= high:
            # Residuals beyond any plausible noise: the fit failed, and the
            # noise is put back inside its prior so that the result exists.
            # Said without "outside its prior": that is kept for a value the user gave.
            found = (f"its residuals give a noise {name} of {value:.3g}, beyond the "
                     f"{low:.3g} to {high:.3g} its prior allows: the simulation does not "
                     "follow the record" if np.isfinite(value) else
                     "the simulation fails at its optimum, so its residuals give no noise "
                     "estimate")
            failure = f"{FAILED}: {found} (a wrong forcing, or a chaotic record: try --window)"
            prior = lp.priors[name]
            z_low, z_high = prior.sampled_bounds()
            z = prior.to_sampled(value) if np.isfinite(value) else 0.5 * (z_low + z_high)
            noise[name] = float(prior.to_natural(inside_bounds(z, z_low, z_high, margin=1e-3)))
    values.update(noise)
    theta = lp.to_theta({k: v for k, v in values.items() if k in lp.names})
    try:
        covariance = laplace_covariance(lp, theta)
    except RuntimeError as exc:
        # The simulation fails next to the optimum (it sits where the model
        # breaks down): no curvature there, so the priors' alone, and the
        # fit is said to have failed -- a result, not a traceback.
        covariance = np.diag([lp.priors[name].sampled_variance() for name in lp.names])
        failure = failure or (f"{FAILED}: {exc}, so it has no Laplace covariance (a wrong "
                              "forcing, a chaotic record: try --window, or a --start nearer "
                              "the rig)")
    laplace_simulations = 2 * len(difference_groups(lp, structural_index(lp))[0]) + 1
    say.done(laplace_simulations)
    total += laplace_simulations
    natural = lp.to_natural(theta)
    sigma, _ = lp.noise_model.sigma_and_ar1({k: np.atleast_1d(v) for k, v in natural.items()}, 1)
    message = "converged" if converged else "the final stage stopped at its evaluation cap"
    if failure is not None:
        converged, message = False, failure
    return FitResult(mu=lp.mu(theta), values={k: float(v) for k, v in natural.items()},
                     theta=theta, F=F, sigma=np.asarray(sigma[0], dtype=float),
                     covariance=covariance, names=list(lp.names), log_scale=lp.log_scale.copy(),
                     n_evaluations=total, converged=converged, message=message, stages=stages,
                     starts=summaries)
