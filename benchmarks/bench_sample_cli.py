"""``bayespend sample`` with default flags, end to end: wall time and the ESS reached.

The issue's command on the issue's record: a synthetic reference record of
100 s at 0.01 s (square drive 2 N m at 0.4 Hz, phase 0.163, 0.2 deg angle
noise, seed 7), a start 25 % off every entry of mu, then

    bayespend sample rec.csv --forcing square --q 2 --freq 0.4 --phase 0.163
                     --start s.json --out DIR --seed 1 --quiet

with nothing else: the fit from the start included, the sampler stopping at
its default target (ESS 1000).  Reported: the wall time (target <= 60 s on the
2-core machine), the ess_bulk range of the summary (target 1000-3000), the
steps run and the stop reason.  Then the same command without ``--start``
(issue 22: the start from the data, checked by simulation; target <= 30 s).  Baseline, in the same process: the same fit
and walkers with the previous default rule (emcee's 50 tau with tau stable to
1 %, no ESS target), its time and ESS: the ratio is what the new default saves.
Last, ``bayespend fit`` with default flags and no ``--start`` on that record
and on the same 100 s sampled at 1 kHz (issue 22: at most 30 s and 2 minutes),
with the fit's sigma-hat against the true noise.

    python benchmarks/bench_sample_cli.py [--json FILE]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.sampling.posterior import ess_bulk
from bayespend.sampling.sample import ShortChainWarning
from bayespend.sampling.workflow import sample_from_fit

TARGET_SECONDS = 60.0
NO_START_TARGET_SECONDS = 30.0
#: Default fits without a start, by sampling rate (Hz): at most these seconds.
FIT_TARGET_SECONDS = {100.0: 30.0, 1000.0: 120.0}
NOISE_DEG = 0.2
ESS_RANGE = (1000.0, 3000.0)


def make_record(folder, rate=100.0):
    """The issue's 100-s record sampled at ``rate`` (Hz), written as a CSV."""
    drive = bp.SquareWave(2.0, 0.4, 0.163)
    times = np.arange(round(100 * rate) + 1) * (1.0 / rate)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times,
                                 noise_sd=np.deg2rad(NOISE_DEG), seed=7)
    path = folder / f"rec_{rate:g}.csv"
    bp.write_record(path, record)
    return path


def make_inputs(folder):
    path = make_record(folder)
    start = dict(zip(bp.param_names(3), map(float, bp.PAPER_PARAMS * 1.25)))
    (folder / "s.json").write_text(json.dumps(start))
    return path, folder / "s.json", start


def run_cli(folder, path, start_path):
    out = folder / ("run" if start_path is not None else "run_no_start")
    command = [sys.executable, "-m", "bayespend", "sample", str(path), "--forcing", "square",
               "--q", "2", "--freq", "0.4", "--phase", "0.163",
               *(["--start", str(start_path)] if start_path is not None else []),
               "--out", str(out), "--seed", "1", "--quiet"]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    # 3-6: results written that the command does not call good; the ESS check judges them.
    if done.returncode not in (0, 3, 4, 5, 6):
        raise RuntimeError(done.stderr)
    summary = json.loads((out / "summary.json").read_text())
    rows = summary.get("parameters", summary)
    ess = [row["ess_bulk"] for row in rows.values() if isinstance(row, dict) and "ess_bulk" in row]
    return seconds, (min(ess), max(ess)), done.stdout + done.stderr


def run_fit(folder, path):
    """``bayespend fit PATH`` with the drive and nothing else: seconds and sigma-hat / true."""
    out = folder / f"fit_{path.stem}"
    command = [sys.executable, "-m", "bayespend", "fit", str(path), "--forcing", "square",
               "--q", "2", "--freq", "0.4", "--phase", "0.163", "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    sigma = json.loads((out / "fit.json").read_text())["sigma"]
    return seconds, float(np.degrees(np.mean(sigma)) / NOISE_DEG)


def run_old_rule(path, start):
    record = bp.read_record(path)
    lp = bp.LogPosterior(bp.Experiment(record, bp.SquareWave(2.0, 0.4, 0.163)))
    t0 = time.perf_counter()
    result = bp.fit(lp, start)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)
        samples = sample_from_fit(lp, result, seed=1, progress=False, target_ess=None,
                                  min_tau_multiple=50, tau_rtol=0.01, check_interval=100)
    seconds = time.perf_counter() - t0
    ess = ess_bulk(samples.chain[samples.burn_in:])
    return seconds, (float(ess.min()), float(ess.max())), samples.n_steps


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", metavar="FILE")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        path, start_path, start = make_inputs(folder)
        print("bayespend sample, default flags ...", file=sys.stderr, flush=True)
        seconds, ess, output = run_cli(folder, path, start_path)
        print("bayespend sample, default flags, no --start ...", file=sys.stderr, flush=True)
        free_seconds, free_ess, _ = run_cli(folder, path, None)
        print("the previous default rule (50 tau, stable to 1 %) ...", file=sys.stderr, flush=True)
        old_seconds, old_ess, old_steps = run_old_rule(path, start)
        fits = {}
        for rate in FIT_TARGET_SECONDS:
            print(f"bayespend fit, default flags, no --start, 100 s at {rate:g} Hz ...",
                  file=sys.stderr, flush=True)
            fits[rate] = run_fit(folder, make_record(folder, rate))
    results = {"fit_seconds": {f"{rate:g}": fits[rate][0] for rate in fits},
               "fit_sigma_ratio": {f"{rate:g}": fits[rate][1] for rate in fits},
               "cli_seconds": seconds, "cli_ess_bulk": ess,
               "old_rule_seconds": old_seconds, "old_rule_ess_bulk": old_ess,
               "old_rule_steps": old_steps, "speedup": old_seconds / seconds,
               "no_start_seconds": free_seconds, "no_start_ess_bulk": free_ess}
    print(f"bayespend sample (defaults): {seconds:.1f} s, ess_bulk {ess[0]:.0f}-{ess[1]:.0f}")
    print(f"previous default rule:       {old_seconds:.1f} s, ess_bulk "
          f"{old_ess[0]:.0f}-{old_ess[1]:.0f} ({old_steps} steps); ratio {old_seconds / seconds:.1f}x")
    print(f"bayespend sample (no --start): {free_seconds:.1f} s, ess_bulk "
          f"{free_ess[0]:.0f}-{free_ess[1]:.0f}")
    ok = seconds <= TARGET_SECONDS and ESS_RANGE[0] <= ess[0] and ess[1] <= ESS_RANGE[1]
    print(f"{'PASS' if ok else 'FAIL'}  <= {TARGET_SECONDS:g} s and ess_bulk in "
          f"[{ESS_RANGE[0]:g}, {ESS_RANGE[1]:g}]")
    free_ok = free_seconds <= NO_START_TARGET_SECONDS and ESS_RANGE[0] <= free_ess[0]
    print(f"{'PASS' if free_ok else 'FAIL'}  no --start: <= {NO_START_TARGET_SECONDS:g} s and "
          f"ess_bulk >= {ESS_RANGE[0]:g}")
    ok = ok and free_ok
    for rate, (fit_seconds, ratio) in fits.items():
        fit_ok = fit_seconds <= FIT_TARGET_SECONDS[rate] and abs(ratio - 1) < 0.05
        print(f"{'PASS' if fit_ok else 'FAIL'}  bayespend fit (no --start), 100 s at {rate:g} Hz: "
              f"{fit_seconds:.1f} s (<= {FIT_TARGET_SECONDS[rate]:g} s), sigma-hat / true "
              f"{ratio:.3f} (within 5 %)")
        ok = ok and fit_ok
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
