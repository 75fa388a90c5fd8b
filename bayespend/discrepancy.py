"""From misfit to cause: rank the model extensions, refit the best, measure the gain.

:func:`diagnose` takes a posterior and its fitted optimum (the baseline) and

1. tests the residuals against the noise floor of the records
   (:func:`bayespend.residuals.analyse_residuals`);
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
5. measures the gain of the extended model (the named cause, or else the
   best refit): delta log-likelihood, delta BIC, delta ELPD (PSIS-LOO on
   draws from each model's Laplace approximation), and the residual rms on a
   held-out later part of every record, both models fitted without it.

Candidates are the names of :func:`bayespend.extensions.extension_parameters`
(``"coulomb_friction[2]"``, ``"forcing_lag"``, ...); the drive extensions are
candidates only for records with a square or sine drive.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import norm

from .extensions import (
    extension_parameters,
    get_effect,
    parse_extension_parameter,
    placement,
)
from .fit import FitResult, fit, inside_bounds, sensitivities
from .forcing import PeriodicDrive
from .likelihood import LogPosterior
from .residuals import analyse_residuals
from .simulate import DEFAULT_MAX_STEP

__all__ = ["DECISIVE_BIC", "Cause", "Diagnosis", "candidate_parameters", "diagnose"]

#: Delta BIC above which a refit counts as decisive.
DECISIVE_BIC = 10.0

#: Below this share of the residual sum of squares, the misfit beyond the
#: noise floor is taken as no misfit when computing explained fractions.
_MIN_MISFIT_SHARE = 0.05


def candidate_parameters(log_posterior: LogPosterior, effects=None) -> list[str]:
    """The extension coefficients a diagnosis of ``log_posterior`` can try.

    Every placement of every extension in ``effects`` (all by default), less
    those already free, and the drive extensions only when some record has a
    square or sine drive.
    """
    lp = log_posterior
    driven = any(isinstance(e.forcing, PeriodicDrive) for e in lp.experiments)
    names = []
    for name in extension_parameters(lp.n_links, effects):
        effect, _ = parse_extension_parameter(name, lp.n_links)
        if get_effect(effect).needs_periodic_drive and not driven:
            continue
        if name not in lp.extension_names:
            names.append(name)
    return names


@dataclass
class Cause:
    """One candidate extension and what it explains.

    Attributes
    ----------
    parameter : str
        ``"coulomb_friction[2]"``.
    effect, where : str
        ``"coulomb_friction"``, ``"joint 2"``.
    score : float
        Score statistic at the baseline (weighted by the noise floor).
    estimate : float
        Linearised estimate of the coefficient.
    explained_fraction : float
        Share of the baseline's misfit beyond the noise floor it removes:
        linearised, or from the refit when there is one.
    delta_bic, delta_log_likelihood : float or None
        Of the refit against the baseline; None when not refitted.
    refit : FitResult or None
    analyses : list of ResidualAnalysis or None
        Residuals of the refit, one per record.
    """

    parameter: str
    effect: str
    where: str
    score: float
    estimate: float
    explained_fraction: float
    delta_bic: float | None = None
    delta_log_likelihood: float | None = None
    refit: FitResult | None = None
    analyses: list | None = None

    @property
    def reaches_noise_floor(self) -> bool | None:
        """Whether the refit's residuals pass the detection rule everywhere."""
        if self.analyses is None:
            return None
        return not any(a.discrepancy_detected for a in self.analyses)

    def to_dict(self) -> dict:
        return {"effect": self.effect, "where": self.where, "parameter": self.parameter,
                "score": float(self.score), "delta_bic": _opt(self.delta_bic),
                "explained_fraction": float(self.explained_fraction),
                "estimate": float(self.estimate),
                "delta_log_likelihood": _opt(self.delta_log_likelihood),
                "reaches_noise_floor": self.reaches_noise_floor}


def _opt(x):
    return None if x is None else float(x)


