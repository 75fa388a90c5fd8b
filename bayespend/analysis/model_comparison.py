"""Models side by side on the same records: held-out rms, BIC, PSIS-LOO, shared parameters.

:func:`compare_models` takes saved models (:class:`~bayespend.inference.saved_model.SavedModel`)
and records and gives, per model, what :mod:`bayespend.inference.prediction`
says of each record (rms per channel), the BIC of the model at its optimum
on the records, PSIS-LOO where the model holds posterior draws
(:func:`bayespend.sampling.posterior.loo_draws`, through ArviZ) and the
parameters every model shares, with their intervals.  Its own module: the
comparison of models, apart from the prediction of one record and the
page that shows it.

The pointwise log-likelihood treats each time sample as one observation;
the samples of one trajectory are not exchangeable, so the ELPD ranks how
well each model explains the samples given its posterior, as ArviZ's
``compare`` does, not how well it would predict a new record: that is the
held-out rms.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..inference.experiment import Experiment
from ..inference.prediction import BAND, predict, record_forcing
from ..sampling.posterior import loo_draws

__all__ = ["Comparison", "compare_models"]


@dataclass
class Comparison:
    """Models on the same records.

    Attributes
    ----------
    labels : list of str
        One per model (its run folder's name).
    records : list of str
        The records' names.
    rms : ndarray, shape (n_models, n_records, n_links)
        Residual rms of each model's prediction of each record (rad).
    fitted_on : ndarray of bool, shape (n_models, n_records)
        Whether the model was fitted on the record (its rms is no prediction).
    bic : ndarray, shape (n_models,)
        On all the records, at each model's optimum (start states estimated
        or read off as the predictions were).
    n_parameters : ndarray of int, shape (n_models,)
    loo : list of dict or None
        :func:`bayespend.sampling.posterior.loo_draws`'s numbers per model;
        None for a model without posterior draws.
    shared : dict
        Name -> per model ``(value, low, high)``: the optimum and the
        :data:`~bayespend.inference.prediction.BAND` interval (posterior
        draws' quantiles, else the Laplace approximation's).
    """

    labels: list
    records: list
    rms: np.ndarray
    fitted_on: np.ndarray
    bic: np.ndarray
    n_parameters: np.ndarray
    loo: list
    shared: dict

    @property
    def heldout_rms(self) -> np.ndarray:
        """Per model, the rms over every channel of the records it was not fitted on (rad); NaN if none."""
        out = np.full(len(self.labels), np.nan)
        for m in range(len(self.labels)):
            held = ~self.fitted_on[m]
            if held.any():
                out[m] = float(np.sqrt(np.mean(self.rms[m][held] ** 2)))
        return out

    def ranking(self) -> list[int]:
        """Model indices, best first: by ELPD where every model has one, else by held-out rms, else BIC."""
        if all(entry is not None for entry in self.loo):
            return sorted(range(len(self.labels)), key=lambda m: -self.loo[m]["elpd_loo"])
        held = self.heldout_rms
        if np.all(np.isfinite(held)):
            return sorted(range(len(self.labels)), key=lambda m: held[m])
        return sorted(range(len(self.labels)), key=lambda m: self.bic[m])

    def to_dict(self) -> dict:
        """The content of ``comparison.json``."""
        def plain(x):
            return float(x) if math.isfinite(x) else None

        return {"models": [{"label": label, "n_parameters": int(k), "bic": plain(b),
                            "heldout_rms_deg": plain(np.rad2deg(h)), "loo": loo,
                            "records": [{"name": r, "fitted_on": bool(f),
                                         "rms_deg": np.rad2deg(rms).tolist()}
                                        for r, f, rms in zip(self.records, fitted, rms_m)]}
                           for label, k, b, h, loo, fitted, rms_m in zip(
                               self.labels, self.n_parameters, self.bic, self.heldout_rms,
                               self.loo, self.fitted_on, self.rms)],
                "ranking": [self.labels[m] for m in self.ranking()],
                "shared": {name: [list(v) for v in values] for name, values in self.shared.items()},
                "band": BAND}


def _interval(model, name):
    """The optimum of ``name`` and its :data:`BAND` interval, natural units."""
    value = model.values[name]
    j = model.names.index(name)
    if model.draws is not None:
        low, high = np.quantile(model.draws[:, j], [(1 - BAND) / 2, (1 + BAND) / 2])
        return float(value), float(low), float(high)
    z = 1.880794  # the 97th percentile of the standard normal: a central 94 %
    sd = math.sqrt(max(model.covariance[j, j], 0.0))
    prior = model.priors[name]
    if prior.log_scale:
        return float(value), float(value * math.exp(-z * sd)), float(value * math.exp(z * sd))
    return float(value), float(value - z * sd), float(value + z * sd)


def compare_models(models, records, *, labels=None, initial_state="estimate", window=None,
                   seed=0) -> Comparison:
    """Compare ``models`` on ``records``.

    Parameters
    ----------
    models : sequence of SavedModel
        Of one chain length.
    records : sequence of Record
        Of that chain, each driven as it says (checked against every model).
    labels : sequence of str, optional
        Names of the models; ``model 1``, ... by default.
    initial_state : {"record", "estimate"}
        Of each record's start, as :func:`bayespend.predict` takes it.
    window : float, optional
        Predict stretches of this many seconds, each from its own start
        (:func:`bayespend.predict`'s ``window``); the BIC and ELPD are of
        the same stretches.
    seed : int

    Returns
    -------
    Comparison
    """
    models, records = list(models), list(records)
    if len(models) < 2:
        raise ValueError("compare needs at least two models")
    labels = list(labels) if labels is not None else [f"model {m + 1}" for m in range(len(models))]
    names = [Path(r.source).stem if r.source else f"record {k + 1}" for k, r in enumerate(records)]
    names = [n if names.count(n) == 1 else f"{n}_{k + 1}" for k, n in enumerate(names)]
    n_links = models[0].n_links
    forcings = {}  # (model, record) -> the record's forcing, checked against the model once
    for m, (label, model) in enumerate(zip(labels, models)):
        if model.n_links != n_links:
            raise ValueError(f"{label} is a model of {model.n_links} links, {labels[0]} of {n_links}")
        for name, record in zip(names, records):
            if record.n_links != n_links:
                raise ValueError(f"{name} is a record of {record.n_links} links; the models are "
                                 f"of {n_links}")
            forcings[m, name] = record_forcing(model, record, what=name)
    rms = np.empty((len(models), len(records), n_links))
    fitted_on = np.zeros((len(models), len(records)), dtype=bool)
    bic = np.empty(len(models))
    loo = []
    for m, model in enumerate(models):
        starts = []
        for k, (name, record) in enumerate(zip(names, records)):
            p = predict(model, record, initial_state=initial_state, window=window,
                        forcing=forcings[m, name], name=name, seed=seed)
            rms[m, k] = p.rms
            fitted_on[m, k] = model.was_fitted_on(record.source)
            starts.append(p.start_state)
        # The records again, each from the start its prediction used, in one posterior.
        experiments = [Experiment(record, forcings[m, name], initial_state=start, name=f"r{k}",
                                  window=window)
                       for k, (name, record, start) in enumerate(zip(names, records, starts))]
        lp = model.log_posterior(experiments)
        theta = model.theta(lp)
        pointwise = lp.log_likelihood_pointwise(theta[None, :])
        log_likelihood = float(sum(v.sum() for v in pointwise.values()))
        bic[m] = len(model.names) * math.log(lp.n_observations) - 2.0 * log_likelihood
        if model.draws is None:
            loo.append(None)
        else:
            draws = model.draw_thetas(lp)
            with warnings.catch_warnings():
                # Said per model by its n_high_pareto_k, on the page, not once on stderr.
                warnings.simplefilter("ignore", UserWarning)
                loo.append(loo_draws(lp.log_likelihood_pointwise(draws)))
    shared_names = [n for n in models[0].names if all(n in model.names for model in models)]
    shared = {name: [_interval(model, name) for model in models] for name in shared_names}
    return Comparison(labels=labels, records=names, rms=rms, fitted_on=fitted_on, bic=bic,
                      n_parameters=np.array([len(m.names) for m in models]), loo=loo,
                      shared=shared)
