"""Fits kept by what they are a fit of, so that an interrupted diagnosis resumes where it stopped.

A diagnosis is a chain of fits: the refits of the best candidates, each
forward step's, the backward step's, the held-out fits.  Every one is a
deterministic function of its posterior (records included), its start and
its options.  A :class:`FitStore` keeps each finished fit under the sha256
of those three (:func:`bayespend.inference.description.posterior_digest`),
in memory and, given a folder, as one JSON file each, written when the fit
ends.  A diagnosis run again over the same store takes every fit it finds
there instead of making it, so it walks the same path and reaches the same
result, at the cost only of what lies between the fits (score tests and
residual analyses, seconds): that is ``bayespend diagnose --resume``.

The store also carries the diagnosis's time limit: a fit that is not in the
store is not begun after its deadline, and one that runs past it stops at
its next batch of simulations (:class:`~bayespend.inference.fit.TimeLimitReached`,
re-exported here), so a diagnosis stops within seconds of its limit and
loses only the fit it was in.

:func:`stored_fit` is what the modules of a diagnosis, the widening of a
prior bound and the CLI's fit call instead of
:func:`bayespend.inference.fit.fit`; :meth:`FitStore.active` makes a store
the one it consults, for the span of a ``with`` block.  Without an active
store, :func:`stored_fit` is :func:`~bayespend.inference.fit.fit`.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import time
from pathlib import Path

import numpy as np

from .. import __version__
from .._io import atomic_write, make_folder
from .description import posterior_digest
from .fit import FitResult, TimeLimitReached, fit

__all__ = ["FitStore", "TimeLimitReached", "stored_fit"]

_ACTIVE = contextvars.ContextVar("bayespend_fit_store", default=None)


class FitStore:
    """Finished fits by the sha256 of their posterior, start and options.

    Parameters
    ----------
    folder : path-like, optional
        Where each fit is kept as ``<key>.json`` (made with
        :func:`bayespend._io.make_folder`); in memory only without one.
    deadline : float, optional
        A :func:`time.monotonic` time after which no fit is begun that the
        store does not hold, and a fit under way stops: :func:`stored_fit`
        raises :class:`TimeLimitReached` instead.

    Attributes
    ----------
    hits, made : int
        Fits taken from the store, and fits made and kept in it.
    """

    def __init__(self, folder=None, *, deadline=None):
        self.folder = None if folder is None else Path(folder)
        self.deadline = deadline
        self.hits = 0
        self.made = 0
        self._fits = {}
        if self.folder is not None:
            make_folder(self.folder)

    @staticmethod
    def key(log_posterior, start, options) -> str:
        """sha256 (hex) of the posterior with its records, the start and the options of a fit."""
        if isinstance(start, dict):
            start = {str(k): float(v) for k, v in sorted(start.items())}
        elif start is not None:
            start = [float(v) for v in np.ravel(start)]
        text = json.dumps({"posterior": posterior_digest(log_posterior), "start": start,
                           "options": options, "bayespend": __version__},
                          sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def get(self, key) -> FitResult | None:
        """The fit kept under ``key`` (a fresh copy), or None."""
        data = self._fits.get(key)
        if data is None and self.folder is not None:
            path = self.folder / f"{key}.json"
            if path.exists():
                try:
                    data = json.loads(path.read_text())
                except (OSError, ValueError):
                    return None  # a file cut short by a crash: made again
                self._fits[key] = data
        return None if data is None else FitResult.from_dict(data)

    def put(self, key, result: FitResult):
        """Keep ``result`` under ``key``, on disk at once where the store has a folder."""
        data = result.to_dict()
        self._fits[key] = data
        if self.folder is not None:
            with atomic_write(self.folder / f"{key}.json") as temporary:
                temporary.write_text(json.dumps(data))

    def check_deadline(self):
        """Raise :class:`TimeLimitReached` if the store's deadline has passed."""
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise TimeLimitReached("the time limit was reached")

    @contextlib.contextmanager
    def active(self):
        """Make this the store :func:`stored_fit` consults within the ``with`` block."""
        token = _ACTIVE.set(self)
        try:
            yield self
        finally:
            _ACTIVE.reset(token)


def stored_fit(log_posterior, start=None, **options) -> FitResult:
    """``fit(log_posterior, start, **options)``, from the active :class:`FitStore` if it holds it.

    Without an active store this is :func:`bayespend.inference.fit.fit`.
    With one, a fit it holds is returned as it was made, and a fit it does
    not hold is made (unless the store's deadline has passed) and kept.
    ``progress`` is not part of the key: it changes what is printed only.
    """
    store = _ACTIVE.get()
    if store is None:
        return fit(log_posterior, start, **options)
    key = FitStore.key(log_posterior, start,
                       {k: v for k, v in options.items() if k != "progress"})
    result = store.get(key)
    if result is not None:
        store.hits += 1
        return result
    store.check_deadline()
    store.put(key, fit(log_posterior, start, deadline=store.deadline, **options))
    store.made += 1
    # As a resume will read it, so that a run and its resume go on from the same numbers.
    return store.get(key)
