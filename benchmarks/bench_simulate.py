"""Speed and accuracy of the simulators on the reference experiment.

The experiment is the one every likelihood evaluation repeats: the triple
pendulum with :data:`bayespend.PAPER_PARAMS`, driven from rest by the square
torque ``2 sign(sin(2 pi 0.4 t + 0.163))`` N m in joint 1, sampled for 100 s
every 0.01 s (10 001 samples).  Measured, in one process:

- the fast path (compiled fixed-step RK4, split at the forcing switches),
  single calls at ``max_step`` 0.01 s (the default) and 0.005 s: median of
  ``--repeats`` calls after a warm-up call that compiles the kernel;
- the fast path batched: :func:`bayespend.simulate_batch` of ``--batch``
  parameter vectors (the reference and perturbations of it by 1 %), which
  runs them in the lanes of the batch kernel (``_lanes.integrate_lanes``,
  LANES simulations to a vector, the vectors spread over the cores): wall
  time per simulation and per simulation per core (wall time * cores / batch
  size), the cost that matters when a sampler keeps every core busy, and the
  CPU time per simulation, which a machine shared with other jobs inflates
  less than the wall time;
- :func:`scipy.integrate.solve_ivp` the way a competent user writes it (the
  honest baseline): the matrices unpacked once, a NumPy right-hand side that
  builds ``M(psi)`` and the forces directly and calls ``np.linalg.solve`` on
  the 3x3 system, the torque inside it, one call over the whole 100 s across
  the switches, with RK45 (rtol 1e-6, atol 1e-9) and DOP853 (rtol 1e-8,
  atol 1e-11); timed once.  The speed targets are ratios of these to the
  batch's time per simulation per core (column "vs batch"; "vs fast" is the
  ratio to one call of the fast path);
- the same through the package's own NumPy model functions
  (:func:`bayespend.model.parameters.mass_matrix`, :func:`~bayespend.model.parameters.generalized_forces`,
  which unpack ``mu`` at every call): slower, shown for comparison only;
- the tight reference, ``simulate(..., backend="scipy")``: DOP853 at
  rtol = atol = 1e-12, piecewise between the switches; timed once.

Accuracy is the largest deviation of any link angle at any sample from the
tight reference, in degrees.  For the batch it is that of the unperturbed
member, which must reproduce the single call to rounding (the batch kernel's
sin and cos are not libm's); that difference is reported too.  So is the
time of the first batch call, the kernel's compilation unless numba's cache
already holds it.

Absolute times depend on the machine, so the speed claim against SciPy is a
ratio to a baseline measured in the same process on the same machine; the
millisecond targets are for the 2-core reference machine.

Run ``python benchmarks/bench_simulate.py [--repeats N] [--batch K] [--json FILE]``;
progress goes to stderr, the table to stdout, and the exit status is 1 if a
target fails.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numba
import numpy as np
from scipy.integrate import solve_ivp

import bayespend as bp
from bayespend.simulation import _lanes
from timing import machine, median_time
from bayespend.model.parameters import generalized_forces, mass_matrix
from bayespend.simulation.simulate import DEFAULT_MAX_STEP

Q, FREQ, PHASE = 2.0, 0.4, 0.163
DURATION, DT = 100.0, 0.01
PERTURBATION = 0.01
SEED = 20240601

TARGET_MS_PER_CORE = 1.0
TARGET_MS_SINGLE = 3.0
TARGET_RK45_RATIO = 1000.0
TARGET_DEVIATION_DEG = 0.005


def _deviation_deg(angles, reference):
    return float(np.degrees(np.max(np.abs(angles - reference))))


def user_solve_ivp(mu, t, method, rtol, atol):
    """What a user writes: matrices unpacked once, ``np.linalg.solve`` in the RHS."""
    B, N, M, c = bp.model.parameters.unpack_params(mu)
    C = bp.model.parameters.damping_matrix(c)
    diag = np.diag(B)

    def rhs(time_, y):
        psi, omega = y[:3], y[3:]
        d = psi[:, None] - psi[None, :]
        mass = diag + N * np.cos(d)
        tau = np.array([Q * np.sign(np.sin(2 * np.pi * FREQ * time_ + PHASE)), 0.0, 0.0])
        force = (tau - np.append(tau[1:], 0.0)) - (N * np.sin(d)) @ omega ** 2 - C @ omega \
            - M * np.sin(psi)
        return np.concatenate([omega, np.linalg.solve(mass, force)])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.zeros(6), method=method, rtol=rtol, atol=atol,
                    t_eval=t)
    if sol.status != 0:
        raise RuntimeError(f"solve_ivp {method} failed: {sol.message}")
    return sol.y[:3].T, sol.nfev


def naive_solve_ivp(mu, t, method, rtol, atol):
    """One ``solve_ivp`` call over the whole record through the package's model functions."""

    def rhs(time_, y):
        psi, omega = y[:3], y[3:]
        tau = np.array([Q * np.sign(np.sin(2 * np.pi * FREQ * time_ + PHASE)), 0.0, 0.0])
        accel = np.linalg.solve(mass_matrix(mu, psi), generalized_forces(mu, psi, omega, tau))
        return np.concatenate([omega, accel])

    sol = solve_ivp(rhs, (t[0], t[-1]), np.zeros(6), method=method, rtol=rtol, atol=atol,
                    t_eval=t)
    if sol.status != 0:
        raise RuntimeError(f"solve_ivp {method} failed: {sol.message}")
    return sol.y[:3].T, sol.nfev


