"""Command-line interface: a thin shell over the library.

Every sub-command parses its flags, calls the public functions (the run
folders are :mod:`bayespend.app.rundir`'s) and prints what they did.  All flags
and inputs are checked before anything is computed or written.  Bad input
ends with one line on stderr and exit code 2, never a traceback; warnings
are one line each.  A result written but not one the command calls good
(a failed or poor fit, say) ends with its own code (:data:`EXIT_CODES`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import time
import warnings
from contextlib import contextmanager, nullcontext
from pathlib import Path

import numpy as np

from .. import __version__
from ..data.record import MAX_RECORD_BYTES, RecordError, escape_control, read_record, write_record
from ..model.forcing import NoForcing, SineWave, SquareWave
from ..model.parameters import (
    PAPER_PARAMS,
    check_fixed_realisable,
    check_realisable,
    param_names,
    params_from_dict,
)
from ..report.pages import write_fit_page, write_sample_page, write_sweep_page
from .._io import atomic_write, write_json
from .rundir import (
    PosteriorSettings,
    RunFolder,
    check_output_folder,
    posterior_from_settings,
    run_identity,
)
from ..sampling.sample import ChainWriteError
from ..simulation.simulate import COMPILING_NOTICE, check_budget, prepare_kernels

__all__ = ["build_parser", "main"]


class CLIError(Exception):
    """A user error reported as one line and exit code 2."""


#: Exit codes, with what each means: the epilog of ``bayespend --help`` and
#: the README's "Exit codes".  0 only for a result the command itself calls
#: good; 3-6 for results written but not good, the worst one counting.
EXIT_CODES = {
    0: "done: a result the command calls good",
    1: "a bug: an unexpected error, with its traceback",
    2: "usage, input or file error: bad flags, a refused record or folder, a full disk",
    3: "the fit failed (fit, sample; diagnose: its baseline fit)",
    4: "converged to a poor fit (fit, sample; diagnose: a misfit it leaves unexplained)",
    5: "converged, with a parameter on a bound of its prior (fit, sample)",
    6: "sample without --steps: the chain stopped at --max-steps before reaching --ess",
    130: "interrupted (Ctrl-C); sample keeps its chain for --resume",
}
#: The code of each verdict of :func:`bayespend.inference.fit.fit_verdict`, and of a
#: chain that stopped at its cap.
FIT_EXIT = {"good": 0, "failed": 3, "poor": 4, "on_bound": 5}
CAPPED_EXIT = 6


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line (the usage is in ``--help``)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


#: Options whose value may start with '-' and a digit (``--y0 -0.5,0,0,0,0,0``);
#: argparse would take such a value for an option.  Filled by :func:`_number_option`.
_NUMBER_OPTIONS = set()
_NEGATIVE_NUMBER = re.compile(r"^-\.?\d")


def _number_option(parser, flag, **options):
    """``parser.add_argument(flag, ...)`` for a value that may be a negative number."""
    _NUMBER_OPTIONS.add(flag)
    parser.add_argument(flag, **options)


def _join_negative_values(argv):
    """``--flag -0.5,...`` as ``--flag=-0.5,...`` for the options of :data:`_NUMBER_OPTIONS`."""
    out = []
    i = 0
    while i < len(argv):
        if argv[i] in _NUMBER_OPTIONS and i + 1 < len(argv) and _NEGATIVE_NUMBER.match(argv[i + 1]):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def _positive(convert, what):
    """argparse type of a positive finite number: checked when the flags are parsed."""
    def parse(text):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a positive {what}, got {text!r}") from None
        if not (np.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a positive {what}, got {text}")
        return value
    return parse


_positive_int = _positive(int, "integer")


def _seed(text):
    """argparse type of a seed: NumPy takes non-negative integers only."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {text!r}")
    return value
_positive_float = _positive(float, "number")


