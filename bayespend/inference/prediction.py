"""Predict a record with a saved model: the fit's optimum, or the posterior's band.

:func:`predict` simulates one record with a :class:`~bayespend.inference.saved_model.SavedModel`
from the record's own start (read off it, or estimated with every model
parameter held) and returns a :class:`Prediction`: the residual rms per
channel and, from a sampled run's draws, the posterior predictive mean, its
94 % band and how much of the record the band holds.  Its own module: what a
model says of a record it was not fitted on, apart from the file that keeps
the model and the commands and pages that show it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..model.forcing import NoForcing, forcing_from_record
from .experiment import Experiment
from .fit import fit
from .saved_model import SavedModel

__all__ = ["BAND", "INITIAL_STATES", "Prediction", "predict", "record_forcing"]

#: Central probability of the predictive band (ArviZ's default interval).
BAND = 0.94
#: How the start state of a predicted record is known: estimated by a fit of
#: the start alone with every model parameter held, or read off the record
#: (its ``omega`` columns where present, the smoothed record otherwise).
INITIAL_STATES = ("estimate", "record")


@dataclass
class Prediction:
    """What a model predicts of one record, and how well.

    Attributes
    ----------
    name : str
    path : str or None
        The record's file.
    times : ndarray, shape (n_samples,)
    measured : ndarray, shape (n_samples, n_links)
        The record's angles (rad).
    predicted : ndarray, shape (n_samples, n_links)
        The model at its optimum (rad), measured as the record is (channel
        effects applied).
    residuals : ndarray, shape (n_samples, n_links)
        ``measured - predicted``.
    initial_state : {"record", "estimate"}
    start_state : ndarray, shape (2 n_links,)
        The state the simulation started from (angles then rates).
    window : float or None
        Length of the stretches predicted each from its own start (s); None: one trajectory.
    mean : ndarray, shape (n_samples, n_links), or None
        Posterior predictive mean (a sampled model only).
    band : ndarray, shape (2, n_samples, n_links), or None
        The :data:`BAND` central interval of a new measurement: simulated
        draws plus noise drawn from each draw's noise model.
    n_draws : int
        Posterior draws simulated (0 without a band).
    source : str
        The model's :attr:`SavedModel.source`.
    """

    name: str
    path: str | None
    times: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray
    residuals: np.ndarray
    initial_state: str
    start_state: np.ndarray
    mean: np.ndarray | None = None
    band: np.ndarray | None = None
    n_draws: int = 0
    source: str = "fit"
    window: float | None = None

    @property
    def band_level(self) -> float:
        """Central probability of :attr:`band`."""
        return BAND

    @property
    def n_samples(self) -> int:
        return int(self.times.size)

    @property
    def rms(self) -> np.ndarray:
        """Residual rms per channel (rad), shape (n_links,)."""
        return np.sqrt(np.mean(self.residuals ** 2, axis=0))

    @property
    def coverage(self) -> np.ndarray | None:
        """Share of the samples inside the band, per channel, shape (n_links,); None without one."""
        if self.band is None:
            return None
        inside = (self.measured >= self.band[0]) & (self.measured <= self.band[1])
        return inside.mean(axis=0)

    def to_dict(self) -> dict:
        """An entry of ``prediction.json``'s ``records``."""
        coverage = self.coverage
        return {"name": self.name, "path": self.path, "n_samples": self.n_samples,
                "t_start": float(self.times[0]), "t_end": float(self.times[-1]),
                "rms": self.rms.tolist(), "rms_deg": np.rad2deg(self.rms).tolist(),
                "initial_state": self.initial_state, "start_state": self.start_state.tolist(),
                "window": self.window,
                "band": BAND if self.band is not None else None, "n_draws": self.n_draws,
                "coverage": None if coverage is None else coverage.tolist(),
                "source": self.source}


def record_forcing(model: SavedModel, record, *, what="the record"):
    """The forcing ``record`` says drove it, checked against ``model``.

    A record that says none is a free swing when the model was fitted on
    free swings; otherwise it is refused (the model's drive is no default).
    """
    forcing = forcing_from_record(record)
    if forcing is None:
        if model.drive_types <= {"none"}:
            forcing = NoForcing()
        else:
            raise ValueError(f"{what} says no forcing (no tau columns, no '# forcing:' line); the "
                             f"model was fitted on driven records ({', '.join(sorted(model.drive_types))}): "
                             "add the record's '# forcing:' line, 'none' for a free swing")
    model.check_forcing(forcing, what)
    return forcing