def _log(message):
    print(message, file=sys.stderr, flush=True)


def timed(call, repeats):
    """Median wall and CPU time (s) of ``repeats`` calls, and the last call's result."""
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        result = call()
        cpus.append(time.process_time() - cpu)
        walls.append(time.perf_counter() - wall)
    return statistics.median(walls), statistics.median(cpus), result


def run(repeats, batch):
    mu = np.array(bp.PAPER_PARAMS)
    forcing = bp.SquareWave(Q, FREQ, PHASE)
    t = np.arange(round(DURATION / DT) + 1) * DT
    n_cores = os.cpu_count() or numba.get_num_threads()
    rows = {}

    def add(key, label, seconds, angles, n_rhs, per_core=None, cpu=None):
        rows[key] = {"label": label, "ms_per_sim": 1e3 * seconds,
                     "ms_per_sim_per_core": None if per_core is None else 1e3 * per_core,
                     "cpu_ms_per_sim": None if cpu is None else 1e3 * cpu,
                     "deviation_deg": None if angles is None else _deviation_deg(angles, ref),
                     "n_rhs": int(n_rhs)}

    _log("tight reference (DOP853, rtol 1e-12) ...")
    ref_seconds, ref_result = median_time(
        lambda: bp.simulate(mu, forcing, t, backend="scipy", rtol=1e-12, atol=1e-12), 1)
    ref = ref_result.angles

    _log("fast path, single ...")
    bp.simulate(mu, forcing, t)
    for key, max_step in (("fast", DEFAULT_MAX_STEP), ("fast_half_step", 0.5 * DEFAULT_MAX_STEP)):
        seconds, cpu, result = timed(lambda: bp.simulate(mu, forcing, t, max_step=max_step), repeats)
        add(key, f"fast, max_step {max_step:g}", seconds, result.angles, result.n_rhs, cpu=cpu)

    _log(f"fast path, batch of {batch} ...")
    rng = np.random.default_rng(SEED)
    mus = mu * (1 + PERTURBATION * rng.standard_normal((batch, mu.size)))
    mus[0] = mu
    first_call, _, _ = timed(lambda: bp.simulate_batch(mus[:2], forcing, t), 1)
    seconds, cpu, result = timed(lambda: bp.simulate_batch(mus, forcing, t), repeats)
    if result.n_failed:
        raise RuntimeError(f"{result.n_failed} of {batch} batched simulations failed")
    add("fast_batch", f"fast, batch of {batch}", seconds / batch, result.angles[0],
        result.n_rhs[0], per_core=seconds * n_cores / batch, cpu=cpu / batch)
    batch_vs_single_deg = _deviation_deg(result.angles[0], bp.simulate(mu, forcing, t).angles)

    for key, method, rtol, atol in (("rk45", "RK45", 1e-6, 1e-9),
                                    ("dop853", "DOP853", 1e-8, 1e-11)):
        _log(f"user-style solve_ivp {method} ...")
        seconds, cpu, (angles, nfev) = timed(lambda: user_solve_ivp(mu, t, method, rtol, atol), 1)
        add(key, f"user solve_ivp {method} {rtol:g}", seconds, angles, nfev, cpu=cpu)
    _log("solve_ivp RK45 through bayespend.model.parameters ...")
    seconds, cpu, (angles, nfev) = timed(lambda: naive_solve_ivp(mu, t, "RK45", 1e-6, 1e-9), 1)
    add("rk45_model", "model-fn solve_ivp RK45 1e-6", seconds, angles, nfev, cpu=cpu)

    add("reference", "reference DOP853 rtol 1e-12", ref_seconds, None, ref_result.n_rhs)

    fast = rows["fast"]
    per_core = rows["fast_batch"]["ms_per_sim_per_core"]
    for row in rows.values():
        row["ratio_to_fast"] = row["ms_per_sim"] / fast["ms_per_sim"]
        row["ratio_to_batch"] = row["ms_per_sim"] / per_core

    rk45_ratio = rows["rk45"]["ratio_to_batch"]
    dop853_ratio = rows["dop853"]["ratio_to_batch"]
    deviation = max(fast["deviation_deg"], rows["fast_batch"]["deviation_deg"])
    targets = [
        {"name": f"fast batched <= {TARGET_MS_PER_CORE:g} ms per sim per core",
         "value": f"{per_core:.3f} ms", "passed": per_core <= TARGET_MS_PER_CORE},
        {"name": "fast batched, CPU per sim (reported)",
         "value": f"{rows['fast_batch']['cpu_ms_per_sim']:.3f} ms", "passed": True},
        {"name": f"fast single <= {TARGET_MS_SINGLE:g} ms per sim",
         "value": f"{fast['ms_per_sim']:.2f} ms",
         "passed": fast["ms_per_sim"] <= TARGET_MS_SINGLE},
        {"name": f"user RK45 / fast batched >= {TARGET_RK45_RATIO:g}x",
         "value": f"{rk45_ratio:.0f}x", "passed": rk45_ratio >= TARGET_RK45_RATIO},
        {"name": "user DOP853 / fast batched (reported)", "value": f"{dop853_ratio:.0f}x",
         "passed": True},
        {"name": f"fast (max_step {DEFAULT_MAX_STEP:g}) deviation <= {TARGET_DEVIATION_DEG:g} deg",
         "value": f"{deviation:.2g} deg", "passed": deviation <= TARGET_DEVIATION_DEG},
        {"name": "batch member 0 vs single call (reported)",
         "value": f"{batch_vs_single_deg:.1e} deg", "passed": True},
        {"name": "first batch call, compilation unless cached (reported)",
         "value": f"{first_call:.1f} s", "passed": True},
    ]
    machine_info = machine()
    settings = {"repeats": repeats, "batch": batch, "duration_s": DURATION, "dt_s": DT,
                "n_samples": t.size, "forcing": forcing.to_dict(),
                "perturbation": PERTURBATION, "seed": SEED, "lanes": _lanes.LANES}
    return {"machine": machine_info, "settings": settings, "results": rows, "targets": targets}


