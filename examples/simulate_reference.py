"""Simulate the reference experiment at the three drive frequencies and plot it.

    python examples/simulate_reference.py --out out/examples
"""

import argparse
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.report.record_plots import plot_record


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/examples", type=Path)
    parser.add_argument("--noise-deg", type=float, default=0.2)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    times = np.arange(10001) * 0.01
    for seed, freq in enumerate((0.4, 0.6, 0.8)):
        drive = bp.SquareWave(q=2.0, freq=freq, phase=0.163)
        record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times,
                                     noise_sd=np.deg2rad(args.noise_deg), seed=seed)
        clean = bp.simulate(bp.PAPER_PARAMS, drive, times)
        bp.write_record(args.out / f"reference_{freq:.1f}Hz.csv", record)
        fig = plot_record(record, simulation=clean, t_window=(80.0, 100.0))
        fig.savefig(args.out / f"reference_{freq:.1f}Hz.png", dpi=120)
        print(f"{freq:.1f} Hz: max |psi| = {np.rad2deg(np.abs(clean.angles).max(axis=0)).round(1)} deg")


if __name__ == "__main__":
    main()
