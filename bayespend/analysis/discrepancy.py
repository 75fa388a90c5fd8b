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
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import norm

from ..model.extensions import (
    extension_parameters,
    get_effect,
    is_torque_term,
    parse_extension_parameter,
    placement,
)
from ..inference.fit import FitResult, fit, inside_bounds, sensitivities
from ..model.forcing import PeriodicDrive
from ..inference.likelihood import LogPosterior
from .missing_term import MAX_TERMS as MAX_OUTSIDE_TERMS
from .missing_term import TorqueSearch, search_torque_terms
from .residuals import analyse_residuals
from ..simulation.simulate import DEFAULT_MAX_STEP

__all__ = ["DECISIVE_BIC", "WINDOW_STARTS", "Cause", "Diagnosis", "PathSearch", "PathStep",
           "candidate_parameters", "diagnose", "diagnosis_candidates", "in_model", "term_formula"]

#: Delta BIC above which a refit counts as decisive.
DECISIVE_BIC = 10.0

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


def _with_window_starts(lp, free: bool) -> LogPosterior:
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


def _window_starts_formula(lp) -> str:
    windows = sum(len(e.window_starts) - 1 for e in lp.experiments)
    return (f"the start state of each of the {windows} windows after the first, estimated "
            f"({2 * lp.n_links * windows} parameters) instead of read off the record")


#: Below this share of the residual sum of squares, the misfit beyond the
#: noise floor is taken as no misfit when computing explained fractions.
_MIN_MISFIT_SHARE = 0.05


