"""The identity of a run: what ``run.json`` says the run was.

:func:`run_identity` gathers the command line, the
:class:`~bayespend.app.posterior_settings.PosteriorSettings`, a plain
description of the posterior
(:func:`bayespend.inference.description.posterior_description`: forcings,
priors, noise model, initial states, windows, extensions, free and fixed
parameters), the package version and the sha256 of every record file.  Its
own module: what a run was, apart from the folder that keeps it and refuses
a run whose identity differs (:func:`bayespend.app.rundir.check_identity`).
"""

from __future__ import annotations

from pathlib import Path

from .. import __version__
from .._io import file_sha256
from ..inference.description import array_sha256, posterior_description
from ..inference.likelihood import LogPosterior
from .posterior_settings import PosteriorSettings

__all__ = ["KINDS", "posterior_description", "prediction_identity", "run_identity"]

#: The kinds of run a folder can hold.
KINDS = ("fit", "sample", "diagnose", "demo", "predict", "compare", "design")


def _record_files(log_posterior):
    """Record files of the experiments (each once), with their sha256."""
    files = []
    for e in log_posterior.experiments:
        source = e.record.source
        if source is None:
            files.append({"path": None, "sha256": array_sha256(e.record.times, e.record.angles)})
        elif str(Path(source).resolve()) not in (f["path"] for f in files):
            files.append({"path": str(Path(source).resolve()), "sha256": file_sha256(source)})
    return files


def prediction_identity(model_dirs, records, *, settings, command=None,
                        kind="predict") -> dict:
    """The identity of a ``predict``, ``compare`` or ``design`` run: models' folders, records, settings.

    Parameters
    ----------
    model_dirs : path-like or sequence of path-like
        The run folder(s) whose ``model.json`` predicted.
    records : sequence of Record
        Read from files.
    settings : dict
        The command's options (``initial_state``, ``seed``).
    command : sequence of str, optional
    kind : {"predict", "compare", "design"}

    Returns
    -------
    dict
        As :func:`run_identity`'s, ``posterior`` None (the models are
        ``models`` in the settings: each folder and the sha256 of its ``model.json``).
    """
    from ..inference.saved_model import MODEL_FILE

    if isinstance(model_dirs, (str, Path)):
        model_dirs = [model_dirs]
    files = [Path(folder).resolve() / MODEL_FILE for folder in model_dirs]
    return {"kind": kind, "command": None if command is None else list(command),
            "bayespend_version": __version__,
            "settings": {"models": [{"folder": str(f.parent), "sha256": file_sha256(f)}
                                    for f in files], **settings},
            "records": [{"path": str(Path(r.source).resolve()), "sha256": file_sha256(r.source)}
                        for r in records],
            "posterior": None}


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
