"""The path of a diagnosis: forward steps of decisive refits, then the backward step.

:class:`PathSearch` holds what the steps share (the noise-floor weights and
the baseline's misfit) and takes them: :meth:`PathSearch.forward` scores the
remaining candidates at the current optimum, refits the best and keeps the
most decisive refit that also predicts the held-out end better, until none
is (at the noise floor's estimate, once more: docs/design.md §4.3);
:meth:`PathSearch.backward` drops every
kept term whose removal is not decisively worse.  Its own module, public,
since the search outside the library
(:func:`bayespend.analysis.missing_term.search_torque_terms`) takes the same
steps over its own candidates.
"""

from __future__ import annotations

import numpy as np

from ..model.extensions import parse_extension_parameter, placement
from ..inference.fit_store import stored_fit
from ..inference.prior_bounds import widen_default_bounds
from .candidates import WINDOW_STARTS, in_model, score_test, values_for, with_window_starts
from .diagnosis import Cause, PathStep, window_starts_cause
from .refit import (
    DECISIVE_BIC,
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

__all__ = ["PathSearch"]

#: Below this share of the residual sum of squares, the misfit beyond the
#: noise floor is taken as no misfit when computing explained fractions.
_MIN_MISFIT_SHARE = 0.05


class PathSearch:
    """The forward and backward steps of a diagnosis, sharing its weights and misfit.

    Those of :func:`~bayespend.analysis.discrepancy.diagnose`.  Public so that
    the search outside the library
    (:func:`bayespend.analysis.missing_term.search_torque_terms`) runs the same
    steps over its own candidates.

    Parameters
    ----------
    lp : LogPosterior
        The baseline model.
    weights : ndarray, shape (n_links,)
        Inverse noise floor per channel (1/rad).
    total, misfit : float
        The baseline's weighted sum of squares, and its part beyond the noise floor.
    n_confirm : int
        Candidates refitted per forward step, the best by score.
    heldout_fraction : float
    max_terms : int
        Most terms a forward step may bring the model to, unless it is told otherwise.
    progress : bool

    Attributes
    ----------
    failed : set of str
        Candidates the score tests skipped: a simulation a secant step away failed.
    rounds : int
        Score tests run by the forward steps.
    stopped : str
        Why the last forward run stopped: ``"noise floor"``, ``"nothing
        decisive"``, ``"held-out worse"`` (every decisive refit predicted the
        held-out end worse), ``"max terms"`` or ``"no candidates"``.
    rejected : list of dict
        Decisive refits not kept because they predicted the held-out end
        worse (:meth:`predicts_better`): ``parameter``, ``after_step``,
        ``delta_bic``, ``heldout_rms``.
    """

    def __init__(self, lp, *, weights, total, misfit, n_confirm, heldout_fraction, max_terms,
                 progress):
        self.lp, self.weights = lp, weights
        self.total, self.misfit = total, misfit
        self.n_confirm, self.heldout_fraction = n_confirm, heldout_fraction
        self.max_terms, self.progress = max_terms, progress
        self.failed, self.rounds, self.stopped = set(), 0, ""
        self.rejected = []

    @classmethod
    def start(cls, lp, analyses, *, n_confirm=3, heldout_fraction=0.25, max_terms=6,
              progress=False) -> "PathSearch":
        """The search from the baseline ``lp`` whose residuals are ``analyses`` (one per record).

        The weights are the inverse noise floor, pooled over the records;
        the misfit is the weighted sum of squares beyond the floor's (at
        least a twentieth of the sum, so that fractions of it stay finite).
        """
        floor = pooled(analyses, "noise_floor")
        rms = pooled(analyses, "residual_rms")
        weights = 1.0 / np.maximum(floor, 1e-9 * np.max(rms))
        total = weighted_squares(analyses, "residual_rms", weights)
        misfit = max(total - weighted_squares(analyses, "noise_floor", weights),
                     _MIN_MISFIT_SHARE * total)
        return cls(lp, weights=weights, total=total, misfit=misfit, n_confirm=n_confirm,
                   heldout_fraction=heldout_fraction, max_terms=max_terms, progress=progress)

    def state(self, model, result, chosen, analyses, *, step, cause, delta_bic=None):
        ll = total_log_likelihood(model, result.theta)
        after = weighted_squares(analyses, "residual_rms", self.weights)
        floor, rms = pooled(analyses, "noise_floor"), pooled(analyses, "residual_rms")
        return PathStep(step=step, parameter=None if cause is None else cause.parameter,
                        chosen=list(chosen), model=model, fit=result, analyses=analyses,
                        log_likelihood=ll, bic=float(bic(model, ll)), delta_bic=delta_bic,
                        explained_fraction=float(np.clip((self.total - after) / self.misfit,
                                                         0.0, 1.0)),
                        residual_rms=rms,
                        heldout_rms=heldout_rms(model, result.values, self.heldout_fraction),
                        misfit=float(np.sqrt(np.mean((rms / floor) ** 2))), cause=cause)

    def _refits(self, state, remaining, min_score=0.0):
        """Score the remaining candidates at ``state``'s optimum and refit the best.

        :data:`WINDOW_STARTS`, unscored, is refitted beside them while it remains.
        A candidate whose score (the drop of the weighted sum of squares it
        promises, about chi-squared units) is ``min_score`` or less is not refitted.
        """
        group = [window_starts_cause()] if WINDOW_STARTS in remaining else []
        remaining = [name for name in remaining if name != WINDOW_STARTS]
        scores, _, failed = score_test(state.model, state.fit, remaining, self.weights)
        self.failed.update(failed)
        self.rounds += 1
        if failed:
            say(self.progress, f"  {len(failed)} candidates skipped: a simulation failed")
        causes = sorted((Cause(parameter=name, effect=effect,
                               where=placement(effect, parse_extension_parameter(
                                   name, self.lp.n_links)[1]),
                               score=drop, estimate=estimate,
                               explained_fraction=min(drop / self.misfit, 1.0))
                         for name, effect, drop, estimate in scores), key=lambda c: -c.score)
        models = {}
        for cause in causes[:self.n_confirm] + group:
            if cause.score <= min_score:
                continue
            model, result = refit_candidate(state.model, state.fit, cause, self.progress,
                                            1.0 / self.weights)
            ll = total_log_likelihood(model, result.theta)
            before = base_log_likelihood(state.model, state.log_likelihood, result,
                                          cause.parameter)
            cause.refit = result
            cause.delta_log_likelihood = ll - before
            cause.delta_bic = float(bic(state.model, before) - bic(model, ll))
            cause.analyses, _ = analyse_records(model, result.theta)
            if any(cause is g for g in group):
                after = weighted_squares(cause.analyses, "residual_rms", self.weights)
                cause.explained_fraction = float(np.clip((self.total - after) / self.misfit, 0, 1))
            models[cause.parameter] = model
        return [c for c in causes + group if c.refit is not None], models

    def forward(self, state, candidates, path, *, first_refits=None, max_terms=None):
        """Add the most decisive candidate while one is decisive and predicts better.

        Above the noise floor, and once more at it: the floor is an estimate
        with its own error (docs/design.md §4.3), so the search stops at the
        floor only when no refit there is decisive and predicts better.

        Of the refits decisive by delta BIC, the best that also predicts the
        held-out end better (:meth:`predicts_better`) is kept, so that
        held-out rms falls at every kept step.  ``max_terms`` (default: the
        search's) bounds the number of chosen terms.
        """
        max_terms = self.max_terms if max_terms is None else max_terms
        while True:
            remaining = [name for name in candidates if not in_model(state.model, name)]
            # At the floor estimate the path looks once more: the estimate
            # has its own error (about 1.1/sqrt(n) of it, for fourth
            # differences), and a weak effect beside strong ones can sit
            # within it while its refit is still decisive.
            at_floor = state.reaches_noise_floor and state.step > 0
            self.stopped = ("max terms" if len(state.chosen) >= max_terms
                            else "no candidates" if not remaining
                            else "noise floor" if state.reaches_noise_floor and not at_floor
                            else "")
            if self.stopped:
                break
            if first_refits is not None:
                refits, models = first_refits
                first_refits = None
            else:
                # At the floor, only what the score test says could be decisive:
                # half the delta BIC a refit needs, for the linear score's error.
                refits, models = self._refits(
                    state, remaining,
                    min_score=0.5 * (DECISIVE_BIC + np.log(self.lp.n_observations))
                    if at_floor else 0.0)
            ordered = sorted(refits, key=lambda c: -c.delta_bic)
            decisive = [c for c in ordered if c.delta_bic > DECISIVE_BIC]
            if not decisive:
                self.stopped = "noise floor" if at_floor else "nothing decisive"
                say(self.progress, "forward: nothing more is decisive"
                    + ("" if not ordered else f" (best {ordered[0].parameter}, delta BIC "
                                              f"{ordered[0].delta_bic:.1f})"))
                break
            step = None
            for cause in decisive:
                trial = self.state(models[cause.parameter], cause.refit,
                                   state.chosen + [cause.parameter], cause.analyses,
                                   step=path[-1].step + 1, cause=cause, delta_bic=cause.delta_bic)
                if self.predicts_better(trial, state):
                    step = trial
                    break
                self.rejected.append({"parameter": cause.parameter, "after_step": state.step,
                                      "delta_bic": float(cause.delta_bic),
                                      "heldout_rms": trial.heldout_rms.tolist()})
                say(self.progress, f"forward: {cause.parameter} is decisive (delta BIC "
                                   f"{cause.delta_bic:.1f}) but predicts the held-out end worse: "
                                   "not kept")
            if step is None:
                self.stopped = "noise floor" if at_floor else "held-out worse"
                break
            state = self.widened(step)
            path.append(state)
            value = ("" if state.parameter == WINDOW_STARTS
                     else f" = {state.fit.values[state.parameter]:.4g}")
            say(self.progress, f"forward step {state.step}: {state.parameter}{value}, delta BIC "
                               f"{state.delta_bic:.1f}, misfit {state.misfit:.3g} x floor")
        return state

    def widened(self, step):
        """``step``, refitted where its fit ended on a default bound of mu, that bound widened.

        The default priors reach a factor of 10 about the start, and a start
        made from records with an effect the model lacks can be far off:
        a Coulomb friction of 0.015 N m in joint 3 made the start's c2 20
        times too small, and the model with the friction named held c2 on
        the upper bound, 1.07 noise floors, "unexplained".  Priors the
        diagnosed posterior was given (the user's, the baseline's widened)
        are kept (:func:`bayespend.inference.prior_bounds.widen_default_bounds`).
        """
        widening = widen_default_bounds(step.model, step.fit,
                                        kept=set(self.lp.options["priors"] or {}))
        if not widening.widened:
            return step
        for line in widening.lines():
            say(self.progress, f"  {line}")
        if step.cause is not None:
            step.cause.refit = widening.result
        analyses, _ = analyse_records(widening.log_posterior, widening.result.theta)
        return self.state(widening.log_posterior, widening.result, step.chosen, analyses,
                          step=step.step, cause=step.cause, delta_bic=step.delta_bic)

    def predicts_better(self, step, before) -> bool:
        """Whether ``step`` predicts the held-out end of the records better than ``before``.

        Both fitted without the end (:attr:`heldout_fraction`); compared by
        the held-out rms over every channel, unweighted as the fit's F is.
        A term that buys its delta BIC on the fitted part and loses on the
        unseen end fits something the records do not repeat.
        """
        return bool(np.sum(step.heldout_rms ** 2) < np.sum(before.heldout_rms ** 2))

    def backward(self, state, removed, path=()):
        """Drop, once each, every chosen term whose removal is not decisively worse.

        Each drop is refitted from several starts, the best kept (one start
        can land in a worse optimum: quadratic_drag[3] of the real triple,
        the detent's stiffness): the extended optimum with the term zeroed,
        and the fit of the latest model of ``path`` (the path's own earlier
        models) whose terms are all in the dropped model.
        """
        for name in list(state.chosen):
            if len(state.chosen) < 2:
                break  # a single term was decisive against the model without it
            kept = [x for x in state.chosen if x != name]
            model = (with_window_starts(state.model, False) if name == WINDOW_STARTS else
                     state.model.derive(free_extensions=[x for x in state.model.extension_names
                                                         if x != name]))
            starts = [values_for(model, state.fit.values)]
            earlier = [step for step in path if set(step.chosen) <= set(kept)]
            if earlier:
                latest = max(earlier, key=lambda step: (len(step.chosen), step.step))
                # Its values, and the extended optimum's for what it lacks (the
                # window states, a term it has not): a start near both.
                starts.append({**starts[0], **values_for(model, latest.fit.values)})
            refits = [stored_fit(model, start, continuation=False, final_nelder_mead=False)
                      for start in starts]
            lls = np.array([total_log_likelihood(model, r.theta) for r in refits])
            best = int(np.argmax(lls))
            result, ll = refits[best], float(lls[best])
            loss = float(bic(model, ll) - state.bic)
            ended = lls[np.isfinite(lls)]  # a start whose refit failed has none
            spread = float(np.ptp(ended)) if ended.size else None
            say(self.progress, f"backward: dropping {name} costs delta BIC {loss:.1f} (best of "
                               f"{len(refits)} starts, {ended.size} ended"
                               + ("" if spread is None else f", {spread:.3g} apart in "
                                                            "log-likelihood") + ")")
            if loss <= DECISIVE_BIC:
                analyses, _ = analyse_records(model, result.theta)
                removed.append({"parameter": name, "delta_bic_loss": loss,
                                "n_starts": len(refits), "n_ended": int(ended.size),
                                "start_spread": spread})
                state = self.state(model, result, kept, analyses, step=state.step, cause=None)
        return state
