"""Run folders: what ``fit``, ``sample`` and ``diagnose`` write, and which run it was.

A run folder holds one kind of run:

``fit``
    ``run.json``, ``fit.json``, ``model.json``.
``sample``
    ``run.json``, ``fit.json``, ``model.json``, ``chain.h5`` (every finished step, so an
    interrupted run can be resumed), and once the chain is finished
    ``sample.json``, ``posterior.nc`` and ``summary.json``; ``bayespend
    report`` adds the identifiability report.
``diagnose``
    ``run.json``, ``diagnosis.json``, ``fit_baseline.json`` and the files of
    :func:`bayespend.report.pages.write_diagnosis`.

``model.json`` is the run's model apart from its records
(:class:`~bayespend.inference.saved_model.SavedModel`): the fit's, with a
sample run's posterior draws once its chain is finished, a diagnosis's
final model once it is finished (its baseline's before, and the model of
its last finished step when it stops early).
``demo``
    :func:`bayespend.app.demo.run_demo`'s folder.
``predict``
    ``run.json``, ``prediction.json``, a figure per record and ``report.html``
    (:func:`bayespend.report.pages.write_prediction`).
``compare``
    ``run.json``, ``comparison.json``, ``comparison.png`` and ``report.html``
    (:func:`bayespend.report.pages.write_comparison`).

``run.json`` holds the run's identity
(:func:`bayespend.app.identity.run_identity`): the command line, the
:class:`~bayespend.app.posterior_settings.PosteriorSettings`, a plain
description of the :class:`~bayespend.inference.likelihood.LogPosterior`
(forcings, priors, noise model, initial states, windows, extensions, free
and fixed parameters), the package version and the sha256 of every record
file.  Resuming a chain and reporting on it are refused when any of them
differs (:func:`check_identity`), and a folder that holds one kind of run is
not written over by another (:meth:`RunFolder.prepare`).

A run is written only into a new (or empty) folder, a run folder of the same
kind, or, with ``force``, beside files that are not bayespend's; never into
the root of the file system, the home folder or the package's own source
(:func:`check_output_folder`).  A run folder's manifest
(:data:`bayespend._io.MANIFEST`, written before any result) lists every file
bayespend wrote there, and no other file is ever replaced
(:func:`bayespend._io.atomic_write`).  Folders written by a bayespend without
manifests are taken over whole: what they hold is bayespend's.

Every file is written under a temporary name in its folder and renamed when
complete (:func:`atomic_write`), so a kill never leaves half a file under
the final name.  ``chain.h5`` is the exception: it grows step by step, each
step one transaction that a kill or Ctrl-C never cuts in half
(:class:`bayespend.sampling.chain_file.ChainBackend`), which is what makes ``--resume``
possible.  One process at a time writes a folder (:meth:`RunFolder.lock`).

The settings and the posterior they define are
:mod:`bayespend.app.posterior_settings`'s, the identity itself
:mod:`bayespend.app.identity`'s; this module keeps the folder and its rules.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import (
    MANIFEST,
    atomic_write,
    file_sha256,
    is_transient,
    make_folder,
    read_manifest,
    write_json,
    write_manifest,
)
from ..data.record import MAX_RECORD_BYTES
from ..inference.fit import FitResult
from ..inference.likelihood import LogPosterior
from ..inference.saved_model import MODEL_FILE, SavedModel, load_model
from ..inference.units import parameter_units
from ..sampling.chain_file import read_chain, writer_lock
from ..sampling.sample import DEFAULT_TARGET_ESS, SampleResult
from ..sampling.workflow import inference_data, sample_from_fit
from .identity import run_identity
from .posterior_settings import PosteriorSettings, posterior_from_settings

__all__ = ["DiagnosisRecord", "RunFolder", "RunFolderError", "check_identity",
           "check_output_folder"]


#: The names each kind of run writes whatever its results (figures come on top):
#: a file of one of these names that is not bayespend's refuses the run at once.
OUTPUTS = {
    "fit": ("run.json", "fit.json", "model.json", "report.html"),
    "sample": ("run.json", "fit.json", "model.json", "chain.h5", "sample.json", "posterior.nc",
               "summary.json", "report.html"),
    "diagnose": ("run.json", "fit.json", "model.json", "diagnosis.json", "fit_baseline.json",
                 "fit_extended.json", "diagnosis.md", "report.html", "fits"),
    "demo": ("run.json", "fit.json", "model.json", "chain.h5", "sample.json", "posterior.nc",
             "summary.json", "posterior", "diagnosis", "extended", "response_0.6Hz.png",
             "summary.md", "report.html"),
    "predict": ("run.json", "prediction.json", "report.html"),
    "compare": ("run.json", "comparison.json", "comparison.png", "report.html"),
    "design": ("run.json", "design.json", "discrimination.json", "design.png", "report.html"),
}


class RunFolderError(ValueError):
    """A folder that cannot take the run asked for, or does not hold the run expected."""


def check_output_folder(path):
    """Refuse a folder no run may be written into: the root, the home folder, bayespend's source.

    Parameters
    ----------
    path : path-like
        The ``--out`` folder; it need not exist.

    Raises
    ------
    RunFolderError
        ``path`` is the root of the file system, the user's home folder, or
        the installed package's own folder or a folder inside it.
    """
    where = Path(path).resolve()
    package = Path(__file__).resolve().parents[1]
    try:
        home = Path.home().resolve()
    except (KeyError, RuntimeError):  # no home to tell
        home = None
    if where.parent == where:
        reason = "is the root of the file system"
    elif where == home:
        reason = "is your home folder"
    elif where == package:
        reason = "is bayespend's own source folder"
    elif package in where.parents:
        reason = f"is inside bayespend's own source folder ({package})"
    else:
        return
    raise RunFolderError(f"--out {path} {reason}: a run is written into a folder of its own; "
                         "choose one")


# --------------------------------------------------------------------------
# Comparing a run with the stored one
# --------------------------------------------------------------------------


def _show(value):
    if isinstance(value, list) and len(value) == 1:
        value = value[0]
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _first_difference(old, new, where=""):
    """Dotted path, old and new value of the first difference, or None."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in list(old) + [k for k in new if k not in old]:
            found = _first_difference(old.get(key), new.get(key), f"{where}.{key}" if where else key)
            if found:
                return found
        return None
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new) \
            and any(isinstance(v, (dict, list)) for v in old):
        for k, (a, b) in enumerate(zip(old, new)):
            found = _first_difference(a, b, f"{where}[{k}]")
            if found:
                return found
        return None
    return None if old == new else (where, old, new)