@dataclass
class Diagnosis:
    """What the simulation gets wrong, its cause, and the gain of the extended model.

    Attributes
    ----------
    baseline : FitResult
    analyses : list of ResidualAnalysis
        Baseline residuals, one per record.
    noise_floor, residual_rms : ndarray, shape (n_links,)
        Per channel (rad), pooled over the records.
    discrepancy_detected : bool
    ranked : list of Cause
        Best first: refitted candidates by delta BIC, then the rest by score.
    named : Cause or None
    unexplained : bool
        A discrepancy that no candidate brings to the noise floor.
    gain : dict
        ``delta_log_likelihood``, ``delta_bic``, ``delta_elpd``,
        ``heldout_rms_before``, ``heldout_rms_after`` (per channel, rad),
        and ``extension`` (the parameter they are for), all None when no
        candidate was refitted.
    extended : LogPosterior or None
        The posterior with the gain's extension free.
    interval_prob : float
    heldout_fraction : float
    criterion : str
    timings : dict
        Seconds per stage.
    """

    baseline: FitResult
    analyses: list
    noise_floor: np.ndarray
    residual_rms: np.ndarray
    discrepancy_detected: bool
    ranked: list
    named: Cause | None
    unexplained: bool
    gain: dict
    extended: LogPosterior | None
    interval_prob: float
    heldout_fraction: float
    criterion: str
    timings: dict = field(default_factory=dict)

    @property
    def named_cause(self) -> dict | None:
        """``{effect, where, parameters, interval}`` of the named cause, or None."""
        c = self.named
        if c is None:
            return None
        return {"effect": c.effect, "where": c.where,
                "parameters": {c.parameter: float(c.refit.values[c.parameter])},
                "interval": {c.parameter: _interval(c, self.extended, self.interval_prob)},
                "interval_prob": self.interval_prob,
                "alternatives": {a.parameter: float(c.delta_bic - a.delta_bic)
                                 for a in self.alternatives}}

    @property
    def alternatives(self) -> list:
        """Other refitted candidates that also meet the naming criterion, best first.

        ``named_cause["alternatives"]`` gives how many BIC units each trails
        the named one by: under 10, the data do not decisively tell them apart.
        """
        if self.named is None:
            return []
        return [c for c in self.ranked if c is not self.named and c.delta_bic is not None
                and c.delta_bic > DECISIVE_BIC and c.reaches_noise_floor]

    def to_dict(self) -> dict:
        """The contents of ``diagnosis.json``."""
        return {
            "discrepancy_detected": bool(self.discrepancy_detected),
            "noise_floor": self.noise_floor.tolist(),
            "residual_rms": self.residual_rms.tolist(),
            "ranked_causes": [c.to_dict() for c in self.ranked],
            "named_cause": self.named_cause,
            "unexplained": bool(self.unexplained),
            "gain": self.gain,
            "criterion": self.criterion,
            "findings": [f for a in self.analyses for f in a.findings],
            "findings_after": ([f for a in self._gain_cause.analyses for f in a.findings]
                               if self._gain_cause is not None else None),
            "timings": self.timings,
        }

    @property
    def _gain_cause(self):
        if self.gain.get("extension") is None:
            return None
        return next(c for c in self.ranked if c.parameter == self.gain["extension"])

    def save(self, path):
        """Write :meth:`to_dict` as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    def verdict_lines(self) -> list[str]:
        """The verdict alone: the named cause (and its rivals), or why nothing is named."""
        lines = []
        named = self.named_cause
        if named is not None:
            (name, value), = named["parameters"].items()
            low, high = named["interval"][name]
            lines.append(f"**Named cause: {named['effect']} at {named['where']}**, "
                         f"{name} = {value:.4g} ({100 * self.interval_prob:.0f} % interval "
                         f"[{low:.4g}, {high:.4g}]).")
            for other, behind in named["alternatives"].items():
                verdict = ("not decisively worse" if behind < DECISIVE_BIC
                           else "decisively worse")
                lines.append(f"{other} also brings the residuals to the noise floor, delta BIC "
                             f"{behind:.1f} behind: {verdict}.")
        elif self.unexplained:
            lines.append("**The misfit remains unexplained**: no candidate extension brings the "
                         "residuals to the noise floor with a decisive gain.")
            cause = self._gain_cause
            if cause is not None:
                lines.append("")
                lines.append(f"After the best refit ({cause.effect} at {cause.where}) the "
                             "residuals still show:")
                lines += [f"- {f}" for a in cause.analyses for f in a.findings]
        else:
            lines.append("No discrepancy beyond the noise: nothing to name.")
        return lines

    def summary_lines(self) -> list[str]:
        """A readable account, one line per item (Markdown)."""
        deg = np.rad2deg
        lines = ["# Diagnosis", ""]
        lines.append("Residual rms / noise floor per channel (deg): " + ", ".join(
            f"{deg(r):.3g} / {deg(f):.3g}" for r, f in zip(self.residual_rms, self.noise_floor)))
        lines.append("")
        lines += [f"- {f}" for a in self.analyses for f in a.findings]
        lines += ["", "## Candidates", "",
                  "| rank | effect | where | score | explained | delta BIC | to noise floor |",
                  "|---|---|---|---|---|---|---|"]
        for k, c in enumerate(self.ranked, 1):
            bic = "" if c.delta_bic is None else f"{c.delta_bic:.1f}"
            floor = {None: "", True: "yes", False: "no"}[c.reaches_noise_floor]
            lines.append(f"| {k} | {c.effect} | {c.where} | {c.score:.3g} | "
                         f"{c.explained_fraction:.2f} | {bic} | {floor} |")
        lines += ["", "## Verdict", "", f"Criterion: {self.criterion}", ""]
        lines += self.verdict_lines()
        g = self.gain
        if g.get("extension") is not None:
            lines += ["", f"## Gain of the extended model ({g['extension']} free)", "",
                      f"- delta log-likelihood {g['delta_log_likelihood']:.1f}",
                      f"- delta BIC {g['delta_bic']:.1f}",
                      "- delta ELPD (PSIS-LOO, Laplace draws) "
                      + ("n/a" if g["delta_elpd"] is None else f"{g['delta_elpd']:.1f}"),
                      f"- held-out rms (last {100 * self.heldout_fraction:.0f} % of each record, "
                      "deg): before " + ", ".join(f"{deg(x):.3g}" for x in g["heldout_rms_before"])
                      + "; after " + ", ".join(f"{deg(x):.3g}" for x in g["heldout_rms_after"])]
        lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items())]
        return lines


def _interval(cause, extended, prob):
    """Laplace interval of the cause's coefficient, cut to its prior's support."""
    refit = cause.refit
    i = refit.names.index(cause.parameter)
    sd = float(np.sqrt(refit.covariance[i, i]))
    value = float(refit.values[cause.parameter])
    z = float(norm.ppf(0.5 + prob / 2))
    low, high = value - z * sd, value + z * sd
    if extended is not None:
        support_low, support_high = extended.priors[cause.parameter].bounds()
        low, high = max(low, support_low), min(high, support_high)
    return [low, high]


def _drive_signal(experiment, n_links):
    forcing = experiment.forcing
    if not isinstance(forcing, PeriodicDrive):
        return None, None
    torques = forcing.joint_torques(experiment.record.times, n_links)
    return torques[:, forcing.joint - 1], forcing.freq


def _analyse(lp, theta):
    """Residual analysis of every record at ``theta``; also returns the residuals."""
    residuals = lp.residuals(theta)
    analyses = []
    for e, r, (angles, rates) in zip(lp.experiments, residuals, lp.trajectories(theta)):
        drive, freq = _drive_signal(e, lp.n_links)
        analyses.append(analyse_residuals(e.record.times, r, record_angles=e.record.angles,
                                          rates=rates, angles_sim=angles, drive=drive,
                                          drive_freq=freq))
    return analyses, residuals


def _pooled(analyses, attribute):
    n = np.array([a.n_samples for a in analyses], dtype=float)
    values = np.stack([getattr(a, attribute) for a in analyses])
    return np.sqrt(np.sum(n[:, None] * values**2, axis=0) / n.sum())


def _log_likelihood(lp, theta):
    return float(sum(p.sum() for p in lp.log_likelihood_pointwise(theta[None, :]).values()))


def _bic(lp, log_likelihood):
    return lp.n_dim * np.log(lp.n_observations) - 2.0 * log_likelihood


def _with_free(lp, names, *, refit=False) -> LogPosterior:
    max_step = lp.max_step
    if refit:
        for name in names:
            step = get_effect(parse_extension_parameter(name, lp.n_links)[0]).refit_max_step
            if step is not None:
                max_step = min(step, max_step or DEFAULT_MAX_STEP)
    return lp.derive(free_extensions=list(lp.extension_names) + list(names), max_step=max_step)


def _values_for(lp, values):
    return {k: v for k, v in values.items() if k in lp.names_all and k not in lp.fixed}


def _score_test(lp, baseline, candidates, weights):
    """Score, linearised estimate and sum-of-squares drop of each candidate at the baseline."""
    theta = baseline.theta
    _, jacobians = sensitivities(lp, theta)
    residuals = lp.residuals(theta)
    w = np.concatenate([np.broadcast_to(weights, r.shape).ravel() for r in residuals])
    r = w * np.concatenate([x.ravel() for x in residuals])
    J = w[:, None] * np.concatenate([j.reshape(-1, j.shape[-1]) for j in jacobians])
    q, _ = np.linalg.qr(J)
    r_perp = r - q @ (q.T @ r)

    wide = _with_free(lp, candidates)
    origin = wide.to_theta(_values_for(wide, baseline.values))
    points, steps = [origin], []
    for name in candidates:
        effect, _ = parse_extension_parameter(name, lp.n_links)
        step = get_effect(effect).secant_step
        i = wide.names.index(name)
        plus = origin.copy()
        plus[i] += step
        points.append(plus)
        if not get_effect(effect).non_negative:
            minus = origin.copy()
            minus[i] -= step
            points.append(minus)
        steps.append((effect, step))
    predictions, ok = wide.predict(np.array(points))
    if not ok.all():
        raise RuntimeError("a simulation failed within a score-test step of the baseline")
    flat = np.concatenate([p.reshape(p.shape[0], -1) for p in predictions], axis=1)
    results = []
    k = 1
    for name, (effect, step) in zip(candidates, steps):
        if get_effect(effect).non_negative:
            g, k = (flat[k] - flat[0]) / step, k + 1
        else:
            g, k = (flat[k] - flat[k + 1]) / (2 * step), k + 2
        g = w * g
        g_perp = g - q @ (q.T @ g)
        gg = float(g_perp @ g_perp)
        gr = float(g_perp @ r_perp)
        estimate = gr / gg if gg > 0 else 0.0
        if get_effect(effect).non_negative and estimate < 0:
            estimate, drop = 0.0, 0.0  # one-sided: the effect cannot be negative
        else:
            drop = gr * gr / gg if gg > 0 else 0.0
        results.append((name, effect, drop, estimate))
    return results, float(r @ r)


def _refit(lp, baseline, cause, progress):
    """Refit with the cause's coefficient free, from the baseline and its estimate."""
    extended = _with_free(lp, [cause.parameter], refit=True)
    prior = extended.priors[cause.parameter]
    low, high = prior.bounds()
    start = float(inside_bounds(cause.estimate, low, high, margin=1e-6))
    values = {**_values_for(extended, baseline.values), cause.parameter: start}
    result = fit(extended, values, continuation=False, final_nelder_mead=False)
    if result.F > baseline.F:
        # The extended model holds the baseline, so it cannot fit worse: LM
        # stepped past a prior bound (c2 at the edge of its prior on the real
        # record) and was put back there.  Nelder-Mead keeps within the bounds.
        result = fit(extended, {**values, **result.values}, continuation=False,
                     final_nelder_mead=True)
    if result.F > baseline.F:
        # Still worse (a rugged misfit): the best extended fit known is the
        # baseline itself, with the coefficient at zero (or its prior's edge).
        nested = {**values, cause.parameter: float(np.clip(0.0, low, high))}
        result = fit(extended, nested, continuation=False, final_nelder_mead=False,
                     max_evaluations=1)
        _say(progress, f"  refit {cause.parameter}: no better than the baseline")
    _say(progress, f"  refit {cause.parameter}: {cause.parameter} = "
                   f"{result.values[cause.parameter]:.4g}")
    return extended, result