def predict(model: SavedModel, record, *, initial_state="estimate", window=None, forcing=None,
            name=None, seed=0, max_evaluations=2000) -> Prediction:
    """Predict ``record`` with ``model``, from the record's own start.

    Parameters
    ----------
    model : SavedModel
        :func:`bayespend.load_model`'s.
    record : Record
        Of a chain of ``model.n_links`` links, driven as its ``tau`` columns
        or ``# forcing:`` line say (checked against the model:
        :meth:`SavedModel.check_forcing`).
    initial_state : {"estimate", "record"}
        Fit the start (every model parameter held at the optimum) to the
        record, at most ``max_evaluations`` simulations (the default); or
        read it off the record.  Read off, it carries the smoothing's error
        at the record's edge, which one trajectory keeps: a plain model of
        the 0.8 Hz stand-in cut at 100 s predicted 1.0-1.6 deg rms from the
        start read off, 0.11-0.19 deg from the start estimated.
    window : float, optional
        Predict stretches of ``window`` seconds, each from the state read
        off the record at its start (the first as ``initial_state`` says):
        for a chaotic record, whose one trajectory no model follows for
        long.  One trajectory by default.
    forcing : Forcing, optional
        Instead of the record's own.
    name : str, optional
        The record's name in outputs; its file's stem by default.
    seed : int
        Of the noise drawn for the band.

    Returns
    -------
    Prediction

    Raises
    ------
    ValueError
        A record of another chain length, a forcing the model contradicts,
        or an unknown ``initial_state``.
    """
    if initial_state not in INITIAL_STATES:
        raise ValueError(f"initial_state must be one of {', '.join(INITIAL_STATES)}, got "
                         f"{initial_state!r}")
    label = name or (None if record.source is None else _stem(record.source)) or "record"
    if record.n_links != model.n_links:
        raise ValueError(f"{label} is a record of {record.n_links} links; the model is of "
                         f"{model.n_links}")
    if forcing is None:
        forcing = record_forcing(model, record, what=label)
    else:
        model.check_forcing(forcing, label)
    experiment = Experiment(record, forcing, initial_state=initial_state, name="record",
                            window=window)
    lp = model.log_posterior([experiment])
    states = {}
    if initial_state == "estimate":
        held = lp.derive(fixed={**lp.fixed, **{n: model.values[n] for n in model.names}})
        found = fit(held, continuation=True, final_nelder_mead=False,
                    max_evaluations=max_evaluations)
        states = {n: found.values[n] for n in lp.state_names}
    theta = model.theta(lp, values={**model.values, **states})
    predictions, ok = lp.predict(theta[None, :])
    if not ok[0]:
        raise ValueError(f"the model's simulation of {label} failed")
    predicted = predictions[0][0]
    start_state = _simulated_start(lp, theta)
    mean = band = None
    n_draws = 0
    if model.draws is not None:
        thetas = model.draw_thetas(lp, states=states)
        simulated, ok = lp.predict(thetas)
        simulated, thetas = simulated[0][ok], thetas[ok]
        rng = np.random.default_rng(seed)
        sigma, ar1 = lp.noise_model.sigma_and_ar1(lp.to_natural(thetas), len(thetas))
        measured = simulated + lp.noise_model.draw(rng, record.times, sigma, ar1)
        mean = simulated.mean(axis=0)
        band = np.quantile(measured, [(1 - BAND) / 2, (1 + BAND) / 2], axis=0)
        n_draws = int(len(thetas))
    return Prediction(name=label, path=record.source, times=record.times, measured=record.angles,
                      predicted=predicted, residuals=record.angles - predicted,
                      initial_state=initial_state, start_state=start_state, mean=mean,
                      band=band, n_draws=n_draws, source=model.source, window=window)


def _simulated_start(lp, theta):
    """The start state of the prediction: its estimated state parameters, or the one read off."""
    natural = lp.to_natural(theta)
    if lp.state_names:
        return np.array([float(natural[n]) for n in lp.state_names])
    states, _ = lp.experiments[0].read_states()
    return states[0] if states.size else np.zeros(2 * lp.n_links)


def _stem(path) -> str:
    return Path(path).stem