def candidate_parameters(log_posterior: LogPosterior, effects=None) -> list[str]:
    """The extension coefficients a diagnosis of ``log_posterior`` can try.

    Every placement of every extension in ``effects`` (all by default), less
    those already free, and the drive extensions only when some record has a
    square or sine drive (``forcing_delay`` only with drives at two or more
    frequencies), the start errors only for a single record whose start is
    read off it or given, and not the effects that mean nothing on a joint or
    channel that turns over (``Effect.on_turning_joint``) there.  Torque
    terms outside the library
    (:func:`bayespend.model.extensions.register_torque_term`) are candidates only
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
        Score statistic at the baseline (weighted by the noise floor); NaN
        for :data:`WINDOW_STARTS`, which has none.
    estimate : float
        Linearised estimate of the coefficient (NaN for :data:`WINDOW_STARTS`).
    explained_fraction : float
        Share of the baseline's misfit beyond the noise floor it removes:
        linearised, or from the refit when there is one.
    delta_bic, delta_log_likelihood : float or None
        Of the refit against the model before it, at the better of that
        model's optimum and the refit's point with the new coefficient at
        zero; None when not refitted.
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
                "score": _finite(self.score), "delta_bic": _opt(self.delta_bic),
                "explained_fraction": float(self.explained_fraction),
                "estimate": _finite(self.estimate),
                "delta_log_likelihood": _opt(self.delta_log_likelihood),
                "reaches_noise_floor": self.reaches_noise_floor}


def _opt(x):
    return None if x is None else float(x)


def _finite(x):
    return float(x) if x is not None and np.isfinite(x) else None


def _window_starts_cause() -> "Cause":
    """The :data:`WINDOW_STARTS` candidate, unscored."""
    return Cause(parameter=WINDOW_STARTS, effect=WINDOW_STARTS, where="windows after the first",
                 score=np.nan, estimate=np.nan, explained_fraction=0.0)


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
        The strongest kept step, when the final model reaches the noise floor.
    unexplained : bool
        A discrepancy the final model does not bring to the noise floor.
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
    path : list of PathStep
        The baseline, then each term the forward path kept, in order.
    final : PathStep
        The model after the backward step.
    removed : list of dict
        Terms the backward step dropped, ``{parameter, delta_bic_loss}``.
    outside : TorqueSearch or None
        What the search outside the library did (None when it did not run).
    failed : list of str
        Candidates the score tests skipped because a simulation failed.
    rejected : list of dict
        Decisive refits not kept since they predicted the held-out end
        worse (:attr:`PathSearch.rejected`).
    extended_fit : FitResult or None
        Optimum of ``extended``.
    extended_analyses : list of ResidualAnalysis or None
        Its residuals, one per record.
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
    path: list = field(default_factory=list)
    final: PathStep | None = None
    removed: list = field(default_factory=list)
    outside: TorqueSearch | None = None
    failed: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    extended_fit: FitResult | None = None
    extended_analyses: list | None = None

    def _cause_dict(self, parameter):
        if parameter == WINDOW_STARTS:
            return {"effect": WINDOW_STARTS, "where": "windows after the first", "parameters": {},
                    "interval": {}, "interval_prob": self.interval_prob, "outside_library": False,
                    "formula": _window_starts_formula(self.final.model)}
        effect, index = parse_extension_parameter(parameter, self.final.model.n_links)
        value = float(self.final.fit.values[parameter])
        return {"effect": effect, "where": placement(effect, index),
                "parameters": {parameter: value},
                "interval": {parameter: _interval_at(self.final.model, self.final.fit, parameter,
                                                     self.interval_prob)},
                "interval_prob": self.interval_prob,
                "outside_library": is_torque_term(effect),
                "formula": term_formula(parameter, value, self.final.model.n_links)}

    @property
    def outside_library_terms(self) -> list:
        """The final model's torque terms outside the physical library, in path order.

        Each ``{parameter, joint, where, formula, coefficient, interval,
        interval_prob, delta_bic, outside_library}``: the formula in the
        joint where it acts, the coefficient and interval of the final
        model, and the delta BIC of the step that added it.
        """
        if self.final is None:
            return []
        added = {step.parameter: step.delta_bic for step in self.path[1:]}
        out = []
        for name in self.final.chosen:
            if name == WINDOW_STARTS:
                continue
            effect, index = parse_extension_parameter(name, self.final.model.n_links)
            if not is_torque_term(effect):
                continue
            cause = self._cause_dict(name)
            out.append({"parameter": name, "joint": index + 1, "where": cause["where"],
                        "formula": cause["formula"], "coefficient": cause["parameters"][name],
                        "interval": cause["interval"][name], "interval_prob": self.interval_prob,
                        "delta_bic": _opt(added.get(name)), "outside_library": True})
        return out

    @property
    def named_causes(self) -> list:
        """Every term of the final model, as :attr:`named_cause` gives one; in path order.

        Listed whenever a decisive term was kept; they explain the misfit only
        when :attr:`unexplained` is False.
        """
        if self.final is None or not self.discrepancy_detected:
            return []
        return [self._cause_dict(name) for name in self.final.chosen]

    @property
    def named_cause(self) -> dict | None:
        """``{effect, where, parameters, interval}`` of the strongest kept step, or None.

        None unless the final model reaches the noise floor; values and
        intervals are those of the final model.
        """
        c = self.named
        if c is None:
            return None
        return {**self._cause_dict(c.parameter),
                "alternatives": {a.parameter: float(c.delta_bic - a.delta_bic)
                                 for a in self.alternatives}}

    @property
    def alternatives(self) -> list:
        """Other refitted candidates that also meet the naming criterion, best first.

        Only for a single named term: the candidates refitted at the baseline
        that also reach the noise floor with a decisive gain.
        ``named_cause["alternatives"]`` gives how many BIC units each trails
        the named one by: under 10, the data do not decisively tell them apart.
        """
        if self.named is None or len(self.final.chosen) != 1:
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
            "findings_after": ([f for a in self.extended_analyses for f in a.findings]
                               if self.extended_analyses is not None else None),
            "path": [step.to_dict(self.interval_prob) for step in self.path],
            "backward_removed": self.removed,
            "outside_library_search": None if self.outside is None else self.outside.to_dict(),
            "outside_library_terms": self.outside_library_terms,
            "failed_candidates": list(self.failed),
            "rejected_by_heldout": list(self.rejected),
            "named_causes": self.named_causes,
            "timings": self.timings,
        }

    def save(self, path):
        """Write :meth:`to_dict` as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    def verdict_lines(self) -> list[str]:
        """The verdict alone: the named cause (and its rivals), or why nothing is named."""
        lines = []
        named = self.named_cause
        percent = f"{100 * self.interval_prob:.0f} %"
        if named is not None and named["effect"] == WINDOW_STARTS:
            lines.append(f"**Named cause: the starts of the windows**: {named['formula']}.")
        elif named is not None:
            (name, value), = named["parameters"].items()
            low, high = named["interval"][name]
            if named["outside_library"]:
                lines.append(f"**Named cause, outside the physical library: {named['formula']}** "
                             f"({percent} interval [{low:.4g}, {high:.4g}]): a fitted basis "
                             "function, not a named physical effect.")
            else:
                lines.append(f"**Named cause: {named['effect']} at {named['where']}**, "
                             f"{name} = {value:.4g} ({percent} interval [{low:.4g}, "
                             f"{high:.4g}]).")
            for other, behind in named["alternatives"].items():
                verdict = ("not decisively worse" if behind < DECISIVE_BIC
                           else "decisively worse")
                lines.append(f"{other} also brings the residuals to the noise floor, delta BIC "
                             f"{behind:.1f} behind: {verdict}.")
        if len(self.named_causes) > 1 or (self.named_causes and named is None):
            lines.append("")
            lines.append("Terms of the final model" + ("" if named is not None else
                                                        " (together they do not reach the "
                                                        "noise floor)") + ":")
            for c in self.named_causes:
                if c["effect"] == WINDOW_STARTS:
                    lines.append(f"- {c['formula']}")
                    continue
                (name, value), = c["parameters"].items()
                low, high = c["interval"][name]
                label = (" -- **outside the physical library**: a fitted basis function, not "
                         "a named physical effect" if c["outside_library"] else "")
                lines.append(f"- {c['formula']} ({percent} interval [{low:.4g}, "
                             f"{high:.4g}]){label}")
        if self.unexplained:
            lines.append("")
            lines.append("**The misfit remains unexplained**: no set of candidate terms brings "
                         "the residuals to the noise floor with decisive gains.")
            if self.extended_analyses is not None:
                lines.append("")
                lines.append("After the best model found the residuals still show:")
                lines += [f"- {f}" for a in self.extended_analyses for f in a.findings]
        elif named is None:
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
            score = f"{c.score:.3g}" if np.isfinite(c.score) else ""
            lines.append(f"| {k} | {c.effect} | {c.where} | {score} | "
                         f"{c.explained_fraction:.2f} | {bic} | {floor} |")
        if len(self.path) > 1:
            lines += ["", "## Path", "",
                      "| step | term | value | delta BIC | explained | misfit / floor | "
                      "held-out rms (deg) |", "|---|---|---|---|---|---|---|"]
            for step in self.path:
                d = step.to_dict(self.interval_prob)
                term = ("baseline" if d["parameter"] is None else d["parameter"]
                        + (" (outside the library)" if d["outside_library"] else ""))
                value = "" if d["value"] is None else f"{d['value']:.4g}"
                bic = "" if d["delta_bic"] is None else f"{d['delta_bic']:.1f}"
                lines.append(f"| {d['step']} | {term} | {value} | {bic} | "
                             f"{d['explained_fraction']:.2f} | {d['misfit']:.3g} | "
                             + ", ".join(f"{deg(x):.3g}" for x in d["heldout_rms"]) + " |")
            for r in self.removed:
                lines.append(f"\nBackward step: dropped {r['parameter']} (its removal costs "
                             f"delta BIC {r['delta_bic_loss']:.1f}, not decisive).")
        for r in self.rejected:
            lines.append(f"\nNot kept after step {r['after_step']}: {r['parameter']} (delta BIC "
                         f"{r['delta_bic']:.1f}) predicts the held-out end worse.")
        if self.outside is not None:
            o = self.outside
            lines += ["", "## Outside the physical library", "",
                      f"Scored {o.n_candidates} torque terms (functions of the state and the "
                      f"drive, each in each joint) in {o.rounds} rounds, refitted the best, "
                      f"kept a term only at delta BIC > {DECISIVE_BIC:g}; "
                      f"{len(o.failed)} skipped (a simulation failed); {o.seconds:.0f} s; "
                      f"stopped: {o.stopped}.", ""]
            terms = self.outside_library_terms
            if terms:
                lines += ["| joint | term (outside the physical library) | "
                          f"{100 * self.interval_prob:g} % interval | delta BIC |",
                          "|---|---|---|---|"]
                lines += [f"| {t['joint']} | {t['formula']} | [{t['interval'][0]:.4g}, "
                          f"{t['interval'][1]:.4g}] | {t['delta_bic']:.1f} |" for t in terms]
            else:
                lines.append("No term outside the library was decisive.")
        lines += ["", "## Verdict", "", f"Criterion: {self.criterion}", ""]
        lines += self.verdict_lines()
        g = self.gain
        if g.get("extension") is not None:
            lines += ["", f"## Gain of the extended model ({', '.join(g['extensions'])} free)", "",
                      f"- delta log-likelihood {g['delta_log_likelihood']:.1f}",
                      f"- delta BIC {g['delta_bic']:.1f}",
                      "- delta ELPD (PSIS-LOO, Laplace draws) "
                      + ("n/a" if g["delta_elpd"] is None else f"{g['delta_elpd']:.1f}"),
                      f"- held-out rms (last {100 * self.heldout_fraction:.0f} % of each record, "
                      "deg): before " + ", ".join(f"{deg(x):.3g}" for x in g["heldout_rms_before"])
                      + "; after " + ", ".join(f"{deg(x):.3g}" for x in g["heldout_rms_after"])]
        lines += ["", "Timings (s): " + ", ".join(f"{k} {v:.1f}" for k, v in self.timings.items())]
        return lines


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


