"""What a fit is to be called beyond its optimiser's word (docs/design.md §3.6).

A fit that converged may still sit far above the noise floor of its records
(a wrong basin, a chaotic record fitted in one piece, a missing effect) or
on a bound of its prior; :func:`fit_verdict` names the worst of these with
what to try, from the residuals at the optimum and the records alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.noise_floor import noise_floor
from ..model.forcing import NoForcing
from .fit import FAILED, FitResult

__all__ = ["ON_BOUND_SHARE", "POOR_FIT_EXCESS", "FitVerdict", "fit_verdict", "fit_warnings",
           "on_bounds", "residual_summary"]


#: A fit whose residual rms exceeds this many noise floors is called poor: a
#: right model leaves residuals at the floor (excess 1.0-1.02 on the
#: discrepancy tests), a missing effect leaves 1.02-5, a fit that went wrong
#: (a wrong basin, a chaotic record fitted in one piece) tens to hundreds.
POOR_FIT_EXCESS = 5.0
#: A parameter within this share of its prior's width (in the sampled
#: space) from a bound is said to sit on it.
ON_BOUND_SHARE = 0.01


def residual_summary(log_posterior, result: FitResult) -> list[dict]:
    """Residual rms of a fit against the records' own noise floor, per record and channel.

    Parameters
    ----------
    log_posterior : LogPosterior
    result : FitResult

    Returns
    -------
    list of dict
        One per experiment: ``name``; ``rms`` and ``floor``, ndarray of shape
        (n_links,), rad: the residual rms of each channel at the optimum and
        the noise floor of the record's channel, measured from the record
        alone (:func:`bayespend.data.noise_floor.noise_floor`); ``excess``, their
        ratio (``inf`` where the floor is zero, NaN where the simulation
        failed).
    """
    out = []
    for e, r in zip(log_posterior.experiments, log_posterior.residuals(result.theta)):
        floor = noise_floor(e.record.angles, e.record.times)
        rms = np.sqrt(np.mean(r ** 2, axis=0))
        with np.errstate(divide="ignore", invalid="ignore"):
            excess = rms / floor
        out.append({"name": e.name, "rms": rms, "floor": floor, "excess": excess})
    return out


@dataclass(frozen=True)
class FitVerdict:
    """What a fit is to be called (docs/design.md §3.6), and why.

    Attributes
    ----------
    verdict : {"good", "failed", "poor", "on_bound"}
        The worst of the problems: ``"failed"`` (the optimiser failed, or the
        simulation at the optimum does not run through the records), then
        ``"poor"`` (converged, to a residual rms more than
        :data:`POOR_FIT_EXCESS` noise floors), then ``"on_bound"`` (a
        parameter on a bound of its prior); ``"good"`` without a problem.
    lines : list of str
        One line per problem, with what to try.
    """

    verdict: str
    lines: list

    @property
    def good(self) -> bool:
        """bool : No problem: the fit may be called converged."""
        return self.verdict == "good"


def fit_verdict(log_posterior, result: FitResult, *, summary=None) -> FitVerdict:
    """What a fit is to be called beyond its optimiser's word, and the lines that say why.

    Parameters
    ----------
    log_posterior : LogPosterior
    result : FitResult
    summary : list of dict, optional
        :func:`residual_summary` of the fit, if already computed (it costs
        one simulation).

    Returns
    -------
    FitVerdict
        The problems: a failed optimiser, a residual rms far above the noise
        floor of the records (measured from the records alone,
        :func:`bayespend.data.noise_floor.noise_floor`), and each parameter on a
        bound of its prior (with the flag that widens it).
    """
    lp = log_posterior
    lines = []
    # A driven record read as a free swing (its "# forcing: none" wrong, or no
    # drive given) fits poorly too, and nothing but the forcing mends it.
    forcing_hint = ("--forcing if the rig was driven (this fit has no drive)"
                    if all(isinstance(e.forcing, NoForcing) for e in lp.experiments) else None)
    # fit's own word that it failed (and why), as against stopping at its cap.
    failed = result.message.startswith(FAILED)
    if not result.converged:
        lines.append(result.message if failed else f"{FAILED}: {result.message}")
    verdict = "good" if result.converged else "failed"
    if summary is None:
        summary = residual_summary(lp, result)
    excess = np.concatenate([part["excess"] for part in summary])
    if np.any(np.isnan(excess)):
        if not failed:
            lines.append(f"{FAILED}: the simulation at its optimum does not run through the "
                         "records (try --window for a long or chaotic record, or a --start "
                         f"nearer the rig{'; or ' + forcing_hint if forcing_hint else ''})")
        verdict = "failed"
    elif np.max(excess) > POOR_FIT_EXCESS:
        lines.append(f"{'a' if failed else 'converged to a'} poor fit: residual "
                     f"{np.max(excess):.0f}x the noise floor (try --window for a long or "
                     f"chaotic record, a --start nearer the rig"
                     f"{', ' + forcing_hint if forcing_hint else ''}, or bayespend diagnose for "
                     "a missing effect)")
        verdict = "poor" if verdict == "good" else verdict
    if failed:
        # Where a failed fit left its parameters (its noise put back inside
        # the prior by fit) says nothing a wider prior would fix.
        return FitVerdict(verdict, lines)
    for name, side in on_bounds(lp, result):
        lines.append(f"{name} = {result.values[name]:.4g} is on the {side} bound of its prior "
                     f"{lp.priors[name].to_dict()}: widen it with --prior {name}=LOW:HIGH")
        verdict = "on_bound" if verdict == "good" else verdict
    return FitVerdict(verdict, lines)


def on_bounds(log_posterior, result: FitResult) -> list[tuple[str, str]]:
    """The free parameters a fit left on a bound of their prior, with the side.

    Within :data:`ON_BOUND_SHARE` of the prior's width in the sampled space;
    priors without a finite bound (normal ones) have none.

    Returns
    -------
    list of (str, str)
        ``(name, "lower" or "upper")``, in the order of ``log_posterior.names``.
    """
    out = []
    for i, name in enumerate(log_posterior.names):
        low, high = log_posterior.priors[name].sampled_bounds()
        if not (np.isfinite(low) and np.isfinite(high)):
            continue
        share = (result.theta[i] - low) / (high - low)
        if share < ON_BOUND_SHARE or share > 1 - ON_BOUND_SHARE:
            out.append((name, "lower" if share < 0.5 else "upper"))
    return out


def fit_warnings(log_posterior, result: FitResult, *, summary=None) -> list[str]:
    """The lines of :func:`fit_verdict`: what a user must be told about a fit, none for a sane one."""
    return fit_verdict(log_posterior, result, summary=summary).lines