def _read_json_object(path, what):
    """A JSON object from ``path``, or the one under its key ``mu``."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CLIError(f"cannot read {what} {path}: {exc.strerror}") from None
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CLIError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if isinstance(values, dict) and isinstance(values.get("mu"), dict):
        values = values["mu"]
    if not isinstance(values, dict):
        raise CLIError(f"{path}: expected a JSON object of parameter name -> value "
                       "(or one under the key 'mu')")
    return values


def _read_params(path, n_links):
    """``mu`` from a JSON object name -> value, or such an object under key ``mu``."""
    values = _read_json_object(path, "parameter file")
    default = PAPER_PARAMS if n_links == 3 else None
    try:
        return params_from_dict(values, n_links, default=default)
    except ValueError as exc:
        raise CLIError(f"{path}: {exc}") from None


def _default_params(args):
    if args.params:
        return _read_params(args.params, args.links)
    if args.links != 3:
        raise CLIError(f"--params is required for --links {args.links}: reference values exist "
                       "for the triple pendulum only")
    return np.array(PAPER_PARAMS)


#: The drive of ``simulate`` and, with ``--forcing square`` or ``sine``, of the
#: record commands when a number is not given: the reference experiment's.
DRIVE_DEFAULTS = {"q": 2.0, "freq": "0.4", "phase": 0.163}


def _add_forcing_args(parser, *, records=False):
    if records:
        parser.add_argument(
            "--forcing", choices=["record", "square", "sine", "none", "column"],
            help="drive torque in joint 1: record: each record's own, from its tau columns or "
                 "its '# forcing:' line; q*sign(sin(2 pi freq t + phase)), q*sin(...), none "
                 "(free swing), or the record's tau columns (default: record; square when "
                 "--q, --freq or --phase is given)")
        drive_default = dict.fromkeys(DRIVE_DEFAULTS)
        given = " (of a square or sine drive; default: {})"
    else:
        parser.add_argument("--forcing", choices=["square", "sine", "none"], default="square",
                            help="drive torque in joint 1: q*sign(sin(2 pi freq t + phase)), "
                                 "q*sin(...), none (free swing) (default: square)")
        drive_default = DRIVE_DEFAULTS
        given = " (default: {})"
    _number_option(parser, "--q", type=float, default=drive_default["q"],
                   help="amplitude, N m" + given.format(DRIVE_DEFAULTS["q"]))
    _number_option(parser, "--freq", default=drive_default["freq"],
                   help="frequency, Hz" + given.format(DRIVE_DEFAULTS["freq"])
                        + ("; one per record, comma-separated, for records driven at "
                           "different frequencies" if records else ""))
    _number_option(parser, "--phase", type=float, default=drive_default["phase"],
                   help="initial phase, rad" + given.format(DRIVE_DEFAULTS["phase"]))


def _drive_options(args):
    """``forcing, q, freq, phase`` of the settings.

    Without ``--forcing``, each record's own forcing, or the square drive when
    a drive number (``--q``, ``--freq``, ``--phase``) is given.
    """
    numbers = {name: getattr(args, name) for name in DRIVE_DEFAULTS}
    given = [f"--{name}" for name, value in numbers.items() if value is not None]
    forcing = args.forcing or ("square" if given else "record")
    if given and forcing not in ("square", "sine"):
        raise CLIError(f"{', '.join(given)} set a square or sine drive, but --forcing {forcing} "
                       + ("takes each record's own forcing" if forcing == "record"
                          else "has no such number"))
    numbers = {name: DRIVE_DEFAULTS[name] if value is None else value
               for name, value in numbers.items()}
    return dict(forcing=forcing, q=numbers["q"],
                freq=tuple(_parse_floats(numbers["freq"], "--freq", None)),
                phase=numbers["phase"])


def _forcing_from_args(args):
    """The forcing of ``simulate``."""
    if args.forcing == "none":
        return NoForcing()
    freq = _parse_floats(args.freq, "--freq", 1)[0]
    for name, value in (("--q", args.q), ("--phase", args.phase)):
        if not np.isfinite(value):
            raise CLIError(f"{name} must be finite, got {value}")
    if freq <= 0:
        raise CLIError(f"--freq must be positive, got {args.freq}")
    return (SquareWave if args.forcing == "square" else SineWave)(args.q, freq, args.phase)


def _parse_floats(text, name, count):
    """Comma-separated numbers; ``count`` of them unless None."""
    try:
        values = np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise CLIError(f"{name}: expected comma-separated numbers, got {text!r}") from None
    if (count is not None and values.size != count) or not np.all(np.isfinite(values)):
        what = f"{count} finite" if count is not None else "finite"
        raise CLIError(f"{name}: expected {what} comma-separated numbers, got {text!r}")
    return values


def _parse_fix(text):
    """``--fix NAME=VALUE,...`` as a dict."""
    return _parse_values(text, "--fix")


def _writable_parent(path, flag):
    """Create the folder of the file ``path`` now, so a bad path fails before any work."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"{flag} {path}: cannot create its folder ({exc.strerror})") from None
    if Path(path).is_dir():
        raise CLIError(f"{flag} {path} is a folder, not a file")


