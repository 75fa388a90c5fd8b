"""The commands over a run folder's model: ``predict``, ``compare`` and ``design``.

As :mod:`bayespend.app.commands` (one ``cmd_NAME(args)`` per command, no
computation of its own); these read ``model.json`` of a fit, sample or
diagnose folder (:func:`bayespend.load_model`) rather than records and a posterior.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..data.record_reader import read_record
from .cli_flags import max_record_bytes, parse_floats
from .exit_codes import CLIError
from .rundir import RunFolder

__all__ = ["cmd_compare", "cmd_design", "cmd_predict"]


def cmd_predict(args):
    """``bayespend predict``: the model of a run folder on new records; rms, band and page."""
    from ..inference.prediction import predict
    from ..inference.saved_model import load_model
    from ..report.pages import write_prediction
    from .identity import prediction_identity

    model = load_model(args.run_dir)
    records, names = _read_checked_records(args.records, [(args.run_dir, model)], args)
    folder = RunFolder(args.out)
    identity = prediction_identity(args.run_dir, records, settings={
        "initial_state": args.initial_state, "window": args.window, "seed": args.seed},
        command=args.command_line)
    folder.prepare(identity, force=args.force)
    clock = time.perf_counter()
    predictions = [predict(model, record, initial_state=args.initial_state, window=args.window,
                           name=name, seed=args.seed) for record, name in zip(records, names)]
    timings = {"predict": time.perf_counter() - clock}
    written = write_prediction(folder.path, model, predictions, model_dir=args.run_dir,
                               identity=identity, timings=timings)
    folder.write_identity(identity)
    for p in predictions:
        coverage = p.coverage
        band = ("" if coverage is None else
                f"; in the {100 * p.band_level:g}% band: "
                + ", ".join(f"{100 * c:.0f}%" for c in coverage))
        print(f"  {p.name}: rms " + ", ".join(f"{np.rad2deg(r):.4g}" for r in p.rms)
              + f" deg ({p.n_samples} samples){band}")
    print(f"wrote {written['prediction']}, {written['page']} and {len(predictions)} figure(s)")
    return 0


def _design_starts(text, n_links):
    """``--start a1,...,aN[,w1,...,wN][;...]`` as start states (rates zero where left out)."""
    starts = []
    for item in text.split(";"):
        values = parse_floats(item.strip(), "--start", None)
        if values.size not in (n_links, 2 * n_links):
            raise CLIError(f"--start: each start is {n_links} angles, or {n_links} angles and "
                           f"{n_links} rates; got {item.strip()!r}")
        starts.append(np.concatenate([values, np.zeros(2 * n_links - values.size)]))
    return starts


def _print_design(result, seconds):
    best = result.recommended
    print(f"targets {', '.join(result.targets)} ({result.targets_reason}); "
          f"{len(result.scores)} candidates in {seconds:.0f} s")
    print("  now:         " + ", ".join(f"{t} sd {result.current_sd[t]:.3g}" for t in result.targets))
    print(f"  recommended: {best.candidate.label}, {best.candidate.duration:g} s at "
          f"{best.candidate.rate:g} Hz: "
          + ", ".join(f"{t} sd {best.expected_sd[t]:.3g}" for t in result.targets)
          + (" (chaotic: windows)" if best.chaotic else ""))
    if result.repeat is not None:
        print("  the run's own experiment again: "
              + ", ".join(f"{t} sd {result.repeat.expected_sd[t]:.3g}" for t in result.targets))


def _print_discrimination(result, seconds):
    best = result.recommended
    a, b = result.labels
    print(f"{a} against {b}: delta BIC on the run's records {result.current_delta_bic:.3g}; "
          f"{len(result.scores)} candidates in {seconds:.0f} s")
    print(f"  recommended: {best.candidate.label}, {best.candidate.duration:g} s at "
          f"{best.candidate.rate:g} Hz: expected delta BIC {best.delta_bic[0]:.3g} were {a} "
          f"true, {best.delta_bic[1]:.3g} were {b} true"
          + (" (chaotic)" if best.chaotic else ""))


def cmd_design(args):
    """``bayespend design``: candidate next experiments ranked by what they are expected to tell."""
    from ..analysis.candidate_runs import base_experiment, parse_space, planned_candidates
    from ..analysis.design import design
    from ..analysis.discrimination import discriminate, parse_hypothesis
    from ..inference.saved_model import load_model
    from ..report.pages import write_design, write_discrimination
    from .identity import prediction_identity

    model = load_model(args.run_dir)
    targets = None if args.target is None else [t.strip() for t in args.target.split(",")
                                                 if t.strip()]
    unknown = [t for t in targets or () if t not in model.structural_names]
    if unknown:
        raise CLIError(f"--target: unknown target(s) {', '.join(unknown)}; the model's "
                       f"parameters are {', '.join(model.structural_names)}")
    hypotheses = None
    if args.discriminate is not None:
        if targets is not None:
            raise CLIError("--discriminate ranks by delta BIC, --target by sd: give one")
        if args.scheduler is not None or args.workers is not None:
            raise CLIError("--discriminate runs in this process: drop --scheduler and --workers")
        hypotheses = [h.strip() for h in args.discriminate.split(",")]
        if len(hypotheses) != 2:
            raise CLIError(f"--discriminate: two hypotheses A,B (each 'none' or coefficients "
                           f"joined by '+'), got {args.discriminate!r}")
        hypotheses = [parse_hypothesis(h, model.n_links) for h in hypotheses]
        try:
            experiments = model.fitted_experiments(max_bytes=max_record_bytes(args))
        except ValueError as exc:
            raise CLIError(f"--discriminate refits the run's records: {exc}") from None
    space = None if args.space is None else parse_space(args.space)
    starts = None if args.start is None else _design_starts(args.start, model.n_links)
    noise_sd = None if args.noise_deg is None else np.deg2rad(args.noise_deg)
    # Built here, so that a space the forcing does not take is refused before anything is written.
    candidates = planned_candidates(model, base_experiment(model), space=space,
                                    forcing=args.forcing, starts=starts,
                                    duration=args.duration, rate=args.rate)
    settings = {"target": targets, "discriminate": args.discriminate, "forcing": args.forcing,
                "space": args.space,
                "start": None if starts is None else [s.tolist() for s in starts],
                "duration": args.duration, "rate": args.rate, "noise_deg": args.noise_deg,
                "seed": args.seed}
    folder = RunFolder(args.out)
    identity = prediction_identity(args.run_dir, [], settings=settings,
                                   command=args.command_line, kind="design")
    folder.prepare(identity, force=args.force)
    clock = time.perf_counter()
    options = dict(candidates=candidates, noise_sd=noise_sd, progress=True)
    if hypotheses is None:
        result = design(model, targets=targets, scheduler=args.scheduler,
                        n_workers=args.workers, seed=args.seed, **options)
    else:
        result = discriminate(model, experiments, *hypotheses, **options)
    timings = {"design": time.perf_counter() - clock}
    write = write_design if hypotheses is None else write_discrimination
    written = write(folder.path, result, model_dir=args.run_dir, identity=identity,
                    timings=timings)
    folder.write_identity(identity)
    (_print_design if hypotheses is None else _print_discrimination)(result, timings["design"])
    print(f"wrote {written['result']}, {written['figure']} and {written['page']}")
    return 0


def _read_checked_records(paths, models, args):
    """The records of ``paths`` (each file once), each checked against every model; their names."""
    from ..inference.prediction import record_forcing

    records, names = [], []
    for path in dict.fromkeys(str(Path(p).resolve()) for p in paths):
        record = read_record(path, max_bytes=max_record_bytes(args))
        name = Path(path).stem
        if name in names:
            name = f"{name}_{len(names) + 1}"
        what = Path(path).name
        for folder, model in models:
            if record.n_links != model.n_links:
                raise CLIError(f"{what} is a record of {record.n_links} links; the model of "
                               f"{folder} is of {model.n_links}")
            record_forcing(model, record, what=what)  # refused here, before anything is written
        records.append(record)
        names.append(name)
    return records, names


def cmd_compare(args):
    """``bayespend compare``: several run folders' models side by side on the same records."""
    from ..analysis.model_comparison import compare_models
    from ..inference.saved_model import load_model
    from ..report.pages import write_comparison
    from .identity import prediction_identity

    folders = list(dict.fromkeys(str(Path(p).resolve()) for p in args.run_dirs))
    if len(folders) < 2:
        raise CLIError("compare needs at least two run folders")
    models = [(folder, load_model(folder)) for folder in folders]
    paths = args.records
    if not paths:  # the records the models were fitted on, where they are files still
        paths = list(dict.fromkeys(r["path"] for _, m in models for r in m.fitted_on
                                   if r.get("path") and Path(r["path"]).is_file()))
        if not paths:
            raise CLIError("the models' records are gone: give --records")
    records, _ = _read_checked_records(paths, models, args)
    folder = RunFolder(args.out)
    identity = prediction_identity([f for f, _ in models], records, kind="compare", settings={
        "initial_state": args.initial_state, "window": args.window, "seed": args.seed},
        command=args.command_line)
    folder.prepare(identity, force=args.force)
    clock = time.perf_counter()
    labels = [Path(f).name for f, _ in models]
    labels = [label if labels.count(label) == 1 else f"{label} ({k + 1})"
              for k, label in enumerate(labels)]
    comparison = compare_models([m for _, m in models], records, labels=labels,
                                initial_state=args.initial_state, window=args.window,
                                seed=args.seed)
    timings = {"compare": time.perf_counter() - clock}
    written = write_comparison(folder.path, comparison, run_dirs=[f for f, _ in models],
                               identity=identity, timings=timings)
    folder.write_identity(identity)
    held = comparison.heldout_rms
    for rank, m in enumerate(comparison.ranking()):
        loo = comparison.loo[m]
        print(f"  {rank + 1}. {comparison.labels[m]}: held-out rms "
              + ("-" if not np.isfinite(held[m]) else f"{np.rad2deg(held[m]):.4g} deg")
              + f", BIC {comparison.bic[m]:.1f}"
              + ("" if loo is None else f", ELPD {loo['elpd_loo']:.1f} (se {loo['se']:.1f})"))
    print(f"wrote {written['comparison']}, {written['page']}")
    return 0
