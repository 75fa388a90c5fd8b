"""The identity of a run: what ``run.json`` says the run was.

:func:`run_identity` gathers the command line, the
:class:`~bayespend.app.posterior_settings.PosteriorSettings`, a plain
description of the posterior (:func:`posterior_description`: forcings,
priors, noise model, initial states, windows, extensions, free and fixed
parameters), the package version and the sha256 of every record file.  Its
own module: what a run was, apart from the folder that keeps it and refuses
a run whose identity differs (:func:`bayespend.app.rundir.check_identity`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from .. import __version__
from .._io import file_sha256
from ..inference.likelihood import LogPosterior
from ..model.forcing import TabulatedTorque
from .posterior_settings import PosteriorSettings

__all__ = ["KINDS", "posterior_description", "run_identity"]

#: The kinds of run a folder can hold.
KINDS = ("fit", "sample", "diagnose", "demo")


def _array_sha256(*arrays) -> str:
    digest = hashlib.sha256()
    for array in arrays:
        digest.update(np.ascontiguousarray(array, dtype=float).tobytes())
    return digest.hexdigest()


def _forcing_description(forcing):
    if isinstance(forcing, TabulatedTorque):
        # The table can be as long as the record: its hash stands for it.
        return {"type": "table", "sha256": _array_sha256(forcing.times, forcing.torques)}
    return forcing.to_dict()


def posterior_description(log_posterior: LogPosterior) -> dict:
    """Everything that defines ``log_posterior``, as plain JSON values.

    Returns
    -------
    dict
        ``names`` (free), ``fixed``, ``noise``, ``known_sd``, ``ar1``,
        ``extensions`` (held values), ``free_extensions``, ``max_step``,
        ``priors`` (of every parameter) and ``experiments`` (name, record
        length, forcing, initial state, window of each).
    """
    lp = log_posterior
    experiments = []
    for e in lp.experiments:
        state = e.initial_state
        experiments.append({
            "name": e.name, "n_samples": int(e.record.n_samples),
            "t_start": float(e.record.times[0]), "t_end": float(e.record.times[-1]),
            "forcing": _forcing_description(e.forcing),
            "initial_state": state if isinstance(state, str) else [float(v) for v in state],
            "window": None if e.window is None else float(e.window),
            "window_states": e.window_states})
    return {"names": list(lp.names), "fixed": dict(lp.fixed), "noise": lp.noise,
            "known_sd": (None if lp.noise_model.known_sd is None
                         else lp.noise_model.known_sd.tolist()),
            "ar1": bool(lp.ar1), "extensions": lp.extensions.to_dict(),
            "free_extensions": list(lp.extension_names),
            "max_step": None if lp.max_step is None else float(lp.max_step),
            "priors": {name: lp.priors[name].to_dict() for name in lp.names_all},
            "experiments": experiments}


def _record_files(log_posterior):
    """Record files of the experiments (each once), with their sha256."""
    files = []
    for e in log_posterior.experiments:
        source = e.record.source
        if source is None:
            files.append({"path": None, "sha256": _array_sha256(e.record.times, e.record.angles)})
        elif str(Path(source).resolve()) not in (f["path"] for f in files):
            files.append({"path": str(Path(source).resolve()), "sha256": file_sha256(source)})
    return files


def run_identity(kind, log_posterior: LogPosterior, *, settings=None, command=None) -> dict:
    """The identity of a run, the content of ``run.json``.

    Parameters
    ----------
    kind : {"fit", "sample", "diagnose", "demo"}
    log_posterior : LogPosterior
    settings : PosteriorSettings or dict, optional
        What built ``log_posterior`` (a dict for other runs, e.g. the demo's options).
    command : sequence of str, optional
        The command line.

    Returns
    -------
    dict
        ``kind``, ``command``, ``bayespend_version``, ``settings``,
        ``records`` (path and sha256 of each record file) and ``posterior``
        (:func:`posterior_description`).
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if isinstance(settings, PosteriorSettings):
        settings = settings.to_dict()
    return {"kind": kind, "command": None if command is None else list(command),
            "bayespend_version": __version__, "settings": settings,
            "records": _record_files(log_posterior),
            "posterior": posterior_description(log_posterior)}
