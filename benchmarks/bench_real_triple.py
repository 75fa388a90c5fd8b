"""The real triple pendulum, validated in time: fit with default settings, predict what it did not see.

The shipped free swing (``data/real/multiarm/triple_free_swing.csv``, 33.9 s
at 1 kHz) is split: the first 75 % is fitted as ``bayespend fit`` does with
default flags (start from the data, the scale fixed by ``B1 = 1``, windows
chosen from the data), and so is its first 5 s alone, for comparison.  Each
fit then predicts every 1-s stretch of the last 25 %, started from the
record's smoothed state at the stretch's start (as a window of the
multiple-shooting likelihood is).  Printed: the wall time of each fit, and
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
from bayespend.inference.experiment import record_states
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


def prediction_rms(mu, record, t_from):
    """rms (deg) per channel of 1-s predictions over ``record`` after ``t_from`` s."""
    times = record.times - record.times[0]
    starts = np.arange(t_from, times[-1] - STRETCH, STRETCH)
    indices = np.searchsorted(times, starts)
    states, _ = record_states(record, indices)
    squares, count = 0.0, 0
    for i, y0 in zip(indices, states):
        j = np.searchsorted(times, times[i] + STRETCH)
        run = bp.simulate(mu, None, record.times[i:j + 1], y0=y0)
        squares = squares + np.sum((run.angles - record.angles[i:j + 1]) ** 2, axis=0)
        count += j + 1 - i
    return np.rad2deg(np.sqrt(squares / count)), len(indices)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    record = bp.real_record(3)
    split = TRAIN_FRACTION * record.duration
    results = {}
    for label, part in (("first 75 %", record.select(end=split)),
                        ("first 5 s", record.select(end=5.0))):
        print(f"fitting the {label} ...", file=sys.stderr, flush=True)
        lp, result, choice, seconds = fit_default(part)
        mu = lp.mu(result.theta)
        rms, n_stretches = prediction_rms(mu, record, split)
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
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0 if better else 1


if __name__ == "__main__":
    sys.exit(main())