def _heldout_rms(lp, values, fraction):
    """Fit without the last ``fraction`` of each record; rms there, per channel (rad)."""
    duration = min(e.record.duration for e in lp.experiments)
    train = lp.restricted((1.0 - fraction) * duration)
    result = fit(train, _values_for(train, values), continuation=False, final_nelder_mead=False)
    theta = lp.to_theta(_values_for(lp, {**values, **result.values}))
    squares, count = 0.0, 0
    for e, r in zip(lp.experiments, lp.residuals(theta)):
        later = e.record.times > e.record.times[0] + (1.0 - fraction) * duration
        squares = squares + np.sum(r[later] ** 2, axis=0)
        count += int(later.sum())
    return np.sqrt(squares / count)


def _elpd(lp, result, n_draws, rng):
    """PSIS-LOO elpd from draws of the Laplace approximation at ``result``."""
    from .posterior import loo_draws

    draws = rng.multivariate_normal(result.theta, result.covariance, size=n_draws)
    draws = draws[np.isfinite(lp.log_prior(draws))]
    pointwise = lp.log_likelihood_pointwise(draws)
    finite = np.all([np.all(np.isfinite(p), axis=1) for p in pointwise.values()], axis=0)
    if finite.sum() < 20:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # high Pareto k is reported, not warned
        return loo_draws({k: v[finite] for k, v in pointwise.items()})


