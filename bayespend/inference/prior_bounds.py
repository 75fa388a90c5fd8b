"""Default priors that cannot exclude the rig: a fit on a default bound widens it and refits.

The default prior of each entry of mu reaches a factor of
:data:`~bayespend.inference.likelihood.PRIOR_FACTOR` either side of the start
(docs/design.md §3.3).  A start checked by simulation is seldom that far off,
but an optimum on such a bound says only that the start was: the bound, not
the records, stopped the fit.  :func:`widen_default_bounds` moves each such
bound that the user did not give a further factor outwards and refits from
the optimum, up to :data:`MAX_WIDENINGS` times, so that a default bound ends
at most 1000 times from the start, as the start search's own bounds
(:data:`bayespend.inference.start_search.SEARCH_FACTOR`).  A log-uniform
prior stays positive, the physical limit of every entry of mu; a bound the
user gave is kept, and the fit's verdict reports it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..model.priors import LogUniform
from .fit import FAILED, FitResult
from .fit_store import stored_fit
from .likelihood import PRIOR_FACTOR, LogPosterior
from .verdict import POOR_FIT_EXCESS, on_bounds, residual_summary

__all__ = ["MAX_WIDENINGS", "WIDENING_GAIN", "Widening", "widen_default_bounds"]

#: Times a default bound is widened by PRIOR_FACTOR at most (10 -> 1000 from the start).
MAX_WIDENINGS = 2
#: Relative fall of F a widening must bring to be kept: 1e-3 of F is about
#: N / 2000 log-likelihood units at the optimum (1.5 on 3 000 residuals).
WIDENING_GAIN = 1e-3


@dataclass
class Widening:
    """What :func:`widen_default_bounds` did.

    Attributes
    ----------
    log_posterior : LogPosterior
        The posterior with the widened priors (the one given if none was).
    result : FitResult
        The fit on it (the one given if no bound was widened).
    widened : list of dict
        One per bound moved: ``name``, ``side`` (``"lower"`` or
        ``"upper"``), the prior's ``before`` and ``after`` bounds (natural
        values) and the ``value`` the fit had reached on it.
    """

    log_posterior: LogPosterior
    result: FitResult
    widened: list = field(default_factory=list)

    @property
    def priors(self) -> dict[str, tuple[float, float]]:
        """Name -> the final (low, high) of every prior widened."""
        return {name: self.log_posterior.priors[name].bounds()
                for name in dict.fromkeys(w["name"] for w in self.widened)}

    def lines(self) -> list[str]:
        """One line per bound moved, for the user."""
        return [f"{w['name']} = {w['value']:.4g} was on the {w['side']} bound of its default prior "
                f"[{w['before'][0]:.4g}, {w['before'][1]:.4g}]: widened to "
                f"[{w['after'][0]:.4g}, {w['after'][1]:.4g}] and refitted" for w in self.widened]


def widen_default_bounds(log_posterior: LogPosterior, result: FitResult, *, kept=(),
                         max_widenings=MAX_WIDENINGS, progress=False) -> Widening:
    """Widen each default bound of mu the fit ended on, and refit; repeat while one is reached.

    Parameters
    ----------
    log_posterior : LogPosterior
    result : FitResult
        Its fit.
    kept : iterable of str
        Parameters whose prior the user gave: never widened.
    max_widenings : int
        Widenings of one bound at most, each by ``PRIOR_FACTOR``.
    progress : bool
        The refits' progress lines.

    Returns
    -------
    Widening
        Nothing widened after a failed fit (:data:`bayespend.inference.fit.FAILED`);
        a widening whose refit does not lower F by :data:`WIDENING_GAIN`, or
        leaves a poor fit (over :data:`bayespend.inference.verdict.POOR_FIT_EXCESS`
        noise floors) poor, is undone, and the widening ends there.
    """
    kept = set(kept)
    lp, widened, times = log_posterior, [], {}
    while True:
        if result.message.startswith(FAILED):
            # Where a failed fit left its parameters says nothing a wider prior would fix.
            return Widening(lp, result, widened)
        moves = []
        for name, side in on_bounds(lp, result):
            prior = lp.priors[name]
            if (name not in lp.mu_names or name in kept or not isinstance(prior, LogUniform)
                    or times.get((name, side), 0) >= max_widenings):
                continue
            low, high = prior.bounds()
            after = (low / PRIOR_FACTOR, high) if side == "lower" else (low, high * PRIOR_FACTOR)
            moves.append({"name": name, "side": side, "before": (low, high), "after": after,
                          "value": float(result.values[name])})
        if not moves:
            return Widening(lp, result, widened)
        priors = dict(lp.options["priors"] or {})
        for move in moves:
            priors[move["name"]] = LogUniform(*move["after"])
            times[move["name"], move["side"]] = times.get((move["name"], move["side"]), 0) + 1
        wider = lp.derive(priors=priors)
        # From the optimum reached: it lies inside the wider prior, near its optimum.
        refit = stored_fit(wider, {name: result.values[name] for name in wider.names},
                    continuation=False, progress=progress)
        if not refit.F < result.F * (1 - WIDENING_GAIN) or (_poor(lp, result)
                                                            and _poor(wider, refit)):
            # The bound did not hold the fit back: parameters run to bounds to
            # mimic what the model lacks (a damping run towards zero, a wrong
            # drive), not a prior that excluded the rig.  A poor fit's
            # widening is kept only where the refit is poor no longer.  Kept
            # as it was, said by the verdict.
            return Widening(lp, result, widened)
        lp, result, widened = wider, refit, widened + moves


def _poor(lp, result):
    """Whether the fit's residual rms exceeds POOR_FIT_EXCESS noise floors on some channel."""
    return any(float(max(part["excess"])) > POOR_FIT_EXCESS
               for part in residual_summary(lp, result))
