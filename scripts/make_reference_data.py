"""Write the synthetic stand-in for the reference experiment to data/reference/.

The measurements of the reference study are unpublished, so bayespend ships
simulated ones in their place, made by this script:

    python scripts/make_reference_data.py            # writes data/reference/
    python scripts/make_reference_data.py --out DIR

The recipe is the constants below: the reference parameters, the reference
square drive at 0.4, 0.6 and 0.8 Hz from rest, 300 s at 0.01 s, plus an
effect the baseline model lacks (Coulomb friction in joint 2) so that a
model check on these records has something real to find, and white
Gaussian angle noise with a fixed seed per file.  data/README.md describes
the result.
"""

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

import bayespend as bp

#: Rig parameters: the reference values (docs/design.md §1.2).
MU = bp.PAPER_PARAMS
#: Square drive in joint 1, q * sign(sin(2 pi f t + phase)): amplitude (N m) and phase (rad).
Q, PHASE = 2.0, 0.163
#: Drive frequency (Hz) -> noise seed of that file.
SEEDS = {0.4: 4001, 0.6: 6001, 0.8: 8001}
#: Sample interval and duration (s); the rig starts at rest at t = 0.
DT, T_END = 0.01, 300.0
#: Largest step of the fast simulator (s): a quarter of the default, so the
#: integration error (about 1e-5 deg) is far below the noise.
MAX_STEP = 0.0025
#: The planted effect: Coulomb friction of 0.01 N m in joint 2.
PLANTED = {"coulomb_friction": [0.0, 0.01, 0.0]}
#: Standard deviation of the white angle noise (degrees; radians in the file).
NOISE_DEG = 0.1
#: Angles are written rounded to 1e-7 rad (1e-4 of the noise sd): it halves
#: the files (to about 1.2 MB each) and changes nothing measurable.
DECIMALS = 7

REPO = Path(__file__).resolve().parents[1]


def make_record(freq: float) -> bp.Record:
    """The stand-in record at drive frequency ``freq`` (Hz)."""
    drive = bp.SquareWave(Q, freq, PHASE)
    times = np.round(np.arange(round(T_END / DT) + 1) * DT, 10)  # 0.07, not 0.07000000000000001
    record = bp.synthetic_record(MU, drive, times, noise_sd=np.deg2rad(NOISE_DEG),
                                 seed=SEEDS[freq], extensions=PLANTED, max_step=MAX_STEP)
    metadata = dict(record.metadata)
    metadata.update({
        "synthetic": "yes: a simulated stand-in for the unpublished reference measurements",
        "generator": "scripts/make_reference_data.py (bayespend)",
        "planted_effect": "coulomb_friction of 0.01 N m in joint 2, "
                          + json.dumps(PLANTED) + "; not in the baseline model",
        "noise": f"white Gaussian, sd {NOISE_DEG} deg = {np.deg2rad(NOISE_DEG):.6g} rad on every "
                 f"angle, seed {SEEDS[freq]}; angles rounded to 1e-{DECIMALS} rad",
        "simulation": f"bayespend fast simulator, steps of at most {MAX_STEP} s, "
                      f"rest at t = 0, sampled every {DT} s",
    })
    return dataclasses.replace(record, angles=np.round(record.angles, DECIMALS), metadata=metadata)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "data" / "reference",
                        help="output folder (default: data/reference in the repository)")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    for freq in SEEDS:
        path = args.out / f"reference_{freq:.1f}Hz.csv"
        bp.write_record(path, make_record(freq))
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
