"""The Laplace approximation of the posterior at a point: sensitivities, information, covariance.

At the optimum of :func:`bayespend.inference.fit.fit` (and wherever else a
curvature is asked for: the identifiability analysis, the diagnosis's score
test) the posterior is approximated in the sampling space by a Gaussian:
Gauss-Newton curvature ``J^T Sigma^-1 J`` from finite-difference simulator
sensitivities (whitened for AR(1) noise), the exact curvature of the noise
parameters, and the curvature of a Gaussian with each prior's variance (which
keeps directions the data do not determine at their prior width).

Its own module because it is a question asked of a posterior at any point,
not a step of the search for the optimum: the fit uses it once, at its end,
and :mod:`bayespend.analysis` asks it of fits it did not make.
"""

from __future__ import annotations

import numpy as np

__all__ = ["difference_groups", "fisher_information", "laplace_covariance", "sensitivities",
           "structural_index"]


def structural_index(log_posterior):
    """Indices of the free parameters that change the simulation (not the noise).

    Parameters
    ----------
    log_posterior : LogPosterior

    Returns
    -------
    ndarray of int, shape (d,)
        Entries of the sampling-space point ``theta`` that are not noise
        parameters, in order.
    """
    return np.array([i for i, name in enumerate(log_posterior.names)
                     if name not in log_posterior.noise_names], dtype=int)


def difference_groups(log_posterior, index):
    """Columns of a finite-difference Jacobian that one simulation can perturb together.

    Parameters whose samples (:meth:`LogPosterior.sample_spans`) do not
    overlap move disjoint parts of the prediction, so one simulation with
    all of them stepped gives each its own column exactly (the kernel's
    lanes are independent).  Windows' estimated start states are the case:
    a record in ``W`` windows of ``2 n`` states needs ``2 n`` simulations
    for them, not ``2 n W``.  Greedy interval colouring, in the order of
    the spans.

    Parameters
    ----------
    log_posterior : LogPosterior
    index : ndarray of int, shape (d,)
        Entries of ``theta`` that are differenced.

    Returns
    -------
    groups : list of ndarray of int
        Positions within ``index``, each group simulated once.
    spans : list
        The span of each position: ``(experiment, first, stop)``, or None
        for every sample.
    """
    every = log_posterior.sample_spans()
    spans = [every[i] for i in index]
    groups = [[k] for k, span in enumerate(spans) if span is None]
    local = sorted((k for k, span in enumerate(spans) if span is not None),
                   key=lambda k: (spans[k][0], spans[k][1], k))
    reach = []  # per local group: experiment -> end of its last span there
    local_groups = []
    for k in local:
        experiment, first, stop = spans[k]
        for members, ends in zip(local_groups, reach):
            if ends.get(experiment, 0) <= first:
                members.append(k)
                ends[experiment] = stop
                break
        else:
            local_groups.append([k])
            reach.append({experiment: stop})
    return [np.array(g, dtype=int) for g in groups + local_groups], spans


def sensitivities(log_posterior, theta, *, step=1e-5):
    """Derivatives of the simulated angles with respect to the structural parameters.

    Central differences in the sampling space, all in one batch: two
    simulations per group of :func:`difference_groups` (parameters that
    move disjoint samples, such as windows' start states, share them).

    Parameters
    ----------
    log_posterior : LogPosterior
    theta : array_like, shape (n_dim,)
    step : float
        Difference step in the sampling space (relative for log-scale entries).

    Returns
    -------
    index : ndarray of int, shape (d,)
        Which entries of ``theta`` the columns belong to.
    jacobians : list of ndarray, shape (n_samples, n_links, d)
        One per experiment.
    """
    lp = log_posterior
    theta = np.asarray(theta, dtype=float)
    index = structural_index(lp)
    groups, spans = difference_groups(lp, index)
    plus = np.full(len(groups), float(step))
    minus = np.full(len(groups), float(step))
    points = np.repeat(theta[None, :], 2 * len(groups), axis=0)
    for g, members in enumerate(groups):
        points[2 * g, index[members]] += step
        points[2 * g + 1, index[members]] -= step
    predictions, ok = lp.predict(points)
    failed = ~ok.reshape(-1, 2)
    if failed.any():
        # A coefficient at the edge of what the model allows (a friction
        # fitted to zero): a one-sided difference there.  Only there -- a
        # central difference keeps the exact symmetries of the equations
        # (a free swing's invariance to the scale of mu) to second order.
        redo = np.flatnonzero(failed.any(axis=1))
        for g in redo:
            side = 0 if failed[g, 0] else 1
            points[2 * g + side] = theta
            (plus if side == 0 else minus)[g] = 0.0
        rows = np.concatenate([2 * redo, 2 * redo + 1])
        again, ok_again = lp.predict(points[rows])
        if not ok_again.all():
            raise RuntimeError("a simulation failed within a finite-difference step of the optimum")
        for p, q in zip(predictions, again):
            p[rows] = q
    width = plus + minus
    jacobians = [np.zeros(p.shape[1:] + (index.size,)) for p in predictions]
    for g, members in enumerate(groups):
        for k in members:
            if spans[k] is None:
                for J, p in zip(jacobians, predictions):
                    J[..., k] = (p[2 * g] - p[2 * g + 1]) / width[g]
            else:
                experiment, first, stop = spans[k]
                p = predictions[experiment]
                jacobians[experiment][first:stop, :, k] = (
                    (p[2 * g, first:stop] - p[2 * g + 1, first:stop]) / width[g])
    return index, jacobians


