"""Experiment design: its speed, and whether what it expects is what a joint fit then gives.

    python benchmarks/bench_design.py --out design-study             # everything
    python benchmarks/bench_design.py --out design-study --cases 5   # a smaller family
    python benchmarks/bench_design.py --out design-study --speed     # the speed part alone

Speed: the reference rig's 100-s record at 0.4 Hz (square, q = 2, 0.1 deg,
100 Hz), fitted; ``bp.design`` with target c3 over the default grid (100
candidates of 100 s, frequency and amplitude 0.5x to 2x), in this process
and on a local Dask cluster of every core.  The baseline is what a
competent user would do without the design: simulate each candidate and fit
it jointly with the record (a Monte Carlo design), timed on three
candidates and scaled to the grid.  Then the recommended run and a second
0.4 Hz record are each simulated and fitted jointly with the first: the c3
sd each leaves.

Validation: ``bayespend.analysis.design_validation.validate_family`` on
``--cases`` generated base runs (2 and 3 links; square, sine, free swing;
30-100 s; 50-200 Hz; 0.05-0.2 deg), on Dask, each finished run kept in
DIR/tasks (rerun to continue).  Printed per run: expected and realised sd of
each target under the recommended run, a repeat and random runs; then the
rates the design is held to (docs/design.md §4.5).  Written: DIR/design_study.json.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.analysis.design import design, realised_sd
from bayespend.analysis.design_validation import summarise, validate_family


def reference_run(folder):
    """The reference 100-s record at 0.4 Hz, fitted from the reference values."""
    forcing = bp.SquareWave(2.0, 0.4, 0.163)
    times = np.arange(10_001) * 0.01
    record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, times, noise_sd=np.deg2rad(0.1),
                                 seed=1)
    path = Path(folder) / "reference_100s_0.4Hz.csv"
    bp.write_record(path, record)
    experiment = bp.Experiment(bp.read_record(path), forcing, name="reference")
    lp = bp.LogPosterior([experiment], start=bp.PAPER_PARAMS)
    result = bp.fit(lp, start=bp.PAPER_PARAMS)
    return bp.SavedModel.from_posterior(lp, result), experiment


def speed(folder, *, workers):
    model, experiment = reference_run(folder)
    truth = dict(zip(bp.PARAM_NAMES, map(float, bp.PAPER_PARAMS)))
    design(model, targets=["c3"], space="freq=0.4,q=2")  # compile, outside the clocks
    clock = time.perf_counter()
    here = design(model, targets=["c3"], seed=0)
    t_here = time.perf_counter() - clock
    clock = time.perf_counter()
    there = design(model, targets=["c3"], seed=0, n_workers=workers, progress=False)
    t_there = time.perf_counter() - clock
    same = [s.candidate.label for s in here.scores] == [s.candidate.label for s in there.scores]
    clock = time.perf_counter()
    for k, score in enumerate(here.scores[::40][:3]):
        realised_sd(model, score, [experiment], values=truth, seed=[9, k])
    t_monte_carlo = (time.perf_counter() - clock) / 3 * len(here.scores)
    best = here.recommended
    rec = realised_sd(model, best, [experiment], values=truth, seed=[1, 1])["c3"]
    again = realised_sd(model, here.repeat, [experiment], values=truth, seed=[1, 2])["c3"]
    print(f"design of {len(here.scores)} candidates of 100 s (target c3):")
    print(f"  in this process        {t_here:6.1f} s")
    print(f"  on {workers} Dask workers      {t_there:6.1f} s  (same ranking: {same})")
    print(f"  Monte Carlo baseline   {t_monte_carlo:6.1f} s  (a joint fit per candidate, "
          f"3 timed): {t_monte_carlo / t_here:.1f}x the design's time")
    print(f"c3 sd now {here.current_sd['c3']:.3g}; recommended {best.candidate.label}: "
          f"expected {best.expected_sd['c3']:.3g}, realised {rec:.3g}; "
          f"a second 0.4 Hz record: expected {here.repeat.expected_sd['c3']:.3g}, "
          f"realised {again:.3g}; ratio {again / rec:.2f}")
    return {"n_candidates": len(here.scores), "seconds_in_process": t_here,
            "seconds_dask": t_there, "workers": workers, "same_ranking": same,
            "seconds_monte_carlo": t_monte_carlo, "c3_now": here.current_sd["c3"],
            "recommended": best.candidate.label, "c3_expected": best.expected_sd["c3"],
            "c3_realised": rec, "c3_repeat_expected": here.repeat.expected_sd["c3"],
            "c3_repeat_realised": again}


def validation(folder, *, cases, seed, workers, scheduler):
    results = validate_family(cases, seed=seed, folder=folder, scheduler=scheduler,
                              n_workers=workers)
    for r in results:
        print(f"{r['label']}: {r['n_candidates']} candidates ({r['n_chaotic']} chaotic), "
              f"design {r['design_seconds']:.0f} s; recommended {r['recommended']['label']}")
        for t in r["targets"]:
            best, repeat = r["recommended"], r["repeat"]
            random = np.median([x["realised"][t] for x in r["random"]])
            print(f"  {t:>4}: now {r['current'][t]:.3g}; recommended expected "
                  f"{best['expected'][t]:.3g} realised {best['realised'][t]:.3g} "
                  f"({best['realised'][t] / best['expected'][t]:.2f}); repeat realised "
                  f"{repeat['realised'][t]:.3g}; median random realised {random:.3g}")
    summary = summarise(results)
    print(f"{summary['n']} base runs: realised sd within 1.5x of the expected "
          f"{100 * summary['within_factor']:.0f} % of (run, target) pairs; the recommended run "
          f"beats a repeat in {100 * summary['beats_repeat']:.0f} %, the median random run in "
          f"{100 * summary['beats_random_median']:.0f} %")
    return {"summary": summary, "runs": results}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, type=Path)
    parser.add_argument("--cases", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scheduler")
    parser.add_argument("--speed", action="store_true", help="the speed part alone")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    study = {"speed": speed(args.out, workers=args.workers)}
    if not args.speed:
        study["validation"] = validation(args.out, cases=args.cases, seed=args.seed,
                                         workers=args.workers, scheduler=args.scheduler)
    (args.out / "design_study.json").write_text(json.dumps(study, indent=1, default=float))


if __name__ == "__main__":
    main()
