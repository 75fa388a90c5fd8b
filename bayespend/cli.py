"""Command-line interface: a thin shell over the library.

Every sub-command parses its flags, calls the public functions (the run
folders are :mod:`bayespend.rundir`'s) and prints what they did.  All flags
and inputs are checked before anything is computed or written.  Bad input
ends with one line on stderr and exit code 2, never a traceback; warnings
are one line each.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from . import __version__
from .data import RecordError, read_record, write_record
from .forcing import NoForcing, SineWave, SquareWave
from .model import PAPER_PARAMS, param_names, params_from_dict
from .rundir import (PosteriorSettings, RunFolder, atomic_write, posterior_from_settings,
                     run_identity, write_json)

__all__ = ["build_parser", "main"]


class CLIError(Exception):
    """A user error reported as one line and exit code 2."""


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


def _add_forcing_args(parser, *, records=False):
    choices = ["square", "sine", "none"] + (["column"] if records else [])
    parser.add_argument("--forcing", choices=choices, default="square",
                        help="drive torque in joint 1: q*sign(sin(2 pi freq t + phase)), "
                             "q*sin(...), none (free swing)"
                             + (", or the record's tau columns" if records else "")
                             + " (default: square)")
    _number_option(parser, "--q", type=float, default=2.0, help="amplitude, N m (default: 2)")
    _number_option(parser, "--freq", default="0.4",
                   help="frequency, Hz (default: 0.4)"
                        + ("; one per record, comma-separated, for records driven at "
                           "different frequencies" if records else ""))
    _number_option(parser, "--phase", type=float, default=0.163,
                   help="initial phase, rad (default: 0.163)")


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
    fixed = {}
    for item in (text or "").split(","):
        if item.strip():
            name, sep, value = item.partition("=")
            try:
                fixed[name.strip()] = float(value)
            except ValueError:
                sep = ""
            if not sep:
                raise CLIError(f"--fix: expected NAME=VALUE, got {item!r}")
    return fixed


def _writable_parent(path, flag):
    """Create the folder of the file ``path`` now, so a bad path fails before any work."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"{flag} {path}: cannot create its folder ({exc.strerror})") from None
    if Path(path).is_dir():
        raise CLIError(f"{flag} {path} is a folder, not a file")


