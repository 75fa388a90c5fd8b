"""From misfit to cause: rank the model extensions, refit the best, measure the gain.

:func:`diagnose` takes a posterior and its fitted optimum (the baseline) and

1. tests the residuals against the noise floor of the records
   (:func:`bayespend.analysis.residuals.analyse_residuals`);
2. ranks every candidate extension and placement by a score test at the
   baseline (sensitivity regression): the sensitivity ``g`` of the predicted
   angles to the extension's coefficient, orthogonalised against the
   sensitivities to every baseline parameter, is regressed on the residuals,
   all weighted by the noise floor.  ``score = (g'r)^2 / g'g`` is the drop
   in the weighted sum of squares that a small step along the extension buys
   beyond what re-tuning the baseline parameters would; it is the score
   statistic (chi-squared with one degree of freedom under no effect, when
   the noise floor is the noise sd).  One simulation per candidate;
3. refits the ``n_confirm`` best with their coefficient free (Levenberg-
   Marquardt from the baseline optimum and the linearised estimate);
4. names a cause only when

   - the baseline shows a discrepancy (the rule of ``analyse_residuals``),
   - its refit is decisive: ``delta BIC = BIC_baseline - BIC_extended >``
     :data:`DECISIVE_BIC` (10: "very strong" on the Kass-Raftery scale), and
   - the extended model reaches the noise floor: its residuals no longer
     meet the detection rule in any channel of any record;

   the best such candidate by delta BIC is named, with the Laplace interval
   of its coefficient.  A discrepancy that no candidate removes is reported
   as unexplained, with what the residuals still show;
5. follows a forward path: after the first decisive step, scores every
   remaining candidate at the extended optimum, refits the best and keeps
   it when delta BIC > 10 against the model before it, until the residuals
   reach the noise floor or nothing more is decisive; then a backward step
   drops, once each, every kept term whose removal is not decisively worse.
   Several terms of one kind are allowed (friction in joints 2 and 3).
   A path that ends above the noise floor then searches outside the
   library (:func:`bayespend.analysis.missing_term.search_torque_terms`): functions
   of the state and the drive, each in each joint, scored by the same test
   and refitted as further steps while decisive, labelled as outside the
   physical library, followed by the backward step again;
6. measures the gain of the final model (every kept term; else the best
   single refit): delta log-likelihood, delta BIC, delta ELPD (PSIS-LOO on
   draws from each model's Laplace approximation), and the residual rms on a
   held-out later part of every record, both models fitted without it.

The misfit counts as explained only when the final model reaches the noise
floor; ``named_cause`` (kept for compatibility) is then its strongest step,
``named_causes`` every kept term, and ``unexplained`` says when the final
model still misses the floor.

Candidates are the names of :func:`bayespend.model.extensions.extension_parameters`
(``"coulomb_friction[2]"``, ``"forcing_lag"``, ...); the drive extensions are
candidates only for records with a square or sine drive.

The steps have their own modules: the candidates and the score test in
:mod:`bayespend.analysis.candidates`, the refit and its measures in
:mod:`bayespend.analysis.refit`, the forward and backward steps in
:mod:`bayespend.analysis.path_search`, and what a diagnosis found
(:class:`~bayespend.analysis.diagnosis.Diagnosis`, its causes and path) in
:mod:`bayespend.analysis.diagnosis`; this module runs them in order.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..model.extensions import parse_extension_parameter, placement
from ..inference.fit import FitResult
from ..inference.likelihood import LogPosterior
from ..inference.fit_store import FitStore, TimeLimitReached, stored_fit
from .candidates import WINDOW_STARTS, diagnosis_candidates, score_test
from .diagnosis import Cause, Diagnosis, PartialDiagnosis, window_starts_cause
from .missing_term import MAX_TERMS as MAX_OUTSIDE_TERMS
from .missing_term import search_torque_terms
from .path_search import PathSearch
from .refit import (
    DECISIVE_BIC,
    Heartbeat,
    analyse_records,
    base_log_likelihood,
    bic,
    heldout_rms,
    pooled,
    refit_candidate,
    say,
    total_log_likelihood,
    weighted_squares,
)

__all__ = ["DiagnosisInterrupted", "diagnose"]


class DiagnosisInterrupted(Exception):
    """A diagnosis stopped before its end: by Ctrl-C or its time limit.

    Attributes
    ----------
    partial : PartialDiagnosis
        What it had found.
    """

    def __init__(self, partial: PartialDiagnosis):
        super().__init__(f"the diagnosis stopped ({partial.reason}) in the stage: {partial.stage}")
        self.partial = partial


def diagnose(log_posterior: LogPosterior, baseline: FitResult | None = None, *, candidates=None,
             n_confirm=3, interval_prob=0.95, heldout_fraction=0.25, n_draws=200, seed=None,
             start=None, progress=False, max_terms=6, outside_library=True,
             max_outside_terms=MAX_OUTSIDE_TERMS, store=None, max_time=None) -> Diagnosis:
    """Find what the model gets wrong and which extension, if any, explains it.

    Parameters
    ----------
    log_posterior : LogPosterior
        The baseline model and its records.
    baseline : FitResult, optional
        Its optimum; fitted from ``start`` when not given.
    candidates : sequence of str, optional
        Extension names (``"coulomb_friction"``, all placements) or
        coefficient names (``"coulomb_friction[2]"``); every candidate of
        :func:`candidate_parameters` by default.
    n_confirm : int
        How many of the best-scoring candidates to refit.
    interval_prob : float
        Probability of the named coefficient's interval.
    heldout_fraction : float
        The later part of every record held out for the prediction check.
    n_draws : int
        Laplace draws for PSIS-LOO.
    seed : int, optional
        Of the Laplace draws.
    start : dict or array_like, optional
        Start of the baseline fit.
    progress : bool
        Report stages on stderr.
    max_terms : int
        Most terms the forward path adds from the library.
    outside_library : bool
        When the path ends above the noise floor, search for the missing
        joint torque outside the library
        (:func:`bayespend.analysis.missing_term.search_torque_terms`: some 600
        functions of the state and the drive, each in each joint, scored and
        refitted as further steps of the path), then take the backward step
        again.  It runs only where the verdict would otherwise be
        "unexplained", and costs a few seconds per round of scores on a 20 s
        record (docs/design.md §4.3).
    max_outside_terms : int
        Most terms the search outside the library adds.
    store : FitStore, optional
        Where the fits are kept (:mod:`bayespend.inference.fit_store`).  A
        diagnosis run again over the store of one that stopped takes the
        fits that finished from it and walks the same path; a store in
        memory by default.
    max_time : float, optional
        Seconds after which no further fit is begun and the fit under way
        stops at its next batch of simulations: the diagnosis stops with
        :class:`DiagnosisInterrupted`.  It sets the deadline of ``store``;
        without it, the store's own deadline holds.

    Returns
    -------
    Diagnosis

    Raises
    ------
    DiagnosisInterrupted
        On Ctrl-C (KeyboardInterrupt) or at ``max_time``, with what was found
        so far; every finished fit is in ``store``.
    """
    lp = log_posterior
    _check_arguments(interval_prob, heldout_fraction, n_confirm, max_outside_terms)
    if max_time is not None and not max_time > 0:
        raise ValueError(f"max_time must be a positive number of seconds, got {max_time!r}")
    names = diagnosis_candidates(lp, candidates)
    store = FitStore() if store is None else store
    if max_time is not None:
        store.deadline = time.monotonic() + float(max_time)
    found = {"stage": "baseline fit", "baseline": None, "ranked": [], "path": [], "timings": {}}
    try:
        with store.active(), Heartbeat(progress, lambda: found["stage"]):
            return _diagnose(lp, baseline, found, names=names, n_confirm=n_confirm,
                             interval_prob=interval_prob, heldout_fraction=heldout_fraction,
                             n_draws=n_draws, seed=seed, start=start, progress=progress,
                             max_terms=max_terms, outside_library=outside_library,
                             max_outside_terms=max_outside_terms)
    except (TimeLimitReached, KeyboardInterrupt) as exc:
        reason = "time limit" if isinstance(exc, TimeLimitReached) else "interrupted"
        say(progress, f"diagnosis stopped ({reason}) in the stage: {found['stage']}")
        raise DiagnosisInterrupted(PartialDiagnosis(
            reason=reason, stage=found["stage"], baseline=found["baseline"],
            ranked=list(found["ranked"]), path=list(found["path"]),
            interval_prob=float(interval_prob), timings=dict(found["timings"]))) from exc


def _diagnose(lp, baseline, found, *, names, n_confirm, interval_prob, heldout_fraction, n_draws,
              seed, start, progress, max_terms, outside_library, max_outside_terms):
    """The stages of :func:`diagnose`; ``found`` keeps the stage and what it found so far."""
    rng = np.random.default_rng(seed)
    timings = found["timings"]
    clock = time.perf_counter()
    baseline = _baseline_fit(lp, baseline, start, progress)
    found.update(baseline=baseline, stage="score test")
    timings["baseline_fit"] = time.perf_counter() - clock

    clock = time.perf_counter()
    analyses, _ = analyse_records(lp, baseline.theta)
    floor = pooled(analyses, "noise_floor")
    rms = pooled(analyses, "residual_rms")
    detected = any(a.discrepancy_detected for a in analyses)
    say(progress, f"residuals: rms {np.rad2deg(rms)} deg, noise floor {np.rad2deg(floor)} deg; "
                  f"discrepancy {'detected' if detected else 'not detected'}")

    search = PathSearch.start(lp, analyses, n_confirm=int(n_confirm),
                              heldout_fraction=heldout_fraction, max_terms=int(max_terms),
                              progress=progress)
    causes, failed = _scored_causes(lp, baseline, names, search)
    found.update(ranked=causes, stage="refits")
    timings["score_test"] = time.perf_counter() - clock
    say(progress, "score test: " + ", ".join(f"{c.parameter} {c.score:.3g}" for c in causes[:5]))

    clock = time.perf_counter()
    ll_base = total_log_likelihood(lp, baseline.theta)
    refitted, ranked, extended_lps = _first_refits(lp, baseline, causes, names, search, ll_base,
                                                   floor, int(n_confirm), progress)
    timings["refits"] = time.perf_counter() - clock

    clock = time.perf_counter()
    found.update(ranked=ranked, stage="path")
    first_state = search.state(lp, baseline, [], analyses, step=0, cause=None)
    path = [first_state]
    found["path"] = path  # the forward step appends to it
    final, removed, outside = first_state, [], None
    if detected:
        final = search.forward(first_state, names, path, first_refits=(refitted, extended_lps))
        final = search.backward(final, removed, path)
    timings["path"] = time.perf_counter() - clock
    if detected and outside_library and not final.reaches_noise_floor:
        clock = time.perf_counter()
        found["stage"] = "outside the library"
        final, outside = _search_outside_library(search, final, path, removed, max_outside_terms,
                                                 progress)
        timings["outside_library"] = time.perf_counter() - clock

    chosen = [step for step in path[1:] if step.parameter in final.chosen]
    named = None
    if detected and chosen and final.reaches_noise_floor:
        named = max(chosen, key=lambda step: step.delta_bic).cause
    unexplained = detected and not final.reaches_noise_floor

    clock = time.perf_counter()
    found["stage"] = "gain"
    extension = _gain_model(final, chosen, refitted, extended_lps)
    gain = _gain(lp, baseline, ll_base, first_state, final, chosen, extension, n_draws=n_draws,
                 rng=rng, heldout_fraction=heldout_fraction, progress=progress)
    timings["gain"] = time.perf_counter() - clock

    gain_model, gain_fit, gain_analyses = ((None, None, None) if extension is None else
                                           (extension.model, extension.fit, extension.analyses))
    return Diagnosis(baseline=baseline, analyses=analyses, noise_floor=floor, residual_rms=rms,
                     discrepancy_detected=detected, ranked=ranked, named=named,
                     unexplained=unexplained, gain=gain, extended=gain_model,
                     interval_prob=float(interval_prob), heldout_fraction=float(heldout_fraction),
                     criterion=_criterion(analyses[0].rule), timings=timings, path=path,
                     final=final, removed=removed, outside=outside,
                     failed=sorted(search.failed | set(failed)),
                     rejected=list(search.rejected),
                     extended_fit=gain_fit,
                     extended_analyses=gain_analyses)


def _check_arguments(interval_prob, heldout_fraction, n_confirm, max_outside_terms):
    """Raise ValueError for an argument of :func:`diagnose` out of its range."""
    if not 0 < interval_prob < 1:
        raise ValueError(f"interval_prob must lie in (0, 1), got {interval_prob!r}")
    if not 0 < heldout_fraction < 0.5:
        raise ValueError(f"heldout_fraction must lie in (0, 0.5), got {heldout_fraction!r}")
    if int(n_confirm) != n_confirm or n_confirm < 1:
        raise ValueError(f"n_confirm must be a positive integer, got {n_confirm!r}")
    if int(max_outside_terms) != max_outside_terms or max_outside_terms < 0:
        raise ValueError(f"max_outside_terms must be a non-negative integer, got "
                         f"{max_outside_terms!r}")


def _baseline_fit(lp, baseline, start, progress) -> FitResult:
    """``baseline``, checked against ``lp``; fitted from ``start`` when None."""
    if baseline is None:
        say(progress, "fitting the baseline model ...")
        return stored_fit(lp, start)
    if list(baseline.names) != list(lp.names):
        raise ValueError("baseline was fitted with other parameters than log_posterior has")
    return baseline


def _scored_causes(lp, baseline, names, search):
    """The candidates ``names`` (less :data:`WINDOW_STARTS`) scored at the baseline, best first.

    Also returns the candidates the score test skipped (a simulation failed).
    """
    scores, _, failed = score_test(lp, baseline, [n for n in names if n != WINDOW_STARTS],
                                   search.weights)
    causes = [Cause(parameter=name, effect=effect,
                    where=placement(effect, parse_extension_parameter(name, lp.n_links)[1]),
                    score=drop, estimate=estimate,
                    explained_fraction=min(drop / search.misfit, 1.0))
              for name, effect, drop, estimate in scores]
    causes.sort(key=lambda c: -c.score)
    return causes, failed


def _first_refits(lp, baseline, causes, names, search, ll_base, floor, n_confirm, progress):
    """Refit the ``n_confirm`` best ``causes`` at the baseline, and :data:`WINDOW_STARTS` if named.

    Each refitted cause gets its refit, delta log-likelihood and delta BIC
    (against the baseline), residual analyses and explained fraction.

    Returns
    -------
    refitted : list of Cause
        The refitted causes, best delta BIC first.
    ranked : list of Cause
        ``refitted``, then the others by score.
    extended_lps : dict
        Parameter -> the model its refit was fitted in.
    """
    extended_lps = {}
    group = [window_starts_cause()] if WINDOW_STARTS in names else []
    for cause in causes[:n_confirm] + group:
        if cause.score <= 0:
            continue
        extended, result = refit_candidate(lp, baseline, cause, progress, floor)
        ll = total_log_likelihood(extended, result.theta)
        before = base_log_likelihood(lp, ll_base, result, cause.parameter)
        cause.refit = result
        cause.delta_log_likelihood = ll - before
        cause.delta_bic = float(bic(lp, before) - bic(extended, ll))
        cause.analyses, _ = analyse_records(extended, result.theta)
        after = weighted_squares(cause.analyses, "residual_rms", search.weights)
        cause.explained_fraction = float(np.clip((search.total - after) / search.misfit, 0.0, 1.0))
        extended_lps[cause.parameter] = extended
    causes += group
    refitted = sorted([c for c in causes if c.refit is not None], key=lambda c: -c.delta_bic)
    ranked = refitted + [c for c in causes if c.refit is None]
    return refitted, ranked, extended_lps


def _search_outside_library(search, final, path, removed, max_outside_terms, progress):
    """The path continued outside the library, and the backward step again if it added a term.

    Returns the final model and the search's :class:`~bayespend.analysis.missing_term.TorqueSearch`.
    """
    say(progress, "outside the library: scoring torque terms in every joint ...")
    final, outside = search_torque_terms(search, final, path, max_terms=max_outside_terms)
    say(progress, f"outside the library: {outside.n_candidates} candidates, "
                  f"{len(outside.failed)} failed, added {outside.added or 'nothing'} "
                  f"({outside.stopped})")
    if outside.added:
        final = search.backward(final, removed, path)
    return final, outside


@dataclass
class _GainModel:
    """The model whose gain is measured: posterior, optimum, term, residuals, log-likelihood."""

    model: LogPosterior
    fit: FitResult
    name: str
    analyses: list
    log_likelihood: float


def _gain_model(final, chosen, refitted, extended_lps) -> _GainModel | None:
    """The final model when the path kept a term, else the best single refit, else None."""
    if chosen:
        strongest = max(chosen, key=lambda step: step.delta_bic)
        return _GainModel(final.model, final.fit, strongest.parameter, final.analyses,
                          final.log_likelihood)
    if refitted:
        gain_cause = refitted[0]
        gain_model = extended_lps[gain_cause.parameter]
        return _GainModel(gain_model, gain_cause.refit, gain_cause.parameter,
                          gain_cause.analyses,
                          total_log_likelihood(gain_model, gain_cause.refit.theta))
    return None


def _gain(lp, baseline, ll_base, first_state, final, chosen, extension, *, n_draws, rng,
          heldout_fraction, progress) -> dict:
    """The gain of ``extension`` over the baseline: :attr:`Diagnosis.gain`, all None without one."""
    gain = {"extension": None, "extensions": [], "delta_log_likelihood": None,
            "delta_bic": None, "delta_elpd": None, "heldout_rms_before": None,
            "heldout_rms_after": None}
    if extension is None:
        return gain
    gain_model, gain_fit, gain_name = extension.model, extension.fit, extension.name
    ll_gain = extension.log_likelihood
    say(progress, f"gain of {', '.join(final.chosen) or gain_name}: ELPD and held-out "
                  "prediction ...")
    elpd_base = _elpd(lp, baseline, n_draws, rng)
    elpd_ext = _elpd(gain_model, gain_fit, n_draws, rng)
    after = (final.heldout_rms if chosen
             else heldout_rms(gain_model, gain_fit.values, heldout_fraction))
    gain.update(
        extension=gain_name, extensions=list(final.chosen) or [gain_name],
        delta_log_likelihood=float(ll_gain - ll_base),
        delta_bic=float(bic(lp, ll_base) - bic(gain_model, ll_gain)),
        delta_elpd=(None if elpd_base is None or elpd_ext is None
                    else float(elpd_ext["elpd_loo"] - elpd_base["elpd_loo"])),
        heldout_rms_before=first_state.heldout_rms.tolist(),
        heldout_rms_after=np.asarray(after).tolist())
    return gain


def _criterion(rule) -> str:
    """:attr:`Diagnosis.criterion`: the naming rule, with the detection ``rule`` of the residuals."""
    return (f"add a term only when its refit gains delta BIC > {DECISIVE_BIC:g} over the "
            "model before it, stop when the residuals pass the detection rule "
            f"({rule}) in every channel or no candidate is decisive, keep "
            "only steps that predict the held-out end of the records better, then "
            f"drop every term whose removal costs delta BIC <= {DECISIVE_BIC:g}; the "
            "misfit is explained only when the final model reaches the noise floor")


def _elpd(lp, result, n_draws, rng):
    """PSIS-LOO elpd from draws of the Laplace approximation at ``result``."""
    from ..sampling.posterior import loo_draws

    draws = rng.multivariate_normal(result.theta, result.covariance, size=n_draws)
    draws = draws[np.isfinite(lp.log_prior(draws))]
    pointwise = lp.log_likelihood_pointwise(draws)
    finite = np.all([np.all(np.isfinite(p), axis=1) for p in pointwise.values()], axis=0)
    if finite.sum() < 20:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # high Pareto k is reported, not warned
        return loo_draws({k: v[finite] for k, v in pointwise.items()})