def _weighted_squares(analyses, attribute, weights):
    """Sum over the records of ``n_samples * sum((attribute * weights)^2)``."""
    return sum(a.n_samples * float(np.sum((getattr(a, attribute) * weights) ** 2))
               for a in analyses)


def _log_likelihood(lp, theta):
    return float(sum(p.sum() for p in lp.log_likelihood_pointwise(theta[None, :]).values()))


def _bic(lp, log_likelihood):
    return lp.n_dim * np.log(lp.n_observations) - 2.0 * log_likelihood


def _base_log_likelihood(lp, log_likelihood, refit, name):
    """The better of ``lp``'s optimum so far and the point a refit found, its new term at zero.

    A refit frees every parameter; from the base model's optimum it may
    reach a better optimum of the base model itself (on 5 s of the real
    triple pendulum a Stribeck friction refitted to 5e-6 N m gained 106 BIC
    units: the term did nothing, the other parameters moved).  Measured
    against this, a term is credited with what it adds, not with the
    optimiser's luck.
    """
    theta = lp.to_theta(_values_for(lp, {**refit.values, name: 0.0}))
    at_zero = _log_likelihood(lp, theta)
    return max(log_likelihood, at_zero) if np.isfinite(at_zero) else log_likelihood


def _with_free(lp, names, *, refit=False) -> LogPosterior:
    if list(names) == [WINDOW_STARTS]:
        return _with_window_starts(lp, True)
    max_step = lp.max_step
    if refit:
        for name in names:
            step = get_effect(parse_extension_parameter(name, lp.n_links)[0]).refit_max_step
            if step is not None:
                max_step = min(step, max_step or DEFAULT_MAX_STEP)
    return lp.derive(free_extensions=list(lp.extension_names) + list(names), max_step=max_step)


