"""The calibration study: SBC of the posterior and the power of the diagnosis, at scale.

    python benchmarks/bench_calibrate.py --out calibration-study            # everything
    python benchmarks/bench_calibrate.py --out calibration-study --first    # the first pass
    python benchmarks/bench_calibrate.py --out calibration-study --full     # every placement
    python benchmarks/bench_calibrate.py --out DIR --scheduler tcp://host:8786

Runs on Dask distributed (a LocalCluster on every core unless --scheduler);
every finished task is kept under DIR/sbc/tasks and DIR/power/tasks, so the
command can be stopped at any time and rerun to continue, and a larger grid
reuses what a smaller one ran (task seeds come from the task keys);
``--stored-only`` prints the numbers of the tasks finished so far.

SBC: 100 datasets (``--sbc-datasets``) from the narrow prior (log-normal, 5 % on every entry of
mu, 20 % on the noise sd around 0.1 deg), 10 s records at 100 Hz under the
reference square drive at 0.6 Hz, each fitted and sampled to an ESS of 200,
truths ranked among 99 draws one autocorrelation time apart.

Power (the default study): one placement per effect (joint, link or
channel 2; the drive), 4 magnitudes (``bayespend.analysis.diagnosis_power.DEFAULT_MAGNITUDES``,
set for 20 s at 0.1 deg and scaled to each length and noise), 4 records per
magnitude, 40 clean records, for 20 s and 100 s at 0.1 and 0.2 deg: 800
diagnoses, ~5 s each for 20 s and ~15 s for 100 s on one core.  ``--first``
runs 20 s at 0.1 deg alone; ``--full`` every placement, 20 records per
magnitude and 100 clean (about 8,000 diagnoses: a cluster's work).

Printed: the SBC numbers (band, coverage, chi-squared) and the power
numbers (false alarms, minimal detectable effects); written: DIR/sbc/sbc.json,
DIR/sbc/sbc_ranks.png, DIR/power/power.json, one power-curve figure per
record length and noise, and DIR/power/power_curves.png with all of them.
"""

import argparse
import json
import time
from pathlib import Path

from bayespend.analysis.diagnosis_power import calibrate_diagnosis
from bayespend.analysis.sbc import calibrate_posterior
from bayespend.model.extensions import EXTENSION_NAMES, get_effect
from bayespend.report.calibration_plots import plot_power_curves, plot_rank_histograms


def first_pass_placements():
    """One placement per effect: the second joint, link or channel, or the drive."""
    return [name if not get_effect(name).per_placement else f"{name}[2]"
            for name in EXTENSION_NAMES]


def run_sbc(out, *, n_datasets, scheduler, n_workers, stored_only):
    clock = time.perf_counter()
    sbc = calibrate_posterior(n_datasets=n_datasets, duration=10.0, target_ess=200.0, max_steps=3000,
                              n_draws=99, seed=0, out=out, scheduler=scheduler,
                              n_workers=n_workers, stored_only=stored_only)
    sbc.save(out / "sbc.json")
    plot_rank_histograms(sbc).savefig(out / "sbc_ranks.png", dpi=120)
    s = sbc.summary()
    print(f"SBC: {s['n_datasets']} datasets ({s['n_failed']} failed), {s['n_bins']} bins, "
          f"{time.perf_counter() - clock:.0f} s")
    print(f"  all 13 rank histograms within the 99 % band: {s['all_within_band']}")
    print("  coverage of the 50 % intervals {:.2f}-{:.2f}, 90 % intervals {:.2f}-{:.2f} "
          "(mean {:.3f})".format(*s["coverage_50_range"], *s["coverage_90_range"],
                                 s["coverage_90_pooled"]))
    for name, row in s["parameters"].items():
        print(f"  {name:>6s}: chi2 {row['chi2']:5.1f} (p {row['p_value']:.2f}), "
              f"coverage 50 % {row['coverage_50']:.2f}, 90 % {row['coverage_90']:.2f}"
              + ("" if row["within_band"] else "  OUTSIDE THE BAND"))


def run_power(out, *, size, scheduler, n_workers, stored_only):
    clock = time.perf_counter()
    if size == "first":
        options = dict(placements=first_pass_placements(), durations=[20.0], noise_degs=[0.1],
                       n_datasets=4, n_clean=40)
    elif size == "study":
        options = dict(placements=first_pass_placements(), durations=[20.0, 100.0],
                       noise_degs=[0.1, 0.2], n_datasets=4, n_clean=40)
    else:
        options = dict(durations=[20.0, 100.0], noise_degs=[0.1, 0.2], n_datasets=20,
                       n_clean=100)
    power = calibrate_diagnosis(seed=0, out=out, scheduler=scheduler, n_workers=n_workers,
                                stored_only=stored_only, **options)
    power.save(out / "power.json")
    for duration in power.settings["durations"]:
        for noise in power.settings["noise_degs"]:
            if not any(c["duration"] == duration and c["noise_deg"] == noise
                       for c in power.cells):
                continue
            plot_power_curves(power, duration=duration, noise_deg=noise).savefig(
                out / f"power_{duration:g}s_{noise:g}deg.png", dpi=120)
    if len({(c["duration"], c["noise_deg"]) for c in power.cells}) > 1:
        # The README's figure (docs/power_curves.png): every length and noise.
        figure = plot_power_curves(power, across_conditions=True)
        figure.savefig(out / "power_curves.png", dpi=110)
    print(f"power: {len(power.cells)} cells, {time.perf_counter() - clock:.0f} s")
    for c in power.clean:
        print(f"  clean, {c['duration']:g} s at {c['noise_deg']:g} deg: false alarms "
              f"{c['false_alarms']}/{c['n']} (95 % {c['false_alarm_interval'][0]:.3f}-"
              f"{c['false_alarm_interval'][1]:.3f}), causes named {c['wrong_names']}/{c['n']}")
    print("\n".join(power.mde_table()))
    print(json.dumps({"task_seconds_mean": power.settings["task_seconds_mean"]}))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="calibration-study")
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--first", action="store_true", help="the power study's first pass alone")
    size.add_argument("--full", action="store_true",
                      help="every placement, 20 records per magnitude, 100 clean")
    parser.add_argument("--only", choices=["sbc", "power"])
    parser.add_argument("--sbc-datasets", type=int, default=100,
                        help="SBC datasets (default 100); more reuse the first ones")
    parser.add_argument("--scheduler")
    parser.add_argument("--workers", type=int)
    parser.add_argument("--stored-only", action="store_true",
                        help="run nothing: the numbers of the tasks finished so far")
    args = parser.parse_args()
    out = Path(args.out)
    if args.only in (None, "sbc"):
        (out / "sbc").mkdir(parents=True, exist_ok=True)
        run_sbc(out / "sbc", n_datasets=args.sbc_datasets, scheduler=args.scheduler, n_workers=args.workers,
                stored_only=args.stored_only)
    if args.only in (None, "power"):
        (out / "power").mkdir(parents=True, exist_ok=True)
        run_power(out / "power", size="first" if args.first else "full" if args.full else "study", scheduler=args.scheduler,
                  n_workers=args.workers, stored_only=args.stored_only)


if __name__ == "__main__":
    main()