def _cell(value, fmt):
    return "-" if value is None else format(value, fmt)


def _ratio(value):
    return f"{value:.0f}x" if value >= 10 else f"{value:.2f}x"


def report(results):
    m, s = results["machine"], results["settings"]
    lines = [
        f"Reference experiment: {s['duration_s']:g} s at {s['dt_s']:g} s "
        f"({s['n_samples']} samples), square wave q={s['forcing']['q']:g} "
        f"f={s['forcing']['freq']:g} Hz phase={s['forcing']['phase']:g}, from rest",
        f"Machine: {m['cores']} cores, {m['numba_threads']} numba threads, "
        f"Python {m['python']}, NumPy {m['numpy']}, SciPy {m['scipy']}, numba {m['numba']}",
        f"Fast path: median of {s['repeats']} after a warm-up, batches {s['lanes']} "
        "simulations to a vector; SciPy: timed once",
        "",
    ]
    header = (f"{'method':<30} {'ms/sim':>10} {'ms/sim/core':>12} {'cpu ms/sim':>11} "
              f"{'vs fast':>9} {'vs batch':>9} {'max dev (deg)':>14} {'n_rhs':>9}")
    lines += [header, "-" * len(header)]
    for row in results["results"].values():
        lines.append(
            f"{row['label']:<30} {row['ms_per_sim']:>10.3f} "
            f"{_cell(row['ms_per_sim_per_core'], '.3f'):>12} "
            f"{_cell(row['cpu_ms_per_sim'], '.3f'):>11} "
            f"{_ratio(row['ratio_to_fast']):>9} {_ratio(row['ratio_to_batch']):>9} "
            f"{_cell(row['deviation_deg'], '.2e'):>14} {row['n_rhs']:>9}")
    lines += ["", "Targets:"]
    for target in results["targets"]:
        verdict = "PASS" if target["passed"] else "FAIL"
        lines.append(f"  {verdict}  {target['name']:<46} {target['value']}")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7,
                        help="timed calls of the fast path, after the warm-up (default 7)")
    parser.add_argument("--batch", type=int, default=64,
                        help="parameter vectors per simulate_batch call (default 64)")
    parser.add_argument("--json", metavar="FILE", help="also write the numbers to FILE")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.batch < 1:
        parser.error("--repeats and --batch must be at least 1")
    results = run(args.repeats, args.batch)
    print(report(results))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)
    return 0 if all(t["passed"] for t in results["targets"]) else 1


if __name__ == "__main__":
    sys.exit(main())
