"""Run folders: what ``fit``, ``sample`` and ``diagnose`` write, and which run it was.

A run folder holds one kind of run:

``fit``
    ``run.json``, ``fit.json``.
``sample``
    ``run.json``, ``fit.json``, ``chain.h5`` (every finished step, so an
    interrupted run can be resumed), and once the chain is finished
    ``sample.json``, ``posterior.nc`` and ``summary.json``; ``bayespend
    report`` adds the identifiability report.
``diagnose``
    ``run.json``, ``diagnosis.json``, ``fit_baseline.json`` and the files of
    :func:`bayespend.report.pages.write_diagnosis`.
``demo``
    :func:`bayespend.app.demo.run_demo`'s folder.

``run.json`` holds the run's identity (:func:`run_identity`): the command
line, the :class:`PosteriorSettings`, a plain description of the
:class:`~bayespend.inference.likelihood.LogPosterior` (forcings, priors, noise model,
initial states, windows, extensions, free and fixed parameters), the
package version and the sha256 of every record file.  Resuming a chain and
reporting on it are refused when any of them differs
(:func:`check_identity`), and a folder that holds one kind of run is not
written over by another (:meth:`RunFolder.prepare`).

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
(:class:`bayespend.sampling.sample.ChainBackend`), which is what makes ``--resume``
possible.  One process at a time writes a folder (:meth:`RunFolder.lock`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import __version__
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
from ..data.record import MAX_RECORD_BYTES, escape_control, read_record
from ..inference.fit import MIN_RESIDUALS_PER_PARAMETER, FitResult, check_fittable
from ..model.forcing import (
    NoForcing,
    SineWave,
    SquareWave,
    TabulatedTorque,
    forcing_from_record,
    forcing_metadata,
)
from ..inference.likelihood import Experiment, LogPosterior
from ..model.parameters import PAPER_PARAMS, params_from_dict
from ..model.priors import LogUniform, Uniform
from ..sampling.sample import DEFAULT_TARGET_ESS, SampleResult, read_chain, writer_lock
from ..simulation.simulate import check_budget
from ..sampling.workflow import inference_data, sample_from_fit

__all__ = ["DiagnosisRecord", "PosteriorSettings", "RunFolder", "RunFolderError",
           "check_identity", "check_output_folder", "posterior_description",
           "posterior_from_settings", "run_identity"]

#: The kinds of run a folder can hold.
KINDS = ("fit", "sample", "diagnose", "demo")
#: ``"record"``: each record's own forcing (its ``tau`` columns, else its
#: ``# forcing:`` line); ``"column"``: the ``tau`` columns, required.
FORCINGS = ("record", "square", "sine", "none", "column")
NOISE_MODELS = ("shared", "per_channel", "known")
INITIAL_STATES = ("auto", "rest", "record", "estimate")


#: The names each kind of run writes whatever its results (figures come on top):
#: a file of one of these names that is not bayespend's refuses the run at once.
OUTPUTS = {
    "fit": ("run.json", "fit.json", "report.html"),
    "sample": ("run.json", "fit.json", "chain.h5", "sample.json", "posterior.nc", "summary.json",
               "report.html"),
    "diagnose": ("run.json", "fit.json", "diagnosis.json", "fit_baseline.json",
                 "fit_extended.json", "diagnosis.md", "report.html"),
    "demo": ("run.json", "fit.json", "chain.h5", "sample.json", "posterior.nc", "summary.json",
             "posterior", "diagnosis", "extended", "response_0.6Hz.png", "summary.md",
             "report.html"),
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
# Writing files
# --------------------------------------------------------------------------


def _array_sha256(*arrays) -> str:
    digest = hashlib.sha256()
    for array in arrays:
        digest.update(np.ascontiguousarray(array, dtype=float).tobytes())
    return digest.hexdigest()


# --------------------------------------------------------------------------
# The settings of fit / sample / diagnose and the posterior they define
# --------------------------------------------------------------------------


@dataclass
class PosteriorSettings:
    """The options of ``fit``, ``sample`` and ``diagnose`` that define the posterior, as plain values.

    Checked on construction, before any record is read.  Error messages name
    the command-line flag of each setting.

    Attributes
    ----------
    data : tuple of str
        Record files, made absolute; each file (and each content) at most once.
    forcing : {"record", "square", "sine", "none", "column"}
        ``"record"`` (the default): each record's own, from its ``tau``
        columns or its ``# forcing:`` metadata
        (:func:`bayespend.forcing_from_record`); a record that says neither
        is refused.  ``"column"``: the records' ``tau`` columns.
    q, phase : float
        Amplitude (N m) and initial phase (rad) of a square or sine drive;
        unused by the other forcings.
    freq : tuple of float
        Drive frequency (Hz) of a square or sine drive: one for all records,
        or one per record.
    start : dict or None
        Rough ``mu``, parameter name -> value (the rest from the reference
        values); for 1 or 2 links also the scale of the default priors.
    noise : {"shared", "per_channel", "known"}
    noise_deg : float or None
        Known noise sd in degrees, with ``noise="known"`` (and only then).
    ar1 : bool
    fix : dict
        Parameters held fixed, name -> value.
    initial_state : {"auto", "rest", "record", "estimate"}
    window : float, "auto" or None
        Multiple-shooting window, s; None: one trajectory; ``"auto"``: chosen
        from the data (:func:`bayespend.inference.windows.choose_window`) for free
        swings longer than :data:`AUTO_WINDOW_SECONDS`, one trajectory for
        driven records.
    priors : dict
        Name -> ``[low, high]`` of priors that replace the defaults
        (``--prior``): log-uniform where the default prior is on the log
        scale, uniform otherwise.
    free : tuple of str
        Model extension coefficients to estimate (``--free``), e.g.
        ``"coulomb_friction[2]"``; an effect's plain name frees every placement.
    extensions : dict
        Extension coefficients held at given values (``--extensions``), name
        (``"coulomb_friction[2]"``, or the effect for every placement) -> value.
    """

    data: tuple
    forcing: str = "record"
    q: float = 2.0
    freq: tuple = (0.4,)
    phase: float = 0.163
    start: dict | None = None
    noise: str = "shared"
    noise_deg: float | None = None
    ar1: bool = False
    fix: dict = field(default_factory=dict)
    initial_state: str = "auto"
    window: float | str | None = "auto"
    priors: dict = field(default_factory=dict)
    free: tuple = ()
    extensions: dict = field(default_factory=dict)

    def __post_init__(self):
        self.data = tuple(str(Path(path).resolve()) for path in self.data)
        if not self.data:
            raise ValueError("give at least one record (DATA.csv)")
        seen = set()
        for path in self.data:
            if path in seen:
                raise ValueError(f"{Path(path).name} is given twice: its data would count twice")
            seen.add(path)
        for name, choices in (("forcing", FORCINGS), ("noise", NOISE_MODELS),
                              ("initial_state", INITIAL_STATES)):
            if getattr(self, name) not in choices:
                raise ValueError(f"--{name.replace('_', '-')} must be one of {', '.join(choices)}, "
                                 f"got {getattr(self, name)!r}")
        self.freq = tuple(float(f) for f in np.atleast_1d(self.freq))
        for name, value in (("--q", self.q), ("--phase", self.phase)):
            if not np.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if not all(np.isfinite(f) and f > 0 for f in self.freq):
            raise ValueError(f"--freq must be positive, got {','.join(map(str, self.freq))}")
        if len(self.freq) not in (1, len(self.data)):
            raise ValueError(f"--freq: {len(self.freq)} frequencies for {len(self.data)} records; "
                             "give one, or one per record")
        if self.noise == "known" and self.noise_deg is None:
            raise ValueError("--noise known needs --noise-deg")
        if self.noise != "known" and self.noise_deg is not None:
            # It would be stored in run.json and used nowhere.
            raise ValueError(f"--noise-deg {self.noise_deg:g} gives a known noise sd, but --noise "
                             f"{self.noise} estimates it: add --noise known, or drop --noise-deg")
        if self.noise_deg is not None and not (np.isfinite(self.noise_deg) and self.noise_deg > 0):
            raise ValueError(f"--noise-deg must be positive, got {self.noise_deg}")
        if self.window == "none":
            self.window = None
        if self.window not in (None, "auto"):
            try:
                self.window = float(self.window)
            except (TypeError, ValueError):
                self.window = math.nan
            if not (np.isfinite(self.window) and self.window > 0):
                raise ValueError("--window must be a positive number of seconds, auto or none")
        self.fix = {str(k): float(v) for k, v in self.fix.items()}
        for name, value in self.fix.items():
            if not np.isfinite(value):
                raise ValueError(f"--fix {name}={value}: must be a finite number")
        self.ar1 = bool(self.ar1)
        self.priors = {str(k): [float(v[0]), float(v[1])] for k, v in self.priors.items()}
        for name, (low, high) in self.priors.items():
            if not (np.isfinite(low) and np.isfinite(high) and low < high):
                raise ValueError(f"--prior {name}: needs finite LOW < HIGH, got {low}:{high}")
        self.free = tuple(dict.fromkeys(str(name).strip() for name in self.free))
        self.extensions = {str(k).strip(): float(v) for k, v in self.extensions.items()}
        for flag, names in (("--free", self.free), ("--extensions", self.extensions)):
            for name in names:
                _check_extension_name(name, flag)
        for name, value in self.extensions.items():
            if not np.isfinite(value):
                raise ValueError(f"--extensions {name}: must be finite, got {value}")
        both = _overlap(self.free, self.extensions)
        if both:
            raise ValueError(f"{', '.join(both)}: both free (--free) and held (--extensions); "
                             "give each coefficient once")

    def to_dict(self) -> dict:
        """JSON form, the ``settings`` of ``run.json``."""
        out = asdict(self)
        out["data"], out["freq"] = list(self.data), list(self.freq)
        out["free"] = list(self.free)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "PosteriorSettings":
        """Inverse of :meth:`to_dict`."""
        return cls(**values)

    def fit_start(self, log_posterior: LogPosterior) -> dict | None:
        """The start of the fit: :attr:`start` restricted to the free parameters."""
        if self.start is None:
            return None
        mu = _start_mu(self.start, log_posterior.n_links)
        return {name: float(v) for name, v in zip(log_posterior.mu_names, mu)
                if name in log_posterior.names}


def _check_extension_name(name, flag):
    """Refuse a name that is no extension coefficient (the joint's range is checked later)."""
    from ..model.extensions import EXTENSION_NAMES, get_effect

    effect, bracket, rest = name.partition("[")
    try:
        per_placement = get_effect(effect).per_placement
    except (KeyError, ValueError):
        per_placement = None
    index_ok = not bracket or (rest.endswith("]") and rest[:-1].isdigit() and int(rest[:-1]) > 0)
    if per_placement is None or not index_ok or (bracket and not per_placement):
        raise ValueError(f"{flag}: {name!r} is no model extension coefficient; expected one of "
                         f"{', '.join(EXTENSION_NAMES)}, with the joint, link or channel in "
                         "brackets (coulomb_friction[2]) or without for every one")


def _overlap(free, held):
    """Coefficients both free and held: the same name, or an effect named whole on one side."""
    def effect(name):
        return name.partition("[")[0]

    return sorted({h for h in held for f in free
                   if h == f or (effect(h) == effect(f) and ("[" not in h or "[" not in f))})


def _extension_options(settings, n_links):
    """``free_extensions``, ``extensions`` and ``max_step`` of the posterior of ``settings``."""
    from ..model.extensions import extension_parameters, get_effect, parse_extension_parameter

    free = []
    for name in settings.free:
        try:
            names = [name] if "[" in name or not get_effect(name).per_placement \
                else extension_parameters(n_links, [name])
            for coefficient in names:
                parse_extension_parameter(coefficient, n_links)
        except ValueError as exc:
            raise ValueError(f"--free: {exc}") from None
        free += [n for n in names if n not in free]
    held = {}
    for name, value in settings.extensions.items():
        try:
            effect, index = parse_extension_parameter(name, n_links) if "[" in name \
                else (name, None)
            per_placement = get_effect(effect).per_placement
        except ValueError as exc:
            raise ValueError(f"--extensions: {exc}") from None
        if per_placement:
            values = np.asarray(held.get(effect, np.zeros(n_links)), dtype=float)
            values[slice(None) if index is None else index] = value
            held[effect] = values.tolist()
        else:
            held[effect] = value
    # A free term with a kink the kernel's sub-steps at rate reversals do not
    # see needs a finer step, as the diagnosis's refit uses (Effect.refit_max_step).
    steps = [get_effect(parse_extension_parameter(n, n_links)[0]).refit_max_step for n in free]
    steps = [s for s in steps if s is not None]
    options = {"free_extensions": free, "extensions": held or None}
    if steps:
        options["max_step"] = min(steps)
    return options


def _start_mu(start, n_links):
    default = PAPER_PARAMS if n_links == 3 else None
    try:
        return params_from_dict(start, n_links, default=default)
    except ValueError as exc:
        raise ValueError(f"--start: {exc}") from None


def _record_forcing(record, path):
    """The forcing ``record`` says drove it, or a refusal that says which flags to give."""
    try:
        forcing = forcing_from_record(record)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if forcing is not None:
        return forcing
    said = record.metadata.get("forcing")
    what = ("has no tau columns and no '# forcing:' line" if said is None else
            f"says its forcing was {escape_control(said)[:80]!r}, which names no drive "
            "with all of q, freq and phase")
    raise ValueError(f"{path}: the record {what}: give --forcing none for a free swing, "
                     "--forcing square or sine with --q --freq --phase for a periodic drive")


def _check_forcing_matches(record, forcing, path):
    """Refuse a forcing that contradicts what the record's metadata say it was."""
    said = record.metadata.get("forcing")
    if said is None:
        return
    try:
        spec = forcing_metadata(said)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if spec is None:
        return
    given = forcing.to_dict()
    if spec["type"] != given["type"]:
        raise ValueError(f"{path}: the record says its forcing was {escape_control(said)[:80]}, "
                         f"but the flags give --forcing {given['type']}")
    for key in ("q", "freq", "phase"):
        if key in spec and key in given and not np.isclose(spec[key], given[key], rtol=1e-9):
            raise ValueError(f"{path}: the record says its forcing had {key} = {spec[key]:g}, "
                             f"but the flags give --{key} {given[key]:g}")


#: Samples a multiple-shooting window must span: shorter windows are each
#: simulated afresh at every evaluation, so a fit of them would run for hours.
MIN_WINDOW_SAMPLES = 10


def _check_posterior(lp, settings):
    """Refuse, before any fit, a posterior that nothing could be learnt from or that excludes its fixed values."""
    for name, value in settings.fix.items():
        prior = lp.priors.get(name)
        if prior is not None and not prior.contains(value):
            low, high = prior.bounds()
            raise ValueError(f"--fix {name}={value:g}: outside {name}'s prior, which allows "
                             f"{low:g} to {high:g}")
    if lp.n_dim == 0:
        raise ValueError(f"--fix holds all {len(lp.names_all)} parameters fixed: nothing is left "
                         "to fit")
    if not set(lp.names) - set(lp.noise_names):
        raise ValueError(f"--fix holds every model parameter fixed ({', '.join(lp.fixed)}): only "
                         f"the noise ({', '.join(lp.noise_names)}) is left, which the fit "
                         "estimates from a model fit; free at least one parameter")
    for path, e in zip(settings.data, lp.experiments):
        name = Path(path).name
        if e.window is not None and e.window < MIN_WINDOW_SAMPLES * e.record.sample_interval:
            raise ValueError(f"--window {e.window:g}: a window spans "
                             f"{e.window / e.record.sample_interval:.3g} samples of {name} (one "
                             f"every {e.record.sample_interval:g} s); it must span at least "
                             f"{MIN_WINDOW_SAMPLES} ({MIN_WINDOW_SAMPLES * e.record.sample_interval:g} s)")
        try:
            check_budget(e.forcing, e.record.n_samples, lp.n_links, e.record.times[0],
                         e.record.times[-1], max_step=lp.max_step)
        except ValueError as exc:
            raise ValueError(f"{name} with the forcing {_forcing_words(e.forcing)}: "
                             f"{exc}") from None
    needed = MIN_RESIDUALS_PER_PARAMETER * lp.n_dim
    if lp.n_observations < needed:
        samples = ", ".join(f"{Path(path).name}: {e.record.n_samples}"
                            for path, e in zip(settings.data, lp.experiments))
        raise ValueError(f"the records are too short to fit: {lp.n_observations} angle samples "
                         f"({samples} rows) for {lp.n_dim} free parameters; need at least "
                         f"{needed} ({MIN_RESIDUALS_PER_PARAMETER} per parameter)")
    # The fit's own checks (a record that does not move, said in the same words
    # by bp.fit), here and not a minute into a fit that could only fail.
    check_fittable(lp)


#: Free swings up to this long (s) are fitted as one trajectory by ``--window
#: auto`` without a look: a few seconds of a laboratory pendulum stay
#: predictable.  Driven records are fitted as one trajectory: the fit's
#: continuation in time follows them, and a first fit's drift there is its
#: parameters' error, not chaos (a chaotic driven record needs --window).
AUTO_WINDOW_SECONDS = 5.0


def posterior_from_settings(settings: PosteriorSettings, *, note=None,
                            max_record_bytes=MAX_RECORD_BYTES) -> LogPosterior:
    """Read the records of ``settings`` and build their posterior.

    Parameters
    ----------
    settings : PosteriorSettings
    note : callable, optional
        Called with one line for each choice made from the data (the
        window of ``window="auto"``).
    max_record_bytes : int or None
        Largest record file read (``read_record``'s ``max_bytes``): a limit
        on reading, not a setting of the posterior.

    Raises
    ------
    RecordError
        A record that cannot be read.
    ValueError
        Records of different chains, the same content twice, a forcing that
        contradicts a record's metadata, options the posterior rejects, or a
        posterior no fit could learn from (:func:`bayespend.inference.fit.check_fittable`:
        a record that does not move, records too short).  A record that does
        not move raises :class:`bayespend.inference.start.StillRecordError` first when
        the start comes from the data.
    """
    by_hash = {}
    for path in settings.data:
        digest = file_sha256(path) if Path(path).is_file() else None
        if digest is not None and digest in by_hash:
            raise ValueError(f"{Path(by_hash[digest]).name} and {Path(path).name} are the same "
                             "record: its data would count twice")
        by_hash[digest] = path
    records = [read_record(path, max_bytes=max_record_bytes) for path in settings.data]
    n_links = records[0].n_links
    for path, record in zip(settings.data, records):
        if record.turning_links and note is not None:
            note(f"{Path(path).name}: link(s) {', '.join(map(str, record.turning_links))} turn "
                 "over (angles unwrapped over more than a turn): accepted")
    for path, record in zip(settings.data, records):
        if record.n_links != n_links:
            raise ValueError(f"{path} has {record.n_links} links but {settings.data[0]} has {n_links}")
    freqs = settings.freq * len(records) if len(settings.freq) == 1 else settings.freq
    experiments = []
    for k, (path, record, freq) in enumerate(zip(settings.data, records, freqs)):
        if settings.forcing == "column":
            if record.torques is None:
                raise ValueError(f"{path}: --forcing column needs tau columns, the record has none")
            forcing = TabulatedTorque.from_record(record)
        elif settings.forcing == "record":
            forcing = _record_forcing(record, path)
        else:
            drive = {"square": SquareWave, "sine": SineWave}.get(settings.forcing)
            forcing = NoForcing() if drive is None else drive(settings.q, freq, settings.phase)
            _check_forcing_matches(record, forcing, path)
        name = Path(path).stem if len(records) > 1 else "record"
        if name in (e.name for e in experiments):
            name = f"{name}_{k + 1}"
        window = None if settings.window == "auto" else settings.window
        experiments.append(Experiment(record, forcing, initial_state=settings.initial_state,
                                      name=name, window=window))
    # Without --start, the start (and the centre of the default priors) comes
    # from the records, for every chain: a new rig has no mu yet.
    start = "data" if settings.start is None else _start_mu(settings.start, n_links)
    noise_sd = None if settings.noise_deg is None else np.deg2rad(settings.noise_deg)
    options = dict(noise=settings.noise, noise_sd=noise_sd if settings.noise == "known" else None,
                   ar1=settings.ar1, start=start, fixed=settings.fix,
                   **_extension_options(settings, n_links))
    if settings.priors:
        defaults = LogPosterior(experiments, **options).priors
        unknown = sorted(set(settings.priors) - set(defaults))
        if unknown:
            raise ValueError(f"--prior: unknown parameter(s) {', '.join(unknown)}")
        options["priors"] = {
            name: (LogUniform if defaults[name].log_scale else Uniform)(low, high)
            for name, (low, high) in settings.priors.items()}
    lp = LogPosterior(experiments, **options)
    _check_posterior(lp, settings)
    if (settings.window == "auto" and min(r.duration for r in records) > AUTO_WINDOW_SECONDS
            and all(isinstance(e.forcing, NoForcing) for e in experiments)):
        from ..inference.windows import choose_window

        choice = choose_window(lp)
        if note is not None:
            note(f"window auto: {choice.reason}")
        if choice.window is not None:
            lp = lp.derive(experiments=[dataclasses.replace(e, window=choice.window)
                                        for e in experiments])
    return lp


# --------------------------------------------------------------------------
# Identity of a run
# --------------------------------------------------------------------------


def _forcing_words(forcing):
    """A forcing as a reader would write it: ``square q=2 freq=0.4 phase=0.163``."""
    if isinstance(forcing, TabulatedTorque):
        return "of the tau columns"
    spec = forcing.to_dict()
    return " ".join([spec.pop("type")] + [f"{key}={value:g}" for key, value in spec.items()])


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

    def save_fit(self, result: FitResult):
        """Write ``fit.json``."""
        with atomic_write(self.fit_file) as temporary:
            result.save(temporary)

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
        if samples.interrupted:
            return samples, None
        idata = inference_data(log_posterior, samples, attrs=attrs)
        with atomic_write(self.posterior_file) as temporary:
            save(idata, temporary)
        table = summary(idata, tau=samples.tau)
        write_json(self.summary_file, table)
        # Written last: its presence marks a finished run.
        write_json(self.sample_file, {
            "names": list(samples.names), "n_steps": samples.n_steps,
            "n_walkers": samples.n_walkers,
            "tau": [float(t) if np.isfinite(t) else None for t in samples.tau],
            "converged": samples.converged, "stop_reason": samples.stop_reason,
            "moves": samples.moves})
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
                            backend_path=str(self.chain_file), moves=info["moves"])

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