def _say(progress, text):
    if progress:
        print(text, file=sys.stderr, flush=True)


def diagnose(log_posterior: LogPosterior, baseline: FitResult | None = None, *, candidates=None,
             n_confirm=3, interval_prob=0.95, heldout_fraction=0.25, n_draws=200, seed=None,
             start=None, progress=False) -> Diagnosis:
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

    Returns
    -------
    Diagnosis
    """
    lp = log_posterior
    if not 0 < interval_prob < 1:
        raise ValueError(f"interval_prob must lie in (0, 1), got {interval_prob!r}")
    if not 0 < heldout_fraction < 0.5:
        raise ValueError(f"heldout_fraction must lie in (0, 0.5), got {heldout_fraction!r}")
    if int(n_confirm) != n_confirm or n_confirm < 1:
        raise ValueError(f"n_confirm must be a positive integer, got {n_confirm!r}")
    names = _candidate_names(lp, candidates)
    rng = np.random.default_rng(seed)
    timings = {}
    clock = time.perf_counter()

    if baseline is None:
        _say(progress, "fitting the baseline model ...")
        baseline = fit(lp, start)
    elif list(baseline.names) != list(lp.names):
        raise ValueError("baseline was fitted with other parameters than log_posterior has")
    timings["baseline_fit"] = time.perf_counter() - clock

    clock = time.perf_counter()
    analyses, _ = _analyse(lp, baseline.theta)
    floor = _pooled(analyses, "noise_floor")
    rms = _pooled(analyses, "residual_rms")
    detected = any(a.discrepancy_detected for a in analyses)
    _say(progress, f"residuals: rms {np.rad2deg(rms)} deg, noise floor {np.rad2deg(floor)} deg; "
                   f"discrepancy {'detected' if detected else 'not detected'}")

    weights = 1.0 / np.maximum(floor, 1e-9 * np.max(rms))
    scores, total = _score_test(lp, baseline, names, weights)
    floor_ss = sum(a.n_samples * float(np.sum((a.noise_floor * weights) ** 2)) for a in analyses)
    misfit = max(total - floor_ss, _MIN_MISFIT_SHARE * total)
    causes = [Cause(parameter=name, effect=effect,
                    where=placement(effect, parse_extension_parameter(name, lp.n_links)[1]),
                    score=drop, estimate=estimate, explained_fraction=min(drop / misfit, 1.0))
              for name, effect, drop, estimate in scores]
    causes.sort(key=lambda c: -c.score)
    timings["score_test"] = time.perf_counter() - clock
    _say(progress, "score test: " + ", ".join(f"{c.parameter} {c.score:.3g}" for c in causes[:5]))

    clock = time.perf_counter()
    ll_base = _log_likelihood(lp, baseline.theta)
    bic_base = _bic(lp, ll_base)
    extended_lps = {}
    for cause in causes[:int(n_confirm)]:
        if cause.score <= 0:
            continue
        extended, result = _refit(lp, baseline, cause, progress)
        ll = _log_likelihood(extended, result.theta)
        cause.refit = result
        cause.delta_log_likelihood = ll - ll_base
        cause.delta_bic = float(bic_base - _bic(extended, ll))
        cause.analyses, _ = _analyse(extended, result.theta)
        after = sum(a.n_samples * float(np.sum((a.residual_rms * weights) ** 2))
                    for a in cause.analyses)
        cause.explained_fraction = float(np.clip((total - after) / misfit, 0.0, 1.0))
        extended_lps[cause.parameter] = extended
    refitted = sorted([c for c in causes if c.refit is not None], key=lambda c: -c.delta_bic)
    ranked = refitted + [c for c in causes if c.refit is None]
    timings["refits"] = time.perf_counter() - clock

    named = None
    if detected:
        named = next((c for c in refitted
                      if c.delta_bic > DECISIVE_BIC and c.reaches_noise_floor), None)
    unexplained = detected and named is None

    clock = time.perf_counter()
    gain_cause = named or (refitted[0] if refitted else None)
    gain = {"extension": None, "delta_log_likelihood": None, "delta_bic": None,
            "delta_elpd": None, "heldout_rms_before": None, "heldout_rms_after": None}
    extended = None
    if gain_cause is not None:
        extended = extended_lps[gain_cause.parameter]
        _say(progress, f"gain of {gain_cause.parameter}: ELPD and held-out prediction ...")
        elpd_base = _elpd(lp, baseline, n_draws, rng)
        elpd_ext = _elpd(extended, gain_cause.refit, n_draws, rng)
        gain.update(
            extension=gain_cause.parameter,
            delta_log_likelihood=float(gain_cause.delta_log_likelihood),
            delta_bic=float(gain_cause.delta_bic),
            delta_elpd=(None if elpd_base is None or elpd_ext is None
                        else float(elpd_ext["elpd_loo"] - elpd_base["elpd_loo"])),
            heldout_rms_before=_heldout_rms(lp, baseline.values, heldout_fraction).tolist(),
            heldout_rms_after=_heldout_rms(extended, gain_cause.refit.values,
                                           heldout_fraction).tolist())
    timings["gain"] = time.perf_counter() - clock

    criterion = (f"name a cause only when the baseline residuals show a discrepancy, the refit "
                 f"gains delta BIC > {DECISIVE_BIC:g}, and the extended model's residuals pass "
                 f"the detection rule ({analyses[0].rule}) in every channel")
    return Diagnosis(baseline=baseline, analyses=analyses, noise_floor=floor, residual_rms=rms,
                     discrepancy_detected=detected, ranked=ranked, named=named,
                     unexplained=unexplained, gain=gain, extended=extended,
                     interval_prob=float(interval_prob), heldout_fraction=float(heldout_fraction),
                     criterion=criterion, timings=timings)


def _candidate_names(lp, candidates):
    available = candidate_parameters(lp)
    if candidates is None:
        return available
    if isinstance(candidates, str):
        candidates = [c for c in candidates.split(",") if c.strip()]
    names = []
    for item in candidates:
        item = item.strip()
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