def _cmd_simulate(args):
    from ..simulation.synthetic import synthetic_record

    if args.links < 1 or args.links > 3:
        raise CLIError(f"--links must be 1, 2 or 3, got {args.links}")
    mu = _default_params(args)
    realisable = check_realisable(mu)
    if not realisable.realisable:
        raise CLIError(f"--params {args.params}: no physical pendulum has these parameters: "
                       f"{realisable.message}")
    forcing = _forcing_from_args(args)
    if not (args.t_end > 0 and args.dt > 0 and np.isfinite(args.t_end) and np.isfinite(args.dt)):
        raise CLIError(f"--t-end and --dt must be positive, got {args.t_end} and {args.dt}")
    if args.t_end < args.dt:
        raise CLIError(f"--t-end {args.t_end:g} is shorter than --dt {args.dt:g}: a record needs "
                       "at least 2 samples")
    try:
        check_budget(forcing, math.floor(args.t_end / args.dt) + 1, args.links, 0.0, args.t_end)
    except ValueError as exc:
        flags = f"--t-end {args.t_end:g} --dt {args.dt:g}" + (
            "" if args.forcing == "none" else f" --freq {args.freq}")
        raise CLIError(f"{flags}: {exc}") from None
    if not (args.noise_deg >= 0 and np.isfinite(args.noise_deg)):
        raise CLIError(f"--noise-deg must be non-negative, got {args.noise_deg}")
    times = np.arange(int(round(args.t_end / args.dt)) + 1) * args.dt
    y0 = None if args.y0 is None else _parse_floats(args.y0, "--y0", 2 * args.links)
    _writable_parent(args.out, "--out")
    if args.plot:
        _writable_parent(args.plot, "--plot")
    try:
        record = synthetic_record(mu, forcing, times, y0=y0, noise_sd=np.deg2rad(args.noise_deg),
                                  seed=args.seed, include_rates=args.noise_deg == 0)
    except RuntimeError as exc:  # the integration failed: say from which flags
        raise CLIError(f"{exc} (from --y0 {args.y0})" if args.y0 else str(exc)) from None
    write_record(args.out, record)
    print(f"wrote {args.out}: {record.n_links} link(s), {record.n_samples} samples, "
          f"{record.duration:g} s")
    if args.plot:
        from ..report.plots import plot_record

        with atomic_write(args.plot) as temporary:
            plot_record(record).savefig(temporary, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _check_fix_realisable(fix):
    """:func:`bayespend.model.parameters.check_fixed_realisable` of ``--fix``, as a CLI error."""
    try:
        check_fixed_realisable(fix)
    except ValueError as exc:
        raise CLIError(f"--fix {exc}") from None


def _settings_from_args(args) -> PosteriorSettings:
    """The flags that define the posterior, checked; the records are not read yet."""
    _check_fix_realisable(_parse_fix(args.fix))
    return PosteriorSettings(
        data=args.data, **_drive_options(args),
        start=_read_json_object(args.start, "start file") if args.start else None,
        noise=args.noise, noise_deg=args.noise_deg, ar1=args.ar1, fix=_parse_fix(args.fix),
        initial_state=args.initial_state, window=args.window,
        priors=_parse_priors(getattr(args, "prior", None)),
        free=_parse_free(args.free), extensions=_parse_values(args.extensions, "--extensions"))


def _parse_free(text):
    """``--free NAME,...`` as a tuple of names."""
    return tuple(item.strip() for item in (text or "").split(",") if item.strip())


def _parse_values(text, flag):
    """``NAME=VALUE,...`` as a dict."""
    values = {}
    for item in (text or "").split(","):
        if item.strip():
            name, sep, value = item.partition("=")
            if not (sep and name.strip()):
                raise CLIError(f"{flag}: expected NAME=VALUE, got {item!r}")
            try:
                values[name.strip()] = float(value)
            except ValueError:
                raise CLIError(f"{flag} {item.strip()}: {value.strip()!r} is not a number") from None
    return values


def _parse_priors(items):
    """``--prior NAME=LOW:HIGH`` (repeatable) -> name -> [low, high]."""
    out = {}
    for item in items or []:
        name, eq, bounds = item.partition("=")
        low, colon, high = bounds.partition(":")
        try:
            if not (eq and colon):
                raise ValueError
            out[name.strip()] = [float(low), float(high)]
        except ValueError:
            raise ValueError(f"--prior {item!r}: expected NAME=LOW:HIGH") from None
    return out


def _add_extension_args(p, *, confirm=False):
    check = " (checked against the run's: a report never changes the model)" if confirm else ""
    p.add_argument("--free", metavar="NAME,...",
                   help="model extensions to estimate, e.g. coulomb_friction[2],forcing_lag "
                        "(an effect without brackets: every joint, link or channel)" + check)
    p.add_argument("--extensions", metavar="NAME=VALUE,...",
                   help="model extensions held at given values, e.g. coulomb_friction[2]=0.01"
                        + check)


def _add_max_record_arg(p):
    """``--max-record-mb``, of every command that reads records."""
    p.add_argument("--max-record-mb", type=_positive_float, default=MAX_RECORD_BYTES / 1e6,
                   metavar="MB",
                   help=f"largest record file read, MB (default: {MAX_RECORD_BYTES / 1e6:g}); a "
                        "larger one is refused before it is read")


def _max_record_bytes(args):
    """``--max-record-mb`` in bytes, as read_record's ``max_bytes``."""
    return max(1, int(args.max_record_mb * 1e6))


def _add_record_args(p):
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig, each once")
    _add_max_record_arg(p)
    _add_forcing_args(p, records=True)
    p.add_argument("--start", metavar="FILE.json",
                   help="rough start and centre of the default priors: the JSON of simulate "
                        "--params or of bayespend start (default: estimated from the records)")
    p.add_argument("--noise", choices=["shared", "per_channel", "known"], default="shared",
                   help="angle noise sd: one sampled sd, one per channel, or --noise-deg")
    _number_option(p, "--noise-deg", type=float,
                   help="known noise sd, degrees (with --noise known)")
    p.add_argument("--ar1", action="store_true", help="correlated (AR(1)) noise")
    p.add_argument("--fix", metavar="NAME=VALUE,...", help="parameters held fixed")
    p.add_argument("--prior", action="append", metavar="NAME=LOW:HIGH",
                   help="replace a default prior (log-uniform for positive parameters, "
                        "uniform otherwise); repeatable")
    p.add_argument("--initial-state", choices=["auto", "rest", "record", "estimate"],
                   default="auto", help="rest for driven records, read off the record for free "
                                        "swings (auto); or estimated")
    p.add_argument("--window", default="auto", metavar="SECONDS|auto|none",
                   help="multiple-shooting windows for long or chaotic records; auto "
                        "(default): for a free swing over 5 s, from how long a first fit "
                        "predicts it; one trajectory for a driven record")
    _add_extension_args(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="the run folder: created, or an earlier run of the same command "
                        "replaced (see --force; sample continues its own with --resume)")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run (or, for sample, "
                        "a stored chain), or into a folder that is not a run folder, beside "
                        "its files (a file bayespend did not write is never replaced)")


def _print_fit(lp, result, path):
    """Print the fit and its problems; its :class:`bayespend.inference.fit.FitVerdict`."""
    from ..inference.fit import fit_verdict, residual_summary

    sd = result.sd
    summary = residual_summary(lp, result)
    verdict = fit_verdict(lp, result, summary=summary)
    problems = verdict.lines
    if lp.start_estimate is not None and lp.start_estimate.scale_convention:
        print(f"scale: {lp.start_estimate.scale_convention}")
    print(f"F = {result.F:.6g} rad^2 over {lp.n_observations} residuals, sigma = "
          f"{np.rad2deg(result.sigma.mean()):.4g} deg, {result.n_evaluations} simulations, "
          f"{'converged' if not problems else 'see the warnings below'}")
    for part in summary:
        where = f" of {part['name']}" if len(summary) > 1 else ""
        print(f"residual rms{where} against the record's noise floor (deg): " + ", ".join(
            f"psi{i + 1} {np.rad2deg(r):.3g} / {np.rad2deg(f):.3g}"
            for i, (r, f) in enumerate(zip(part["rms"], part["floor"]))))
    for name in lp.names:
        print(f"  {name:>22s} = {result.values[name]:.6g} +- {sd[name]:.2g}")
    for line in problems:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {path}")
    return verdict


def _fit_into(folder, lp, start, identity, *, progress=True, timings=None):
    """Fit, write fit.json then run.json, print the result; its seconds go into ``timings``.

    Returns
    -------
    result : FitResult
    verdict : FitVerdict
    """
    from ..inference.fit import fit

    clock = time.perf_counter()
    result = fit(lp, start, progress=progress)
    if timings is not None:
        timings["fit"] = time.perf_counter() - clock
    folder.save_fit(result)
    folder.write_identity(identity)
    return result, _print_fit(lp, result, folder.fit_file)


def _cmd_convert(args):
    from ..data.markers import read_marker_track

    record = read_marker_track(args.markers, y_axis=args.y_axis, frame_rate=args.fps)
    write_record(args.out, record)
    turning = f"; link(s) {', '.join(map(str, record.turning_links))} turn over" \
        if record.turning_links else ""
    print(f"{record.n_samples} samples of {record.n_links} link(s) over {record.duration:g} s"
          f"{turning}; wrote {args.out}")
    return 0




def _note(line):
    """A choice the package made from the data, said on stderr."""
    print(line, file=sys.stderr, flush=True)


def _posterior(settings, args, *, note=None):
    """The posterior of ``settings``; a record with no motion to identify is refused at once."""
    from ..inference.start import StillRecordError

    prepare_kernels(notice=lambda: _note(COMPILING_NOTICE))
    try:
        # With --start, posterior_from_settings refuses such a record itself
        # (bayespend.inference.fit.check_fittable); without, the start from the data does.
        return posterior_from_settings(settings, note=note,
                                       max_record_bytes=_max_record_bytes(args))
    except StillRecordError as exc:
        name = Path(settings.data[exc.index or 0]).name  # index None: the only record
        raise CLIError(f"{name}: {exc}: there is nothing to identify") from None


def _cmd_start(args):
    from ..inference.likelihood import StartWarning

    settings = PosteriorSettings(data=args.data, **_drive_options(args), window=None)
    with warnings.catch_warnings():
        # The start is what this command makes: no falling back to the reference values.
        warnings.simplefilter("error", StartWarning)
        try:
            estimate = _posterior(settings, args).start_estimate
        except StartWarning as exc:
            raise CLIError(f"no start from the data: {exc.reason}; check the forcing "
                           "flags") from None
    write_json(args.out, estimate.to_dict())
    residual = estimate.equation_residual
    print(f"equation-error residual {residual['total']:.3g} (relative rms; per link "
          + ", ".join(f"{v:.3g}" for k, v in residual.items() if k != "total") + ")")
    if estimate.scale_convention:
        print(f"scale: {estimate.scale_convention}")
    for name, value in zip(estimate.names, estimate.mu):
        print(f"  {name:>4s} = {value:.6g}")
    print(f"wrote {args.out}")
    return 0


def _prepared_run(args, kind):
    """The posterior of the flags, its fit's start, and the run folder checked for ``kind``."""
    settings = _settings_from_args(args)
    lp = _posterior(settings, args, note=_note)
    folder = RunFolder(args.out)
    identity = run_identity(kind, lp, settings=settings, command=args.command_line)
    folder.prepare(identity, force=args.force)
    return lp, settings.fit_start(lp), folder, identity


def _cmd_fit(args):
    lp, start, folder, identity = _prepared_run(args, "fit")
    timings = {}
    result, verdict = _fit_into(folder, lp, start, identity, progress=not args.quiet,
                                timings=timings)
    print(f"wrote {write_fit_page(folder.path, lp, result, identity=identity, timings=timings)}")
    return FIT_EXIT[verdict.verdict]


@contextmanager
def _walker_pool(scheduler):
    """emcee's ``pool`` on a Dask cluster (``--scheduler``): the client's executor maps walkers."""
    if scheduler is None:
        yield None
        return
    from ..analysis.calibrate import dask_client

    with dask_client(scheduler) as client:
        yield client.get_executor()


def _with_the_stored_drive(args, settings):
    """``settings`` with the stored run's drive flags, for a resume given none of its own.

    Once such a resume was refused ("forcing differs: run has square, now
    record") though the record's own forcing line was the same drive: a
    resume continues the run it finds, so it takes that run's drive.
    """
    given = args.forcing is not None or any(getattr(args, n) is not None for n in DRIVE_DEFAULTS)
    stored = RunFolder(args.out).identity()
    if given or not stored or not isinstance(stored.get("settings"), dict):
        return settings
    try:
        drive = {name: stored["settings"][name] for name in ("forcing", *DRIVE_DEFAULTS)}
    except KeyError:  # not made from PosteriorSettings: check_resume_settings says what differs
        return settings
    return dataclasses.replace(settings, **{**drive, "freq": tuple(drive["freq"])})


def _cmd_sample(args):
    from ..sampling.workflow import check_sample_options

    settings = _settings_from_args(args)
    if args.resume:
        settings = _with_the_stored_drive(args, settings)
        RunFolder(args.out).check_resume_settings(settings)
    lp = _posterior(settings, args, note=_note)
    start = settings.fit_start(lp)
    check_sample_options(lp, n_walkers=args.walkers, n_steps=args.steps, max_steps=args.max_steps)
    folder = RunFolder(args.out)
    identity = run_identity("sample", lp, settings=settings, command=args.command_line)
    resuming = folder.prepare(identity, resume=args.resume, force=args.force)
    if args.resume and not resuming:
        print(f"nothing to resume in {folder.chain_file}; starting a new run")
    timings = {}
    if resuming:  # its problems were said when it was made; its exit code counts still
        from ..inference.fit import fit_verdict

        fit_result = folder.load_fit()
        verdict = fit_verdict(lp, fit_result)
    else:
        fit_result, verdict = _fit_into(folder, lp, start, identity, progress=not args.quiet,
                                        timings=timings)
    clock = time.perf_counter()
    try:
        with _walker_pool(args.scheduler) as pool:
            samples, table = folder.sample(
                lp, fit_result, resume=resuming, n_walkers=args.walkers, seed=args.seed,
                n_steps=args.steps, max_steps=args.max_steps, target_ess=args.ess,
                progress=not args.quiet, pool=pool,
                attrs={"data": list(settings.data), "seed": -1 if args.seed is None else args.seed})
    except OSError as exc:  # a full disk, a folder made read-only: every finished step is kept
        kept = "" if isinstance(exc, ChainWriteError) else \
            f"; {folder.chain_file} keeps every finished step"
        raise CLIError(f"{_error_words(exc)}{kept}: make room (or make the folder writable), "
                       "then run the same command with --resume to continue") from None
    if table is None:
        print(f"interrupted after {samples.n_steps} steps, all kept in {folder.chain_file}; "
              "run the same command with --resume to continue", file=sys.stderr)
        return 130
    print(f"{samples.n_steps} steps of {samples.n_walkers} walkers: {samples.stop_reason}")
    for name, row in table.items():
        print(f"  {name:>22s}  mean {row['mean']:.6g}  sd {row['sd']:.2g}  "
              f"ess_bulk {row['ess_bulk'] or float('nan'):.0f}  "
              f"r_hat {row['r_hat'] or float('nan'):.3f}")
    timings["sample"] = time.perf_counter() - clock
    page = write_sample_page(folder.path, lp, fit_result, samples, table, identity=identity,
                             timings=timings)
    print(f"wrote {folder.chain_file}, {folder.posterior_file}, {folder.summary_file}, {page}")
    # With --steps the length is the user's: only a chain that stopped on its own counts.
    capped = args.steps is None and not samples.converged
    return FIT_EXIT[verdict.verdict] or (CAPPED_EXIT if capped else 0)


def _cmd_diagnose(args):
    from ..analysis.discrepancy import diagnose

    lp, start, folder, identity = _prepared_run(args, "diagnose")
    timings = {}
    # The baseline is fitted here, so that its continuation stages show progress.
    baseline, verdict = _fit_into(folder, lp, start, identity, progress=not args.quiet,
                                  timings=timings)
    diagnosis = diagnose(lp, baseline, candidates=args.candidates, n_confirm=args.confirm,
                         seed=args.seed, progress=not args.quiet)
    timings.update((k, v) for k, v in diagnosis.timings.items() if k != "baseline_fit")
    written = folder.save_diagnosis(lp, diagnosis, identity=identity, timings=timings)
    folder.write_identity(identity)
    print("\n".join(diagnosis.verdict_lines()))
    print(f"wrote {written['diagnosis']}, {written['summary']} and {len(written) - 2} more files")
    # A poor baseline is what a diagnosis is for: only a failed one, or a
    # misfit left unexplained, is a result it does not call good.
    if verdict.verdict == "failed":
        return FIT_EXIT["failed"]
    return FIT_EXIT["poor"] if diagnosis.unexplained else 0


def _cmd_demo(args):
    from .demo import QUICK, run_demo

    options = QUICK if args.quick else {}
    start = time.perf_counter()
    written = run_demo(args.out, seed=args.seed, progress=not args.quiet, force=args.force,
                       command=args.command_line, **options)
    print(f"demo finished in {time.perf_counter() - start:.0f} s; open {written['page']} "
          f"(or {written['summary']})")
    return 0


def _cmd_report(args):
    folder = RunFolder(args.dir)
    stored = (folder.identity() or {}).get("settings") or {}
    # --free and --extensions only confirm the run's model: a report never changes it.
    for flag, key, given in (("--free", "free", args.free and list(_parse_free(args.free))),
                             ("--extensions", "extensions",
                              args.extensions and _parse_values(args.extensions, "--extensions"))):
        if given and given != stored.get(key, [] if key == "free" else {}):
            raise CLIError(f"report: {flag} differs: the run has "
                           f"{json.dumps(stored.get(key))}, now {json.dumps(given)}")
    for path in folder.write_report(max_record_bytes=_max_record_bytes(args)).values():
        print(f"wrote {path}")
    return 0


def _cmd_inspect(args):
    record = read_record(args.data, max_bytes=_max_record_bytes(args))
    print(record.describe())
    return 0


def _cmd_sweep(args):
    from ..simulation.chaos import bifurcation_sweep
    from ..report.plots import plot_bifurcation

    for name, value in (("--freq-min", args.freq_min), ("--freq-max", args.freq_max)):
        if not (np.isfinite(value) and value > 0):
            raise CLIError(f"{name} must be a positive frequency (Hz), got {value}")
    if args.freq_max < args.freq_min:
        raise CLIError(f"--freq-max {args.freq_max} is below --freq-min {args.freq_min}")
    if args.n < 1:
        raise CLIError(f"--n must be at least 1, got {args.n}")
    if args.periods < 1:
        raise CLIError(f"--periods must be at least 1, got {args.periods}")
    if not (np.isfinite(args.t_transient) and args.t_transient >= 0):
        raise CLIError(f"--t-transient must be >= 0 (s), got {args.t_transient}")
    for name, value in (("--q", args.q), ("--phase", args.phase)):
        if not np.isfinite(value):
            raise CLIError(f"{name} must be finite, got {value}")
    mu = _read_params(args.params, 3) if args.params else np.array(PAPER_PARAMS)
    freqs = np.linspace(args.freq_min, args.freq_max, args.n)
    out = Path(args.out)
    check_output_folder(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {out}: cannot create it ({exc.strerror})") from None
    clock = time.perf_counter()
    try:
        if args.scheduler is None:
            sweep = bifurcation_sweep(mu, q=args.q, freqs=freqs, phase=args.phase,
                                      t_transient=args.t_transient, n_periods=args.periods,
                                      progress=not args.quiet)
        else:
            from ..analysis.calibrate import map_tasks

            tasks = {f"{i}": dict(mu=mu, q=args.q, freqs=[float(f)], phase=args.phase,
                                  t_transient=args.t_transient, n_periods=args.periods)
                     for i, f in enumerate(freqs)}
            sweep = list(map_tasks(_sweep_point, tasks, scheduler=args.scheduler,
                                   progress=not args.quiet, desc="sweep").results.values())
    except RuntimeError as exc:
        raise CLIError(str(exc)) from None
    timings = {"sweep": time.perf_counter() - clock}
    write_json(out / "sweep.json", [p.to_dict() for p in sweep])
    with atomic_write(out / "bifurcation.png") as temporary:
        plot_bifurcation(sweep).savefig(temporary, dpi=120)
    # A sweep writes no run.json; its page says what was run from the flags.
    settings = {k: getattr(args, k) for k in ("freq_min", "freq_max", "n", "t_transient",
                                              "periods", "q", "phase", "params")}
    write_sweep_page(out, sweep, (out / "bifurcation.png").read_bytes(), timings=timings,
                     identity={"kind": "sweep", "command": args.command_line,
                               "bayespend_version": __version__, "settings": settings})
    for p in sweep:
        kind = f"period {p.period}" if p.periodic else "not periodic"
        print(f"  {p.freq:8.4f} Hz  lambda = {p.lyapunov:+.3f} 1/s  "
              f"{p.poincare_points:4d} Poincare point(s)  {kind}")
    print(f"wrote {out / 'sweep.json'}, {out / 'bifurcation.png'}, {out / 'report.html'}")
    return 0


def _sweep_point(options):
    """One frequency of a sweep, as a task of :func:`bayespend.analysis.calibrate.map_tasks`."""
    from ..simulation.chaos import bifurcation_sweep

    return bifurcation_sweep(progress=False, **options)[0]


def _parse_magnitudes(items):
    """``--magnitudes NAME=LOW:HIGH:COUNT`` or ``NAME=V1,V2,...`` (repeatable) -> dict."""
    out = {}
    for item in items or []:
        name, eq, values = item.partition("=")
        try:
            if not eq:
                raise ValueError
            if ":" in values:
                low, high, count = values.split(":")
                out[name.strip()] = (float(low), float(high), int(count))
            else:
                out[name.strip()] = [float(v) for v in values.split(",")]
        except ValueError:
            raise CLIError(f"--magnitudes {item!r}: expected NAME=LOW:HIGH:COUNT or "
                           "NAME=V1,V2,...") from None
    return out


def _calibration_folder(path):
    out = Path(path)
    check_output_folder(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {out}: cannot create it ({exc.strerror})") from None
    return out


def _cmd_calibrate_posterior(args):
    from ..analysis.calibrate import calibrate_posterior, narrow_priors
    from ..report.plots import plot_rank_histograms

    if not (np.isfinite(args.noise_deg) and args.noise_deg > 0):
        raise CLIError(f"--noise-deg must be positive, got {args.noise_deg}")
    priors = ("default" if args.prior == "default"
              else narrow_priors(width=args.prior_width, noise_deg=args.noise_deg))
    out = _calibration_folder(args.out)
    sbc = calibrate_posterior(n_datasets=args.datasets, priors=priors, duration=args.duration,
                              dt=args.dt, target_ess=args.ess, max_steps=args.max_steps,
                              n_draws=args.draws, seed=args.seed, out=out,
                              scheduler=args.scheduler, n_workers=args.workers,
                              progress=not args.quiet)
    from ..report.html import Image, Section, Table, write_page

    sbc.save(out / "sbc.json")
    figure = plot_rank_histograms(sbc, n_bins=args.bins)
    with atomic_write(out / "sbc_ranks.png") as temporary:
        figure.savefig(temporary, dpi=120)
    summary = sbc.summary(args.bins)
    write_page(out, [Section("Simulation-based calibration", [
        f"{sbc.n_datasets} datasets drawn from the prior, each fitted and sampled; the rank of "
        "each true value among its posterior draws.",
        Table(["quantity", "value"], [
            ["all rank histograms within the 99 % band", str(summary["all_within_band"])],
            ["coverage of the 50 % intervals", "{:.2f}-{:.2f}".format(*summary["coverage_50_range"])],
            ["coverage of the 90 % intervals", "{:.2f}-{:.2f}".format(*summary["coverage_90_range"])],
            ["failed datasets", summary["n_failed"]]]),
        Image(figure, "Rank of each true value among the posterior draws, per parameter. Look "
                      "for: bars inside the grey band uniform ranks fill 99 % of the time; a "
                      "U shape means intervals too narrow, a hump too wide, a slope a bias.")])],
        title="bayespend calibrate posterior")
    print(f"{sbc.n_datasets} datasets ranked ({summary['n_failed']} failed; "
          f"{sbc.settings['ran']} run now, {sbc.settings['reused']} reused)")
    print(f"all rank histograms within the 99 % band: {summary['all_within_band']}; "
          "coverage of the 50 % intervals {:.2f}-{:.2f}, of the 90 % intervals {:.2f}-{:.2f}"
          .format(*summary["coverage_50_range"], *summary["coverage_90_range"]))
    print(f"wrote {out / 'sbc.json'}, {out / 'sbc_ranks.png'}, {out / 'report.html'}")
    return 0


def _cmd_calibrate_diagnosis(args):
    from ..analysis.calibrate import calibrate_diagnosis
    from ..report.plots import plot_power_curves

    split = (lambda text: [v.strip() for v in text.split(",") if v.strip()])
    out = _calibration_folder(args.out)
    power = calibrate_diagnosis(
        effects=split(args.effects) if args.effects else None,
        placements=split(args.placements) if args.placements else None,
        magnitudes=_parse_magnitudes(args.magnitudes),
        durations=_parse_floats(args.durations, "--durations", None),
        noise_degs=_parse_floats(args.noise_deg, "--noise-deg", None),
        n_datasets=args.datasets, n_clean=args.clean, seed=args.seed, out=out,
        scheduler=args.scheduler, n_workers=args.workers, progress=not args.quiet)
    from ..report.html import Image, Section, Table, write_page

    power.save(out / "power.json")
    written = [out / "power.json"]
    blocks = [Table(["record", "noise (deg)", "false alarms", "causes named"],
                    [[f"{c['duration']:g} s", c["noise_deg"], f"{c['false_alarms']}/{c['n']}",
                      f"{c['wrong_names']}/{c['n']}"] for c in power.clean],
                    caption="Clean records: a false alarm is a discrepancy reported where there "
                            "is none; a named cause there is a wrong name.")]
    for duration in power.settings["durations"]:
        for noise in power.settings["noise_degs"]:
            if not power.cells:
                continue
            path = out / f"power_{duration:g}s_{noise:g}deg.png"
            figure = plot_power_curves(power, duration=duration, noise_deg=noise)
            with atomic_write(path) as temporary:
                figure.savefig(temporary, dpi=120)
            written.append(path)
            blocks.append(Image(figure, f"Detection power against effect size, {duration:g} s "
                                        f"at {noise:g} deg of noise. Look for: where each curve "
                                        "crosses 80 %, the minimal detectable effect."))
    write_page(out, [Section("The power of the diagnosis", blocks)],
               title="bayespend calibrate diagnosis")
    written.append(out / "report.html")
    for c in power.clean:
        print(f"clean records, {c['duration']:g} s at {c['noise_deg']:g} deg: false alarms "
              f"{c['false_alarms']}/{c['n']}, causes named {c['wrong_names']}/{c['n']}")
    if power.cells:
        print("minimal detectable effects at 80 % power (the coefficient named):")
        print("\n".join(power.mde_table()))
    print("wrote " + ", ".join(str(p) for p in written))
    return 0


def _add_scheduler_args(p, *, workers=True):
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler of an existing cluster (default: a local cluster of one "
                        "single-threaded process per core)")
    if workers:
        p.add_argument("--workers", type=_positive_int,
                       help="processes of the local cluster (default: every core)")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="bayespend",
        description="Bayesian parameter estimation of driven multi-link physical pendulums.",
        epilog="exit codes:\n" + "\n".join(f"  {code:<5d}{words}"
                                            for code, words in EXIT_CODES.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"bayespend {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("simulate", help="simulate a pendulum and write a record (CSV)",
                       description="Simulate the pendulum from rest (or --y0) and write a "
                                   "record; the reference experiment by default.")
    p.add_argument("--links", type=int, default=3, help="number of links (default: 3)")
    p.add_argument("--params", metavar="FILE.json",
                   help="JSON object name -> value (or one under key 'mu'); names: "
                        + ", ".join(param_names(3)) + " (default: the reference values)")
    _add_forcing_args(p)
    _number_option(p, "--t-end", type=float, default=100.0, help="duration, s (default: 100)")
    _number_option(p, "--dt", type=float, default=0.01,
                   help="sample interval, s (default: 0.01)")
    _number_option(p, "--y0", metavar="a1,...,aN,w1,...,wN",
                   help="initial angles (rad) then rates (rad/s); rest by default")
    _number_option(p, "--noise-deg", type=float, default=0.0,
                   help="sd of white angle noise, degrees (default: 0)")
    p.add_argument("--seed", type=_seed, default=None, help="seed of the noise")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="the record to write")
    p.add_argument("--plot", metavar="FILE.png", help="also plot the angles")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("convert", help="a record from another format (marker tracks)",
                       description="Turn pivot/joint/tip image coordinates of a tracked "
                                   "pendulum into a record of absolute link angles from the "
                                   "downward vertical, unwrapped.")
    p.add_argument("--markers", required=True, metavar="TRACK.csv",
                   help="columns t (s) or frame, then x0,y0 (pivot), x1,y1, ..., xN,yN")
    p.add_argument("--y-axis", choices=["down", "up"], default="down",
                   help="direction of the image's +y axis (default: down, as image rows)")
    _number_option(p, "--fps", type=_positive_float, help="frame rate, with a frame column")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="the record to write")
    p.set_defaults(run=_cmd_convert)

    p = sub.add_parser("start", help="a start for mu from the data alone (equation error)",
                       description="Estimate mu from the records by equation-error regression "
                                   "(docs/design.md §3.3); writes FILE.json for --start.")
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig, each once")
    _add_max_record_arg(p)
    _add_forcing_args(p, records=True)
    p.add_argument("--out", required=True, metavar="FILE.json",
                   help="the start to write, for --start of fit, sample and diagnose")
    p.set_defaults(run=_cmd_start)

    p = sub.add_parser("fit", help="least-squares optimum of F and its Laplace approximation",
                       description="Minimise F(mu), the sum of squared angle deviations, from a "
                                   "rough start; writes DIR/fit.json.")
    _add_record_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(run=_cmd_fit)

    p = sub.add_parser("sample", help="posterior by emcee, started at the optimum",
                       description="Fit, then sample the posterior with emcee; writes "
                                   "DIR/chain.h5 (every finished step: interrupt at any time "
                                   "and continue with --resume), DIR/posterior.nc and "
                                   "DIR/summary.json.")
    _add_record_args(p)
    p.add_argument("--walkers", type=_positive_int,
                   help="walkers, at least twice the parameters (default: 4 per parameter)")
    p.add_argument("--steps", type=_positive_int,
                   help="steps of the chain in all: a --resume runs the steps it lacks "
                        "(default: until every parameter reaches --ess)")
    p.add_argument("--ess", type=_positive_float, default=1000.0,
                   help="effective sample size to stop at, checked with ArviZ's ess_bulk "
                        "(default 1000)")
    p.add_argument("--max-steps", type=_positive_int, default=20000,
                   help="cap without --steps")
    p.add_argument("--seed", type=_seed, help="seed of the walkers and the sampler")
    p.add_argument("--resume", action="store_true",
                   help="continue DIR/chain.h5 (refused if the flags or records differ)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="map the walkers over this Dask scheduler's cluster (long records, "
                        "where one evaluation is expensive)")
    p.set_defaults(run=_cmd_sample)

    p = sub.add_parser("report", help="identifiability, diagnostic plots and a summary page",
                       description="Read a finished sample run from DIR and write "
                                   "DIR/identifiability.json, the plots and DIR/report.md.")
    p.add_argument("dir", metavar="DIR", help="the --out folder of bayespend sample")
    _add_max_record_arg(p)
    _add_extension_args(p, confirm=True)
    p.set_defaults(run=_cmd_report)

    p = sub.add_parser("diagnose", help="what the model gets wrong, its cause, and the gain",
                       description="Fit, test the residuals against the records' noise floor, "
                                   "rank the model extensions by a score test, refit the best, "
                                   "and name a cause only when decisive; writes "
                                   "DIR/diagnosis.json, DIR/diagnosis.md and plots.")
    _add_record_args(p)
    p.add_argument("--candidates", metavar="NAME,...",
                   help="extensions (all placements, e.g. coulomb_friction) or coefficients "
                        "(coulomb_friction[2]) to try (default: every one)")
    p.add_argument("--confirm", type=_positive_int, default=3, metavar="N",
                   help="best-scoring candidates to refit (default: 3)")
    p.add_argument("--seed", type=_seed, help="seed of the Laplace draws for the ELPD")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(run=_cmd_diagnose)

    p = sub.add_parser("demo", help="the whole workflow on the shipped records",
                       description="Fit, sample, identifiability report, diagnosis and the "
                                   "extended model on the shipped stand-in for the reference "
                                   "experiment; writes DIR/summary.md and everything it links.")
    p.add_argument("--out", default="bayespend-demo", metavar="DIR",
                   help="output folder (default: bayespend-demo)")
    p.add_argument("--quick", action="store_true",
                   help="every stage on 20 s of each record, with short chains (about a minute)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the start and the sampler")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run, or into one that "
                        "is not a run folder, beside its files (never over them)")
    p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("inspect", help="validate a record and describe it")
    p.add_argument("data", metavar="DATA.csv", help="the record (CSV) to check")
    _add_max_record_arg(p)
    p.set_defaults(run=_cmd_inspect)

    p = sub.add_parser("sweep", help="bifurcation sweep: periodic or chaotic vs drive frequency",
                       description="Poincare section and largest Lyapunov exponent at K drive "
                                   "frequencies from A to B (square drive in joint 1, from "
                                   "rest); writes DIR/sweep.json and DIR/bifurcation.png.")
    _number_option(p, "--freq-min", type=float, required=True, metavar="A",
                   help="lowest frequency, Hz")
    _number_option(p, "--freq-max", type=float, required=True, metavar="B",
                   help="highest frequency, Hz")
    p.add_argument("--n", type=int, required=True, metavar="K", help="number of frequencies")
    _number_option(p, "--t-transient", type=float, default=200.0,
                   help="time the section and the exponent start, s (default: 200)")
    p.add_argument("--periods", type=int, default=100,
                   help="drive periods after the transient (default: 100)")
    _number_option(p, "--q", type=float, default=2.0,
                   help="drive amplitude, N m (default: 2)")
    _number_option(p, "--phase", type=float, default=0.163,
                   help="initial phase, rad (default: 0.163)")
    p.add_argument("--params", metavar="FILE.json",
                   help="parameters as for simulate --params (default: the reference values)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the frequencies on this Dask scheduler's cluster")
    p.set_defaults(run=_cmd_sweep)

    p = sub.add_parser("calibrate", help="calibration at scale: SBC and the diagnosis's power",
                       description="Thousands of seeded fits on Dask distributed; every "
                                   "finished task is kept in DIR/tasks, so a rerun skips it.")
    calibrate = p.add_subparsers(dest="study", required=True, metavar="STUDY")
    p = calibrate.add_parser("posterior", help="simulation-based calibration (Talts et al. 2018)",
                             description="Draw datasets from the prior, fit and sample each, "
                                         "rank the truths among the draws; writes "
                                         "DIR/sbc.json and DIR/sbc_ranks.png.")
    p.add_argument("--datasets", type=_positive_int, default=100, help="(default: 100)")
    p.add_argument("--prior", choices=["narrow", "default"], default="narrow",
                   help="log-normal around the reference values (narrow, default) or the "
                        "package's default priors")
    p.add_argument("--prior-width", type=_positive_float, default=0.05,
                   help="sd of log mu of the narrow prior (default: 0.05)")
    _number_option(p, "--noise-deg", type=float, default=0.1,
                   help="median noise sd of the narrow prior, degrees (default: 0.1)")
    p.add_argument("--duration", type=_positive_float, default=10.0,
                   help="record length, s (default: 10)")
    p.add_argument("--dt", type=_positive_float, default=0.01, help="sample interval, s")
    p.add_argument("--ess", type=_positive_float, default=200.0,
                   help="target ESS of each chain (default: 200)")
    p.add_argument("--max-steps", type=_positive_int, default=3000,
                   help="step cap of each chain (default: 3000)")
    p.add_argument("--draws", type=_positive_int, default=99,
                   help="thinned draws each truth is ranked among (default: 99)")
    p.add_argument("--bins", type=_positive_int, help="histogram bins (default: datasets / 10)")
    p.add_argument("--seed", type=_seed, default=0, help="base seed (default: 0)")
    _add_scheduler_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.set_defaults(run=_cmd_calibrate_posterior)

    p = calibrate.add_parser("diagnosis", help="power of the diagnosis, false alarms",
                             description="Hide each effect at each placement and magnitude in "
                                         "records of the reference rig, diagnose them, and "
                                         "diagnose clean records; writes DIR/power.json and a "
                                         "power-curve figure per length and noise.")
    p.add_argument("--effects", metavar="NAME,...", help="effects to hide (default: every one)")
    p.add_argument("--placements", metavar="NAME[j],...",
                   help="coefficients to hide (default: every placement of --effects)")
    p.add_argument("--magnitudes", action="append", metavar="NAME=LOW:HIGH:COUNT",
                   help="magnitude grid of an effect or coefficient (geometric), or "
                        "NAME=V1,V2,...; repeatable")
    p.add_argument("--durations", default="20", metavar="S,...",
                   help="record lengths, s (default: 20)")
    p.add_argument("--noise-deg", default="0.1", metavar="DEG,...",
                   help="noise sds, degrees (default: 0.1)")
    p.add_argument("--datasets", type=_positive_int, default=20,
                   help="records per magnitude (default: 20)")
    p.add_argument("--clean", type=int, default=100,
                   help="clean records per length and noise (default: 100)")
    p.add_argument("--seed", type=_seed, default=0, help="base seed (default: 0)")
    _add_scheduler_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR", help="the folder of the results (created)")
    p.set_defaults(run=_cmd_calibrate_diagnosis)
    return parser


