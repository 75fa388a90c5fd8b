"""What a diagnosis found: its candidates, the models of its path, and the verdict.

:class:`Diagnosis` is what :func:`bayespend.analysis.discrepancy.diagnose`
returns; :class:`Cause` is one candidate and its refit, :class:`PathStep` one
model of the path of refits.  They hold the results, write them
(``diagnosis.json``: :meth:`Diagnosis.to_dict`, :meth:`Diagnosis.save`) and
tell them (:meth:`Diagnosis.summary_lines`, :meth:`Diagnosis.verdict_lines`,
:func:`term_formula`).  Their own module: they are what the search found,
apart from how it searched (:mod:`bayespend.analysis.path_search`,
:mod:`bayespend.analysis.refit`), and what a report or a run folder reads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import norm

from ..model.extensions import (
    get_effect,
    parse_extension_parameter,
    placement,
)
from ..model.torque_terms import is_torque_term
from ..inference.fit import FitResult
from ..inference.likelihood import LogPosterior
from ..inference.units import parameter_unit, shown_in
from .candidates import WINDOW_STARTS
from .missing_term import TorqueSearch
from .refit import DECISIVE_BIC

__all__ = ["Cause", "Diagnosis", "PartialDiagnosis", "PathStep", "term_formula",
           "window_starts_cause"]


def _window_starts_formula(lp) -> str:
    windows = sum(len(e.window_starts) - 1 for e in lp.experiments)
    return (f"the start state of each of the {windows} windows after the first, estimated "
            f"({2 * lp.n_links * windows} parameters) instead of read off the record")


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


def window_starts_cause() -> "Cause":
    """The :data:`WINDOW_STARTS` candidate, unscored."""
    return Cause(parameter=WINDOW_STARTS, effect=WINDOW_STARTS, where="windows after the first",
                 score=np.nan, estimate=np.nan, explained_fraction=0.0)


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
            reference = self.model.scale_reference
            out.update(effect=effect, where=placement(effect, index),
                       value=float(self.fit.values[self.parameter]),
                       unit=parameter_unit(self.parameter, self.model.n_links,
                                           scale_reference=reference),
                       interval=_interval_at(self.model, self.fit, self.parameter, interval_prob),
                       formula=term_formula(self.parameter, self.fit.values[self.parameter],
                                            self.model.n_links, scale_reference=reference))
        return out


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
        Terms the backward step dropped, ``{parameter, delta_bic_loss, n_starts,
        n_ended, start_spread}``: the refit's starts, how many ended (a failed
        simulation ends none), and how far apart in log-likelihood (None: none ended).
    outside : TorqueSearch or None
        What the search outside the library did (None when it did not run).
    failed : list of str
        Candidates the score tests skipped because a simulation failed.
    rejected : list of dict
        Decisive refits not kept since they predicted the held-out end
        worse (:attr:`~bayespend.analysis.path_search.PathSearch.rejected`).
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
        reference = self.final.model.scale_reference
        return {"effect": effect, "where": placement(effect, index),
                "parameters": {parameter: value},
                "units": {parameter: parameter_unit(parameter, self.final.model.n_links,
                                                    scale_reference=reference)},
                "interval": {parameter: _interval_at(self.final.model, self.final.fit, parameter,
                                                     self.interval_prob)},
                "interval_prob": self.interval_prob,
                "outside_library": is_torque_term(effect),
                "formula": term_formula(parameter, value, self.final.model.n_links,
                                        scale_reference=reference)}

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
        percent = f"{100 * self.interval_prob:.3g} %"  # 99.9 %, not 100 %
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
                scale, unit = shown_in(named["units"][name])
                unit = f" {unit}" if unit else ""
                lines.append(f"**Named cause: {named['effect']} at {named['where']}**, "
                             f"{name} = {scale * value:.4g}{unit} ({percent} interval "
                             f"[{scale * low:.4g}, {scale * high:.4g}]{unit}).")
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


@dataclass
class PartialDiagnosis:
    """What a diagnosis that stopped before its end had found.

    Written as ``diagnosis.json`` (``"partial": true``) by an interrupted
    ``bayespend diagnose`` or one stopped by ``--max-time``; the same command
    with ``--resume`` goes on from its kept fits
    (:mod:`bayespend.inference.fit_store`).

    Attributes
    ----------
    reason : str
        ``"interrupted"`` or ``"time limit"``.
    stage : str
        The stage it stopped in (``"baseline fit"``, ``"score test"``,
        ``"refits"``, ``"path"``, ``"outside the library"``, ``"gain"``).
    baseline : FitResult or None
        None when it stopped in the baseline fit.
    ranked : list of Cause
        The candidates scored at the baseline, refitted ones first; empty
        before the score test ended.
    path : list of PathStep
        The path's finished steps, the baseline first.
    interval_prob : float
    timings : dict
        Stage -> seconds, of the stages that ended.
    """

    reason: str
    stage: str
    baseline: FitResult | None
    ranked: list
    path: list
    interval_prob: float
    timings: dict

    def to_dict(self) -> dict:
        """The contents of a partial ``diagnosis.json``."""
        return {"partial": True, "reason": self.reason, "stage": self.stage,
                "ranked_causes": [c.to_dict() for c in self.ranked],
                "path": [step.to_dict(self.interval_prob) for step in self.path],
                "timings": self.timings}

    def save(self, path):
        """Write :meth:`to_dict` as JSON."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    def summary_lines(self) -> list[str]:
        """A readable account of what was found before it stopped (Markdown)."""
        lines = ["# Diagnosis (partial)", "",
                 f"Stopped ({self.reason}) in the stage: {self.stage}.  Run the same command "
                 "with --resume to go on: the fits that finished are kept.", ""]
        if self.ranked:
            lines += ["Candidates by score: " + ", ".join(
                f"{c.parameter} {c.score:.3g}" for c in self.ranked[:8]), ""]
        for step in self.path:
            d = step.to_dict(self.interval_prob)
            term = "baseline" if d["parameter"] is None else d["parameter"]
            lines.append(f"- step {d['step']}: {term}, misfit {d['misfit']:.3g} x floor")
        return lines


def term_formula(parameter: str, value: float, n_links: int, *,
                 scale_reference: str | None = None) -> str:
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
    scale, unit = shown_in(parameter_unit(parameter, n_links, scale_reference=scale_reference))
    shown = f"{scale * value:.4g} {unit}".rstrip()
    return f"{placement(effect, index)}: {effect} = {shown} in {e.description}"


def _interval_at(model, result, name, prob):
    """Laplace interval of ``name`` at ``result``, cut to its prior's support."""
    i = result.names.index(name)
    sd = float(np.sqrt(result.covariance[i, i]))
    value = float(result.values[name])
    z = float(norm.ppf(0.5 + prob / 2))
    support_low, support_high = model.priors[name].bounds()
    return [max(value - z * sd, support_low), min(value + z * sd, support_high)]
