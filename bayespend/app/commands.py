"""What each ``bayespend`` command does: one function per command, over the library.

``cmd_NAME(args)`` takes the parsed flags of ``bayespend NAME``
(:func:`bayespend.app.cli.build_parser`), checks them, calls the public
functions, writes the results, prints what it wrote and returns the exit
code (:mod:`bayespend.app.exit_codes`).  No computation of its own.  Its own
module: the parser and the entry point (:mod:`bayespend.app.cli`) stay a
thin argparse shell.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .. import __version__
from .._io import atomic_write, write_json
from ..data.record import write_record
from ..data.record_reader import read_record
from ..model.parameters import PAPER_PARAMS, check_realisable
from ..report.pages import write_fit_page, write_sample_page, write_sweep_page
from ..report.run_sections import display_unit
from ..sampling.chain_file import ChainWriteError
from ..simulation.simulate import COMPILING_NOTICE, check_budget, prepare_kernels
from .cli_flags import (
    DRIVE_DEFAULTS,
    default_params,
    drive_options,
    forcing_from_args,
    max_record_bytes,
    parse_floats,
    parse_free,
    parse_magnitudes,
    parse_values,
    read_params,
    settings_from_args,
    writable_parent,
)
from .exit_codes import CAPPED_EXIT, FIT_EXIT, STOPPED_EXIT, CLIError, error_words
from .identity import run_identity
from .posterior_settings import PosteriorSettings, posterior_from_settings
from .rundir import RunFolder, check_output_folder, check_settings

__all__ = ["cmd_simulate", "cmd_convert", "cmd_start", "cmd_fit", "cmd_sample", "cmd_diagnose",
           "cmd_data",
           "cmd_demo", "cmd_report", "cmd_inspect", "cmd_sweep", "cmd_calibrate_posterior",
           "cmd_calibrate_diagnosis"]


# --------------------------------------------------------------------------
# Records
# --------------------------------------------------------------------------


def cmd_simulate(args):
    """``bayespend simulate``: simulate a pendulum and write its record (and a plot)."""
    from ..simulation.synthetic import synthetic_record

    if args.links < 1 or args.links > 3:
        raise CLIError(f"--links must be 1, 2 or 3, got {args.links}")
    mu = default_params(args)
    realisable = check_realisable(mu)
    if not realisable.realisable:
        raise CLIError(f"--params {args.params}: no physical pendulum has these parameters: "
                       f"{realisable.message}")
    forcing = forcing_from_args(args)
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
    y0 = None if args.y0 is None else parse_floats(args.y0, "--y0", 2 * args.links)
    writable_parent(args.out, "--out")
    if args.plot:
        writable_parent(args.plot, "--plot")
    try:
        record = synthetic_record(mu, forcing, times, y0=y0, noise_sd=np.deg2rad(args.noise_deg),
                                  seed=args.seed, include_rates=args.noise_deg == 0)
    except RuntimeError as exc:  # the integration failed: say from which flags
        raise CLIError(f"{exc} (from --y0 {args.y0})" if args.y0 else str(exc)) from None
    write_record(args.out, record)
    print(f"wrote {args.out}: {record.n_links} link(s), {record.n_samples} samples, "
          f"{record.duration:g} s")
    if args.plot:
        from ..report.record_plots import plot_record

        with atomic_write(args.plot) as temporary:
            plot_record(record).savefig(temporary, dpi=120)
        print(f"wrote {args.plot}")
    return 0


def cmd_convert(args):
    """``bayespend convert``: a record from a marker track."""
    from ..data.markers import read_marker_track

    record = read_marker_track(args.markers, y_axis=args.y_axis, frame_rate=args.fps)
    write_record(args.out, record)
    turning = f"; link(s) {', '.join(map(str, record.turning_links))} turn over" \
        if record.turning_links else ""
    print(f"{record.n_samples} samples of {record.n_links} link(s) over {record.duration:g} s"
          f"{turning}; wrote {args.out}")
    return 0


def cmd_data(args):
    """``bayespend data path``: where the shipped records are, so that commands work from anywhere."""
    from ..data.datasets import data_path, shipped_files

    if not args.files:
        print("\n".join(shipped_files()))
        return 0
    try:
        paths = [data_path(name) for name in args.files]
    except FileNotFoundError as exc:
        raise CLIError(f"{exc}; `bayespend data path` lists them") from None
    print("\n".join(str(p) for p in paths))
    return 0


def cmd_inspect(args):
    """``bayespend inspect``: validate a record and describe it."""
    record = read_record(args.data, max_bytes=max_record_bytes(args))
    print(record.describe())
    return 0


# --------------------------------------------------------------------------
# Runs: the posterior of the flags, fitted and sampled
# --------------------------------------------------------------------------


def _note(line):
    """A choice the package made from the data, said on stderr."""
    print(line, file=sys.stderr, flush=True)


def _posterior(settings, args, *, note=None):
    """The posterior of ``settings``; a record with no motion to identify is refused at once."""
    from ..inference.smoothing import StillRecordError

    prepare_kernels(notice=lambda: _note(COMPILING_NOTICE))
    try:
        # With --start, posterior_from_settings refuses such a record itself
        # (bayespend.inference.fit.check_fittable); without, the start from the data does.
        return posterior_from_settings(settings, note=note,
                                       max_record_bytes=max_record_bytes(args))
    except StillRecordError as exc:
        name = Path(settings.data[exc.index or 0]).name  # index None: the only record
        raise CLIError(f"{name}: {exc}: there is nothing to identify") from None


def cmd_start(args):
    """``bayespend start``: a start for mu from the records alone, written for ``--start``."""
    from ..inference.start import StartWarning

    settings = PosteriorSettings(data=args.data, **drive_options(args), window=None)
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
    # The residual is the regression's; the mu written is the one the search chose.
    print(f"equation-error residual of the regression {residual['total']:.3g} (relative rms; "
          "per link " + ", ".join(f"{v:.3g}" for k, v in residual.items() if k != "total") + ")")
    if estimate.search_summary() is not None:
        print(estimate.search_summary())
    if estimate.scale_convention:
        print(f"scale: {estimate.scale_convention}")
    for name, value in zip(estimate.names, estimate.mu):
        print(f"  {name:>4s} = {value:.6g}")
    print(f"wrote {args.out}")
    return 0


def _print_fit(lp, result, path, *, summary=None, verdict=None):
    """Print the fit and its problems; its :class:`bayespend.inference.verdict.FitVerdict`.

    ``summary`` and ``verdict``, of :func:`~bayespend.inference.verdict.residual_summary`
    and :func:`~bayespend.inference.verdict.fit_verdict`, are computed here if not given.
    """
    from ..inference.verdict import fit_verdict, residual_summary

    sd = result.sd
    summary = residual_summary(lp, result) if summary is None else summary
    verdict = fit_verdict(lp, result, summary=summary) if verdict is None else verdict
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
        scale, unit = display_unit(name, lp.n_links, scale_reference=lp.scale_reference)
        print(f"  {name:>22s} = {scale * result.values[name]:.6g} +- {scale * sd[name]:.2g} "
              f"{unit}".rstrip())
    for line in problems:
        print(f"warning: {line}", file=sys.stderr)
    print(f"wrote {path}")
    return verdict


def _fit_into(folder, lp, start, identity, *, settings, progress=True, timings=None):
    """Fit, widen a default prior the fit ends on and refit, write fit.json then run.json.

    The fit and the lines that say what was widened are printed; its
    seconds go into ``timings``.

    Returns
    -------
    result : FitResult
    verdict : FitVerdict
    lp : LogPosterior
        ``lp``, or the posterior with the widened priors.
    identity : dict
        ``identity``, or that of the widened posterior (its settings list the
        widened priors, for a resume).
    """
    from ..inference.fit_store import stored_fit
    from ..inference.prior_bounds import widen_default_bounds
    from ..inference.verdict import fit_verdict, residual_summary

    clock = time.perf_counter()
    # From the active store where there is one (a diagnosis's resume): the same fit.
    result = stored_fit(lp, start, progress=progress)
    widening = widen_default_bounds(lp, result, kept=set(settings.priors) - set(settings.widened_priors),
                                    progress=progress)
    if widening.widened:
        for line in widening.lines():
            _note(f"fit: {line}")
        lp, result = widening.log_posterior, widening.result
        identity = run_identity(identity["kind"], lp, settings=settings.with_widened(widening.priors),
                                command=identity["command"])
    if timings is not None:
        timings["fit"] = time.perf_counter() - clock
    summary = residual_summary(lp, result)
    verdict = fit_verdict(lp, result, summary=summary)
    # fit.json says what the command says of it; a diagnosis's model.json is its baseline's
    # until the diagnosis ends.
    folder.save_fit(result, lp, verdict=verdict, source={"diagnose": "diagnose baseline"}.get(
        identity["kind"], identity["kind"]))
    folder.write_identity(identity)
    return (result, _print_fit(lp, result, folder.fit_file, summary=summary, verdict=verdict),
            lp, identity)


def _prepared_run(args, kind):
    """The posterior of the flags, its fit's start, the run folder checked for ``kind``, the settings."""
    settings = settings_from_args(args)
    lp = _posterior(settings, args, note=_note)
    folder = RunFolder(args.out)
    identity = run_identity(kind, lp, settings=settings, command=args.command_line)
    folder.prepare(identity, force=args.force)
    return lp, settings.fit_start(lp), folder, identity, settings