def _cmd_simulate(args):
    from .synthetic import synthetic_record

    if args.links < 1 or args.links > 3:
        raise CLIError(f"--links must be 1, 2 or 3, got {args.links}")
    mu = _default_params(args)
    forcing = _forcing_from_args(args)
    if not (args.t_end > 0 and args.dt > 0 and np.isfinite(args.t_end) and np.isfinite(args.dt)):
        raise CLIError(f"--t-end and --dt must be positive, got {args.t_end} and {args.dt}")
    if args.t_end / args.dt > 5e7:
        raise CLIError(f"--t-end / --dt asks for {args.t_end / args.dt:.3g} samples; "
                       "at most 5e7")
    if not (args.noise_deg >= 0 and np.isfinite(args.noise_deg)):
        raise CLIError(f"--noise-deg must be non-negative, got {args.noise_deg}")
    times = np.arange(int(round(args.t_end / args.dt)) + 1) * args.dt
    y0 = None if args.y0 is None else _parse_floats(args.y0, "--y0", 2 * args.links)
    _writable_parent(args.out, "--out")
    if args.plot:
        _writable_parent(args.plot, "--plot")
    record = synthetic_record(mu, forcing, times, y0=y0, noise_sd=np.deg2rad(args.noise_deg),
                              seed=args.seed, include_rates=args.noise_deg == 0)
    write_record(args.out, record)
    print(f"wrote {args.out}: {record.n_links} link(s), {record.n_samples} samples, "
          f"{record.duration:g} s")
    if args.plot:
        from .plots import plot_record

        with atomic_write(args.plot) as temporary:
            plot_record(record).savefig(temporary, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _settings_from_args(args) -> PosteriorSettings:
    """The flags that define the posterior, checked; the records are not read yet."""
    return PosteriorSettings(
        data=args.data, forcing=args.forcing, q=args.q,
        freq=tuple(_parse_floats(args.freq, "--freq", None)), phase=args.phase,
        start=_read_json_object(args.start, "start file") if args.start else None,
        noise=args.noise, noise_deg=args.noise_deg, ar1=args.ar1, fix=_parse_fix(args.fix),
        initial_state=args.initial_state, window=args.window)


def _add_record_args(p):
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig, each once")
    _add_forcing_args(p, records=True)
    p.add_argument("--start", metavar="FILE.json",
                   help="rough start, the JSON of simulate --params (default: the reference "
                        "values); for 1 or 2 links also the scale of the default priors")
    p.add_argument("--noise", choices=["shared", "per_channel", "known"], default="shared",
                   help="angle noise sd: one sampled sd, one per channel, or --noise-deg")
    _number_option(p, "--noise-deg", type=float,
                   help="known noise sd, degrees (with --noise known)")
    p.add_argument("--ar1", action="store_true", help="correlated (AR(1)) noise")
    p.add_argument("--fix", metavar="NAME=VALUE,...", help="parameters held fixed")
    p.add_argument("--initial-state", choices=["auto", "rest", "record", "estimate"],
                   default="auto", help="rest for driven records, read off the record for free "
                                        "swings (auto); or estimated")
    _number_option(p, "--window", type=float, metavar="SECONDS",
                   help="multiple-shooting windows for long or chaotic records")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run (or, for sample, "
                        "a stored chain)")


def _print_fit(lp, result, path):
    sd = result.sd
    print(f"F = {result.F:.6g} rad^2 over {lp.n_observations} residuals, sigma = "
          f"{np.rad2deg(result.sigma.mean()):.4g} deg, {result.n_evaluations} simulations, "
          f"{'converged' if result.converged else 'NOT converged: ' + result.message}")
    for name in lp.names:
        print(f"  {name:>22s} = {result.values[name]:.6g} +- {sd[name]:.2g}")
    print(f"wrote {path}")


def _fit_into(folder, lp, start, identity):
    """Fit, write fit.json then run.json, print the result."""
    from .fit import fit

    result = fit(lp, start)
    folder.save_fit(result)
    folder.write_identity(identity)
    _print_fit(lp, result, folder.fit_file)
    return result


def _cmd_fit(args):
    settings = _settings_from_args(args)
    lp = posterior_from_settings(settings)
    start = settings.fit_start(lp)
    folder = RunFolder(args.out)
    identity = run_identity("fit", lp, settings=settings, command=args.command_line)
    folder.prepare(identity, force=args.force)
    _fit_into(folder, lp, start, identity)
    return 0


def _cmd_sample(args):
    from .workflow import check_sample_options

    settings = _settings_from_args(args)
    lp = posterior_from_settings(settings)
    start = settings.fit_start(lp)
    check_sample_options(lp, n_walkers=args.walkers, n_steps=args.steps, max_steps=args.max_steps)
    folder = RunFolder(args.out)
    identity = run_identity("sample", lp, settings=settings, command=args.command_line)
    resuming = folder.prepare(identity, resume=args.resume, force=args.force)
    if args.resume and not resuming:
        print(f"nothing to resume in {folder.chain_file}; starting a new run")
    fit_result = folder.load_fit() if resuming else _fit_into(folder, lp, start, identity)
    samples, table = folder.sample(
        lp, fit_result, resume=resuming, n_walkers=args.walkers, seed=args.seed,
        n_steps=args.steps, max_steps=args.max_steps, target_ess=args.ess, progress=not args.quiet,
        attrs={"data": list(settings.data), "seed": -1 if args.seed is None else args.seed})
    if table is None:
        print(f"interrupted after {samples.n_steps} steps, all kept in {folder.chain_file}; "
              "run the same command with --resume to continue", file=sys.stderr)
        return 130
    print(f"{samples.n_steps} steps of {samples.n_walkers} walkers: {samples.stop_reason}")
    for name, row in table.items():
        print(f"  {name:>22s}  mean {row['mean']:.6g}  sd {row['sd']:.2g}  "
              f"ess_bulk {row['ess_bulk'] or float('nan'):.0f}  "
              f"r_hat {row['r_hat'] or float('nan'):.3f}")
    print(f"wrote {folder.chain_file}, {folder.posterior_file}, {folder.summary_file}")
    return 0


def _cmd_diagnose(args):
    from .discrepancy import diagnose

    settings = _settings_from_args(args)
    lp = posterior_from_settings(settings)
    start = settings.fit_start(lp)
    folder = RunFolder(args.out)
    identity = run_identity("diagnose", lp, settings=settings, command=args.command_line)
    folder.prepare(identity, force=args.force)
    diagnosis = diagnose(lp, start=start, candidates=args.candidates, n_confirm=args.confirm,
                         seed=args.seed, progress=not args.quiet)
    written = folder.save_diagnosis(lp, diagnosis)
    folder.write_identity(identity)
    print("\n".join(diagnosis.verdict_lines()))
    print(f"wrote {written['diagnosis']}, {written['summary']} and {len(written) - 2} more files")
    return 0


def _cmd_demo(args):
    from .demo import run_demo

    options = dict(duration=20.0, n_steps=40, extended_steps=0) if args.quick else {}
    start = time.perf_counter()
    written = run_demo(args.out, seed=args.seed, progress=not args.quiet, force=args.force,
                       **options)
    print(f"demo finished in {time.perf_counter() - start:.0f} s; open {written['summary']}")
    return 0


def _cmd_report(args):
    for path in RunFolder(args.dir).write_report().values():
        print(f"wrote {path}")
    return 0


def _cmd_inspect(args):
    record = read_record(args.data)
    print(record.describe())
    return 0


def _cmd_sweep(args):
    from .chaos import bifurcation_sweep
    from .plots import plot_bifurcation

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
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {out}: cannot create it ({exc.strerror})") from None
    try:
        sweep = bifurcation_sweep(mu, q=args.q, freqs=freqs, phase=args.phase,
                                  t_transient=args.t_transient, n_periods=args.periods,
                                  progress=not args.quiet)
    except RuntimeError as exc:
        raise CLIError(str(exc)) from None
    write_json(out / "sweep.json", [p.to_dict() for p in sweep])
    with atomic_write(out / "bifurcation.png") as temporary:
        plot_bifurcation(sweep).savefig(temporary, dpi=120)
    for p in sweep:
        kind = f"period {p.period}" if p.periodic else "not periodic"
        print(f"  {p.freq:8.4f} Hz  lambda = {p.lyapunov:+.3f} 1/s  "
              f"{p.poincare_points:4d} Poincare point(s)  {kind}")
    print(f"wrote {out / 'sweep.json'}, {out / 'bifurcation.png'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="bayespend",
        description="Bayesian parameter estimation of driven multi-link physical pendulums.")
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
    p.add_argument("--seed", type=int, default=None, help="seed of the noise")
    p.add_argument("--out", required=True, metavar="FILE.csv")
    p.add_argument("--plot", metavar="FILE.png", help="also plot the angles")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("fit", help="least-squares optimum of F and its Laplace approximation",
                       description="Minimise F(mu), the sum of squared angle deviations, from a "
                                   "rough start; writes DIR/fit.json.")
    _add_record_args(p)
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
                   help="steps to run (default: until every parameter reaches --ess)")
    p.add_argument("--ess", type=_positive_float, default=1000.0,
                   help="effective sample size to stop at, checked with ArviZ's ess_bulk "
                        "(default 1000)")
    p.add_argument("--max-steps", type=_positive_int, default=20000,
                   help="cap without --steps")
    p.add_argument("--seed", type=int, help="seed of the walkers and the sampler")
    p.add_argument("--resume", action="store_true",
                   help="continue DIR/chain.h5 (refused if the flags or records differ)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=_cmd_sample)

    p = sub.add_parser("report", help="identifiability, diagnostic plots and a summary page",
                       description="Read a finished sample run from DIR and write "
                                   "DIR/identifiability.json, the plots and DIR/report.md.")
    p.add_argument("dir", metavar="DIR", help="the --out folder of bayespend sample")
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
    p.add_argument("--seed", type=int, help="seed of the Laplace draws for the ELPD")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.set_defaults(run=_cmd_diagnose)

    p = sub.add_parser("demo", help="the whole workflow on the shipped records",
                       description="Fit, sample, identifiability report, diagnosis and the "
                                   "extended model on the shipped stand-in for the reference "
                                   "experiment; writes DIR/summary.md and everything it links.")
    p.add_argument("--out", default="bayespend-demo", metavar="DIR",
                   help="output folder (default: bayespend-demo)")
    p.add_argument("--quick", action="store_true",
                   help="20 s of each record and a short chain (about a minute)")
    p.add_argument("--seed", type=int, default=0, help="seed of the start and the sampler")
    p.add_argument("--quiet", action="store_true", help="no progress messages")
    p.add_argument("--force", action="store_true",
                   help="write over a folder that holds another kind of run")
    p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("inspect", help="validate a record and describe it")
    p.add_argument("data", metavar="DATA.csv")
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
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(run=_cmd_sweep)
    return parser


@contextmanager
def _one_line_warnings():
    """Show each warning as one line ``warning: ...``, without the source line."""
    def show(message, category, filename, lineno, file=None, line=None):
        text = " ".join(str(message).split())
        print(f"warning: {text}", file=sys.stderr if file is None else file)

    saved = warnings.showwarning
    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = saved


def main(argv=None) -> int:
    """Entry point of the ``bayespend`` command."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(argv))
    args.command_line = ["bayespend", *argv]
    with _one_line_warnings():
        try:
            return args.run(args)
        except (CLIError, RecordError, OSError, ValueError) as exc:
            message = " ".join(str(exc).split())
            print(f"bayespend {args.command}: error: {message}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"bayespend {args.command}: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":
    sys.exit(main())
