"""What a diagnosis can try, and the score test that ranks it.

The candidates of :func:`bayespend.analysis.discrepancy.diagnose` are the
coefficients of the model extensions (:func:`candidate_parameters`) and
:data:`WINDOW_STARTS`, the start states of the windows after the first;
:func:`diagnosis_candidates` turns what a user names into them.  The score
test (:func:`score_test`) ranks the coefficients at an optimum with one
simulation per candidate, before any refit.  Its own module, as it is what
both the first ranking of :func:`~bayespend.analysis.discrepancy.diagnose`
and every forward step of its path
(:class:`~bayespend.analysis.path_search.PathSearch`) start from, and it
knows nothing of refits or of their results.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..model.extensions import (
    extension_parameters,
    get_effect,
    parse_extension_parameter,
)
from ..model.torque_terms import is_torque_term
from ..inference.laplace import sensitivities
from ..model.forcing import PeriodicDrive
from ..inference.likelihood import LogPosterior
from ..simulation.simulate import DEFAULT_MAX_STEP

__all__ = ["WINDOW_STARTS", "candidate_parameters", "diagnosis_candidates", "in_model",
           "score_test", "values_for", "with_free", "with_window_starts"]

#: The candidate that is not a model term: the start state of every window
#: after the first, estimated instead of read off the record (the likelihood's
#: own ``window_states="estimate"``), one candidate for all of them.  On the
#: whole real triple pendulum (33.8 s in windows of 1.13 s) estimating them
#: took F from 0.144 to 0.0216 rad^2.  It has no cheap score: while it is not
#: in the model, every round of the path refits it beside the best by score.
WINDOW_STARTS = "window_starts"


def _window_starts_candidate(lp) -> bool:
    """Whether some record has windows after the first whose starts are read off it."""
    return any(len(e.window_starts) > 1 and e.window_states == "record" for e in lp.experiments)


def with_window_starts(lp, free: bool) -> LogPosterior:
    """``lp`` with the starts of the windows after the first estimated (``free``) or read off."""
    experiments = [dataclasses.replace(e, window_states="estimate" if free else "record")
                   if len(e.window_starts) > 1 else e for e in lp.experiments]
    return lp.derive(experiments=experiments)


def in_model(lp, name) -> bool:
    """Whether candidate ``name`` (a coefficient, or :data:`WINDOW_STARTS`) is free in ``lp``."""
    if name == WINDOW_STARTS:
        windowed = any(len(e.window_starts) > 1 for e in lp.experiments)
        return windowed and not _window_starts_candidate(lp)
    return name in lp.extension_names


def candidate_parameters(log_posterior: LogPosterior, effects=None) -> list[str]:
    """The extension coefficients a diagnosis of ``log_posterior`` can try.

    Every placement of every extension in ``effects`` (all by default), less
    those already free, and the drive extensions only when some record has a
    square or sine drive (``forcing_delay`` only with drives at two or more
    frequencies), the start errors only for a single record whose start is
    read off it or given, and not the effects that mean nothing on a joint or
    channel that turns over (``Effect.on_turning_joint``) there.  Torque
    terms outside the library
    (:func:`bayespend.model.torque_terms.register_torque_term`) are candidates only
    when named in ``effects``.
    """
    lp = log_posterior
    driven = any(isinstance(e.forcing, PeriodicDrive) for e in lp.experiments)
    # A clock offset is a phase shift 2 pi freq dt: with one drive frequency
    # it is forcing_phase exactly, and only records at several tell them apart.
    frequencies = {e.forcing.freq for e in lp.experiments if isinstance(e.forcing, PeriodicDrive)}
    compiled = all(e.forcing.compiled for e in lp.experiments if isinstance(e.forcing, PeriodicDrive))
    # Joints and channels whose angle turns over in some record: a stiffness
    # or a gain on an unwrapped angle means nothing there.
    turning = {"joint": {j for e in lp.experiments for j in e.record.turning_joints},
               "channel": {i for e in lp.experiments for i in e.record.turning_links}}
    # A start error corrects the start a record is read off or given: not a
    # start at rest, nor an estimated one; and one record's, as the
    # coefficients are shared by the records of a posterior.
    start = lp.experiments[0].initial_state
    given_start = len(lp.experiments) == 1 and (not isinstance(start, str) or start == "record")
    names = []
    for name in extension_parameters(lp.n_links, effects):
        effect, index = parse_extension_parameter(name, lp.n_links)
        record = get_effect(effect)
        if (record.needs_periodic_drive and not driven
                or record.needs_compiled_drive and not compiled):
            continue
        if record.placed_on == "start" and not given_start:
            continue
        if (not record.on_turning_joint and index is not None
                and index + 1 in turning.get(record.placed_on, ())):
            continue
        if effects is None and is_torque_term(effect):
            continue  # found by the out-of-library search, not a library candidate
        if effect == "forcing_delay" and len(frequencies) < 2:
            continue
        if name not in lp.extension_names:
            names.append(name)
    return names


def with_free(lp, names, *, refit=False) -> LogPosterior:
    """``lp`` with the candidates ``names`` free, beside the extensions already free in it.

    ``[WINDOW_STARTS]`` alone frees the starts of the windows after the first
    instead.  With ``refit``, the simulation's largest step is cut to the
    ``refit_max_step`` of any candidate's effect that sets one.
    """
    if list(names) == [WINDOW_STARTS]:
        return with_window_starts(lp, True)
    max_step = lp.max_step
    if refit:
        for name in names:
            step = get_effect(parse_extension_parameter(name, lp.n_links)[0]).refit_max_step
            if step is not None:
                max_step = min(step, max_step or DEFAULT_MAX_STEP)
    return lp.derive(free_extensions=list(lp.extension_names) + list(names), max_step=max_step)


def values_for(lp, values):
    """The entries of ``values`` that are free parameters of ``lp`` (not fixed in it)."""
    return {k: v for k, v in values.items() if k in lp.names_all and k not in lp.fixed}


#: Candidates simulated per batch of the score test.  Every simulation of a
#: batch visits every candidate's term at each right-hand side (those at zero
#: are skipped, but visited), so hundreds at once cost more than their share:
#: 630 torque terms took 16 s in one batch, 11 s in batches of 100.
_SCORE_BATCH = 64


def score_test(lp, baseline, candidates, weights):
    """Score, linearised estimate and sum-of-squares drop of each candidate at the baseline.

    Returns
    -------
    results : list of (name, effect, drop, estimate)
        For the candidates whose simulations ran, in the order given.
    rss : float
        Weighted residual sum of squares at the baseline.
    failed : list of str
        Candidates skipped because a simulation a secant step away failed.
    """
    theta = baseline.theta
    _, jacobians = sensitivities(lp, theta)
    residuals = lp.residuals(theta)
    w = np.concatenate([np.broadcast_to(weights, r.shape).ravel() for r in residuals])
    r = w * np.concatenate([x.ravel() for x in residuals])
    J = w[:, None] * np.concatenate([j.reshape(-1, j.shape[-1]) for j in jacobians])
    q, _ = np.linalg.qr(J)
    r_perp = r - q @ (q.T @ r)

    results, failed = [], []
    for first in range(0, len(candidates), _SCORE_BATCH):
        batch = candidates[first:first + _SCORE_BATCH]
        wide = with_free(lp, batch)
        origin = wide.to_theta(values_for(wide, baseline.values))
        points, rows = [origin], []
        for name in batch:
            effect = get_effect(parse_extension_parameter(name, lp.n_links)[0])
            i = wide.names.index(name)
            # One-sided for an effect that cannot be negative; and for a torque
            # term outside the library, one of hundreds, whose coefficient
            # enters the equations linearly: the forward difference is within
            # 0.3 % of the central one (the median over the library on the
            # reference record; 12 % for a term 98 % in the model's span),
            # and costs one simulation instead of two.
            one_sided = effect.non_negative or is_torque_term(effect.name)
            steps = ([effect.secant_step, *effect.wide_secant_steps] if one_sided
                     else [effect.secant_step, -effect.secant_step])
            for step in steps:
                point = origin.copy()
                point[i] += step
                points.append(point)
            rows.append((name, effect, len(points) - len(steps), steps, one_sided))
        predictions, ok = wide.predict(np.array(points))
        if not ok[0]:
            raise RuntimeError("the simulation at the baseline failed")
        flat = np.concatenate([p.reshape(p.shape[0], -1) for p in predictions], axis=1)
        for name, effect, k, steps, one_sided in rows:
            if not ok[k:k + len(steps)].all():
                failed.append(name)
                continue
            if one_sided:
                secants = [(flat[k + m] - flat[0]) / step for m, step in enumerate(steps)]
            else:
                secants = [(flat[k] - flat[k + 1]) / (2 * steps[0])]
            # Of several secants (a friction's wide ones), the one that explains most.
            drop, estimate = max((_secant_drop(w * g, q, r_perp, effect.non_negative)
                                  for g in secants), key=lambda pair: pair[0])
            results.append((name, effect.name, drop, estimate))
    return results, float(r @ r), failed


def _secant_drop(g, q, r_perp, non_negative):
    """Sum-of-squares drop and estimate of one secant ``g``, beside the parameters (basis ``q``)."""
    g_perp = g - q @ (q.T @ g)
    gg = float(g_perp @ g_perp)
    gr = float(g_perp @ r_perp)
    estimate = gr / gg if gg > 0 else 0.0
    if non_negative and estimate < 0:
        return 0.0, 0.0  # one-sided: the effect cannot be negative
    return (gr * gr / gg if gg > 0 else 0.0), estimate


def diagnosis_candidates(lp, candidates=None) -> list[str]:
    """What a diagnosis tries: extension coefficients, and :data:`WINDOW_STARTS` where it can.

    The candidates of :func:`~bayespend.analysis.discrepancy.diagnose`.

    Parameters
    ----------
    lp : LogPosterior
    candidates : str or sequence of str, optional
        Effects (every placement), coefficients or :data:`WINDOW_STARTS`;
        comma-separated in a string.  All of :func:`candidate_parameters`
        and :data:`WINDOW_STARTS` (where some record has windows after the
        first whose starts are read off it) by default.

    Raises
    ------
    ValueError
        A candidate that cannot be one here, or none given.
    """
    available = candidate_parameters(lp)
    group = [WINDOW_STARTS] if _window_starts_candidate(lp) else []
    if candidates is None:
        return available + group
    if isinstance(candidates, str):
        candidates = [c for c in candidates.split(",") if c.strip()]
    names = []
    for item in candidates:
        item = item.strip()
        if item == WINDOW_STARTS:
            if not group:
                raise ValueError(f"{WINDOW_STARTS} cannot be a candidate here (no record has "
                                 "windows after the first whose starts are read off it)")
            names += [item] if item not in names else []
            continue
        if "[" in item or item in ("forcing_lag", "forcing_phase"):
            parse_extension_parameter(item, lp.n_links)  # names the valid choices if wrong
            chosen = [item]
        else:
            chosen = extension_parameters(lp.n_links, [item])
        missing = [c for c in chosen if c not in available]
        if missing:
            raise ValueError(f"{', '.join(missing)} cannot be a candidate here (already free, or "
                             "a drive extension without a square or sine drive)")
        names += [c for c in chosen if c not in names]
    if not names:
        raise ValueError("no candidates given")
    return names