def _values_for(lp, values):
    return {k: v for k, v in values.items() if k in lp.names_all and k not in lp.fixed}


#: Candidates simulated per batch of the score test.  Every simulation of a
#: batch visits every candidate's term at each right-hand side (those at zero
#: are skipped, but visited), so hundreds at once cost more than their share:
#: 630 torque terms took 16 s in one batch, 11 s in batches of 100.
_SCORE_BATCH = 64


def _score_test(lp, baseline, candidates, weights):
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
        wide = _with_free(lp, batch)
        origin = wide.to_theta(_values_for(wide, baseline.values))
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


#: Simulations a refit may take, per free parameter and one more: 50
#: Levenberg-Marquardt iterations.  A refit from the baseline takes 100-600
#: simulations of a 13-parameter model; a wide-secant Stribeck estimate on a
#: record of Coulomb friction went on for 48 000, and found nothing.
REFIT_SIMULATIONS_PER_PARAMETER = 50


#: Largest simulation error a refitted model may carry at its step, as a share
#: of the noise floor per channel.  An error e adds e^2 to the residuals'
#: variance: at a tenth of the floor their rms rises by 0.5 %, well inside the
#: 2 % excess the detection rule allows (residuals.THRESHOLDS["excess"]).
STEP_ERROR_SHARE = 0.1
#: Halvings of the step a refit may take to get there.
MAX_STEP_HALVINGS = 3


def _refit_budget(lp):
    """Simulations a fit from a nearby optimum may take: REFIT_SIMULATIONS_PER_PARAMETER per dimension."""
    return REFIT_SIMULATIONS_PER_PARAMETER * (lp.n_dim + 1)


def _step_error(model, theta):
    """Estimated rms simulation error per channel at ``model``'s step, and ``model`` at half the step.

    The error, shape (n_links,), is the difference to the same simulation at
    half the step, doubled: a bound for any method of order one or more (RK4
    is of order four where the motion is smooth, order one across a joint
    that sticks).
    """
    finer = model.derive(max_step=(model.max_step or DEFAULT_MAX_STEP) / 2)
    coarse, ok = model.predict(theta[None])
    fine, ok_fine = finer.predict(theta[None])
    if not (ok[0] and ok_fine[0]):
        return np.full(model.n_links, np.inf), finer
    squares = sum(np.sum((c[0] - f[0]) ** 2, axis=0) for c, f in zip(coarse, fine))
    count = sum(c.shape[1] for c in coarse)
    return 2.0 * np.sqrt(squares / count), finer


