"""Command-line interface: a thin shell over the library.

Every sub-command reads files, calls the public functions and writes files.
Bad input ends with one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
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


def _add_forcing_args(parser, *, records=False):
    choices = ["square", "sine", "none"] + (["column"] if records else [])
    parser.add_argument("--forcing", choices=choices, default="square",
                        help="drive torque in joint 1: q*sign(sin(2 pi freq t + phase)), "
                             "q*sin(...), none (free swing)"
                             + (", or the record's tau columns" if records else "")
                             + " (default: square)")
    parser.add_argument("--q", type=float, default=2.0, help="amplitude, N m (default: 2)")
    parser.add_argument("--freq", default="0.4",
                        help="frequency, Hz (default: 0.4)"
                             + ("; one per record, comma-separated, for records driven at "
                                "different frequencies" if records else ""))
    parser.add_argument("--phase", type=float, default=0.163,
                        help="initial phase, rad (default: 0.163)")


def _forcings_from_args(args, n_records=1):
    """One forcing per record from the forcing flags."""
    if args.forcing in ("none", "column"):
        return [NoForcing()] * n_records
    freqs = _parse_floats(args.freq, "--freq", None)
    if freqs.size == 1:
        freqs = np.repeat(freqs, n_records)
    if freqs.size != n_records:
        raise CLIError(f"--freq: {freqs.size} frequencies for {n_records} records; give one, "
                       "or one per record")
    kind = SquareWave if args.forcing == "square" else SineWave
    for name, value in (("--q", args.q), ("--phase", args.phase)):
        if not np.isfinite(value):
            raise CLIError(f"{name} must be finite, got {value}")
    if np.any(freqs <= 0):
        raise CLIError(f"--freq must be positive, got {args.freq}")
    return [kind(args.q, f, args.phase) for f in freqs]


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


def _make_parent(path):
    Path(path).parent.mkdir(parents=True, exist_ok=True)


def _cmd_simulate(args):
    from .synthetic import synthetic_record

    if args.links < 1 or args.links > 3:
        raise CLIError(f"--links must be 1, 2 or 3, got {args.links}")
    mu = _default_params(args)
    forcing = _forcings_from_args(args)[0]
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


def _check_forcing_matches(record, forcing, path):
    """Refuse a forcing that contradicts what the record's metadata say it was."""
    said = record.metadata.get("forcing")
    if said is None:
        return
    try:
        spec = {"type": "none"} if said.strip() == "none" else json.loads(said)
    except json.JSONDecodeError:
        return  # free text: nothing to check against
    if not isinstance(spec, dict) or "type" not in spec:
        return
    given = forcing.to_dict()
    if spec["type"] != given["type"]:
        raise CLIError(f"{path}: the record says its forcing was {said}, but the flags give "
                       f"--forcing {given['type']}")
    for key in ("q", "freq", "phase"):
        if key in spec and key in given and not np.isclose(spec[key], given[key], rtol=1e-9):
            raise CLIError(f"{path}: the record says its forcing had {key} = {spec[key]}, "
                           f"but the flags give --{key} {given[key]}")