def fisher_information(log_posterior, theta, *, step=1e-5) -> np.ndarray:
    """Gauss-Newton information of the data alone (no prior) at ``theta``.

    ``J^T Sigma^-1 J`` over all records from the finite-difference simulator
    sensitivities (:func:`sensitivities`; time-whitened for
    AR(1) noise), plus the exact curvature of the log-likelihood in the
    noise parameters; the structural-noise cross terms are zero (their
    expectation vanishes), as in the Laplace approximation.

    :func:`laplace_covariance` adds the prior's curvature to it and inverts.

    Parameters
    ----------
    log_posterior : LogPosterior
    theta : array_like, shape (n_dim,)
        Sampling-space point, normally the optimum.
    step : float
        Finite-difference step in the sampling space.

    Returns
    -------
    ndarray, shape (n_dim, n_dim)
        Symmetric positive semi-definite, in the sampling space.
    """
    lp = log_posterior
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (lp.n_dim,):
        raise ValueError(f"theta must have shape ({lp.n_dim},), got {theta.shape}")
    info = np.zeros((lp.n_dim, lp.n_dim))
    index, jacobians = sensitivities(lp, theta, step=step)
    noise = lp.noise_model
    sigma, ar1 = noise.sigma_and_ar1(lp.to_natural(theta[None, :]), 1)
    sigma = sigma[0]
    for e, J in zip(lp.experiments, jacobians):
        # Whitened along time: the AR(1) innovations are independent (white noise: as is).
        white, _ = noise.whiten(J[None], e.record.times, ar1)
        flat = (white[0] / sigma[None, :, None]).reshape(-1, index.size)
        info[np.ix_(index, index)] += flat.T @ flat
    noise_index = [i for i, name in enumerate(lp.names) if name in lp.noise_names]
    if noise_index:
        info[np.ix_(noise_index, noise_index)] += _noise_curvature(lp, theta, noise_index)
    return 0.5 * (info + info.T)


def laplace_covariance(log_posterior, theta, *, step=1e-5):
    """Laplace (inverse curvature) covariance of the posterior at ``theta``.

    The data's information (:func:`fisher_information`) plus, on the
    diagonal, the curvature of a Gaussian with each prior's variance in the
    sampling space (:meth:`bayespend.model.priors.Prior.sampled_variance`).

    Parameters
    ----------
    log_posterior : LogPosterior
    theta : array_like, shape (n_dim,)
        Near the optimum.

    Returns
    -------
    ndarray, shape (n_dim, n_dim)
    """
    lp = log_posterior
    precision = fisher_information(lp, theta, step=step)
    precision[np.diag_indices(lp.n_dim)] += [1.0 / lp.priors[n].sampled_variance()
                                             for n in lp.names]
    covariance = np.linalg.inv(precision)
    return 0.5 * (covariance + covariance.T)


def _noise_curvature(lp, theta, noise_index, h=1e-3):
    """Minus the Hessian of the log-likelihood in the noise parameters (central differences).

    The residuals do not depend on the noise parameters, so one simulation
    serves every point.
    """
    residuals = lp.residuals(theta)
    noise = lp.noise_model

    def loglik(point):
        sigma, ar1 = noise.sigma_and_ar1(lp.to_natural(point[None, :]), 1)
        return sum(noise.log_likelihood_pointwise(r[None], e.record.times, sigma, ar1).sum()
                   for r, e in zip(residuals, lp.experiments))

    m = len(noise_index)
    # The diagonal terms step 2 h: an ar1 near 1 gets a step that keeps it below 1.
    steps = [min(h, 0.25 * (1.0 - theta[i])) if lp.names[i] == "ar1" else h for i in noise_index]
    hess = np.zeros((m, m))
    for a in range(m):
        for b in range(a, m):
            total = 0.0
            for sa, sb, sign in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):
                point = theta.copy()
                point[noise_index[a]] += sa * steps[a]
                point[noise_index[b]] += sb * steps[b]
                total += sign * loglik(point)
            hess[a, b] = hess[b, a] = total / (4 * steps[a] * steps[b])
    return -hess
