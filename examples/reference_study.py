"""Reproduce the reference study: periodic at 0.4, 0.6 and 0.8 Hz, chaotic near 0.7 Hz.

    python examples/reference_study.py --out out/reference_study
    python examples/reference_study.py --quick      # a coarser sweep, in a second or two

Simulates the reference parameters under the reference square drive (q = 2 N m
in joint 1, phase 0.163 rad, from rest), draws the responses over 200-300 s
in black over the shipped stand-in records in grey (the original
measurements are unpublished; see data/README.md), prints the Poincaré
points and largest Lyapunov exponent of each response, and sweeps the drive
frequency around 0.7 Hz.
"""

import argparse
import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

import bayespend as bp
from bayespend.simulation import chaos
from bayespend.report.chaos_plots import plot_bifurcation, plot_reference_response
from bayespend.data.datasets import REFERENCE_FREQUENCIES, reference_record

Q, PHASE = 2.0, 0.163
#: The window of the reference figures, also the one the diagnostics look at.
T_START, T_END = 200.0, 300.0


def diagnose(freq):
    """Section and exponent of the response at ``freq`` Hz over [T_START, T_END]."""
    drive = bp.SquareWave(Q, freq, PHASE)
    n_periods = round((T_END - T_START) * freq)
    section = chaos.poincare_section(bp.PAPER_PARAMS, drive, t_transient=T_START,
                                     n_periods=n_periods)
    lyap = chaos.lyapunov_exponent(bp.PAPER_PARAMS, drive, t_transient=T_START,
                                   n_periods=n_periods)
    return section, lyap


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/reference_study"))
    parser.add_argument("--quick", action="store_true",
                        help="coarser, shorter frequency sweep")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    print(f"Responses against the stand-in records over {T_START:g}-{T_END:g} s:")
    for freq in REFERENCE_FREQUENCIES:
        record = reference_record(freq)
        simulated = bp.simulate(bp.PAPER_PARAMS, bp.SquareWave(Q, freq, PHASE), record.times)
        late = record.times >= T_START
        rms = np.rad2deg(np.sqrt(np.mean((record.angles[late] - simulated.angles[late]) ** 2,
                                         axis=0)))
        path = args.out / f"response_{freq:.1f}Hz.png"
        plot_reference_response(record, simulated.angles, t_window=(T_START, T_END),
                                title=f"{freq:.1f} Hz").savefig(path, dpi=120)
        print(f"  {freq:.1f} Hz: record - simulation RMS {np.round(rms, 3)} deg per link "
              f"(noise sd 0.1 deg; the rest is the planted joint friction); wrote {path}")

    print("Poincare section (one point per drive period) and largest Lyapunov exponent:")
    convergence = Figure(figsize=(7, 3.2), layout="constrained")
    ax = convergence.add_subplot()
    for freq in (0.4, 0.6, 0.7, 0.8, 0.67):
        section, lyap = diagnose(freq)
        period = section.period()
        kind = f"period {period}" if period else "not periodic"
        print(f"  {freq:.2f} Hz: {section.n_distinct():3d} distinct of {section.points.shape[0]} "
              f"points, {kind:>12s}, lambda = {lyap.exponent:+.3f} 1/s")
        ax.plot(lyap.times, lyap.running, label=f"{freq:.2f} Hz")
    ax.axhline(0.0, color="0.7", lw=0.8, zorder=0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(r"running estimate of $\lambda_1$ (1/s)")
    ax.legend(frameon=False, fontsize=8, ncols=5)
    convergence.savefig(args.out / "lyapunov_convergence.png", dpi=120)

    step = 0.02 if args.quick else 0.005
    freqs = np.round(np.arange(0.60, 0.80 + step / 2, step), 4)
    n_periods = 40 if args.quick else 70
    sweep = chaos.bifurcation_sweep(bp.PAPER_PARAMS, q=Q, freqs=freqs, phase=PHASE,
                                    t_transient=T_START, n_periods=n_periods)
    plot_bifurcation(sweep).savefig(args.out / "bifurcation.png", dpi=120)
    (args.out / "sweep.json").write_text(json.dumps([p.to_dict() for p in sweep], indent=2))
    chaotic = [p.freq for p in sweep if p.lyapunov > 0 and not p.periodic]
    if chaotic:
        print(f"Sweep {freqs[0]:g}-{freqs[-1]:g} Hz ({freqs.size} frequencies, {n_periods} "
              f"periods after {T_START:g} s): positive exponent, not periodic at "
              f"{len(chaotic)}, from {min(chaotic):g} to {max(chaotic):g} Hz")
    else:
        print(f"Sweep {freqs[0]:g}-{freqs[-1]:g} Hz: no chaotic frequency found")
    print(f"wrote {args.out / 'bifurcation.png'}, {args.out / 'sweep.json'}, "
          f"{args.out / 'lyapunov_convergence.png'}")


if __name__ == "__main__":
    main()