def check_settings(stored: dict, settings: dict, *, context: str):
    """Refuse settings (:meth:`PosteriorSettings.to_dict`) that differ from a stored identity's.

    The cheap part of :func:`check_identity`, done before any record is read
    or any start is estimated, so that a resume with other flags is refused
    first and alone.
    """
    old_settings = stored.get("settings") or {}
    for key in list(old_settings) + [k for k in settings if k not in old_settings]:
        old, new = old_settings.get(key), settings.get(key)
        if old != new:
            raise RunFolderError(f"{context}: {key} differs: run has {_show(old)}, "
                                 f"now {_show(new)}")


def check_identity(stored: dict, current: dict, *, context: str):
    """Refuse a run whose identity differs from the stored one, naming the first difference.

    Settings come first, then the record files, the package version and the
    posterior's description; the command line is not compared.

    Parameters
    ----------
    stored, current : dict
        From :func:`run_identity`.
    context : str
        Starts the message, e.g. ``"--resume"``.

    Raises
    ------
    RunFolderError
    """
    if stored.get("kind") != current.get("kind"):
        raise RunFolderError(f"{context}: the folder holds a {stored.get('kind')} run, "
                             f"not a {current.get('kind')} run")
    check_settings(stored, current.get("settings") or {}, context=context)
    old_records = {f["path"]: f["sha256"] for f in stored.get("records", [])}
    for record in current["records"]:
        if record["path"] in old_records and old_records[record["path"]] != record["sha256"]:
            raise RunFolderError(f"{context}: the record {Path(record['path']).name} has changed "
                                 "since the run (sha256 differs)")
    if old_records != {f["path"]: f["sha256"] for f in current["records"]}:
        raise RunFolderError(f"{context}: the records differ: run has "
                             f"{', '.join(map(str, old_records))}, now "
                             f"{', '.join(str(f['path']) for f in current['records'])}")
    if stored.get("bayespend_version") != current["bayespend_version"]:
        raise RunFolderError(f"{context}: the run was made by bayespend "
                             f"{stored.get('bayespend_version')}, this is {current['bayespend_version']}")
    found = _first_difference(stored.get("posterior"), current["posterior"])
    if found:
        key, old, new = found
        raise RunFolderError(f"{context}: the posterior's {key} differs: run has {_show(old)}, "
                             f"now {_show(new)}")


