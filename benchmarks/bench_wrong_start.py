"""A start 10x or 100x off in one parameter, given with ``--start``: does the fit still reach the truth's optimum? (issue 22)

The README's rig (the reference triple at 0.6 Hz, 0.2 deg noise, 100 Hz),
on a 20-s record so that the 48 rows take minutes.  Each row multiplies one
entry of the true mu by 0.01, 0.1, 10 or 100 and runs what ``bayespend fit
REC.csv --start START.json`` runs: the default priors a factor of 10 about
that start, checked by simulating it on 1-s windows of the record and
searched from where it does not follow them or is no pendulum
(:func:`bayespend.inference.start_search.check_given_start`; a coupling 10
times too large, or an inertia 10 times too small, makes a mass matrix that
no pendulum has), the fit (continuation in time, then Nelder-Mead), and the
widening of every default bound the fit ends on
(:func:`bayespend.inference.prior_bounds.widen_default_bounds`).  The
command's own functions run it (``posterior_from_settings``).

Printed per row (markdown, on stdout): the entry and factor, whether the
start was searched from, F over the truth-start fit's F minus 1 before and
after the widening, the bounds widened and the seconds.  A row is ``ok`` when the fit ends within 1e-3
(relative) of the truth-start fit's F.  The last line gives the rate, and
the exit status is 1 if a row misses.

    python benchmarks/bench_wrong_start.py [--seed S] [--only K,...]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.app.posterior_settings import PosteriorSettings, posterior_from_settings
from bayespend.inference.fit import FAILED, fit
from bayespend.inference.prior_bounds import widen_default_bounds

FACTORS = (0.01, 0.1, 10.0, 100.0)
#: A fit that ends within this relative F of the truth-start fit is at its optimum.
F_RTOL = 1e-3


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", help="row indices, comma-separated")
    args = parser.parse_args()
    drive = bp.SquareWave(2.0, 0.6, 0.163)
    times = np.arange(0.0, 20.0, 0.01)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.deg2rad(0.2),
                                 seed=args.seed)
    folder = Path(tempfile.mkdtemp(prefix="bench_wrong_start_"))
    path = folder / "record.csv"
    bp.write_record(path, record)
    reference = fit(bp.LogPosterior(bp.Experiment(record, drive)), bp.PAPER_PARAMS)
    rows = [(k, factor) for k in range(12) for factor in FACTORS]
    chosen = range(len(rows)) if args.only is None else [int(i) for i in args.only.split(",")]
    print("| row | entry | factor | searched | F/F_truth - 1, fitted | after widening | widened "
          "| s | ok |")
    print("|---|---|---|---|---|---|---|---|---|")
    n_ok = 0
    clock = time.perf_counter()
    for index in chosen:
        k, factor = rows[index]
        began = time.perf_counter()
        start = bp.PAPER_PARAMS.copy()
        start[k] *= factor
        settings = PosteriorSettings(data=(str(path),), start=bp.params_to_dict(start))
        lp = posterior_from_settings(settings)
        searched = lp.start_estimate is not None and lp.start_estimate.search is not None
        result = fit(lp, settings.fit_start(lp))
        widening = widen_default_bounds(lp, result)
        before = result.F / reference.F - 1
        after = widening.result.F / reference.F - 1
        ok = abs(after) <= F_RTOL and not widening.result.message.startswith(FAILED)
        n_ok += ok
        widened = ", ".join(f"{w['name']} {w['side']}" for w in widening.widened) or "-"
        print(f"| {index} | {bp.PARAM_NAMES[k]} | {factor:g} | {'yes' if searched else 'no'} | "
              f"{before:.2e} | {after:.2e} | {widened} | {time.perf_counter() - began:.0f} | "
              f"{'yes' if ok else 'NO'} |", flush=True)
    print(f"\n{n_ok}/{len(chosen)} rows reach the truth-start optimum "
          f"({time.perf_counter() - clock:.0f} s)")
    return 0 if n_ok == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