@contextmanager
def _one_line_warnings():
    """Show each warning as one line ``warning: ...``, without the source line."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = escape_control(" ".join(str(message).split()))
        print(f"warning: {text}", file=sys.stderr if file is None else file)

    saved = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = saved


def _error_words(exc):
    """The message of ``exc``; of an OSError, ``FILE: reason`` (not ``[Errno 28] ...``)."""
    if isinstance(exc, OSError) and exc.strerror and exc.filename:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


#: Commands that write a run folder (``--out DIR``): one process at a time.
_FOLDER_COMMANDS = ("fit", "sample", "diagnose")


def _held_folder(args):
    """The lock on the run folder of a command that writes one (else a no-op)."""
    return RunFolder(args.out).lock() if args.command in _FOLDER_COMMANDS else nullcontext()


def _interrupt_hint(args):
    """What an interrupted command keeps, and how to go on.

    (An interrupt of sample's chain itself is said where it is caught, with its steps.)
    """
    if args.command == "sample":
        if RunFolder(args.out).chain_file.exists():
            return "the chain keeps every finished step: run the same command with --resume"
        return "no step of the chain was run: run the command again"
    if args.command == "calibrate":
        return "its finished tasks are kept in --out: the same command continues from them"
    return "nothing of it is kept to resume: run the command again"


def main(argv=None) -> int:
    """Entry point of the ``bayespend`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(argv))
    args.command_line = ["bayespend", *argv]
    with _one_line_warnings():
        try:
            with _held_folder(args):
                return args.run(args)
        except (CLIError, RecordError, OSError, ValueError) as exc:
            message = escape_control(" ".join(_error_words(exc).split()))
            print(f"bayespend {args.command}: error: {message}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"bayespend {args.command}: interrupted; {_interrupt_hint(args)}",
                  file=sys.stderr)
            return 130


if __name__ == "__main__":
    sys.exit(main())
