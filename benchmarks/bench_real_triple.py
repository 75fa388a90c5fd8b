"""The real triple pendulum, validated in time: fit with default settings, predict what it did not see.

The shipped free swing (``data/real/multiarm/triple_free_swing.csv``, 33.9 s
at 1 kHz) is split: the first 75 % is fitted as ``bayespend fit`` does with
default flags (start from the data, the scale fixed by ``B1 = 1``, windows
chosen from the data), and so is its first 5 s alone, for comparison.  Each
fit's model (:class:`bayespend.SavedModel`, as ``model.json`` holds it) then
predicts every 1-s stretch of the last 25 % with :func:`bayespend.predict`
(``window=1``), each started from the record's smoothed state at the
stretch's start (as a window of the multiple-shooting likelihood is).  Printed: the wall time of each fit, and
the rms prediction error per channel (deg) over the stretches; the whole
record's fit must predict better than the 5-s fit.

    python benchmarks/bench_real_triple.py [--json FILE]
"""

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.inference.fit import fit
from bayespend.inference.windows import choose_window

TRAIN_FRACTION = 0.75
STRETCH = 1.0


def fit_default(record):
    """The CLI's defaults: start from the data (the equation-error start, unchecked), windows chosen from the data."""
    t0 = time.perf_counter()
    experiment = bp.Experiment(record, bp.NoForcing())
    lp = bp.LogPosterior(experiment, start=bp.equation_error_start(experiment))
    choice = choose_window(lp)
    if choice.window is not None:
        lp = lp.derive(experiments=[dataclasses.replace(e, window=choice.window)
                                    for e in lp.experiments])
    result = fit(lp)
    return lp, result, choice, time.perf_counter() - t0


def prediction_rms(lp, result, record, t_from):
    """rms (deg) per channel of 1-s predictions of ``record`` after ``t_from`` s; the stretches."""
    model = bp.SavedModel.from_posterior(lp, result)
    held_out = record.select(start=t_from)
    prediction = bp.predict(model, held_out, window=STRETCH, initial_state="record")
    n_stretches = int(np.ceil((held_out.duration - 1e-9) / STRETCH))
    return np.rad2deg(prediction.rms), n_stretches


def cli(*argv):
    """``bayespend ARGV...`` in this process; its exit code and seconds."""
    from bayespend.app.cli import main as bayespend_main

    clock = time.perf_counter()
    code = bayespend_main([str(a) for a in argv])
    return code, time.perf_counter() - clock


def models_part(record, split, folder, max_time):
    """Diagnose and fit the first 75 % with the CLI's defaults; predict and compare on the rest."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    train, held = folder / "first75.csv", folder / "last25.csv"
    bp.write_record(train, record.select(end=split))
    bp.write_record(held, record.select(start=split))
    out = {}
    for name, argv in (
            ("diagnose", ["diagnose", train, "--out", folder / "diag", "--max-time", max_time,
                          "--force"]),
            ("fit", ["fit", train, "--out", folder / "plain", "--force"]),
            ("predict extended", ["predict", folder / "diag", held, "--window", STRETCH,
                                  "--out", folder / "pred_diag", "--force"]),
            ("predict plain", ["predict", folder / "plain", held, "--window", STRETCH,
                               "--out", folder / "pred_plain", "--force"]),
            ("compare", ["compare", folder / "plain", folder / "diag", "--records", held,
                         "--initial-state", "record", "--window", STRETCH, "--out",
                         folder / "cmp", "--force"])):
        print(f"bayespend {name} ...", file=sys.stderr, flush=True)
        code, seconds = cli(*argv)
        out[name] = {"exit_code": code, "seconds": seconds}
        print(f"  exit {code}, {seconds:.0f} s", file=sys.stderr, flush=True)
    for label, sub in (("extended", "pred_diag"), ("plain", "pred_plain")):
        rec = json.loads((folder / sub / "prediction.json").read_text())
        out[label] = {"rms_deg": rec["records"][0]["rms_deg"],
                      "free_extensions": rec["model"]["free_extensions"],
                      "source": rec["model"]["source"]}
        print(f"{label} model ({rec['model']['source']}; free: "
              f"{', '.join(rec['model']['free_extensions']) or 'none'}): 1-s prediction rms of "
              "the last 25 %: " + ", ".join(f"{v:.3g}" for v in out[label]["rms_deg"]) + " deg")
    comparison = json.loads((folder / "cmp" / "comparison.json").read_text())
    out["ranking"] = comparison["ranking"]
    out["bic"] = {m["label"]: m["bic"] for m in comparison["models"]}
    print(f"compare ranks: {', '.join(comparison['ranking'])}; BIC "
          + ", ".join(f"{k} {v:.1f}" for k, v in out["bic"].items()))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="FILE")
    parser.add_argument("--models", metavar="DIR",
                        help="also diagnose, fit, predict and compare with the command line, in DIR")
    parser.add_argument("--max-time", type=float, default=3600.0,
                        help="of the diagnosis (s), with --models")
    parser.add_argument("--skip-fits", action="store_true",
                        help="with --models: only the command-line part")
    args = parser.parse_args(argv)
    record = bp.real_record(3)
    split = TRAIN_FRACTION * record.duration
    if args.skip_fits:
        results = {"models": models_part(record, split, args.models, args.max_time)}
        if args.json:
            Path(args.json).write_text(json.dumps(results, indent=2))
        return 0
    results = {}
    for label, part in (("first 75 %", record.select(end=split)),
                        ("first 5 s", record.select(end=5.0))):
        print(f"fitting the {label} ...", file=sys.stderr, flush=True)
        lp, result, choice, seconds = fit_default(part)
        mu = lp.mu(result.theta)
        rms, n_stretches = prediction_rms(lp, result, record, split)
        results[label] = {"fit_seconds": seconds, "window": choice.window,
                          "window_reason": choice.reason, "converged": bool(result.converged),
                          "prediction_rms_deg": rms.tolist(), "n_stretches": n_stretches,
                          "mu": dict(zip(lp.mu_names, map(float, mu)))}
        print(f"{label}: fit {seconds:.1f} s (windows {choice.window}), 1-s prediction rms over "
              f"{n_stretches} stretches of the last 25 %: "
              + ", ".join(f"{v:.3g}" for v in rms) + " deg")
    better = np.all(np.array(results["first 75 %"]["prediction_rms_deg"])
                    < np.array(results["first 5 s"]["prediction_rms_deg"]))
    print(f"{'PASS' if better else 'FAIL'}  the longer fit predicts every channel better")
    if args.models:
        results["models"] = models_part(record, split, args.models, args.max_time)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0 if better else 1


if __name__ == "__main__":
    sys.exit(main())
