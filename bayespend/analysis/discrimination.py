"""Which run tells two causes apart: the expected delta BIC between two hypotheses.

A diagnosis can end with two causes it cannot tell apart on the records it
has: two effects that explain the misfit equally, or an effect and none.
:func:`discriminate` ranks candidate next runs (as
:func:`bayespend.analysis.design.design` builds them) by how decisively a
joint fit of the run's records with the new one would prefer the true
hypothesis, whichever it is (docs/design.md §4.5):

- each hypothesis is the run's model with its extension coefficients free
  (``()`` for "none"), fitted on the run's records; a coefficient the
  records cannot see is planned at the size they cannot exclude (two sd);
- for a candidate, each hypothesis's prediction ``s_H`` of every record
  (the run's and the candidate's, at its fit) and its sensitivities ``J_H``
  with respect to its own parameters, whitened by the planned noise;
- were A true, the best fit of B to its data leaves, to first order, the
  part of ``s_A - s_B`` that ``J_B`` cannot reach:
  ``dBIC(A over B) = |(I - J_B J_B^+)(s_A - s_B)|^2 + (k_B - k_A) log N``;
  and the same with A and B swapped;
- the criterion is the smaller of the two: the run must separate the
  hypotheses whichever is true.  Candidates too nonlinear for the first-order
  prediction (the start-state sensitivity of
  :data:`bayespend.analysis.design.CHAOTIC_GROWTH`) are ranked last.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import write_json
from ..data.record import Record
from ..inference.experiment import Experiment
from ..inference.fit import fit
from ..inference.laplace import sensitivities
from ..inference.saved_model import SavedModel
from ..model.extensions import parse_extension_parameter
from .candidate_runs import Candidate, base_experiment, planned_candidates, planned_noise
from .design import CHAOTIC_GROWTH, lyapunov_from_growth
from .refit import bic, total_log_likelihood

__all__ = ["Discrimination", "Separation", "discriminate", "fit_hypothesis", "parse_hypothesis",
           "planning_values"]

#: The hypothesis of no further effect.
NONE = "none"


def parse_hypothesis(text: str, n_links: int) -> tuple:
    """Extension coefficients of a hypothesis: ``"none"``, or names joined by ``+``.

    ``"coulomb_friction[2]"``, ``"quadratic_drag[2]+coulomb_friction[3]"``.

    Raises
    ------
    ValueError
        On a name that is not an extension coefficient of the chain.
    """
    text = str(text).strip()
    if text == NONE:
        return ()
    names = tuple(dict.fromkeys(n.strip() for n in text.split("+") if n.strip()))
    if not names:
        raise ValueError(f"hypothesis {text!r} is empty: give 'none' or extension coefficients")
    for name in names:
        parse_extension_parameter(name, n_links)
    return names


def _label(names) -> str:
    return "+".join(names) if names else NONE


@dataclass(frozen=True)
class Separation:
    """What one candidate is expected to tell.

    Attributes
    ----------
    candidate : Candidate
    delta_bic : tuple of float
        Expected BIC of B minus that of A were A true, and of A minus B
        were B true, after the joint fit.
    lyapunov : float
        Largest Lyapunov exponent along the candidate's trajectory under A (1/s).
    chaotic : bool
    """

    candidate: Candidate
    delta_bic: tuple
    lyapunov: float
    chaotic: bool

    @property
    def criterion(self) -> float:
        """The smaller expected delta BIC: how decisively it separates, whichever is true."""
        return float(min(self.delta_bic))

    def to_dict(self) -> dict:
        return {**self.candidate.to_dict(), "label": self.candidate.label,
                "delta_bic": [float(x) for x in self.delta_bic], "criterion": self.criterion,
                "lyapunov": float(self.lyapunov), "chaotic": bool(self.chaotic)}

    @classmethod
    def from_dict(cls, data: dict) -> "Separation":
        return cls(candidate=Candidate.from_dict(data), delta_bic=tuple(data["delta_bic"]),
                   lyapunov=float(data["lyapunov"]), chaotic=bool(data["chaotic"]))


@dataclass
class Discrimination:
    """The ranked candidates of :func:`discriminate`.

    Attributes
    ----------
    hypotheses : list of list of str
        A's and B's extension coefficients (empty: none).
    values : list of dict
        Each hypothesis fitted on the run's records, its coefficients as the
        plan takes them (:func:`planning_values`): name -> natural value.
    current_delta_bic : float
        BIC of B minus BIC of A on the run's records (positive favours A).
    noise_sd : list of float
        The planned noise sd per channel (rad).
    scores : list of Separation
        Best first: those that are not chaotic, each group by criterion, highest first.
    """

    hypotheses: list
    values: list
    current_delta_bic: float
    noise_sd: list
    scores: list

    @property
    def labels(self) -> list:
        return [_label(h) for h in self.hypotheses]

    @property
    def recommended(self) -> Separation:
        return self.scores[0]

    def to_dict(self) -> dict:
        best = self.recommended
        return {"hypotheses": [list(h) for h in self.hypotheses], "labels": self.labels,
                "values": [dict(v) for v in self.values],
                "current_delta_bic": float(self.current_delta_bic),
                "noise_sd": [float(s) for s in self.noise_sd],
                "recommended": {"forcing": best.candidate.forcing.to_dict(),
                                "duration": best.candidate.duration, "rate": best.candidate.rate,
                                "start": best.to_dict()["start"], "label": best.candidate.label,
                                "delta_bic": list(best.to_dict()["delta_bic"]),
                                "criterion": best.criterion, "chaotic": best.chaotic},
                "candidates": [s.to_dict() for s in self.scores]}

    @classmethod
    def from_dict(cls, data: dict) -> "Discrimination":
        return cls(hypotheses=[list(h) for h in data["hypotheses"]],
                   values=[dict(v) for v in data["values"]],
                   current_delta_bic=float(data["current_delta_bic"]),
                   noise_sd=list(data["noise_sd"]),
                   scores=[Separation.from_dict(s) for s in data["candidates"]])

    def save(self, path) -> Path:
        path = Path(path)
        write_json(path, self.to_dict())
        return path

    @classmethod
    def load(cls, path) -> "Discrimination":
        return cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))


def _hypothesis_posterior(model, experiments, names, noise_sd=None):
    lp = model.log_posterior(experiments, noise_sd=noise_sd)
    free = [*model.free_extensions, *[n for n in names if n not in model.free_extensions]]
    return lp if list(free) == list(model.free_extensions) else lp.derive(free_extensions=free)


def fit_hypothesis(model: SavedModel, experiments, names) -> tuple:
    """The run's model with ``names`` free, fitted on ``experiments`` from the run's optimum.

    Returns
    -------
    values : dict
        Name -> natural value at the fit (its start states included).
    bic : float
        Of the fit.
    sd : dict
        Name -> Laplace sd (natural units) of each of ``names``.
    """
    lp = _hypothesis_posterior(model, experiments, names)
    start = {n: model.values[n] for n in lp.names if n in model.values}
    result = fit(lp, start=start, continuation=False, final_nelder_mead=False)
    theta = lp.to_theta(result.values)
    return (dict(result.values), bic(lp, total_log_likelihood(lp, theta)),
            {n: result.sd[n] for n in names})


def planning_values(values, sd, names) -> dict:
    """A hypothesis's coefficients as the plan assumes them: as large as the records allow.

    An effect the run's records cannot see is fitted near zero, where it
    would predict nothing anywhere; the plan takes each coefficient at its
    fitted value or two sd from zero, whichever is farther (the size the
    records cannot exclude), with the fitted value's sign.
    """
    out = dict(values)
    for n in names:
        v = float(values[n])
        out[n] = float(np.copysign(max(abs(v), 2.0 * sd[n]), v if v != 0 else 1.0))
    return out


def _whitened(lp, theta, noise_sd, keep_states):
    """Predictions and sensitivities of every record, whitened and stacked; growth of the new record."""
    predictions, ok = lp.predict(theta[None, :])
    if not ok[0]:
        raise ValueError("a hypothesis's simulation of the candidate failed")
    index, jacobians = sensitivities(lp, theta)
    sd = np.asarray(noise_sd)[None, :]
    signal = np.concatenate([(p[0] / sd).ravel() for p in predictions])
    matrix = np.concatenate([(j / sd[..., None]).reshape(-1, index.size) for j in jacobians])
    columns = [lp.names[i] for i in index]
    new_states = [columns.index(n) for n in lp.state_names[-2 * lp.n_links:]]
    growth = np.linalg.svd(jacobians[-1][:, :, new_states], compute_uv=False)[:, 0]
    if not keep_states:
        matrix = np.delete(matrix, new_states, axis=1)
    return signal, matrix, growth


def _separation(model, hypotheses, values, experiments, candidate, noise_sd):
    times = np.arange(candidate.n_samples) / candidate.rate
    blank = Record(times=times, angles=np.zeros((times.size, model.n_links)), source=None)
    new = Experiment(blank, candidate.forcing, initial_state="estimate", name="candidate")
    start = (np.zeros(2 * model.n_links) if candidate.start is None
             else np.asarray(candidate.start, dtype=float))
    fitted = []
    for names, vals in zip(hypotheses, values):
        lp = _hypothesis_posterior(model, [*experiments, new], names, noise_sd)
        states = dict(zip(lp.state_names[-2 * model.n_links:], start))
        theta = lp.to_theta({n: v for n, v in {**model.values, **vals, **states}.items()
                             if n in lp.names})
        fitted.append(_whitened(lp, theta, noise_sd, keep_states=candidate.start is not None))
    n_obs = fitted[0][0].size
    delta = []
    for true, other, k_true, k_other in ((0, 1, len(hypotheses[0]), len(hypotheses[1])),
                                         (1, 0, len(hypotheses[1]), len(hypotheses[0]))):
        gap = fitted[true][0] - fitted[other][0]
        matrix = fitted[other][1]
        reach, *_ = np.linalg.lstsq(matrix, gap, rcond=None)
        left = gap - matrix @ reach
        delta.append(float(left @ left + (k_other - k_true) * np.log(n_obs)))
    lam, log_growth = lyapunov_from_growth(times, fitted[0][2])
    return Separation(candidate=candidate, delta_bic=tuple(delta), lyapunov=lam,
                      chaotic=bool(log_growth > CHAOTIC_GROWTH))


def discriminate(model: SavedModel, experiments, a, b, *, candidates=None, space=None,
                 forcing=None, starts=None, duration=None, rate=None, noise_sd=None,
                 progress=False) -> Discrimination:
    """Rank candidate next runs by the expected delta BIC between hypotheses ``a`` and ``b``.

    Parameters
    ----------
    model : SavedModel
        The run's model (:func:`bayespend.load_model`).
    experiments : sequence of Experiment
        The records it was fitted on.
    a, b : str or sequence of str
        Each a hypothesis: extension coefficients to free (:func:`parse_hypothesis`), or "none".
    candidates, space, forcing, starts, duration, rate :
        As :func:`bayespend.analysis.design.design`.
    noise_sd : array_like, shape (n_links,), optional
        Planned noise sd (rad); the run's own estimate by default.
    progress : bool

    Returns
    -------
    Discrimination

    Raises
    ------
    ValueError
        On a hypothesis that is not one, two equal hypotheses, a noise sd
        that is not positive, or no candidates.
    """
    from tqdm import tqdm

    hypotheses = [parse_hypothesis(h if isinstance(h, str) else "+".join(h) or NONE,
                                   model.n_links) for h in (a, b)]
    if set(hypotheses[0]) == set(hypotheses[1]):
        raise ValueError(f"the hypotheses are the same ({_label(hypotheses[0])})")
    experiments = list(experiments)
    noise_sd = planned_noise(model) if noise_sd is None else np.broadcast_to(
        np.asarray(noise_sd, dtype=float), (model.n_links,)).copy()
    if not (np.all(np.isfinite(noise_sd)) and np.all(noise_sd > 0)):
        raise ValueError(f"noise_sd must be positive, got {noise_sd!r}")
    candidates = planned_candidates(model, base_experiment(model), candidates=candidates,
                                    space=space, forcing=forcing, starts=starts,
                                    duration=duration, rate=rate)
    fits = [fit_hypothesis(model, experiments, h) for h in hypotheses]
    values = [planning_values(v, sd, h) for (v, _, sd), h in zip(fits, hypotheses)]
    scores = [_separation(model, hypotheses, values, experiments, c, noise_sd)
              for c in tqdm(candidates, desc="discriminate", unit="candidate",
                            disable=not progress)]
    order = sorted(range(len(scores)), key=lambda k: (scores[k].chaotic, -scores[k].criterion, k))
    return Discrimination(hypotheses=[list(h) for h in hypotheses], values=values,
                          current_delta_bic=fits[1][1] - fits[0][1], noise_sd=noise_sd.tolist(),
                          scores=[scores[k] for k in order])