def _posterior_from_args(args):
    """Records, forcings and options of ``fit``/``sample``/... as a LogPosterior."""
    from .forcing import TabulatedTorque
    from .likelihood import Experiment, LogPosterior

    records = [read_record(path) for path in args.data]
    n_links = records[0].n_links
    for path, record in zip(args.data, records):
        if record.n_links != n_links:
            raise CLIError(f"{path} has {record.n_links} links but {args.data[0]} has {n_links}")
    forcings = _forcings_from_args(args, len(records))
    experiments = []
    for k, (path, record, forcing) in enumerate(zip(args.data, records, forcings)):
        if args.forcing == "column":
            if record.torques is None:
                raise CLIError(f"{path}: --forcing column needs tau columns, the record has none")
            forcing = TabulatedTorque.from_record(record)
        else:
            _check_forcing_matches(record, forcing, path)
        name = Path(path).stem if len(records) > 1 else "record"
        if name in (e.name for e in experiments):
            name = f"{name}_{k + 1}"
        experiments.append(Experiment(record, forcing, initial_state=args.initial_state,
                                      name=name, window=args.window))
    start = _read_params(args.start, n_links) if args.start else None
    fixed = {}
    for item in (args.fix or "").split(","):
        if item.strip():
            name, sep, value = item.partition("=")
            try:
                fixed[name.strip()] = float(value)
            except ValueError:
                sep = ""
            if not sep:
                raise CLIError(f"--fix: expected NAME=VALUE, got {item!r}")
    noise_sd = None
    if args.noise == "known":
        if args.noise_deg is None:
            raise CLIError("--noise known needs --noise-deg")
        noise_sd = np.deg2rad(args.noise_deg)
    try:
        # The default priors are centred on the reference values for the
        # triple pendulum, not on whatever start the user gives.
        return LogPosterior(experiments, noise=args.noise, noise_sd=noise_sd, ar1=args.ar1,
                            start=None if n_links == 3 else start, fixed=fixed)
    except ValueError as exc:
        raise CLIError(str(exc)) from None


def _add_record_args(p):
    p.add_argument("data", nargs="+", metavar="DATA.csv", help="records of one rig")
    _add_forcing_args(p, records=True)
    p.add_argument("--start", metavar="FILE.json",
                   help="rough start, the JSON of simulate --params (default: the reference "
                        "values); for 1 or 2 links also the scale of the default priors")
    p.add_argument("--noise", choices=["shared", "per_channel", "known"], default="shared",
                   help="angle noise sd: one sampled sd, one per channel, or --noise-deg")
    p.add_argument("--noise-deg", type=float, help="known noise sd, degrees (with --noise known)")
    p.add_argument("--ar1", action="store_true", help="correlated (AR(1)) noise")
    p.add_argument("--fix", metavar="NAME=VALUE,...", help="parameters held fixed")
    p.add_argument("--initial-state", choices=["auto", "rest", "record", "estimate"],
                   default="auto", help="rest for driven records, read off the record for free "
                                        "swings (auto); or estimated")
    p.add_argument("--window", type=float, metavar="SECONDS",
                   help="multiple-shooting windows for long or chaotic records")
    p.add_argument("--out", required=True, metavar="DIR")


def _run_fit(lp, args):
    from .fit import fit

    start = None
    if args.start:
        start = {name: v for name, v in zip(lp.mu_names, _read_params(args.start, lp.n_links))
                 if name in lp.names}
    try:
        result = fit(lp, start)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result.save(out / "fit.json")
    sd = result.sd
    print(f"F = {result.F:.6g} rad^2 over {lp.n_observations} residuals, sigma = "
          f"{np.rad2deg(result.sigma.mean()):.4g} deg, {result.n_evaluations} simulations, "
          f"{'converged' if result.converged else 'NOT converged: ' + result.message}")
    for name in lp.names:
        print(f"  {name:>22s} = {result.values[name]:.6g} +- {sd[name]:.2g}")
    print(f"wrote {out / 'fit.json'}")
    return result


def _cmd_fit(args):
    _run_fit(_posterior_from_args(args), args)
    return 0