# --------------------------------------------------------------------------
# The folder
# --------------------------------------------------------------------------


def _names(names, most=3):
    """``a, b, c and 4 more`` of a set of names, sorted."""
    names = sorted(names)
    shown = ", ".join(names[:most])
    return shown + (f" and {len(names) - most} more" if len(names) > most else "")


@dataclass
class DiagnosisRecord:
    """A diagnosis read back from a diagnose folder.

    :class:`~bayespend.analysis.discrepancy.Diagnosis` holds the residual analyses and
    the extended :class:`~bayespend.inference.likelihood.LogPosterior`, which its JSON
    does not keep, so it cannot be rebuilt; this holds what was written.

    Attributes
    ----------
    contents : dict
        ``diagnosis.json``: :meth:`Diagnosis.to_dict`.
    baseline : FitResult
        ``fit_baseline.json``.
    extended_fit : FitResult or None
        ``fit_extended.json``, the refit of the gain's extension, if any.
    """

    contents: dict
    baseline: FitResult
    extended_fit: FitResult | None = None

    @property
    def named_cause(self) -> dict | None:
        """The named cause as in ``diagnosis.json``, or None."""
        return self.contents.get("named_cause")


class RunFolder:
    """Saves and loads the files of one run folder.

    Parameters
    ----------
    path : path-like
        The folder (the ``--out`` of a command); not created until
        :meth:`prepare`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.run_file = self.path / "run.json"
        self.fit_file = self.path / "fit.json"
        self.chain_file = self.path / "chain.h5"
        self.sample_file = self.path / "sample.json"
        self.posterior_file = self.path / "posterior.nc"
        self.summary_file = self.path / "summary.json"
        self.diagnosis_file = self.path / "diagnosis.json"
        self.model_file = self.path / MODEL_FILE

    def __repr__(self):
        return f"RunFolder({str(self.path)!r})"

    # -- identity and checks -----------------------------------------------------------

    def identity(self) -> dict | None:
        """The content of ``run.json``, or None if there is none."""
        if not self.run_file.exists():
            return None
        try:
            stored = json.loads(self.run_file.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise RunFolderError(f"{self.run_file} is damaged (not JSON)") from None
        if not isinstance(stored, dict):
            raise RunFolderError(f"{self.run_file} is damaged (not a JSON object)")
        # Every later read may then index it: a file edited or cut short says so here.
        for key, kind in (("kind", str), ("bayespend_version", str), ("settings", (dict, type(None))),
                          ("records", list), ("posterior", (dict, type(None)))):
            if key not in stored:
                raise RunFolderError(f"{self.run_file} is damaged: it has no {key!r}")
            if not isinstance(stored[key], kind):
                raise RunFolderError(f"{self.run_file} is damaged: its {key!r} is "
                                     f"{type(stored[key]).__name__}")
        for record in stored["records"]:
            if not (isinstance(record, dict) and isinstance(record.get("path"), (str, type(None)))
                    and isinstance(record.get("sha256"), str)):
                raise RunFolderError(f"{self.run_file} is damaged: a record entry without path "
                                     "and sha256")
        return stored

    @contextmanager
    def lock(self):
        """Hold the folder for this process: a second writer is refused at once.

        Creates the folder, and removes it again if it still holds no result
        on exit (a refused command leaves no trace).  The lock (``.lock`` in the
        folder, removed on exit) is dropped by the kernel if the process dies.

        Raises
        ------
        RunFolderError
            A folder no run may be written into (:func:`check_output_folder`),
            a folder that cannot be created, or one another process holds.
        """
        check_output_folder(self.path)
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} exists and is not a folder")
        created = not self.path.exists()
        try:
            with ExitStack() as stack:
                try:
                    self.path.mkdir(parents=True, exist_ok=True)
                    stack.enter_context(writer_lock(self.path / ".lock",
                                                    what=f"the run folder {self.path}"))
                except OSError as exc:
                    raise RunFolderError(f"cannot write to {self.path}: {exc.strerror}") from None
                yield self
        finally:
            if created and self.path.is_dir() and set(os.listdir(self.path)) <= {MANIFEST}:
                (self.path / MANIFEST).unlink(missing_ok=True)
                self.path.rmdir()

    @property
    def kind(self) -> str | None:
        """The kind of run stored, None for a folder without one."""
        stored = self.identity()
        return None if stored is None else stored.get("kind", "unknown")

    def stored_steps(self) -> int:
        """Steps stored in ``chain.h5`` (0 without one).

        Raises
        ------
        RunFolderError
            ``chain.h5`` is damaged.
        """
        if not self.chain_file.exists():
            return 0
        try:
            return read_chain(self.chain_file)[0].shape[0]
        except ValueError as exc:
            raise RunFolderError(str(exc)) from None

    def check_resume_settings(self, settings: PosteriorSettings):
        """Before any work: refuse to resume a stored run with other settings."""
        stored = self.identity() if self.chain_file.exists() else None
        if stored is not None and "settings" in stored:
            check_settings(stored, settings.to_dict(), context="--resume")

    def prepare(self, identity: dict, *, resume=False, force=False) -> bool:
        """Check that the run may write here, then create the folder and its manifest.

        Parameters
        ----------
        identity : dict
            Of the run about to start (:func:`run_identity`).
        resume : bool
            Continue the stored chain (sample runs).
        force : bool
            Write over a folder of another kind of run, start a new chain
            over a stored one, or write into a folder that is not a run
            folder, beside its files (which are never replaced).

        Returns
        -------
        bool
            Whether the stored chain is continued.

        Raises
        ------
        RunFolderError
            A folder no run may be written into (:func:`check_output_folder`);
            a folder of another kind, or one that is not a run folder and not
            empty; a fresh chain over a stored one; a resume whose identity
            differs (:func:`check_identity`); a file that bayespend did not
            write under a name the run writes (even with ``force``); or a
            folder that cannot be created or written.
        """
        kind = identity["kind"]
        check_output_folder(self.path)
        if self.path.exists() and not self.path.is_dir():
            raise RunFolderError(f"{self.path} exists and is not a folder")
        stored_kind = self.kind
        if stored_kind is not None and stored_kind != kind and not force:
            raise RunFolderError(f"{self.path} holds a run of kind {stored_kind}; a {kind} run "
                                 "would write over it: choose another folder or use --force")
        ours = self._bayespend_files(kind, stored_kind, force=force)
        damaged = False
        try:
            steps = self.stored_steps() if kind == "sample" else 0
        except RunFolderError as exc:
            if not force:
                raise RunFolderError(f"{exc}: move it away, or use --force to start over") from None
            damaged, steps = True, 0
        resuming = resume and steps > 0
        if resuming:
            stored = self.identity()
            if stored is None or "settings" not in stored:
                raise RunFolderError(f"--resume: {self.path} holds no run identity (run.json) "
                                     "to check the chain against")
            check_identity(stored, identity, context="--resume")
            if not self.fit_file.exists():
                raise RunFolderError(f"--resume: {self.fit_file} is missing")
        elif steps > 0 and not force:
            raise RunFolderError(f"{self.chain_file} holds a chain of {steps} steps: use --resume "
                                 "to continue it or --force to start over")
        try:
            make_folder(self.path)
            # Whether files can be written here, before any work is done.
            with tempfile.TemporaryFile(dir=self.path):
                pass
            # Before any result: from now on, what is not listed is never replaced.
            write_manifest(self.path, ours)
        except OSError as exc:
            raise RunFolderError(f"cannot write to {self.path}: {exc.strerror or exc}") from None
        if damaged:  # --force: the new chain starts over a file that cannot be read
            self.chain_file.unlink()
        return resuming

    def _bayespend_files(self, kind, stored_kind, *, force):
        """The names in the folder that bayespend wrote; refuse a folder whose other files are in the way."""
        if not self.path.is_dir():
            return set()
        present = {name for name in os.listdir(self.path) if not is_transient(name)}
        try:
            listed = read_manifest(self.path)
        except ValueError as exc:
            raise RunFolderError(str(exc)) from None
        if listed is None:
            # A run folder of a bayespend before manifests is bayespend's whole;
            # another folder's files are the user's.
            listed = present if stored_kind is not None else set()
            if present and stored_kind is None and not force:
                raise RunFolderError(
                    f"{self.path} is neither a new folder nor a run folder: it holds "
                    f"{_names(present)}, which bayespend did not write; choose a new folder, or "
                    "use --force to write beside them (they are never replaced)")
        in_the_way = sorted((present - listed) & set(OUTPUTS[kind]))
        if in_the_way:
            raise RunFolderError(
                f"{self.path / in_the_way[0]} was not written by bayespend, and a {kind} run "
                "writes that name: it is never replaced; move it away, or choose another folder")
        return listed & present

    def write_identity(self, identity: dict):
        """Write ``run.json``."""
        write_json(self.run_file, identity)

    # -- fit ---------------------------------------------------------------------------

    def save_fit(self, result: FitResult, log_posterior: LogPosterior, *, verdict=None,
                 source="fit"):
        """Write ``fit.json`` and the fit's ``model.json`` (``source`` says what made it).

        ``fit.json`` holds the fit, the ``units`` of its values (SI, radians;
        relative to the entry of mu that fixes the scale, if one does) and,
        given a :class:`~bayespend.inference.verdict.FitVerdict`, ``verdict``
        (good, failed, poor, on_bound) and ``warnings``, as the command says them.
        """
        data = result.to_dict()
        data["units"] = parameter_units(log_posterior)
        if verdict is not None:
            data.update(verdict=verdict.verdict, warnings=list(verdict.lines))
        write_json(self.fit_file, data)
        SavedModel.from_posterior(log_posterior, result, source=source).save(self.model_file)

    def load_fit(self) -> FitResult:
        """Read ``fit.json``."""
        if not self.fit_file.exists():
            raise RunFolderError(f"{self.path} holds no fit: {self.fit_file} is missing")
        return FitResult.load(self.fit_file)

    # -- sample ------------------------------------------------------------------------

    def sample(self, log_posterior: LogPosterior, fit_result: FitResult, *, resume=False,
               n_walkers=None, seed=None, n_steps=None, max_steps=20000,
               target_ess=DEFAULT_TARGET_ESS, progress=True, pool=None, attrs=None):
        """Sample from the fit into ``chain.h5``; save the posterior and its summary when finished.

        Parameters
        ----------
        log_posterior : LogPosterior
        fit_result : FitResult
            The optimum the walkers start from.
        resume : bool
            Continue ``chain.h5``; otherwise start a new chain, after
            removing the previous run's results.
        n_walkers, seed, n_steps, max_steps, target_ess, progress, pool
            As :func:`bayespend.sampling.workflow.sample_from_fit` takes them (``pool``:
            an object with ``map`` over the walkers, e.g. a Dask executor).
        attrs : dict, optional
            Extra attributes of ``posterior.nc``.

        Returns
        -------
        samples : SampleResult
        table : dict or None
            The content of ``summary.json``; None when interrupted (nothing
            but the chain is written then).
        """
        from ..sampling.posterior import save, summary

        if not resume:
            for stale in (self.sample_file, self.posterior_file, self.summary_file):
                stale.unlink(missing_ok=True)
        samples = sample_from_fit(log_posterior, fit_result, n_walkers=n_walkers, seed=seed,
                                  n_steps=n_steps, max_steps=max_steps, target_ess=target_ess,
                                  pool=pool,
                                  backend_path=str(self.chain_file), resume=resume,
                                  progress=progress)
        if samples.restarts:
            # The chain started from the refit: it is the run's fit now (and a --resume's).
            fit_result = FitResult.from_dict(samples.restarts[-1]["fit"])
            self.save_fit(fit_result, log_posterior, source="sample")
        if samples.interrupted:
            return samples, None
        idata = inference_data(log_posterior, samples, attrs=attrs)
        with atomic_write(self.posterior_file) as temporary:
            save(idata, temporary)
        table = summary(idata, tau=samples.tau)
        units = parameter_units(log_posterior)
        table = {name: {**row, "unit": units[name]} for name, row in table.items()}
        write_json(self.summary_file, table)
        SavedModel.from_posterior(log_posterior, fit_result, draws=samples.flat_samples(),
                                  source="sample").save(self.model_file)
        # Written last: its presence marks a finished run.
        write_json(self.sample_file, {
            "names": list(samples.names), "n_steps": samples.n_steps,
            "n_walkers": samples.n_walkers,
            "tau": [float(t) if np.isfinite(t) else None for t in samples.tau],
            "converged": samples.converged, "stop_reason": samples.stop_reason,
            "moves": samples.moves,
            # fit.json holds the last refit: here, what each abandoned chain did.
            "restarts": [{k: v for k, v in r.items() if k != "fit"} for r in samples.restarts]})
        return samples, table

    def load_sample(self) -> SampleResult:
        """The finished chain: ``chain.h5`` with ``sample.json``."""
        missing = [p.name for p in (self.run_file, self.fit_file, self.chain_file,
                                    self.sample_file, self.posterior_file) if not p.exists()]
        if missing:
            raise RunFolderError(f"{self.path} is not a finished sample run: missing "
                                 f"{', '.join(missing)}")
        try:
            info = json.loads(self.sample_file.read_text())
            info["n_steps"], info["tau"], info["names"], info["converged"], info["stop_reason"], info["moves"]
        except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
            raise RunFolderError(f"{self.sample_file} is damaged ({type(exc).__name__}: {exc})") from None
        try:
            chain, log_prob, acceptance = read_chain(self.chain_file)
        except ValueError as exc:
            raise RunFolderError(str(exc)) from None
        if chain.shape[0] != info["n_steps"]:
            raise RunFolderError(f"{self.chain_file} holds {chain.shape[0]} steps but "
                                 f"{self.sample_file.name} says {info['n_steps']}: the chain "
                                 "was changed after the run finished")
        return SampleResult(chain=chain, log_prob=log_prob, acceptance_fraction=acceptance,
                            tau=np.array([np.nan if t is None else t for t in info["tau"]]),
                            names=info["names"], n_steps=info["n_steps"],
                            converged=info["converged"], stop_reason=info["stop_reason"],
                            backend_path=str(self.chain_file), moves=info["moves"],
                            restarts=info.get("restarts", []))

    def load_summary(self) -> dict:
        """Read ``summary.json``."""
        return json.loads(self.summary_file.read_text())

    def current_posterior(self, *, context="report", max_record_bytes=MAX_RECORD_BYTES) -> LogPosterior:
        """Rebuild the posterior of the stored sample run, refusing any change since the run.

        ``max_record_bytes`` is :func:`posterior_from_settings`'s.

        Raises
        ------
        RunFolderError
            No sample run, a run not made from :class:`PosteriorSettings`, a
            record file changed or missing, or another identity.
        """
        if not self.path.is_dir():
            raise RunFolderError(f"{self.path}: no such folder (give the --out of a "
                                 "bayespend sample run)")
        stored = self.identity()
        if stored is None or stored.get("kind") != "sample":
            raise RunFolderError(f"{self.path} is not a finished sample run: "
                                 + ("it holds no run of bayespend (no run.json)" if stored is None
                                    else f"it holds a {stored.get('kind')} run"))
        if not isinstance(stored.get("settings"), dict) or "data" not in stored["settings"]:
            raise RunFolderError(f"{context}: {self.run_file} does not say how to rebuild the "
                                 "posterior (not made by fit, sample or diagnose)")
        for record in stored.get("records", []):
            path = record["path"]
            if path is None:
                continue
            if not Path(path).is_file():
                raise RunFolderError(f"{context}: the record {path} is missing")
            if file_sha256(path) != record["sha256"]:
                raise RunFolderError(f"{context}: the record {Path(path).name} has changed since "
                                     "the run (sha256 differs)")
        if self.model_file.is_file():
            # Registers the terms outside the library the run used (load_model does), so that
            # a report in a new process rebuilds a posterior that frees one.
            load_model(self.path)
        settings = PosteriorSettings.from_dict(stored["settings"])
        lp = posterior_from_settings(settings, max_record_bytes=max_record_bytes)
        current = run_identity("sample", lp, settings=settings)
        check_identity(stored, current, context=context)
        return lp

    def write_report(self, *, seed=0, max_record_bytes=MAX_RECORD_BYTES) -> dict:
        """Write the identifiability report of the stored sample run into the folder.

        ``max_record_bytes`` is :func:`posterior_from_settings`'s.

        Returns
        -------
        dict
            What was written: name -> path.
        """
        from ..report.pages import write_report

        lp = self.current_posterior(context="report", max_record_bytes=max_record_bytes)
        samples = self.load_sample()
        if list(samples.names) != list(lp.names):
            raise RunFolderError(f"report: {self.chain_file} holds {samples.names}, the run's "
                                 f"posterior has {lp.names}")
        return write_report(self.path, lp, samples.chain, burn=samples.burn_in,
                            thin=samples.thin, fit_result=self.load_fit(),
                            summary_table=self.load_summary(), tau=samples.tau, seed=seed)

    # -- diagnose ----------------------------------------------------------------------

    def fit_store(self, *, resume=False):
        """The :class:`~bayespend.inference.fit_store.FitStore` of a diagnosis, in ``fits/``.

        A resume takes the fits there; a new run starts with none, so that it
        makes every fit again.
        """
        from ..inference.fit_store import FitStore

        folder = self.path / "fits"
        if not resume and folder.is_dir():
            for kept in folder.glob("*.json"):
                kept.unlink()
        return FitStore(folder)

    def save_partial_diagnosis(self, log_posterior: LogPosterior, partial, **options) -> dict:
        """Write the diagnosis.json and page of a diagnosis that stopped before its end.

        Returns
        -------
        dict
            What was written: name -> path.
        """
        from ..report.pages import write_partial_diagnosis

        for stale in ("fit_baseline.json", "fit_extended.json", "diagnosis.md"):
            # Of an earlier, finished run: not of this one.
            (self.path / stale).unlink(missing_ok=True)
        return write_partial_diagnosis(self.path, log_posterior, partial, **options)

    def save_diagnosis(self, log_posterior: LogPosterior, diagnosis, **options) -> dict:
        """Write the diagnosis files (:func:`bayespend.report.pages.write_diagnosis`, with ``options``)."""
        from ..report.pages import write_diagnosis

        return write_diagnosis(self.path, log_posterior, diagnosis, **options)

    def load_diagnosis(self) -> DiagnosisRecord:
        """Read the diagnosis written by :meth:`save_diagnosis`."""
        baseline_file = self.path / "fit_baseline.json"
        missing = [p.name for p in (self.diagnosis_file, baseline_file) if not p.exists()]
        if missing:
            raise RunFolderError(f"{self.path} holds no diagnosis: missing {', '.join(missing)}")
        extended_file = self.path / "fit_extended.json"
        return DiagnosisRecord(
            contents=json.loads(self.diagnosis_file.read_text()),
            baseline=FitResult.load(baseline_file),
            extended_fit=FitResult.load(extended_file) if extended_file.exists() else None)
