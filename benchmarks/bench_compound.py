"""The cost of a compound diagnosis: a 100-s record with three effects hidden in it.

    python benchmarks/bench_compound.py

A 100-s record of the reference experiment (0.6 Hz, 0.1 deg noise, generated
at 0.0025 s) hides a Coulomb friction in joint 2, an offset of sensor 3 and
a lag of the drive.  Prints the time of the baseline fit alone and of the
whole diagnosis (baseline fit, score tests, forward and backward path, gain)
in the same process, their ratio, and the path.  Target: the diagnosis in
at most 2 minutes on the reference machine.
"""

import time

import numpy as np

import bayespend as bp
from bayespend.analysis.discrepancy import diagnose
from bayespend.inference.fit import fit
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior

PLANTED = {"coulomb_friction": [0.0, 0.015, 0.0], "sensor_offset": [0.0, 0.0, 0.004],
           "forcing_lag": 0.02}


def main():
    mu = np.array(bp.PAPER_PARAMS)
    drive = bp.SquareWave(2.0, 0.6, 0.163)
    times = np.arange(10001) * 0.01
    record = bp.synthetic_record(mu, drive, times, noise_sd=np.deg2rad(0.1), seed=1,
                                 extensions=PLANTED, max_step=0.0025)
    lp = LogPosterior(Experiment(record, drive))
    fit(lp.restricted(5.0), mu)  # compile and warm up outside the clocks

    clock = time.perf_counter()
    fit(lp, mu)
    baseline = time.perf_counter() - clock

    clock = time.perf_counter()
    d = diagnose(lp, start=mu, seed=0)
    total = time.perf_counter() - clock

    print(f"baseline fit alone: {baseline:.1f} s")
    print(f"compound diagnosis: {total:.1f} s ({total / baseline:.1f} x the baseline fit; "
          f"target <= 120 s)")
    print("stages (s): " + ", ".join(f"{k} {v:.1f}" for k, v in d.timings.items()))
    for step in d.to_dict()["path"]:
        print(f"  step {step['step']}: {step['parameter'] or 'baseline'}"
              + ("" if step["value"] is None else f" = {step['value']:.4g}")
              + f", misfit {step['misfit']:.3g} x floor, explained "
              f"{step['explained_fraction']:.2f}")
    print("named:", [list(c["parameters"]) for c in d.named_causes],
          "unexplained:", d.unexplained)


if __name__ == "__main__":
    main()
