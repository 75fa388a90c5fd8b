"""A fitted model that travels: ``model.json``, written by every run, read by :func:`load_model`.

A :class:`SavedModel` is everything a :class:`~bayespend.inference.likelihood.LogPosterior`
needs apart from its records: the chain length, the noise model, the
extensions held and the free extension coefficients, the terms outside the
library, the priors, the fixed values and the scale convention, with the
fitted values and their covariance (and posterior draws, from a sampled
run).  :meth:`SavedModel.log_posterior` builds the posterior of new records
with the options of the run, so that on the run's own records it is the
run's posterior bit for bit.

The file holds only plain values (no pickle, no code).  A term outside the
library is written as its basis factors (:class:`~bayespend.model.torque_terms.BasisFactor`:
a kind out of a closed list, its links and harmonic) and registered again
on load; any other extension must be registered in the process that loads
(a built-in, or the user's own, imported first).  Its own module: the
model's file and its rebuild, apart from the run folder that writes it and
the prediction that uses it (:mod:`bayespend.inference.prediction`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import file_sha256, write_json
from ..model.extensions import Extensions, get_effect, is_registered, parse_extension_parameter
from ..model.forcing import PeriodicDrive, forcing_from_dict, forcing_from_record
from ..model.parameters import param_names
from ..model.priors import prior_from_dict
from ..model.torque_terms import (
    BasisFactor,
    is_torque_term,
    register_torque_term,
    torque_term_factors,
)
from .experiment import Experiment
from .likelihood import LogPosterior

__all__ = ["MODEL_FILE", "ModelFileError", "SavedModel", "load_model"]

#: The model's file in a run folder.
MODEL_FILE = "model.json"
#: ``format`` of the file; ``version`` counts changes that an older reader cannot read.
FORMAT, VERSION = "bayespend.model", 1
#: Posterior draws kept in the file: enough for a 94 % band's quantiles (3 % of
#: 400 is 12 draws beyond each edge), few enough for a file of a few hundred kB.
MAX_DRAWS = 400


class ModelFileError(ValueError):
    """A ``model.json`` that cannot be read, or a model that cannot be rebuilt here."""


def _forcing_description(forcing) -> dict:
    """What drove a fitted record: its ``to_dict`` (a table is only named: its record holds it)."""
    try:
        spec = forcing.to_dict()
    except (TypeError, ValueError):  # a forcing class that is not registered
        return {"type": type(forcing).__name__, "registered": False}
    if spec.get("type") == "table":
        return {"type": "table"}
    return spec


def _record_sha256(record):
    """The sha256 of the record's file, None for a record in memory or a file since gone."""
    if record.source is None or not Path(record.source).is_file():
        return None
    return file_sha256(record.source)


def _effect_names(extension_names, held, n_links):
    """The effects of the free coefficients and of the held extensions, each once."""
    names = [parse_extension_parameter(name, n_links)[0] for name in extension_names]
    return list(dict.fromkeys([*names, *held]))