def _cmd_sample(args):
    from .posterior import save, summary
    from .workflow import inference_data, sample_from_fit

    lp = _posterior_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    chain_path = out / "chain.h5"
    resuming = args.resume and chain_path.exists() and _stored_iterations_of(chain_path) > 0
    if args.resume and not resuming:
        print(f"nothing to resume in {chain_path}; starting a new run")
    run_file = out / "run.json"
    if resuming:
        stored = json.loads(run_file.read_text()) if run_file.exists() else {}
        if stored.get("names") != lp.names:
            raise CLIError(f"{chain_path} holds a chain of {stored.get('names')}, these flags "
                           f"give {lp.names}: resume with the flags of the first run")
        from .fit import FitResult

        fit_result = FitResult.load(out / "fit.json")
    else:
        fit_result = _run_fit(lp, args)
        settings = {key: getattr(args, key) for key in _RECORD_SETTINGS}
        settings["data"] = [str(Path(path).resolve()) for path in args.data]
        if args.start:
            settings["start"] = str(Path(args.start).resolve())
        run_file.write_text(json.dumps({"names": lp.names, "settings": settings}, indent=2))
    samples = sample_from_fit(lp, fit_result, n_walkers=args.walkers, seed=args.seed,
                              n_steps=args.steps, max_steps=args.max_steps,
                              backend_path=str(chain_path), resume=resuming,
                              progress=not args.quiet)
    if samples.interrupted:
        print(f"interrupted after {samples.n_steps} steps, all kept in {chain_path}; "
              "run the same command with --resume to continue", file=sys.stderr)
        return 130
    print(f"{samples.n_steps} steps of {samples.chain.shape[1]} walkers: {samples.stop_reason}")
    idata = inference_data(lp, samples, attrs={"data": list(map(str, args.data)),
                                               "seed": -1 if args.seed is None else args.seed})
    save(idata, out / "posterior.nc")
    table = summary(idata, tau=samples.tau)
    (out / "summary.json").write_text(json.dumps(table, indent=2))
    for name, row in table.items():
        print(f"  {name:>22s}  mean {row['mean']:.6g}  sd {row['sd']:.2g}  "
              f"ess_bulk {row['ess_bulk'] or float('nan'):.0f}  r_hat {row['r_hat'] or float('nan'):.3f}")
    print(f"wrote {chain_path}, {out / 'posterior.nc'}, {out / 'summary.json'}")
    return 0


def _cmd_diagnose(args):
    from .discrepancy import diagnose
    from .report import write_diagnosis

    lp = _posterior_from_args(args)
    start = None
    if args.start:
        start = {name: v for name, v in zip(lp.mu_names, _read_params(args.start, lp.n_links))
                 if name in lp.names}
    try:
        diagnosis = diagnose(lp, start=start, candidates=args.candidates, n_confirm=args.confirm,
                             seed=args.seed, progress=not args.quiet)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    written = write_diagnosis(args.out, lp, diagnosis)
    print("\n".join(diagnosis.verdict_lines()))
    print(f"wrote {written['diagnosis']}, {written['summary']} and {len(written) - 2} more files")
    return 0


def _cmd_demo(args):
    from .demo import run_demo

    options = dict(duration=20.0, n_steps=40, extended_steps=0) if args.quick else {}
    start = time.perf_counter()
    written = run_demo(args.out, seed=args.seed, progress=not args.quiet, **options)
    print(f"demo finished in {time.perf_counter() - start:.0f} s; open {written['summary']}")
    return 0


# The flags of fit/sample that define the posterior, kept in DIR/run.json so
# that report (and resume) rebuild the same one.
_RECORD_SETTINGS = ("data", "forcing", "q", "freq", "phase", "start", "noise", "noise_deg",
                    "ar1", "fix", "initial_state", "window")


def _cmd_report(args):
    import emcee

    from .fit import FitResult
    from .report import write_report

    run = Path(args.dir)
    needed = [run / name for name in ("run.json", "fit.json", "chain.h5", "posterior.nc")]
    missing = [str(p) for p in needed if not p.exists()]
    if missing:
        raise CLIError(f"{args.dir} is not a finished sample run: missing {', '.join(missing)}")
    stored = json.loads((run / "run.json").read_text())
    lp = _posterior_from_args(argparse.Namespace(**stored["settings"]))
    if lp.names != stored["names"]:
        raise CLIError(f"the records in {run / 'run.json'} no longer give the sampled parameters")
    from .posterior import load

    idata = load(run / "posterior.nc")
    burn, thin = int(idata.posterior.attrs["burn"]), int(idata.posterior.attrs["thin"])
    backend = emcee.backends.HDFBackend(str(run / "chain.h5"), read_only=True)
    chain = backend.get_chain()
    summary_path = run / "summary.json"
    table = json.loads(summary_path.read_text()) if summary_path.exists() else None
    tau = [row["tau"] if row["tau"] is not None else np.nan for row in table.values()] if table else None
    written = write_report(run, lp, chain, burn=burn, thin=thin,
                           fit_result=FitResult.load(run / "fit.json"), summary_table=table, tau=tau)
    for path in written.values():
        print(f"wrote {path}")
    return 0


