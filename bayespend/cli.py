"""Command-line interface: a thin shell over the library.

Every sub-command reads files, calls the public functions and writes files.
Bad input ends with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .data import RecordError, read_record, write_record
from .forcing import NoForcing, SineWave, SquareWave
from .model import PAPER_PARAMS, param_names, params_from_dict

__all__ = ["main"]


class CLIError(Exception):
    """A user error reported as one line and exit code 2."""


def _read_params(path, n_links):
    """``mu`` from a JSON object name -> value, or such an object under key ``mu``."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise CLIError(f"cannot read parameter file {path}: {exc.strerror}") from None
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CLIError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if isinstance(values, dict) and isinstance(values.get("mu"), dict):
        values = values["mu"]
    if not isinstance(values, dict):
        raise CLIError(f"{path}: expected a JSON object of parameter name -> value "
                       "(or one under the key 'mu')")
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


def _add_forcing_args(parser, *, allow_column=False):
    choices = ["square", "sine", "none"] + (["column"] if allow_column else [])
    parser.add_argument("--forcing", choices=choices, default="square",
                        help="drive torque in joint 1: q*sign(sin(2 pi freq t + phase)), "
                             "q*sin(...), none (free swing)"
                             + (", or the record's tau columns" if allow_column else "")
                             + " (default: square)")
    parser.add_argument("--q", type=float, default=2.0, help="amplitude, N m (default: 2)")
    parser.add_argument("--freq", type=float, default=0.4, help="frequency, Hz (default: 0.4)")
    parser.add_argument("--phase", type=float, default=0.163,
                        help="initial phase, rad (default: 0.163)")


def _forcing_from_args(args):
    try:
        if args.forcing == "square":
            return SquareWave(args.q, args.freq, args.phase)
        if args.forcing == "sine":
            return SineWave(args.q, args.freq, args.phase)
    except ValueError as exc:
        raise CLIError(f"--{str(exc).split()[0]}: {exc}") from None
    return NoForcing()


def _parse_floats(text, name, count):
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise CLIError(f"{name}: expected {count} comma-separated numbers, got {text!r}") from None
    if len(values) != count or not np.all(np.isfinite(values)):
        raise CLIError(f"{name}: expected {count} finite comma-separated numbers, got {text!r}")
    return np.array(values)


def _make_parent(path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)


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
    record = synthetic_record(mu, forcing, times, y0=y0, noise_sd=np.deg2rad(args.noise_deg),
                              seed=args.seed, include_rates=args.noise_deg == 0)
    _make_parent(args.out)
    write_record(args.out, record)
    print(f"wrote {args.out}: {record.n_links} link(s), {record.n_samples} samples, "
          f"{record.duration:g} s")
    if args.plot:
        from .plots import plot_record

        fig = plot_record(record)
        _make_parent(args.plot)
        fig.savefig(args.plot, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def _cmd_inspect(args):
    record = read_record(args.data)
    print(record.describe())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    p.add_argument("--t-end", type=float, default=100.0, help="duration, s (default: 100)")
    p.add_argument("--dt", type=float, default=0.01, help="sample interval, s (default: 0.01)")
    p.add_argument("--y0", metavar="a1,...,aN,w1,...,wN",
                   help="initial angles (rad) then rates (rad/s); rest by default")
    p.add_argument("--noise-deg", type=float, default=0.0,
                   help="sd of white angle noise, degrees (default: 0)")
    p.add_argument("--seed", type=int, default=None, help="seed of the noise")
    p.add_argument("--out", required=True, metavar="FILE.csv")
    p.add_argument("--plot", metavar="FILE.png", help="also plot the angles")
    p.set_defaults(run=_cmd_simulate)

    p = sub.add_parser("inspect", help="validate a record and describe it")
    p.add_argument("data", metavar="DATA.csv")
    p.set_defaults(run=_cmd_inspect)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``bayespend`` command."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.run(args)
    except (CLIError, RecordError, OSError, ValueError) as exc:
        print(f"bayespend {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bayespend {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
