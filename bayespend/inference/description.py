"""What defines a posterior, as plain JSON values, and a digest of it with its records.

:func:`posterior_description` is what ``run.json`` records of a run's
posterior (:mod:`bayespend.app.identity`): forcings, priors, noise model,
initial states, windows, extensions, free and fixed parameters.
:func:`posterior_digest` adds the records' own numbers, so that two
posteriors with one digest are the same function of the same data: the key
under which a diagnosis keeps its fits for a resume
(:mod:`bayespend.inference.fit_store`).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from ..model.forcing import TabulatedTorque
from .likelihood import LogPosterior

__all__ = ["array_sha256", "posterior_description", "posterior_digest"]


def array_sha256(*arrays) -> str:
    """sha256 of the float64 bytes of ``arrays``, in order (hex)."""
    digest = hashlib.sha256()
    for array in arrays:
        digest.update(np.ascontiguousarray(array, dtype=float).tobytes())
    return digest.hexdigest()


def _forcing_description(forcing):
    if isinstance(forcing, TabulatedTorque):
        # The table can be as long as the record: its hash stands for it.
        return {"type": "table", "sha256": array_sha256(forcing.times, forcing.torques)}
    return forcing.to_dict()


def posterior_description(log_posterior: LogPosterior) -> dict:
    """Everything that defines ``log_posterior`` but its records' numbers, as plain JSON values.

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


def posterior_digest(log_posterior: LogPosterior) -> str:
    """sha256 of :func:`posterior_description` and of every record's times and angles (hex)."""
    digest = hashlib.sha256(json.dumps(posterior_description(log_posterior), sort_keys=True,
                                       default=str).encode())
    for e in log_posterior.experiments:
        digest.update(array_sha256(e.record.times, e.record.angles).encode())
    return digest.hexdigest()
