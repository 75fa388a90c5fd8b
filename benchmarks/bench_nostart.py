"""No start, default flags: does a fit of a record it has never seen reach the noise? (issue 22)

A seeded grid of generated records, each fitted as a new user would:
``bayespend fit REC.csv --out DIR``, with no ``--start`` and no other flag
(the forcing from the record's own metadata or ``tau`` columns; ``--forcing
none`` for a marker track, whose converted record says nothing of its
forcing).  One row per record:

- chain lengths 1, 2 and 3, with random realisable rigs
  (:func:`bayespend.model.parameters.physical_to_params` of random masses,
  lengths and inertias);
- square and sine drives in joint 1, a tabulated random multisine torque
  column, the reference rig in its chaotic band (square, 0.65-0.70 Hz), and
  free swings from small (10-30 deg) and large (60-120 deg) releases;
- noise 0.05-0.5 deg, rates 50 Hz-1 kHz, durations 2-300 s (at most 100 000
  samples a record);
- a share of the free swings converted from simulated marker tracks (pixel
  coordinates of the pivot, joints and tip with 0.3 px of noise) by
  ``bayespend convert --markers``.

The criterion (the issue's, ``ok``): for a driven record sigma-hat within 5 %
of the true noise sd; for a free swing the F of a fit started at the truth
(``--start``, with B1 fixed at its true value: the motion fixes mu only up to
a common factor, and the default fit holds B1 = 1), within 1e-3 relative.
Where a driven record misses its sigma-hat, the truth-start fit is run too:
the last column says whether the default path reached that optimum (then
the miss is the record's: a short record's sigma-hat has a sampling error
of several per cent) or not (the method's).

Run ``python benchmarks/bench_nostart.py [--rows N] [--seed S] [--out DIR]``;
progress goes to stderr, the table (markdown) to stdout, and the exit status
is 1 if a row misses the criterion.  ``--only K,...`` reruns rows by index.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.model.parameters import physical_to_params
from timing import machine

SEED = 20261224
ROWS = 36
KINDS = ("square", "sine", "multisine", "chaotic", "free_small", "free_large")
RATES = (50.0, 100.0, 200.0, 400.0, 1000.0)
DURATIONS = (2.0, 5.0, 10.0, 30.0, 100.0, 300.0)
MAX_SAMPLES = 100_000
SIGMA_TOLERANCE = 0.05
F_TOLERANCE = 1e-3
#: Share of free swings given as marker tracks.
MARKER_SHARE = 0.5
PIXELS_PER_METRE = 800.0
PIXEL_NOISE = 0.3


def random_rig(rng, n):
    """A realisable random rig: masses, lengths, centres of mass, inertias, damping."""
    masses = rng.uniform(0.2, 2.0, n)
    lengths = rng.uniform(0.1, 0.4, n)
    com = lengths * rng.uniform(0.3, 0.7, n)
    inertias = masses * lengths**2 * rng.uniform(0.02, 0.1, n)
    damping = rng.uniform(0.002, 0.05, n) * masses * lengths**2
    return physical_to_params(masses, com, lengths[:-1], inertias, damping), lengths


def random_forcing(rng, kind, n, mu, duration, dt):
    """The forcing of a row: a drive about the rig's own gravity torque."""
    scale = float(mu[n + n * (n - 1) // 2])  # M1: the gravity torque of the chain on joint 1
    freq = rng.uniform(0.3, 1.2)
    if kind == "square":
        return bp.SquareWave(rng.uniform(0.1, 0.4) * scale, freq, rng.uniform(0, 2 * np.pi))
    if kind == "sine":
        return bp.SineWave(rng.uniform(0.1, 0.5) * scale, freq, rng.uniform(0, 2 * np.pi))
    if kind == "multisine":
        t = np.arange(round(duration / dt) + 1) * dt
        freqs = rng.uniform(0.2, 2.0, 5)
        torque = sum(rng.uniform(0.02, 0.1) * scale * np.sin(2 * np.pi * f * t
                                                            + rng.uniform(0, 2 * np.pi))
                     for f in freqs)
        torques = np.zeros((t.size, n))
        torques[:, 0] = torque
        return bp.TabulatedTorque(t, torques)
    if kind == "chaotic":
        return bp.SquareWave(2.0, rng.uniform(0.65, 0.70), 0.163)
    return bp.NoForcing()


def draw_rows(seed, n_rows):
    """The grid's rows: a dict each, drawn from one seeded generator."""
    rng = np.random.default_rng(seed)
    rows = []
    for k in range(n_rows):
        kind = KINDS[k % len(KINDS)]
        n = 3 if kind == "chaotic" else 1 + (k // len(KINDS)) % 3
        rate = float(rng.choice(RATES))
        duration = float(rng.choice([d for d in DURATIONS if d * rate <= MAX_SAMPLES]))
        rows.append({"index": k, "kind": kind, "n_links": n, "rate": rate, "duration": duration,
                     "noise_deg": float(rng.uniform(0.05, 0.5)),
                     "markers": kind.startswith("free") and rng.uniform() < MARKER_SHARE,
                     "seed": int(rng.integers(2**31))})
    return rows


def make_record(row, folder):
    """Write the row's record (and marker track); return its path, the true mu and noise sd."""
    rng = np.random.default_rng(row["seed"])
    n, dt = row["n_links"], 1.0 / row["rate"]
    if row["kind"] == "chaotic":
        mu, lengths = np.array(bp.PAPER_PARAMS), np.array([0.3, 0.3, 0.3])
    else:
        mu, lengths = random_rig(rng, n)
    forcing = random_forcing(rng, row["kind"], n, mu, row["duration"], dt)
    times = np.arange(round(row["duration"] / dt) + 1) * dt
    y0 = None
    if row["kind"].startswith("free"):
        top = 30 if row["kind"] == "free_small" else 120
        low = 10 if row["kind"] == "free_small" else 60
        y0 = np.concatenate([np.radians(rng.uniform(low, top) * rng.choice([-1, 1], n)),
                             np.zeros(n)])
    noise = np.radians(row["noise_deg"])
    path = folder / f"row{row['index']:02d}.csv"
    if not row["markers"]:
        record = bp.synthetic_record(mu, forcing, times, y0=y0, noise_sd=noise, seed=row["seed"])
        bp.write_record(path, record)
        return path, mu, noise
    # A marker track: the links' end points in pixels, the image's y axis down.
    clean = bp.simulate(mu, forcing, times, y0=y0)
    x, y = np.zeros(times.size), np.zeros(times.size)
    columns = {"t": times, "x0": x.copy(), "y0": y.copy()}
    for i in range(n):
        x = x + lengths[i] * np.sin(clean.angles[:, i])
        y = y + lengths[i] * np.cos(clean.angles[:, i])
        columns[f"x{i + 1}"] = x.copy()
        columns[f"y{i + 1}"] = y.copy()
    for key in columns:
        if key != "t":
            columns[key] = (320.0 + PIXELS_PER_METRE * columns[key] if key[0] == "x"
                            else 40.0 + PIXELS_PER_METRE * columns[key])
            columns[key] = columns[key] + PIXEL_NOISE * rng.standard_normal(times.size)
    track = folder / f"row{row['index']:02d}_track.csv"
    np.savetxt(track, np.column_stack(list(columns.values())), delimiter=",",
               header=",".join(columns), comments="", fmt="%.6f")
    subprocess.run(["bayespend", "convert", "--markers", str(track), "--out", str(path)],
                   check=True, capture_output=True, text=True)
    # The angle noise a pixel noise gives at the links' lengths (the shortest dominates).
    noise = PIXEL_NOISE * np.sqrt(2) / (PIXELS_PER_METRE * lengths.min())
    return path, mu, noise


def run_fit(path, out, *args):
    """``bayespend fit`` on one record: its fit.json (or None), seconds, exit code, last line."""
    began = time.perf_counter()
    done = subprocess.run(["bayespend", "fit", str(path), "--out", str(out), "--quiet", *args],
                          capture_output=True, text=True)
    seconds = time.perf_counter() - began
    fit_json = out / "fit.json"
    result = json.loads(fit_json.read_text()) if fit_json.exists() else None
    last = (done.stderr.strip().splitlines() or [""])[-1]
    return result, seconds, done.returncode, last


def measure(row, folder):
    path, mu, noise = make_record(row, folder)
    args = ["--forcing", "none"] if row["markers"] else []
    result, seconds, code, last = run_fit(path, folder / f"fit{row['index']:02d}", *args)
    out = dict(row, true_sd_deg=float(np.degrees(noise)), seconds=seconds, exit=code)
    if result is None:
        return dict(out, sigma_deg=np.nan, ratio=np.nan, ok=False, note=last)
    sigma = float(np.degrees(np.mean(result["sigma"])))
    out.update(sigma_deg=sigma, ratio=sigma / np.degrees(noise), F=float(result["F"]))
    free = row["kind"].startswith("free")
    sigma_ok = bool(abs(out["ratio"] - 1) <= SIGMA_TOLERANCE)
    if free or not sigma_ok:
        # The fit started at the truth: what the default path should reach.
        truth = folder / f"truth{row['index']:02d}.json"
        truth.write_text(json.dumps(bp.params_to_dict(mu)))
        fix = ["--fix", f"B1={float(mu[0])!r}"] if free else []
        at_truth, *_ = run_fit(path, folder / f"fit{row['index']:02d}_truth", *args,
                               "--start", str(truth), *fix)
        if at_truth is not None:
            out["F_truth"] = float(at_truth["F"])
            out["F_excess"] = out["F"] / out["F_truth"] - 1
    # The criterion: a driven record's sigma-hat within 5 %; a free
    # swing's F within 1e-3 of the truth-start fit's (a marker track's noise
    # differs by channel, so its sigma-hat has no single true value).
    out["ok"] = bool(out.get("F_excess", np.inf) <= F_TOLERANCE) if free else sigma_ok
    out["reaches_truth_fit"] = bool(sigma_ok or out.get("F_excess", np.inf) <= F_TOLERANCE)
    out["note"] = "" if out["ok"] else last
    return out


def table(results):
    head = ("| # | kind | links | rate (Hz) | s | noise (deg) | sigma-hat / true | F / F(truth) - 1 "
            "| time (s) | ok | at the truth-start optimum |")
    lines = [head, "|" + "---|" * 11]
    for r in results:
        excess = f"{r['F_excess']:.1e}" if "F_excess" in r else ""
        kind = r["kind"] + (" (markers)" if r["markers"] else "")
        lines.append(f"| {r['index']} | {kind} | {r['n_links']} | {r['rate']:g} | "
                     f"{r['duration']:g} | {r['true_sd_deg']:.3g} | {r['ratio']:.3f} | {excess} | "
                     f"{r['seconds']:.0f} | {'yes' if r['ok'] else 'no'} | "
                     f"{'yes' if r.get('reaches_truth_fit') else 'no'} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=ROWS)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--only", default=None, help="comma-separated row indices")
    parser.add_argument("--out", type=Path, default=None, help="keep the records and fits here")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    rows = draw_rows(args.seed, args.rows)
    if args.only:
        keep = {int(k) for k in args.only.split(",")}
        rows = [r for r in rows if r["index"] in keep]
    print(f"# {machine()}", file=sys.stderr)
    with tempfile.TemporaryDirectory() as scratch:
        folder = args.out or Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        results = []
        for row in rows:
            results.append(measure(row, folder))
            r = results[-1]
            print(f"row {r['index']}: {r['kind']}, {r['n_links']} links, {r['rate']:g} Hz, "
                  f"{r['duration']:g} s: sigma-hat/true {r['ratio']:.3f}, {r['seconds']:.0f} s "
                  f"{r['note']}", file=sys.stderr, flush=True)
    print(table(results))
    reached = sum(r["ok"] for r in results)
    optimum = sum(bool(r.get("reaches_truth_fit")) for r in results)
    print(f"\n{reached} of {len(results)} rows meet the criterion (driven: sigma-hat within "
          f"{SIGMA_TOLERANCE:.0%} of the true sd; free swings: F within {F_TOLERANCE:g} of the "
          f"truth-start fit's); {optimum} reach the truth-start optimum or the noise")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=float))
    return 0 if reached == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