def _stored_iterations_of(path):
    import emcee

    try:
        return emcee.backends.HDFBackend(str(path), read_only=True).iteration
    except (OSError, KeyError, AttributeError):
        return 0


def _cmd_inspect(args):
    record = read_record(args.data)
    print(record.describe())
    return 0


def _cmd_sweep(args):
    from .chaos import bifurcation_sweep, plot_bifurcation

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
    try:
        sweep = bifurcation_sweep(mu, q=args.q, freqs=freqs, phase=args.phase,
                                  t_transient=args.t_transient, n_periods=args.periods,
                                  progress=not args.quiet)
    except RuntimeError as exc:
        raise CLIError(str(exc)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps([p.to_dict() for p in sweep], indent=2))
    plot_bifurcation(sweep).savefig(out / "bifurcation.png", dpi=120)
    for p in sweep:
        kind = f"period {p.period}" if p.periodic else "not periodic"
        print(f"  {p.freq:8.4f} Hz  lambda = {p.lyapunov:+.3f} 1/s  "
              f"{p.poincare_points:4d} Poincare point(s)  {kind}")
    print(f"wrote {out / 'sweep.json'}, {out / 'bifurcation.png'}")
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
    p.add_argument("--walkers", type=int, help="walkers (default: 4 per parameter)")
    p.add_argument("--steps", type=int,
                   help="steps to run (default: until 50 autocorrelation times, stable)")
    p.add_argument("--max-steps", type=int, default=20000, help="cap without --steps")
    p.add_argument("--seed", type=int, help="seed of the walkers and the sampler")
    p.add_argument("--resume", action="store_true", help="continue DIR/chain.h5")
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
    p.add_argument("--confirm", type=int, default=3, metavar="N",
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
    p.set_defaults(run=_cmd_demo)

    p = sub.add_parser("inspect", help="validate a record and describe it")
    p.add_argument("data", metavar="DATA.csv")
    p.set_defaults(run=_cmd_inspect)

    p = sub.add_parser("sweep", help="bifurcation sweep: periodic or chaotic vs drive frequency",
                       description="Poincare section and largest Lyapunov exponent at K drive "
                                   "frequencies from A to B (square drive in joint 1, from "
                                   "rest); writes DIR/sweep.json and DIR/bifurcation.png.")
    p.add_argument("--freq-min", type=float, required=True, metavar="A",
                   help="lowest frequency, Hz")
    p.add_argument("--freq-max", type=float, required=True, metavar="B",
                   help="highest frequency, Hz")
    p.add_argument("--n", type=int, required=True, metavar="K", help="number of frequencies")
    p.add_argument("--t-transient", type=float, default=200.0,
                   help="time the section and the exponent start, s (default: 200)")
    p.add_argument("--periods", type=int, default=100,
                   help="drive periods after the transient (default: 100)")
    p.add_argument("--q", type=float, default=2.0, help="drive amplitude, N m (default: 2)")
    p.add_argument("--phase", type=float, default=0.163,
                   help="initial phase, rad (default: 0.163)")
    p.add_argument("--params", metavar="FILE.json",
                   help="parameters as for simulate --params (default: the reference values)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--out", required=True, metavar="DIR")
    p.set_defaults(run=_cmd_sweep)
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