def cmd_fit(args):
    """``bayespend fit``: the optimum of F and its Laplace approximation, into the run folder."""
    lp, start, folder, identity, settings = _prepared_run(args, "fit")
    timings = {}
    result, verdict, lp, identity = _fit_into(folder, lp, start, identity, settings=settings,
                                              progress=not args.quiet, timings=timings)
    print(f"wrote {write_fit_page(folder.path, lp, result, identity=identity, timings=timings)}")
    return FIT_EXIT[verdict.verdict]


@contextmanager
def _walker_pool(scheduler):
    """emcee's ``pool`` on a Dask cluster (``--scheduler``): the client's executor maps walkers."""
    if scheduler is None:
        yield None
        return
    from ..analysis.dask_tasks import dask_client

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


def _with_the_stored_widening(args, settings):
    """``settings`` with the priors the stored run's fit widened (the posterior it sampled)."""
    stored = RunFolder(args.out).identity()
    if not stored or not isinstance(stored.get("settings"), dict):
        return settings
    try:
        return settings.stored_widening(PosteriorSettings.from_dict(stored["settings"]))
    except (TypeError, ValueError):  # not made from PosteriorSettings: check_resume_settings says
        return settings


def cmd_sample(args):
    """``bayespend sample``: fit, then sample the posterior with emcee, into the run folder."""
    from ..sampling.workflow import NOT_A_POSTERIOR, check_sample_options

    settings = settings_from_args(args)
    if args.resume:
        settings = _with_the_stored_widening(args, _with_the_stored_drive(args, settings))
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
        from ..inference.verdict import fit_verdict

        fit_result = folder.load_fit()
        verdict = fit_verdict(lp, fit_result)
    else:
        fit_result, verdict, lp, identity = _fit_into(folder, lp, start, identity,
                                                      settings=settings, progress=not args.quiet,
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
        raise CLIError(f"{error_words(exc)}{kept}: make room (or make the folder writable), "
                       "then run the same command with --resume to continue") from None
    if table is None:
        print(f"interrupted after {samples.n_steps} steps, all kept in {folder.chain_file}; "
              "run the same command with --resume to continue", file=sys.stderr)
        return 130
    if samples.restarts:
        from ..inference.verdict import fit_verdict

        fit_result = folder.load_fit()  # the refit the kept chain started from
        verdict = fit_verdict(lp, fit_result)
        print(f"refitted from the best draw: F = {fit_result.F:.6g}, written to {folder.fit_file}")
    print(f"{samples.n_steps} steps of {samples.n_walkers} walkers: {samples.stop_reason}")
    for name, row in table.items():
        scale, unit = display_unit(name, lp.n_links, scale_reference=lp.scale_reference)
        print(f"  {name:>22s}  mean {scale * row['mean']:.6g}  sd {scale * row['sd']:.2g} {unit}  "
              f"ess_bulk {row['ess_bulk'] or float('nan'):.0f}  "
              f"r_hat {row['r_hat'] or float('nan'):.3f}")
    timings["sample"] = time.perf_counter() - clock
    page = write_sample_page(folder.path, lp, fit_result, samples, table, identity=identity,
                             timings=timings)
    print(f"wrote {folder.chain_file}, {folder.posterior_file}, {folder.summary_file}, {page}")
    # With --steps the length is the user's: only a chain that stopped on its own
    # counts, and one that climbed above its fit, whatever its length.
    capped = ((args.steps is None and not samples.converged)
              or samples.stop_reason.startswith(NOT_A_POSTERIOR))
    return FIT_EXIT[verdict.verdict] or (CAPPED_EXIT if capped else 0)


def cmd_diagnose(args):
    """``bayespend diagnose``: fit, then what the model gets wrong, its cause and the gain."""
    from ..analysis.discrepancy import DiagnosisInterrupted, diagnose
    from ..analysis.diagnosis import PartialDiagnosis
    from ..inference.fit_store import TimeLimitReached

    if args.max_time is not None and not (np.isfinite(args.max_time) and args.max_time > 0):
        raise CLIError(f"--max-time must be a positive number of seconds, got {args.max_time}")
    began = time.monotonic()  # --max-time counts the start's search too
    settings = settings_from_args(args)
    folder = RunFolder(args.out)
    if args.resume:
        # The same flags as the run it goes on from (its widened priors aside:
        # the baseline fit, taken from fits/, widens them again).
        stored = folder.identity()
        if stored is None or folder.kind != "diagnose":
            raise CLIError(f"--resume: {folder.path} holds no diagnose run to go on from")
        settings = _with_the_stored_drive(args, settings)  # as sample's resume: the run's drive
        stored_settings = stored.get("settings") or {}
        check_settings(stored, settings.stored_widening(
            PosteriorSettings.from_dict(stored_settings)).to_dict(), context="--resume")
    lp = _posterior(settings, args, note=_note)
    identity = run_identity("diagnose", lp, settings=settings, command=args.command_line)
    folder.prepare(identity, force=args.force)
    store = folder.fit_store(resume=args.resume)
    if args.max_time is not None:
        store.deadline = began + args.max_time
    timings = {}
    try:
        # The baseline is fitted here, so that its continuation stages show progress.
        with store.active():
            baseline, verdict, lp, identity = _fit_into(
                folder, lp, settings.fit_start(lp), identity, settings=settings,
                progress=not args.quiet, timings=timings)
        # The library's search outside it by default only when no --candidates narrows the search.
        outside = args.outside_library or args.candidates is None
        diagnosis = diagnose(lp, baseline, candidates=args.candidates, n_confirm=args.confirm,
                             seed=args.seed, progress=not args.quiet, outside_library=outside,
                             store=store)
    except (DiagnosisInterrupted, TimeLimitReached) as exc:
        partial = (exc.partial if isinstance(exc, DiagnosisInterrupted) else PartialDiagnosis(
            reason="time limit", stage="baseline fit", baseline=None, ranked=[], path=[],
            interval_prob=0.95, timings={}))
        written = folder.save_partial_diagnosis(lp, partial, identity=identity,
                                                timings={**timings, **partial.timings})
        folder.write_identity(identity)
        print(f"diagnose: stopped ({partial.reason}) in the stage: {partial.stage}; "
              f"{store.made + store.hits} finished fits are kept in {folder.path / 'fits'}; "
              f"wrote {written['diagnosis']} (partial) and {written['page']}. Run the same "
              "command with --resume to go on.", file=sys.stderr)
        if partial.reason == "interrupted":
            raise KeyboardInterrupt from None
        return STOPPED_EXIT
    if args.resume:
        print(f"--resume: took {store.hits} finished fits from {folder.path / 'fits'}, "
              f"made {store.made}")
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


def cmd_report(args):
    """``bayespend report``: the identifiability report of a finished sample run."""
    folder = RunFolder(args.dir)
    stored = (folder.identity() or {}).get("settings") or {}
    # --free and --extensions only confirm the run's model: a report never changes it.
    for flag, key, given in (("--free", "free", args.free and list(parse_free(args.free))),
                             ("--extensions", "extensions",
                              args.extensions and parse_values(args.extensions, "--extensions"))):
        if given and given != stored.get(key, [] if key == "free" else {}):
            raise CLIError(f"report: {flag} differs: the run has "
                           f"{json.dumps(stored.get(key))}, now {json.dumps(given)}")
    for path in folder.write_report(max_record_bytes=max_record_bytes(args)).values():
        print(f"wrote {path}")
    return 0


def cmd_demo(args):
    """``bayespend demo``: the whole workflow on the shipped records."""
    from .demo import QUICK, run_demo

    options = QUICK if args.quick else {}
    start = time.perf_counter()
    written = run_demo(args.out, seed=args.seed, progress=not args.quiet, force=args.force,
                       command=args.command_line, **options)
    print(f"demo finished in {time.perf_counter() - start:.0f} s; open {written['page']} "
          f"(or {written['summary']})")
    return 0


# --------------------------------------------------------------------------
# Studies: the sweep and the calibrations
# --------------------------------------------------------------------------


def cmd_sweep(args):
    """``bayespend sweep``: the bifurcation sweep over the drive frequency."""
    from ..simulation.chaos import bifurcation_sweep
    from ..report.chaos_plots import plot_bifurcation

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
    mu = read_params(args.params, 3) if args.params else np.array(PAPER_PARAMS)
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
            from ..analysis.dask_tasks import map_tasks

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
    """One frequency of a sweep, as a task of :func:`bayespend.analysis.dask_tasks.map_tasks`."""
    from ..simulation.chaos import bifurcation_sweep

    return bifurcation_sweep(progress=False, **options)[0]


def _calibration_folder(path):
    """The ``--out`` folder of a calibration, checked and created."""
    out = Path(path)
    check_output_folder(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CLIError(f"--out {out}: cannot create it ({exc.strerror})") from None
    return out


def cmd_calibrate_posterior(args):
    """``bayespend calibrate posterior``: simulation-based calibration."""
    from ..analysis.sbc import calibrate_posterior, narrow_priors
    from ..report.calibration_plots import plot_rank_histograms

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


def cmd_calibrate_diagnosis(args):
    """``bayespend calibrate diagnosis``: the power of the diagnosis, and its false alarms."""
    from ..analysis.diagnosis_power import calibrate_diagnosis
    from ..report.calibration_plots import plot_power_curves

    split = (lambda text: [v.strip() for v in text.split(",") if v.strip()])
    out = _calibration_folder(args.out)
    power = calibrate_diagnosis(
        effects=split(args.effects) if args.effects else None,
        placements=split(args.placements) if args.placements else None,
        magnitudes=parse_magnitudes(args.magnitudes),
        durations=parse_floats(args.durations, "--durations", None),
        noise_degs=parse_floats(args.noise_deg, "--noise-deg", None),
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