def _resolved(model, result, floor, budget, progress):
    """``(model, result)`` refitted at halved steps until its simulation error is small against ``floor``.

    A friction that makes a joint stick is simulated at the default step with
    an error of 0.018 deg (0.16 N m Stribeck, a record of 0.1 deg noise): the
    true model alone then leaves channel 2 at 1.04 times the floor, and
    whether the path called it explained hung on the last bits of the fit.
    """
    for _ in range(MAX_STEP_HALVINGS):
        error, finer = _step_error(model, result.theta)
        if np.all(error <= STEP_ERROR_SHARE * floor):
            break
        _say(progress, f"  simulation error {np.rad2deg(error.max()):.2g} deg at the step: "
                       f"refitting at max_step {finer.max_step:g} s")
        model = finer
        result = fit(model, _values_for(model, result.values), continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
    return model, result


def _refit(lp, baseline, cause, progress, floor):
    """Refit with the cause's coefficient free, from the baseline and its estimate.

    ``floor`` (rad, per channel) sets how small the refit's simulation error
    must be (:func:`_resolved`).
    """
    extended = _with_free(lp, [cause.parameter], refit=True)
    budget = _refit_budget(extended)
    if cause.parameter == WINDOW_STARTS:
        # The starts begin where the record puts them: the model before it.
        result = fit(extended, _values_for(extended, baseline.values), continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
        _say(progress, f"  refit {WINDOW_STARTS}: F = {result.F:.4g}")
        return extended, result
    prior = extended.priors[cause.parameter]
    low, high = prior.bounds()
    start = float(inside_bounds(cause.estimate, low, high, margin=1e-6))
    values = {**_values_for(extended, baseline.values), cause.parameter: start}
    nested = {**values, cause.parameter: float(np.clip(0.0, low, high))}  # the baseline itself
    result = fit(extended, values, continuation=False, final_nelder_mead=False,
                 max_evaluations=budget)
    if get_effect(parse_extension_parameter(cause.parameter, lp.n_links)[0]).wide_secant_steps:
        # A friction that makes a joint stick bends the misfit into basins a
        # fit of the whole record at once stays in: a Stribeck friction of
        # 0.16 N m, refitted from four starts 0.05 to 0.2 N m, ended at 1.7-6.4
        # times the noise floor's F, and at 1.04-1.14 times by the baseline's
        # continuation in time.
        grown = fit(extended, values, continuation=True, final_nelder_mead=False,
                    max_evaluations=budget)
        if grown.F < result.F:
            result = grown
    if result.F > baseline.F:
        # The extended model holds the baseline, so it cannot fit worse: LM
        # went from the score's estimate into a worse basin, or stepped past a
        # prior bound (c2 at the edge of its prior on the real record) and was
        # put back there.  From the baseline itself, the term at zero, with
        # steps kept inside the bounds.  (Nelder-Mead here took 10 000
        # simulations of a 14-parameter model: three quarters of a diagnosis.)
        result = fit(extended, nested, method="bounded-least-squares", continuation=False,
                     final_nelder_mead=False, max_evaluations=budget)
    if result.F > baseline.F:
        # Still worse (a rugged misfit): the best extended fit known is the
        # baseline itself, with the coefficient at zero (or its prior's edge).
        result = fit(extended, nested, continuation=False, final_nelder_mead=False,
                     max_evaluations=1)
        _say(progress, f"  refit {cause.parameter}: no better than the baseline")
    else:
        extended, result = _resolved(extended, result, floor, budget, progress)
        _say(progress, f"  refit {cause.parameter}: {cause.parameter} = "
                       f"{result.values[cause.parameter]:.4g}")
    return extended, result


def _heldout_rms(lp, values, fraction):
    """Fit without the last ``fraction`` of each record; rms there, per channel (rad)."""
    duration = min(e.record.duration for e in lp.experiments)
    train = lp.restricted((1.0 - fraction) * duration)
    # From the fit of the whole record, a refit's budget: without one, LM on
    # a sticking friction's rugged misfit took 28 000 simulations here (110 s
    # of a 140-s diagnosis) for a held-out rms.
    result = fit(train, _values_for(train, values), continuation=False, final_nelder_mead=False,
                 max_evaluations=_refit_budget(train))
    merged = {**values, **result.values}
    # The estimated starts of the windows in the held-out end are local to
    # them: no fit without the end can know them.  Each model gets them its
    # own way there -- read off the record, or, where they are estimated,
    # fitted to the end with every other parameter frozen at the fit without
    # it -- so the end still tests what carries over: mu and the terms.
    local = [name for name in lp.state_names if name not in train.names_all]
    if local:
        frozen = lp.derive(fixed={**(lp.fixed or {}), **{
            name: merged[name] for name in lp.names if name not in local}})
        starts = fit(frozen, {name: lp.defaults[name] for name in local}, continuation=False,
                     final_nelder_mead=False,
                     max_evaluations=_refit_budget(frozen))
        merged.update({name: starts.values[name] for name in local})
    theta = lp.to_theta(_values_for(lp, merged))
    squares, count = 0.0, 0
    for e, r in zip(lp.experiments, lp.residuals(theta)):
        later = e.record.times > e.record.times[0] + (1.0 - fraction) * duration
        squares = squares + np.sum(r[later] ** 2, axis=0)
        count += int(later.sum())
    return np.sqrt(squares / count)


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


def _say(progress, text):
    if progress:
        print(text, file=sys.stderr, flush=True)


def diagnose(log_posterior: LogPosterior, baseline: FitResult | None = None, *, candidates=None,
             n_confirm=3, interval_prob=0.95, heldout_fraction=0.25, n_draws=200, seed=None,
             start=None, progress=False, max_terms=6, outside_library=True,
             max_outside_terms=MAX_OUTSIDE_TERMS) -> Diagnosis:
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
    if int(max_outside_terms) != max_outside_terms or max_outside_terms < 0:
        raise ValueError(f"max_outside_terms must be a non-negative integer, got "
                         f"{max_outside_terms!r}")
    names = diagnosis_candidates(lp, candidates)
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

    search = PathSearch.start(lp, analyses, n_confirm=int(n_confirm),
                              heldout_fraction=heldout_fraction, max_terms=int(max_terms),
                              progress=progress)
    weights, total, misfit = search.weights, search.total, search.misfit
    scores, _, failed = _score_test(lp, baseline, [n for n in names if n != WINDOW_STARTS],
                                    weights)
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
    group = [_window_starts_cause()] if WINDOW_STARTS in names else []
    for cause in causes[:int(n_confirm)] + group:
        if cause.score <= 0:
            continue
        extended, result = _refit(lp, baseline, cause, progress, floor)
        ll = _log_likelihood(extended, result.theta)
        before = _base_log_likelihood(lp, ll_base, result, cause.parameter)
        cause.refit = result
        cause.delta_log_likelihood = ll - before
        cause.delta_bic = float(_bic(lp, before) - _bic(extended, ll))
        cause.analyses, _ = _analyse(extended, result.theta)
        after = _weighted_squares(cause.analyses, "residual_rms", weights)
        cause.explained_fraction = float(np.clip((total - after) / misfit, 0.0, 1.0))
        extended_lps[cause.parameter] = extended
    causes += group
    refitted = sorted([c for c in causes if c.refit is not None], key=lambda c: -c.delta_bic)
    ranked = refitted + [c for c in causes if c.refit is None]
    timings["refits"] = time.perf_counter() - clock

    clock = time.perf_counter()
    first_state = search.state(lp, baseline, [], analyses, step=0, cause=None)
    path = [first_state]
    final, removed, outside = first_state, [], None
    if detected:
        final = search.forward(first_state, names, path, first_refits=(refitted, extended_lps))
        final = search.backward(final, removed)
    timings["path"] = time.perf_counter() - clock
    if detected and outside_library and not final.reaches_noise_floor:
        clock = time.perf_counter()
        _say(progress, "outside the library: scoring torque terms in every joint ...")
        final, outside = search_torque_terms(search, final, path, max_terms=max_outside_terms)
        _say(progress, f"outside the library: {outside.n_candidates} candidates, "
                       f"{len(outside.failed)} failed, added {outside.added or 'nothing'} "
                       f"({outside.stopped})")
        if outside.added:
            final = search.backward(final, removed)
        timings["outside_library"] = time.perf_counter() - clock

    chosen = [step for step in path[1:] if step.parameter in final.chosen]
    named = None
    if detected and chosen and final.reaches_noise_floor:
        named = max(chosen, key=lambda step: step.delta_bic).cause
    unexplained = detected and not final.reaches_noise_floor

    clock = time.perf_counter()
    if chosen:
        strongest = max(chosen, key=lambda step: step.delta_bic)
        gain_model, gain_fit, gain_name = final.model, final.fit, strongest.parameter
        gain_analyses = final.analyses
        ll_gain = final.log_likelihood
    elif refitted:
        gain_cause = refitted[0]
        gain_model, gain_fit, gain_name = (extended_lps[gain_cause.parameter], gain_cause.refit,
                                           gain_cause.parameter)
        gain_analyses = gain_cause.analyses
        ll_gain = _log_likelihood(gain_model, gain_fit.theta)
    else:
        gain_model = gain_fit = gain_name = gain_analyses = None
    gain = {"extension": None, "extensions": [], "delta_log_likelihood": None,
            "delta_bic": None, "delta_elpd": None, "heldout_rms_before": None,
            "heldout_rms_after": None}
    if gain_model is not None:
        _say(progress, f"gain of {', '.join(final.chosen) or gain_name}: ELPD and held-out "
                       "prediction ...")
        elpd_base = _elpd(lp, baseline, n_draws, rng)
        elpd_ext = _elpd(gain_model, gain_fit, n_draws, rng)
        after = (final.heldout_rms if chosen
                 else _heldout_rms(gain_model, gain_fit.values, heldout_fraction))
        gain.update(
            extension=gain_name, extensions=list(final.chosen) or [gain_name],
            delta_log_likelihood=float(ll_gain - ll_base),
            delta_bic=float(bic_base - _bic(gain_model, ll_gain)),
            delta_elpd=(None if elpd_base is None or elpd_ext is None
                        else float(elpd_ext["elpd_loo"] - elpd_base["elpd_loo"])),
            heldout_rms_before=first_state.heldout_rms.tolist(),
            heldout_rms_after=np.asarray(after).tolist())
    timings["gain"] = time.perf_counter() - clock

    criterion = (f"add a term only when its refit gains delta BIC > {DECISIVE_BIC:g} over the "
                 "model before it, stop when the residuals pass the detection rule "
                 f"({analyses[0].rule}) in every channel or no candidate is decisive, keep "
                 "only steps that predict the held-out end of the records better, then "
                 f"drop every term whose removal costs delta BIC <= {DECISIVE_BIC:g}; the "
                 "misfit is explained only when the final model reaches the noise floor")
    return Diagnosis(baseline=baseline, analyses=analyses, noise_floor=floor, residual_rms=rms,
                     discrepancy_detected=detected, ranked=ranked, named=named,
                     unexplained=unexplained, gain=gain, extended=gain_model,
                     interval_prob=float(interval_prob), heldout_fraction=float(heldout_fraction),
                     criterion=criterion, timings=timings, path=path, final=final,
                     removed=removed, outside=outside, failed=sorted(search.failed | set(failed)),
                     rejected=list(search.rejected),
                     extended_fit=gain_fit,
                     extended_analyses=gain_analyses)


@dataclass
class PathStep:
    """One model of the forward path: the terms added so far and its fit.

    Attributes
    ----------
    step : int
        0 for the baseline.
    parameter : str or None
        The term this step added (None for the baseline and after a backward drop).
    chosen : list of str
        Every term added so far (still in the model).
    model : LogPosterior
    fit : FitResult
    analyses : list of ResidualAnalysis
    log_likelihood, bic : float
    delta_bic : float or None
        Against the previous model of the path.
    explained_fraction : float
        Share of the baseline's misfit beyond the noise floor removed so far.
    residual_rms : ndarray, shape (n_links,)
        Pooled over the records (rad).
    heldout_rms : ndarray, shape (n_links,)
        On the held-out later part of every record, fitted without it (rad).
    misfit : float
        Residual rms over the noise floor, the rms over the channels.
    cause : Cause or None
        The refitted candidate of this step.
    """

    step: int
    parameter: str | None
    chosen: list
    model: LogPosterior
    fit: FitResult
    analyses: list
    log_likelihood: float
    bic: float
    delta_bic: float | None
    explained_fraction: float
    residual_rms: np.ndarray
    heldout_rms: np.ndarray
    misfit: float
    cause: Cause | None = None

    @property
    def reaches_noise_floor(self) -> bool:
        """Whether the residuals pass the detection rule in every channel of every record."""
        return not any(a.discrepancy_detected for a in self.analyses)

    @property
    def outside_library(self) -> bool:
        return self.parameter not in (None, WINDOW_STARTS) and is_torque_term(
            parse_extension_parameter(self.parameter, self.model.n_links)[0])

    def to_dict(self, interval_prob) -> dict:
        """``{step, effect, where, parameter, value, interval, delta_bic, ...}``."""
        out = {"step": self.step, "effect": None, "where": None, "parameter": self.parameter,
               "value": None, "interval": None, "delta_bic": _opt(self.delta_bic),
               "explained_fraction": float(self.explained_fraction),
               "heldout_rms": self.heldout_rms.tolist(), "residual_rms": self.residual_rms.tolist(),
               "misfit": float(self.misfit), "reaches_noise_floor": self.reaches_noise_floor,
               "outside_library": self.outside_library, "formula": None}
        if self.parameter == WINDOW_STARTS:
            out.update(effect=WINDOW_STARTS, where="windows after the first",
                       formula=_window_starts_formula(self.model))
        elif self.parameter is not None:
            effect, index = parse_extension_parameter(self.parameter, self.model.n_links)
            out.update(effect=effect, where=placement(effect, index),
                       value=float(self.fit.values[self.parameter]),
                       interval=_interval_at(self.model, self.fit, self.parameter, interval_prob),
                       formula=term_formula(self.parameter, self.fit.values[self.parameter],
                                            self.model.n_links))
        return out


def term_formula(parameter: str, value: float, n_links: int) -> str:
    """The term as it acts.

    ``"joint 3 torque: -0.0213 * sin(6 (psi3 - psi2))"`` (``"joint 2
    torque: 0.005, constant"``) for a torque term outside the library,
    ``"joint 2: coulomb_friction = 0.015 in -F_j tanh(w_j / eps)"`` for a
    library effect.
    """
    effect, index = parse_extension_parameter(parameter, n_links)
    e = get_effect(effect)
    if is_torque_term(effect):
        function = ", constant" if e.description == "1" else f" * {e.description}"
        return f"{placement(effect, index)} torque: {value:.4g}{function}"
    return f"{placement(effect, index)}: {effect} = {value:.4g} in {e.description}"


class PathSearch:
    """The forward and backward steps of :func:`diagnose`, sharing its weights and misfit.

    Public so that the search outside the library
    (:func:`bayespend.analysis.missing_term.search_torque_terms`) runs the same steps
    over its own candidates.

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
        floor = _pooled(analyses, "noise_floor")
        rms = _pooled(analyses, "residual_rms")
        weights = 1.0 / np.maximum(floor, 1e-9 * np.max(rms))
        total = _weighted_squares(analyses, "residual_rms", weights)
        misfit = max(total - _weighted_squares(analyses, "noise_floor", weights),
                     _MIN_MISFIT_SHARE * total)
        return cls(lp, weights=weights, total=total, misfit=misfit, n_confirm=n_confirm,
                   heldout_fraction=heldout_fraction, max_terms=max_terms, progress=progress)

    def state(self, model, result, chosen, analyses, *, step, cause, delta_bic=None):
        ll = _log_likelihood(model, result.theta)
        after = _weighted_squares(analyses, "residual_rms", self.weights)
        floor, rms = _pooled(analyses, "noise_floor"), _pooled(analyses, "residual_rms")
        return PathStep(step=step, parameter=None if cause is None else cause.parameter,
                        chosen=list(chosen), model=model, fit=result, analyses=analyses,
                        log_likelihood=ll, bic=float(_bic(model, ll)), delta_bic=delta_bic,
                        explained_fraction=float(np.clip((self.total - after) / self.misfit,
                                                         0.0, 1.0)),
                        residual_rms=rms,
                        heldout_rms=_heldout_rms(model, result.values, self.heldout_fraction),
                        misfit=float(np.sqrt(np.mean((rms / floor) ** 2))), cause=cause)

    def _refits(self, state, remaining):
        """Score the remaining candidates at ``state``'s optimum and refit the best.

        :data:`WINDOW_STARTS`, unscored, is refitted beside them while it remains.
        """
        group = [_window_starts_cause()] if WINDOW_STARTS in remaining else []
        remaining = [name for name in remaining if name != WINDOW_STARTS]
        scores, _, failed = _score_test(state.model, state.fit, remaining, self.weights)
        self.failed.update(failed)
        self.rounds += 1
        if failed:
            _say(self.progress, f"  {len(failed)} candidates skipped: a simulation failed")
        causes = sorted((Cause(parameter=name, effect=effect,
                               where=placement(effect, parse_extension_parameter(
                                   name, self.lp.n_links)[1]),
                               score=drop, estimate=estimate,
                               explained_fraction=min(drop / self.misfit, 1.0))
                         for name, effect, drop, estimate in scores), key=lambda c: -c.score)
        models = {}
        for cause in causes[:self.n_confirm] + group:
            if cause.score <= 0:
                continue
            model, result = _refit(state.model, state.fit, cause, self.progress, 1.0 / self.weights)
            ll = _log_likelihood(model, result.theta)
            before = _base_log_likelihood(state.model, state.log_likelihood, result,
                                          cause.parameter)
            cause.refit = result
            cause.delta_log_likelihood = ll - before
            cause.delta_bic = float(_bic(state.model, before) - _bic(model, ll))
            cause.analyses, _ = _analyse(model, result.theta)
            if any(cause is g for g in group):
                after = _weighted_squares(cause.analyses, "residual_rms", self.weights)
                cause.explained_fraction = float(np.clip((self.total - after) / self.misfit, 0, 1))
            models[cause.parameter] = model
        return [c for c in causes + group if c.refit is not None], models

    def forward(self, state, candidates, path, *, first_refits=None, max_terms=None):
        """Add the most decisive candidate while the residuals are above the noise floor.

        Of the refits decisive by delta BIC, the best that also predicts the
        held-out end better (:meth:`predicts_better`) is kept, so that
        held-out rms falls at every kept step.  ``max_terms`` (default: the
        search's) bounds the number of chosen terms.
        """
        max_terms = self.max_terms if max_terms is None else max_terms
        while True:
            remaining = [name for name in candidates if not in_model(state.model, name)]
            self.stopped = ("noise floor" if state.reaches_noise_floor
                            else "max terms" if len(state.chosen) >= max_terms
                            else "no candidates" if not remaining else "")
            if self.stopped:
                break
            if first_refits is not None:
                refits, models = first_refits
                first_refits = None
            else:
                refits, models = self._refits(state, remaining)
            ordered = sorted(refits, key=lambda c: -c.delta_bic)
            decisive = [c for c in ordered if c.delta_bic > DECISIVE_BIC]
            if not decisive:
                self.stopped = "nothing decisive"
                _say(self.progress, "forward: nothing more is decisive"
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
                _say(self.progress, f"forward: {cause.parameter} is decisive (delta BIC "
                                    f"{cause.delta_bic:.1f}) but predicts the held-out end worse: "
                                    "not kept")
            if step is None:
                self.stopped = "held-out worse"
                break
            state = step
            path.append(state)
            value = ("" if state.parameter == WINDOW_STARTS
                     else f" = {state.fit.values[state.parameter]:.4g}")
            _say(self.progress, f"forward step {state.step}: {state.parameter}{value}, delta BIC "
                                f"{state.delta_bic:.1f}, misfit {state.misfit:.3g} x floor")
        return state

    def predicts_better(self, step, before) -> bool:
        """Whether ``step`` predicts the held-out end of the records better than ``before``.

        Both fitted without the end (:attr:`heldout_fraction`); compared by
        the held-out rms over every channel, unweighted as the fit's F is.
        A term that buys its delta BIC on the fitted part and loses on the
        unseen end fits something the records do not repeat.
        """
        return bool(np.sum(step.heldout_rms ** 2) < np.sum(before.heldout_rms ** 2))

    def backward(self, state, removed):
        """Drop, once each, every chosen term whose removal is not decisively worse."""
        for name in list(state.chosen):
            if len(state.chosen) < 2:
                break  # a single term was decisive against the model without it
            model = (_with_window_starts(state.model, False) if name == WINDOW_STARTS else
                     state.model.derive(free_extensions=[x for x in state.model.extension_names
                                                         if x != name]))
            result = fit(model, _values_for(model, state.fit.values), continuation=False,
                         final_nelder_mead=False)
            ll = _log_likelihood(model, result.theta)
            loss = float(_bic(model, ll) - state.bic)
            _say(self.progress, f"backward: dropping {name} costs delta BIC {loss:.1f}")
            if loss <= DECISIVE_BIC:
                analyses, _ = _analyse(model, result.theta)
                removed.append({"parameter": name, "delta_bic_loss": loss})
                state = self.state(model, result, [x for x in state.chosen if x != name],
                                   analyses, step=state.step, cause=None)
        return state


def _interval_at(model, result, name, prob):
    """Laplace interval of ``name`` at ``result``, cut to its prior's support."""
    i = result.names.index(name)
    sd = float(np.sqrt(result.covariance[i, i]))
    value = float(result.values[name])
    z = float(norm.ppf(0.5 + prob / 2))
    support_low, support_high = model.priors[name].bounds()
    return [max(value - z * sd, support_low), min(value + z * sd, support_high)]


def diagnosis_candidates(lp, candidates=None) -> list[str]:
    """What :func:`diagnose` tries: extension coefficients, and :data:`WINDOW_STARTS` where it can.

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
