"""Speed of the least-squares fit (bayespend.fit), against SciPy's own loop.

The record: the triple pendulum with :data:`bayespend.PAPER_PARAMS`, driven
by the square torque ``2 sign(sin(2 pi f t + 0.163))`` N m in joint 1 at
0.6 Hz, 60 s every 10 ms with 0.1 deg of white angle noise; the start has
every entry of mu off by a factor up to 1.1 (seeded).  Measured, in one
process, median of ``--repeats`` after a warm-up:

- :func:`bayespend.fit` with Levenberg-Marquardt on the whole record (no
  continuation, no final Nelder-Mead): the Jacobian's point and its shifted
  copies run as one batch of simulations, in the kernel's lanes;
- the baseline a competent user would write: :func:`scipy.optimize.least_squares`
  (``method="lm"``, the same ``diff_step`` and the same log coordinates) on
  residuals from :func:`bayespend.simulate`, one simulation per call.

Both reach the same optimum (their F is printed); the ratio is the speed-up.
Run ``python benchmarks/bench_fit.py [--repeats N] [--json FILE]``.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
from scipy.optimize import least_squares

import bayespend as bp
from timing import machine, median_time

Q, FREQ, PHASE = 2.0, 0.6, 0.163
DURATION, DT = 60.0, 0.01
NOISE_DEG = 0.1
START_SPREAD = 0.1
SEED = 20261222


def baseline(record, forcing, start):
    """``least_squares`` on log mu, one ``bp.simulate`` per residual vector."""
    def residuals(z):
        run = bp.simulate(np.exp(z), forcing, record.times)
        if not run.success:
            return np.full(record.angles.size, 10.0)
        return (record.angles - run.angles).ravel()

    res = least_squares(residuals, np.log(start), method="lm", diff_step=1e-5)
    return float(np.sum(res.fun ** 2))


def run(repeats):
    forcing = bp.SquareWave(Q, FREQ, PHASE)
    times = np.arange(round(DURATION / DT) + 1) * DT
    record = bp.synthetic_record(bp.PAPER_PARAMS, forcing, times,
                                 noise_sd=np.deg2rad(NOISE_DEG), seed=SEED)
    rng = np.random.default_rng(SEED)
    start = np.array(bp.PAPER_PARAMS) * np.exp(rng.uniform(-1, 1, 12) * np.log1p(START_SPREAD))
    lp = bp.LogPosterior(bp.Experiment(record, forcing))
    start_values = dict(zip(bp.PARAM_NAMES, start))

    def ours():
        return bp.fit(lp, start_values, continuation=False, final_nelder_mead=False).F

    print("warming up ...", file=sys.stderr, flush=True)
    ours(), baseline(record, forcing, start)
    t_ours, f_ours = median_time(ours, repeats)
    t_base, f_base = median_time(lambda: baseline(record, forcing, start), repeats)
    return {"machine": machine(), "repeats": repeats,
            "bayespend_fit_s": t_ours, "bayespend_F": f_ours,
            "scipy_loop_s": t_base, "scipy_loop_F": f_base, "speedup": t_base / t_ours}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="timed calls of each (median)")
    parser.add_argument("--json", help="also write the numbers to this file")
    args = parser.parse_args(argv)
    out = run(args.repeats)
    print(f"bayespend.fit (LM, batched Jacobian): {out['bayespend_fit_s']:.2f} s, "
          f"F = {out['bayespend_F']:.6g} rad^2")
    print(f"least_squares over bp.simulate:       {out['scipy_loop_s']:.2f} s, "
          f"F = {out['scipy_loop_F']:.6g} rad^2")
    print(f"speed-up: {out['speedup']:.2f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
