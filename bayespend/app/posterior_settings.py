"""The settings of ``fit``, ``sample`` and ``diagnose``, and the posterior they define.

:class:`PosteriorSettings` holds the options that define a posterior as plain
values, checked before any record is read (the ``settings`` of
``run.json``); :func:`posterior_from_settings` reads the records and builds
their :class:`~bayespend.inference.likelihood.LogPosterior`.  Its own module:
the command line makes the settings from its flags
(:func:`bayespend.app.cli_flags.settings_from_args`) and the run folder
stores them and rebuilds the posterior from them
(:meth:`bayespend.app.rundir.RunFolder.current_posterior`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .._io import file_sha256
from ..data.record import MAX_RECORD_BYTES, escape_control
from ..data.record_reader import read_record
from ..inference.experiment import Experiment
from ..inference.likelihood import FixedOutsidePriorError, LogPosterior
from ..inference.start_search import (
    SEARCH_WINDOW, check_given_start, equation_error_start, search_start)
from ..inference.windows import (
    LONGEST_ESTIMATED_WINDOWS, MAX_ESTIMATED_STATES, choose_window, in_windows)
from ..model.forcing import (
    NoForcing,
    SineWave,
    SquareWave,
    TabulatedTorque,
    forcing_from_record,
    forcing_metadata,
)
from ..model.parameters import PAPER_PARAMS, params_from_dict
from ..model.priors import LogUniform, Uniform
from .posterior_checks import check_posterior

__all__ = ["AUTO_WINDOW_SECONDS", "FORCINGS", "INITIAL_STATES", "NOISE_MODELS",
           "PosteriorSettings", "posterior_from_settings"]

#: ``"record"``: each record's own forcing (its ``tau`` columns, else its
#: ``# forcing:`` line); ``"column"``: the ``tau`` columns, required.
FORCINGS = ("record", "square", "sine", "none", "column")
NOISE_MODELS = ("shared", "per_channel", "known")
INITIAL_STATES = ("auto", "rest", "record", "estimate")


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
    widened_priors : tuple of str
        Entries of ``priors`` that no flag gave: default priors a fit ended on
        the bound of and widened (:func:`bayespend.inference.prior_bounds.widen_default_bounds`).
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
    widened_priors: tuple = ()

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
        self.widened_priors = tuple(self.widened_priors)
        missing = [name for name in self.widened_priors if name not in self.priors]
        if missing:
            raise ValueError(f"widened_priors {', '.join(missing)} have no bounds in priors")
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
        out["free"], out["widened_priors"] = list(self.free), list(self.widened_priors)
        return out

    @classmethod
    def from_dict(cls, values: dict) -> "PosteriorSettings":
        """Inverse of :meth:`to_dict`."""
        return cls(**values)

    def with_widened(self, widened: dict) -> "PosteriorSettings":
        """These settings with the bounds of ``widened`` (name -> (low, high)) among the priors."""
        priors = {**self.priors, **{name: [float(low), float(high)]
                                    for name, (low, high) in widened.items()}}
        return dataclasses.replace(self, priors=priors, widened_priors=tuple(
            dict.fromkeys((*self.widened_priors, *widened))))

    def stored_widening(self, stored: "PosteriorSettings") -> "PosteriorSettings":
        """These settings with the priors a ``stored`` run widened, where no flag gives one now.

        A resume continues the run it finds, on the posterior that run sampled.
        """
        taken = {name: stored.priors[name] for name in stored.widened_priors
                 if name not in self.priors or name in self.widened_priors}
        return self.with_widened(taken) if taken else self

    def fit_start(self, log_posterior: LogPosterior) -> dict | None:
        """The start of the fit: :attr:`start` restricted to the free parameters.

        None (the posterior's defaults: its start) without a ``--start``, and
        where the posterior's start came from a search from it.
        """
        estimate = log_posterior.start_estimate
        if self.start is None or (estimate is not None and estimate.search is not None):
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


#: Free swings up to this long (s) are fitted as one trajectory by ``--window
#: auto`` without a look: a few seconds of a laboratory pendulum stay
#: predictable.  Driven records are fitted as one trajectory: the fit's
#: continuation in time follows them, and a first fit's drift there is its
#: parameters' error, not chaos (a chaotic driven record needs --window).
AUTO_WINDOW_SECONDS = 5.0


def _states_said(estimated, longest):
    """How the windows start, for the note of ``--window auto``."""
    return ("each window's start state estimated" if estimated else
            f"each window from the state read off the record (to estimate them, windows within "
            f"{MAX_ESTIMATED_STATES} states would be longer than the {longest:g} s a fit can "
            "start from those states)")


def _checked_start(lp, settings, options):
    """``lp`` rebuilt on the start of :func:`bayespend.inference.start_search.search_start`, and the search.

    The equation-error estimate ``lp`` was built on is simulated on windows
    of the records and refined where it does not follow them, so that the
    default priors, a factor of 10 about the start, hold the rig.
    """
    search = search_start(lp.experiments, estimate=lp.start_estimate, fixed=settings.fix,
                          priors=_given_priors(settings, options),
                          extensions=options.get("extensions"),
                          free_extensions=options.get("free_extensions", ()),
                          max_step=options.get("max_step"))
    return lp.derive(start=search.estimate), search


def _given_priors(settings, options):
    """The priors the user gave, for the start search: not those a fit widened.

    The run's search had no widened priors; its rebuild (a resume, a report)
    must search as it did, or the default priors about its start move.
    """
    return {name: prior for name, prior in (options.get("priors") or {}).items()
            if name not in settings.widened_priors} or None


def _checked_given_start(lp, settings, options, note):
    """``lp``, or ``lp`` rebuilt on a search from a ``--start`` that does not follow the records.

    (:func:`bayespend.inference.start_search.check_given_start`.)  A start
    outside a prior the user gave is refused first: the two flags contradict
    each other.
    """
    mu = _start_mu(settings.start, lp.n_links)
    for name, value in zip(lp.mu_names, mu):
        if name in lp.names and not lp.priors[name].contains(float(value)):
            raise ValueError(f"--start: {name} = {float(value)!r} is outside its prior "
                             f"{lp.priors[name].to_dict()}")
    search = check_given_start(lp.experiments, mu, fixed=settings.fix,
                               priors=_given_priors(settings, options),
                               extensions=options.get("extensions"),
                               free_extensions=options.get("free_extensions", ()),
                               max_step=options.get("max_step"))
    if search is None:
        return lp
    if note is not None:
        note(f"--start does not follow the records (or is no pendulum): searched from it; "
             f"{search.estimate.search_summary()}")
    return lp.derive(start=search.estimate)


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
    start = (equation_error_start(experiments) if settings.start is None
             else _start_mu(settings.start, n_links))
    noise_sd = None if settings.noise_deg is None else np.deg2rad(settings.noise_deg)
    options = dict(noise=settings.noise, noise_sd=noise_sd if settings.noise == "known" else None,
                   ar1=settings.ar1, start=start, fixed=settings.fix,
                   **_extension_options(settings, n_links))
    if settings.priors:
        # The default priors do not depend on what is fixed, and a fixed value may be in a --prior only.
        defaults = LogPosterior(experiments, **{**options, "fixed": None}).priors
        unknown = sorted(set(settings.priors) - set(defaults))
        if unknown:
            raise ValueError(f"--prior: unknown parameter(s) {', '.join(unknown)}")
        options["priors"] = {
            name: (LogUniform if defaults[name].log_scale else Uniform)(low, high)
            for name, (low, high) in settings.priors.items()}
    try:
        lp = LogPosterior(experiments, **options)
    except FixedOutsidePriorError as exc:
        raise ValueError(f"--fix {exc}") from None
    check_posterior(lp, settings)
    windowed = follows = False
    free = all(isinstance(e.forcing, NoForcing) for e in experiments)
    if settings.start is None:
        lp, search = _checked_start(lp, settings, options)
        # Free swings have their own rule below (choose_window), unless the
        # search's whole-record fit already follows them.
        windowed = settings.window == "auto" and search.needs_windows and not free
        follows = search.follows_whole_records
        if windowed:
            # A driven record as chaotic as a free swing: windows of the search's
            # length or somewhat longer, their start states estimated where affordable.
            longest = min(SEARCH_WINDOW, LONGEST_ESTIMATED_WINDOWS * search.window)
            cut, estimated = in_windows(lp.experiments, search.window, longest=longest)
            if note is not None:
                note(f"window auto: the records do not follow from one start (the start "
                     f"follows {search.window:g}-s windows of them, not the whole records: "
                     f"{search.estimate.search_summary()}): windows of "
                     f"{cut[0].window:g} s, {_states_said(estimated, longest)}")
            lp = lp.derive(experiments=cut)
    else:
        lp = _checked_given_start(lp, settings, options, note)
    if (not windowed and not follows and settings.window == "auto"
            and min(r.duration for r in records) > AUTO_WINDOW_SECONDS and free):
        # Free swings keep the states read off the record: estimated in the
        # windows of this rule, four of bench_nostart's large swings ended
        # further from the truth-start fit (one 37 times above its noise).
        choice = choose_window(lp)
        if note is not None:
            note(f"window auto: {choice.reason}")
        if choice.window is not None:
            lp = lp.derive(experiments=[dataclasses.replace(e, window=choice.window)
                                        for e in experiments])
    return lp
