"""Time a full diagnosis of a 100 s record over every candidate extension.

    python benchmarks/bench_diagnose.py

The record is the first 100 s of the shipped 0.6 Hz stand-in (a Coulomb
friction planted in joint 2).  Printed: the time of each stage and, as the
in-process baseline, the ratio of the whole diagnosis to the baseline fit it
starts with -- what checking the model costs on top of fitting it.
"""

import time
import warnings

import numpy as np

import bayespend as bp


def main():
    record = bp.reference_record(0.6).select(end=100.0)
    lp = bp.LogPosterior(bp.Experiment(record, bp.SquareWave(2.0, 0.6, 0.163)))
    start = bp.PAPER_PARAMS * np.exp(np.random.default_rng(1).uniform(-0.1, 0.1, 12))
    bp.simulate(bp.PAPER_PARAMS, bp.SquareWave(2.0, 0.6, 0.163), record.times[:10])  # compile
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clock = time.perf_counter()
        diagnosis = bp.diagnose(lp, start=bp.params_to_dict(start), seed=0)
        total = time.perf_counter() - clock
    fit_time = diagnosis.timings["baseline_fit"]
    print(f"record: {record.n_samples} samples x 3 channels, "
          f"{len(diagnosis.ranked)} candidates, 3 refitted")
    for stage, seconds in diagnosis.timings.items():
        print(f"  {stage:>14s}: {seconds:6.1f} s")
    print(f"whole diagnosis {total:.1f} s = {total / fit_time:.1f} x the baseline fit "
          f"({fit_time:.1f} s)")
    named = diagnosis.named_cause
    print("named:", None if named is None else (named["effect"], named["where"], named["parameters"]))


if __name__ == "__main__":
    main()
