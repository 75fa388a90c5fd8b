"""Diagnose a record: what does the model get wrong, and which extension explains it?

    python examples/diagnose_record.py --out out/diagnose              # shipped 0.6 Hz stand-in
    python examples/diagnose_record.py --real --out out/diagnose-real  # real triple free swing

The stand-in has a Coulomb friction in joint 2 planted in it (data/README.md);
the diagnosis should name it with its value.  The real recording is a free
swing: its mu is determined only up to a common factor, so M1 is held at an
arbitrary value (11.02) -- the other entries are then in units of M1/11.02.
"""

import argparse
import time

import bayespend as bp
from bayespend.report.pages import write_diagnosis


def stand_in(duration):
    record = bp.reference_record(0.6).select(end=duration)
    return bp.LogPosterior(bp.Experiment(record, bp.SquareWave(2.0, 0.6, 0.163)))


def real_free_swing(duration, every):
    record = bp.real_record(3).select(end=duration, every=every)
    # Initial state read off the record (its rates are the data's own
    # denoised ones); the scale fixed through M1.
    return bp.LogPosterior(bp.Experiment(record, bp.NoForcing(), initial_state="record"),
                           fixed={"M1": 11.02})


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/diagnose")
    parser.add_argument("--real", action="store_true", help="the real triple free swing")
    parser.add_argument("--duration", type=float, help="seconds of record (60 / 5 by default)")
    parser.add_argument("--every", type=int, default=10,
                        help="keep every n-th sample of the 1 kHz real record (default 10)")
    parser.add_argument("--candidates", help="extensions to try (default: all)")
    args = parser.parse_args()

    if args.real:
        lp = real_free_swing(args.duration or 5.0, args.every)
    else:
        lp = stand_in(args.duration or 60.0)
    start = time.perf_counter()
    diagnosis = bp.diagnose(lp, candidates=args.candidates, seed=0, progress=True)
    written = write_diagnosis(args.out, lp, diagnosis)
    print("\n".join(diagnosis.summary_lines()))
    print(f"\n{time.perf_counter() - start:.0f} s; wrote {written['summary']} and "
          f"{written['diagnosis']}")


if __name__ == "__main__":
    main()
