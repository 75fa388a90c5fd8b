"""Speed and accuracy of the start for mu from the data alone (bayespend.inference.start).

The record: the triple pendulum with :data:`bayespend.PAPER_PARAMS`, driven
from rest by the square torque ``2 sign(sin(2 pi 0.4 t + 0.163))`` N m in
joint 1, sampled for 100 s every 1 ms (100 000 samples) with 0.1 deg of
white angle noise.  Measured, in one process:

- :func:`bayespend.inference.start.start_from_data` on it: median of ``--repeats``
  calls after a warm-up call;
- the baseline a competent user would write instead: rates and
  accelerations by :func:`numpy.gradient` twice, the pointwise equations of
  motion as rows (the same unknowns, written independently here) and
  :func:`numpy.linalg.lstsq`; median of ``--repeats`` calls.

Accuracy is the largest relative error of any entry of mu, and of the
inertias and couplings alone (the damping of joints 2 and 3 is 2 % of that
of joint 1 and moves the record least).  Absolute times depend on the
machine; the target (the issue's: at most 1 s for 100 s of 1 kHz data) is
for the 2-core reference machine.

Run ``python benchmarks/bench_start.py [--repeats N] [--json FILE]``;
progress goes to stderr, the table to stdout, and the exit status is 1 if a
target fails.
"""

from __future__ import annotations

import argparse
import json
import sys
from itertools import combinations

import numpy as np

import bayespend as bp
from timing import machine, median_time
from bayespend.model.parameters import joint_to_generalized
from bayespend.inference.start import start_from_data

Q, FREQ, PHASE = 2.0, 0.4, 0.163
DURATION, DT = 100.0, 0.001
NOISE_DEG = 0.1
SEED = 20240601

TARGET_SECONDS = 1.0
TARGET_MAX_ERROR = 0.2


def baseline(record, forcing):
    """``np.gradient`` twice and ``np.linalg.lstsq`` on the pointwise equations."""
    t, psi = record.times, record.angles
    n = psi.shape[1]
    omega = np.gradient(psi, t, axis=0)
    accel = np.gradient(omega, t, axis=0)
    pairs = list(combinations(range(n), 2))
    columns = np.zeros((t.size, n, 3 * n + len(pairs)))
    for i in range(n):
        columns[:, i, i] = accel[:, i]
        columns[:, i, n + len(pairs) + i] = np.sin(psi[:, i])
    for p, (i, j) in enumerate(pairs):
        d = psi[:, i] - psi[:, j]
        columns[:, i, n + p] = np.cos(d) * accel[:, j] + np.sin(d) * omega[:, j] ** 2
        columns[:, j, n + p] = np.cos(d) * accel[:, i] - np.sin(d) * omega[:, i] ** 2
    relative = np.diff(omega, axis=1, prepend=0.0)
    for j in range(n):
        unit = np.zeros((t.size, n))
        unit[:, j] = relative[:, j]
        columns[:, :, 2 * n + len(pairs) + j] = joint_to_generalized(unit)
    rhs = joint_to_generalized(forcing.joint_torques(t, n))
    return np.linalg.lstsq(columns.reshape(-1, columns.shape[2]), rhs.ravel(), rcond=None)[0]


def _log(message):
    print(message, file=sys.stderr, flush=True)


def run(repeats):
    mu = np.array(bp.PAPER_PARAMS)
    forcing = bp.SquareWave(Q, FREQ, PHASE)
    t = np.arange(round(DURATION / DT) + 1) * DT
    _log("synthetic record ...")
    record = bp.synthetic_record(mu, forcing, t, noise_sd=np.radians(NOISE_DEG), seed=SEED)
    inertial = slice(0, 6)  # B and N

    def errors(estimate):
        rel = np.abs(estimate / mu - 1)
        return float(rel.max()), float(rel[inertial].max())

    _log("start_from_data ...")
    start_from_data(record, forcing)
    seconds, start = median_time(lambda: start_from_data(record, forcing), repeats)
    _log("baseline ...")
    base_seconds, base_mu = median_time(lambda: baseline(record, forcing), repeats)
    rows = {}
    for key, label, secs, estimate in (("start", "start_from_data", seconds, start.mu),
                                       ("baseline", "np.gradient x2 + lstsq", base_seconds,
                                        base_mu)):
        worst, worst_inertial = errors(estimate)
        rows[key] = {"label": label, "seconds": secs, "max_rel_error": worst,
                     "max_rel_error_B_N": worst_inertial,
                     "realisable": bool(bp.check_realisable(estimate).realisable)}
    for row in rows.values():
        row["time_ratio_to_start"] = row["seconds"] / rows["start"]["seconds"]

    targets = [
        {"name": f"start <= {TARGET_SECONDS:g} s for {DURATION:g} s at {1 / DT:g} Hz",
         "value": f"{seconds:.3f} s", "passed": seconds <= TARGET_SECONDS},
        {"name": f"start max relative error <= {TARGET_MAX_ERROR:g}",
         "value": f"{rows['start']['max_rel_error']:.3g}",
         "passed": rows["start"]["max_rel_error"] <= TARGET_MAX_ERROR},
    ]
    machine_info = machine()
    settings = {"repeats": repeats, "duration_s": DURATION, "dt_s": DT, "n_samples": t.size,
                "noise_deg": NOISE_DEG, "forcing": forcing.to_dict(), "seed": SEED,
                "window_s": start.window, "n_rows": start.n_rows,
                "equation_residual": start.equation_residual}
    return {"machine": machine_info, "settings": settings, "results": rows, "targets": targets,
            "start": start.to_dict()}


def report(results):
    m, s = results["machine"], results["settings"]
    lines = [
        f"Record: triple pendulum, {s['duration_s']:g} s at {s['dt_s']:g} s "
        f"({s['n_samples']} samples), square wave q={s['forcing']['q']:g} "
        f"f={s['forcing']['freq']:g} Hz, noise {s['noise_deg']:g} deg, seed {s['seed']}",
        f"Machine: {m['cores']} cores, Python {m['python']}, NumPy {m['numpy']}, "
        f"SciPy {m['scipy']}; median of {s['repeats']} calls",
        f"Start: smoothing window {s['window_s'][0]:.3f} s, {s['n_rows']} equations, "
        f"equation residual {s['equation_residual']['total']:.2g}",
        "",
    ]
    header = (f"{'method':<26} {'seconds':>9} {'vs start':>9} {'max rel err':>12} "
              f"{'B, N only':>10} {'realisable':>11}")
    lines += [header, "-" * len(header)]
    for row in results["results"].values():
        lines.append(f"{row['label']:<26} {row['seconds']:>9.3f} "
                     f"{row['time_ratio_to_start']:>8.2f}x {row['max_rel_error']:>12.3g} "
                     f"{row['max_rel_error_B_N']:>10.3g} {str(row['realisable']):>11}")
    lines += ["", "Targets:"]
    for target in results["targets"]:
        verdict = "PASS" if target["passed"] else "FAIL"
        lines.append(f"  {verdict}  {target['name']:<46} {target['value']}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5,
                        help="timed calls of each method (default 5)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be at least 1")
    results = run(args.repeats)
    print(report(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0 if all(t["passed"] for t in results["targets"]) else 1


if __name__ == "__main__":
    sys.exit(main())