@dataclass(frozen=True)
class SavedModel:
    """A fitted model apart from its records: what ``model.json`` holds.

    Attributes
    ----------
    n_links : int
    names : tuple of str
        The free parameters of the model (mu, free extension coefficients,
        noise), in the order of the run's sampling space; the start states
        of records are not among them (they belong to each record).
    values : dict
        Name -> natural value at the run's optimum, for ``names`` and every
        fixed parameter of the model.
    fixed : dict
        Name -> value held fixed (the scale convention of a free swing among them).
    priors : dict
        Name -> :class:`~bayespend.model.priors.Prior` of each of ``names``.
    covariance : ndarray, shape (n_names, n_names)
        Laplace covariance of ``names`` in the sampling space (log for
        log-scale parameters).
    noise : {"shared", "per_channel", "known"}
    noise_sd : list of float or None
        Known noise sd per channel (rad), with ``noise="known"``.
    ar1 : bool
    extensions : dict
        Extension coefficients held at non-zero values, effect -> value(s).
    extension_settings : dict
        Effect -> settings of its term, where they differ from the effect's defaults.
    free_extensions : tuple of str
        Free extension coefficients, e.g. ``"coulomb_friction[2]"``.
    torque_terms : dict
        Effect name -> tuple of :class:`BasisFactor`, for every term outside
        the library the model uses.
    max_step : float or None
        Largest simulator step of the run (s).
    scale_reference : str or None
        The entry of mu that fixes the scale by convention (``"B1"``), if one does.
    fitted_on : tuple of dict
        The run's records: ``name``, ``path``, ``sha256`` (of the file),
        ``n_samples``, ``t_start``, ``t_end`` and ``forcing`` (its description).
    draws : ndarray, shape (n_draws, n_names), or None
        Posterior draws of ``names``, natural values, from a sampled run.
    source : str
        What made it: ``"fit"``, ``"sample"``, ``"diagnose"`` (the final
        model of a diagnosis), ``"diagnose (stopped)"`` (the last finished
        step of a diagnosis stopped before its end) or ``"diagnose baseline"``.
    """

    n_links: int
    names: tuple
    values: dict
    fixed: dict
    priors: dict
    covariance: np.ndarray
    noise: str
    noise_sd: list | None
    ar1: bool
    extensions: dict
    extension_settings: dict
    free_extensions: tuple
    torque_terms: dict
    max_step: float | None
    scale_reference: str | None
    fitted_on: tuple
    draws: np.ndarray | None
    source: str

    # -- from a run -----------------------------------------------------------------

    @classmethod
    def from_posterior(cls, log_posterior: LogPosterior, fit_result, *, draws=None,
                       source="fit") -> "SavedModel":
        """The model of ``log_posterior`` at the optimum ``fit_result``.

        Parameters
        ----------
        log_posterior : LogPosterior
        fit_result : FitResult
            Its optimum (its ``names`` are ``log_posterior.names``).
        draws : ndarray, shape (n, log_posterior.n_dim), optional
            Posterior draws in the sampling space; at most :data:`MAX_DRAWS`
            of them are kept, evenly spread.
        source : str

        Returns
        -------
        SavedModel
        """
        lp = log_posterior
        if list(fit_result.names) != list(lp.names):
            raise ValueError(f"the fit's parameters {fit_result.names} are not the posterior's "
                             f"{lp.names}")
        states = set(lp.state_names)
        names = tuple(name for name in lp.names if name not in states)
        keep = [lp.names.index(name) for name in names]
        options = lp.options
        held = lp.extensions.to_dict()
        effects = _effect_names(lp.extension_names, held, lp.n_links)
        settings = {}
        for effect in effects:
            stored = tuple(lp.extensions.settings.get(effect, ()))
            if stored and stored != tuple(map(float, get_effect(effect).settings)):
                settings[effect] = list(stored)
        kept_draws = None
        if draws is not None:
            draws = np.asarray(draws, dtype=float)
            if draws.shape[0] > MAX_DRAWS:
                draws = draws[np.linspace(0, draws.shape[0] - 1, MAX_DRAWS).round().astype(int)]
            natural = lp.to_natural(draws)
            kept_draws = np.stack([np.asarray(natural[name], dtype=float) for name in names],
                                  axis=-1)
        noise_sd = options.get("noise_sd")
        return cls(
            n_links=lp.n_links, names=names,
            values={name: float(fit_result.values[name])
                    for name in (*names, *(n for n in lp.fixed if n not in states))},
            fixed={name: float(v) for name, v in lp.fixed.items() if name not in states},
            priors={name: lp.priors[name] for name in names},
            covariance=np.asarray(fit_result.covariance, dtype=float)[np.ix_(keep, keep)],
            noise=lp.noise, ar1=lp.ar1,
            noise_sd=None if noise_sd is None else np.broadcast_to(
                np.asarray(noise_sd, dtype=float), (lp.n_links,)).tolist(),
            extensions=held, extension_settings=settings,
            free_extensions=tuple(lp.extension_names),
            torque_terms={effect: torque_term_factors(effect) for effect in effects
                          if is_torque_term(effect)},
            max_step=None if lp.max_step is None else float(lp.max_step),
            scale_reference=lp.scale_reference,
            fitted_on=tuple({"name": e.name, "path": e.record.source,
                             "sha256": _record_sha256(e.record),
                             "n_samples": int(e.record.n_samples),
                             "t_start": float(e.record.times[0]), "t_end": float(e.record.times[-1]),
                             "forcing": _forcing_description(e.forcing)}
                            for e in lp.experiments),
            draws=kept_draws, source=str(source))

    # -- the file -------------------------------------------------------------------

    def to_dict(self) -> dict:
        """The content of ``model.json``: plain JSON values only."""
        return {
            "format": FORMAT, "version": VERSION, "source": self.source,
            "n_links": self.n_links, "names": list(self.names),
            "values": dict(self.values), "fixed": dict(self.fixed),
            "scale_reference": self.scale_reference,
            "priors": {name: prior.to_dict() for name, prior in self.priors.items()},
            "covariance": self.covariance.tolist(),
            "noise": {"kind": self.noise, "sd": self.noise_sd, "ar1": self.ar1},
            "extensions": self.extensions, "extension_settings": self.extension_settings,
            "free_extensions": list(self.free_extensions),
            "torque_terms": {name: {"formula": " * ".join(f.formula for f in factors),
                                    "factors": [{"kind": f.kind, "a": f.a, "b": f.b,
                                                 "harmonic": f.harmonic} for f in factors]}
                             for name, factors in self.torque_terms.items()},
            "max_step": self.max_step,
            "fitted_on": [dict(r) for r in self.fitted_on],
            "draws": None if self.draws is None else self.draws.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict, *, where="model.json") -> "SavedModel":
        """Inverse of :meth:`to_dict`; registers the terms outside the library it names.

        Raises
        ------
        ModelFileError
            Not a bayespend model, a newer version, an entry missing or of
            the wrong kind, or an extension not registered in this process.
        """
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ModelFileError(f"{where} is not a bayespend model file")
        if data.get("version") != VERSION:
            raise ModelFileError(f"{where} is of model file version {data.get('version')!r}; this "
                                 f"bayespend reads version {VERSION}")
        try:
            for name, term in data["torque_terms"].items():
                factors = tuple(BasisFactor(str(f["kind"]), int(f["a"]), int(f["b"]),
                                            int(f["harmonic"])) for f in term["factors"])
                registered = register_torque_term(factors)
                if registered.name != name:
                    raise ModelFileError(f"{where}: the factors of {name} make {registered.name}")
            n_links = int(data["n_links"])
            names = tuple(str(name) for name in data["names"])
            free = tuple(str(name) for name in data["free_extensions"])
            for effect in _effect_names(free, data["extensions"], n_links):
                if not is_registered(effect):
                    raise ModelFileError(
                        f"{where}: the model uses the extension {effect!r}, which is not "
                        "registered in this process: import the module that registers it first")
            covariance = np.array(data["covariance"], dtype=float).reshape(len(names), len(names))
            draws = data["draws"]
            draws = None if draws is None else np.array(draws, dtype=float).reshape(-1, len(names))
            noise = data["noise"]
            return cls(
                n_links=n_links, names=names,
                values={str(k): float(v) for k, v in data["values"].items()},
                fixed={str(k): float(v) for k, v in data["fixed"].items()},
                priors={name: prior_from_dict(data["priors"][name]) for name in names},
                covariance=covariance, noise=str(noise["kind"]),
                noise_sd=None if noise["sd"] is None else [float(s) for s in noise["sd"]],
                ar1=bool(noise["ar1"]), extensions=dict(data["extensions"]),
                extension_settings={str(k): list(v) for k, v in data["extension_settings"].items()},
                free_extensions=free, torque_terms={
                    name: torque_term_factors(name) for name in data["torque_terms"]},
                max_step=None if data["max_step"] is None else float(data["max_step"]),
                scale_reference=data["scale_reference"],
                fitted_on=tuple(dict(r) for r in data["fitted_on"]),
                draws=draws, source=str(data["source"]))
        except ModelFileError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ModelFileError(f"{where} is damaged ({type(exc).__name__}: {exc})") from None

    def save(self, path) -> Path:
        """Write :meth:`to_dict` to ``path`` (a file, or a folder: its ``model.json``), atomically."""
        path = Path(path)
        if path.is_dir():
            path = path / MODEL_FILE
        write_json(path, self.to_dict())
        return path

    # -- what it does ---------------------------------------------------------------

    def was_fitted_on(self, path) -> bool:
        """Whether the record file ``path`` (by its content) is one the model was fitted on."""
        if path is None or not Path(path).is_file():
            return False
        digest = file_sha256(path)
        return any(r.get("sha256") == digest for r in self.fitted_on)

    def fitted_experiments(self, *, max_bytes=None) -> list:
        """The records the model was fitted on, read back from their files, as experiments.

        Each is the stretch (and every k-th sample) that was fitted, with the
        forcing that drove it and the default start (``initial_state="auto"``).

        Parameters
        ----------
        max_bytes : int, optional
            Of :func:`bayespend.read_record`.

        Raises
        ------
        ValueError
            A record whose file is gone or no longer the one fitted (by its sha256).
        """
        from ..data.record_reader import read_record

        experiments = []
        for entry in self.fitted_on:
            path = entry.get("path")
            if not path or not self.was_fitted_on(path):
                raise ValueError(f"the model's record {path or entry.get('name')} is gone or "
                                 "changed since the fit")
            record = read_record(path) if max_bytes is None else read_record(path,
                                                                             max_bytes=max_bytes)
            if record.n_samples != int(entry["n_samples"]):
                t0 = record.times[0]
                record = record.select(float(entry["t_start"]) - t0, float(entry["t_end"]) - t0)
                every = max(1, round((record.n_samples - 1) / max(int(entry["n_samples"]) - 1, 1)))
                record = record.select(every=every)
            forcing = (forcing_from_record(record) if entry["forcing"].get("type") == "table"
                       else forcing_from_dict(entry["forcing"]))
            experiments.append(Experiment(record, forcing, name=entry["name"]))
        return experiments

    @property
    def structural_names(self) -> tuple:
        """:attr:`names` that change the simulation: mu and free extension coefficients, not noise."""
        mu = set(param_names(self.n_links))
        return tuple(n for n in self.names if n in mu or n in self.free_extensions)

    @property
    def drive_types(self) -> set:
        """The forcing types of the records it was fitted on, e.g. ``{"square"}``."""
        return {r["forcing"].get("type") for r in self.fitted_on}

    def check_forcing(self, forcing, what="the record"):
        """Refuse a forcing that contradicts the model (a ValueError that says why).

        A periodic drive of another kind, or on another joint, than the
        drives the model was fitted on is another rig's drive; an extension
        of the drive itself (a lag, a gain) needs a drive.
        """
        fitted = [r["forcing"] for r in self.fitted_on]
        if isinstance(forcing, PeriodicDrive):
            drives = [f for f in fitted if f.get("type") not in ("none", "table")]
            if drives and not any(f.get("type") == forcing.type_name
                                  and int(f.get("joint", 1)) == forcing.joint for f in drives):
                seen = ", ".join(sorted({f"{f['type']} on joint {int(f.get('joint', 1))}"
                                         for f in drives}))
                raise ValueError(f"{what} is driven by a {forcing.type_name} on joint "
                                 f"{forcing.joint}; the model was fitted on {seen}")
        effects = [get_effect(parse_extension_parameter(name, self.n_links)[0])
                   for name in (*self.free_extensions, *self.extensions)]
        needs_drive = [e.name for e in effects if e.placed_on == "drive" or e.needs_periodic_drive]
        if needs_drive and not isinstance(forcing, PeriodicDrive):
            raise ValueError(f"{what} has no periodic drive, but the model's "
                             f"{', '.join(dict.fromkeys(needs_drive))} act(s) on one")

    def log_posterior(self, experiments, *, noise_sd=None) -> LogPosterior:
        """The run's posterior on ``experiments``: the run's options, priors and fixed values.

        Parameters
        ----------
        experiments : Experiment or sequence of Experiment
            Of a chain of :attr:`n_links` links.
        noise_sd : array_like, shape (n_links,), optional
            Known white noise of this sd per channel (rad) in place of the
            run's noise model: a planned experiment's (:mod:`bayespend.analysis.design`).

        Returns
        -------
        LogPosterior
            On the run's own experiments, the run's posterior bit for bit.
        """
        experiments = [experiments] if isinstance(experiments, Experiment) else list(experiments)
        for e in experiments:
            if e.record.n_links != self.n_links:
                raise ValueError(f"record {e.name} has {e.record.n_links} links; the model is of "
                                 f"{self.n_links}")
        start = np.array([self.values[name] for name in param_names(self.n_links)], dtype=float)
        extensions = Extensions.from_dict(self.extensions, self.n_links,
                                          settings=self.extension_settings or None)
        noise = dict(noise=self.noise, ar1=self.ar1,
                     noise_sd=None if self.noise_sd is None else np.array(self.noise_sd))
        priors = dict(self.priors)
        if noise_sd is not None:
            noise = dict(noise="known", ar1=False, noise_sd=np.broadcast_to(
                np.asarray(noise_sd, dtype=float), (self.n_links,)).copy())
            priors = {k: v for k, v in priors.items() if k in self.structural_names}
        lp = LogPosterior(experiments, start=start, **noise,
                          priors=priors, fixed=dict(self.fixed),
                          max_step=self.max_step, extensions=extensions,
                          free_extensions=list(self.free_extensions))
        missing = [name for name in self.names if name not in lp.names
                   and (noise_sd is None or name in priors)]
        if missing:
            raise ValueError(f"the model's {', '.join(missing)} are not parameters of its "
                             "posterior on these records")
        return lp

    def theta(self, log_posterior: LogPosterior, *, values=None) -> np.ndarray:
        """The optimum (or ``values``, name -> natural value) in the sampling space of ``log_posterior``.

        Parameters the model does not hold (start states of new records) take
        the posterior's defaults, read off the records.
        """
        values = dict(self.values if values is None else values)
        return log_posterior.to_theta({name: v for name, v in values.items()
                                       if name in log_posterior.names})

    def draw_thetas(self, log_posterior: LogPosterior, *, states=None) -> np.ndarray:
        """The posterior draws in the sampling space of ``log_posterior``, shape (n_draws, n_dim).

        ``states`` (name -> value) gives the start states of its records; the
        posterior's defaults otherwise.
        """
        if self.draws is None:
            raise ValueError(f"the model ({self.source}) holds no posterior draws")
        rows = []
        for draw in self.draws:
            values = {**(states or {}), **dict(zip(self.names, draw))}
            rows.append(self.theta(log_posterior, values=values))
        return np.array(rows)


def load_model(path) -> SavedModel:
    """Read ``model.json`` (a file, or a run folder that holds one).

    Raises
    ------
    ModelFileError
        No such file, a folder without one, or a file :meth:`SavedModel.from_dict` refuses.
    """
    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
        if not path.is_file():
            raise ModelFileError(f"{path.parent} holds no model (no {MODEL_FILE}): give the folder "
                                 "of a bayespend fit, sample or diagnose run")
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file or folder")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
        raise ModelFileError(f"{path} is damaged (not JSON)") from None
    return SavedModel.from_dict(data, where=str(path))
