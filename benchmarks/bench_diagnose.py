"""Time full diagnoses over every candidate extension: a 100-s record, and a torque column.

    python benchmarks/bench_diagnose.py [--case reference|column|both]

``reference``: the first 100 s of the shipped 0.6 Hz stand-in (a Coulomb
friction planted in joint 2).  Printed: the time of each stage and, as the
in-process baseline, the ratio of the whole diagnosis to the baseline fit it
starts with -- what checking the model costs on top of fitting it.

``column``: 10 s at 500 Hz of the reference rig driven by a measured motor
torque (a tau1 column: the square drive through a 10 ms motor lag, with 1 %
current noise; 5001 table nodes), with a Coulomb friction of 0.01 N m
planted in joint 2 (generated at a 0.5 ms step).  The diagnosis runs at the
default step, where the kernel sub-steps the friction's reversals
(docs/design.md §5.2); the baseline is the refit of the same extended model
at a quarter of the default step, which the friction refits took before.
Printed: the diagnosis's time (target: 2 minutes), the friction it names
and its relative difference from the small-step refit (target: 2 %).
"""

import argparse
import time
import warnings

import numpy as np

import bayespend as bp


def reference_case():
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


def column_record():
    """The torque-column record of ``column`` (see the module docstring)."""
    times = np.arange(5001) * 0.002
    rng = np.random.default_rng(5)
    square = 2.0 * np.sign(np.sin(2 * np.pi * 0.6 * times + 0.163))
    # The motor's 10 ms lag, exactly, between samples; then the current's noise.
    decay = np.exp(-0.002 / 0.01)
    torque = np.empty_like(square)
    torque[0] = 0.0
    for k in range(1, times.size):
        torque[k] = decay * torque[k - 1] + (1 - decay) * square[k]
    torque += 0.02 * rng.standard_normal(times.size)
    drive = bp.TabulatedTorque(times, torque)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.deg2rad(0.1), seed=6,
                                 extensions={"coulomb_friction": [0.0, 0.01, 0.0]},
                                 max_step=0.0005)
    return bp.Record(times=times, angles=record.angles,
                     torques=drive.joint_torques(times, 3))


def column_case():
    from bayespend.inference.fit import fit

    record = column_record()
    drive = bp.forcing_from_record(record)
    lp = bp.LogPosterior(bp.Experiment(record, drive))
    bp.simulate(bp.PAPER_PARAMS, drive, record.times[:10])  # compile
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clock = time.perf_counter()
        diagnosis = bp.diagnose(lp, seed=0)
        total = time.perf_counter() - clock
    named = diagnosis.named_causes
    print(f"torque column: {record.n_samples} samples (500 Hz, 10 s), "
          f"{drive.times.size} table nodes")
    for stage, seconds in diagnosis.timings.items():
        print(f"  {stage:>14s}: {seconds:6.1f} s")
    print(f"whole diagnosis {total:.1f} s (target 120 s)")
    print("named:", [(c["effect"], c["where"], c["parameters"]) for c in named])
    friction = [c["parameters"]["coulomb_friction[2]"] for c in named
                if "coulomb_friction[2]" in c["parameters"]]
    if not friction:
        print("coulomb_friction[2] was not named: no comparison")
        return
    # The baseline: the same extended model refitted at a quarter of the default step.
    small = diagnosis.final.model.derive(max_step=0.0025)
    clock = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        refit = fit(small, diagnosis.final.fit.values, continuation=False)
    seconds = time.perf_counter() - clock
    reference = refit.values["coulomb_friction[2]"]
    print(f"coulomb_friction[2]: {friction[0]:.6g} at the default step, {reference:.6g} "
          f"refitted at 0.0025 s ({seconds:.1f} s): {100 * (friction[0] / reference - 1):+.2f} % "
          "(target: within 2 %; planted 0.01)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", choices=("reference", "column", "both"), default="both")
    args = parser.parse_args()
    if args.case in ("reference", "both"):
        reference_case()
    if args.case in ("column", "both"):
        column_case()


if __name__ == "__main__":
    main()
