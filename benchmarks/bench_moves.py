"""Which emcee moves mix fastest on posteriors shaped like the pendulum's.

Two targets:

- ``gauss12``: a 12-D correlated Gaussian, covariance ``D R diag(lam) R^T D``
  with ``lam`` log-spaced over 1e-2..1e2 (condition number 1e4), ``R`` a
  seeded random rotation and ``D`` coordinate scales log-spaced over
  1e-3..1e3: the shape of the pendulum posterior in log-parameters near its
  mode (12 parameters, strong correlations, very different widths);
- ``banana2``: a curved 2-D target, ``x1 ~ N(0, 10**2)``,
  ``x2 + 0.03 (x1**2 - 100) ~ N(0, 1)`` (Haario et al.'s "moderately
  twisted" Gaussian; with 0.1, "strongly twisted", tau of every move keeps
  growing with the chain length up to 40 000 steps, so it cannot be
  measured in a benchmark's time).

Each move schedule runs ``--steps`` (gauss12) or ``--banana-steps``
(banana2, whose autocorrelation times are longer) steps of :class:`emcee.EnsembleSampler`
(vectorised, in memory) from exact draws of the target, so the chain is
stationary from the start; the first 10 % is dropped anyway.  Reported: the
acceptance fraction, the integrated autocorrelation time (emcee's
``get_autocorr_time(tol=0)``, in steps) as max and mean over the
parameters, the effective sample size ``ESS = walkers * kept steps / max
tau`` per 1000 log-posterior evaluations (the cost that matters when an
evaluation is a 100 s simulation) and per second of wall time (which on
these microsecond targets measures the moves' own overhead).  Means over
``--seeds`` seeds; the spread of max tau over seeds in brackets, and
``N/tau``, the shortest kept chain in units of its max tau (below 50 the
tau estimate is rough).

Run ``python benchmarks/bench_moves.py [--steps N] [--banana-steps N] [--seeds K]
[--walkers N] [--skip-banana] [--only NAME]``;
the table goes to stdout.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import emcee
import numpy as np
from emcee.moves import DEMove, DESnookerMove, KDEMove, StretchMove, WalkMove
from scipy.stats import special_ortho_group

N_DIM = 12
WALKERS = {"gauss12": 48, "banana2": 32}
BANANA_B = 0.03


class Gauss12:
    """Correlated 12-D Gaussian with condition number 1e4 and scales 1e-3..1e3."""

    def __init__(self, seed=7):
        rot = special_ortho_group.rvs(N_DIM, random_state=seed)
        lam = np.logspace(-2, 2, N_DIM)
        scales = np.logspace(-3, 3, N_DIM)
        self.cov = scales[:, None] * (rot @ np.diag(lam) @ rot.T) * scales[None, :]
        self.mean = np.linspace(-1, 1, N_DIM) * scales
        self.prec = np.linalg.inv(self.cov)
        self.chol = np.linalg.cholesky(self.cov)
        self.n_dim = N_DIM

    def __call__(self, x):
        d = x - self.mean
        return -0.5 * np.einsum("ki,ij,kj->k", d, self.prec, d)

    def draw(self, n, rng):
        return self.mean + rng.standard_normal((n, self.n_dim)) @ self.chol.T


class Banana2:
    """``x1 ~ N(0, 100)``, ``x2 + b (x1^2 - 100) ~ N(0, 1)`` with ``b = BANANA_B``."""

    n_dim = 2

    def __call__(self, x):
        x1, x2 = x[:, 0], x[:, 1]
        return -x1**2 / 200.0 - 0.5 * (x2 + BANANA_B * (x1**2 - 100.0)) ** 2

    def draw(self, n, rng):
        x1 = 10.0 * rng.standard_normal(n)
        x2 = rng.standard_normal(n) - BANANA_B * (x1**2 - 100.0)
        return np.column_stack([x1, x2])


def schedules():
    """Name -> fresh move schedule."""
    return {
        "StretchMove (emcee default)": lambda: [(StretchMove(), 1.0)],
        "DEMove": lambda: [(DEMove(), 1.0)],
        "DEMove 0.8 + DESnookerMove 0.2": lambda: [(DEMove(), 0.8), (DESnookerMove(), 0.2)],
        "StretchMove 0.5 + DEMove 0.5": lambda: [(StretchMove(), 0.5), (DEMove(), 0.5)],
        "WalkMove": lambda: [(WalkMove(), 1.0)],
        "KDEMove": lambda: [(KDEMove(), 1.0)],
    }


class Counted:
    def __init__(self, f):
        self.f, self.calls = f, 0

    def __call__(self, x):
        self.calls += len(x)
        return self.f(x)


def run(target, make_moves, n_walkers, n_steps, seed):
    rng = np.random.default_rng(seed)
    p0 = target.draw(n_walkers, rng)
    fn = Counted(target)
    sampler = emcee.EnsembleSampler(n_walkers, target.n_dim, fn, vectorize=True, moves=make_moves())
    sampler.random_state = np.random.RandomState(seed).get_state()
    t0 = time.perf_counter()
    sampler.run_mcmc(p0, n_steps, progress=False)
    wall = time.perf_counter() - t0
    burn = n_steps // 10
    tau = sampler.get_autocorr_time(discard=burn, tol=0)
    kept = n_steps - burn
    ess = n_walkers * kept / np.max(tau)
    evals = fn.calls * kept / n_steps
    return {
        "acc": float(np.mean(sampler.acceptance_fraction)),
        "tau_max": float(np.max(tau)),
        "tau_mean": float(np.mean(tau)),
        "ess_per_kev": 1000.0 * ess / evals,
        "ess_per_s": ess / (wall * kept / n_steps),
        "taus_long": kept / float(np.max(tau)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10000, help="steps on gauss12 (default 10000)")
    ap.add_argument("--banana-steps", type=int, default=40000,
                    help="steps on banana2, whose tau is longer (default 40000)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--walkers", type=int, default=None,
                    help=f"walkers on gauss12 (default {WALKERS['gauss12']}; at least 24)")
    ap.add_argument("--skip-banana", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated schedule names (or their first word, e.g. 'DEMove,StretchMove') to run")
    args = ap.parse_args(argv)

    print(f"emcee {emcee.__version__}, numpy {np.__version__}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores; {args.seeds} seeds, first 10 % dropped")
    if args.walkers is not None:
        WALKERS["gauss12"] = args.walkers
    targets = {"gauss12": (Gauss12(), args.steps), "banana2": (Banana2(), args.banana_steps)}
    if args.skip_banana:
        del targets["banana2"]
    for tname, (target, n_steps) in targets.items():
        n_walkers = WALKERS[tname]
        print(f"\n{tname}: {target.n_dim}-D, {n_walkers} walkers, {n_steps} steps")
        print(f"{'moves':32s} {'accept':>6s} {'max tau':>16s} {'mean tau':>8s} {'ESS/1e3 ev':>10s} {'ESS/s':>8s} {'N/tau':>6s}")
        for mname, make in schedules().items():
            if args.only and mname not in [n for n in schedules() if any(
                    part == n or n.startswith(part + " ") for part in args.only.split(","))]:
                continue
            try:
                rows = [run(target, make, n_walkers, n_steps, seed) for seed in range(1, args.seeds + 1)]
            except Exception as exc:  # e.g. KDEMove with fewer walkers than it needs
                print(f"{mname:32s} failed: {type(exc).__name__}: {str(exc)[:70]}", flush=True)
                continue
            m = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
            lo, hi = min(r["tau_max"] for r in rows), max(r["tau_max"] for r in rows)
            print(f"{mname:32s} {m['acc']:6.3f} {m['tau_max']:7.1f} [{lo:.0f}-{hi:.0f}] "
                  f"{m['tau_mean']:8.1f} {m['ess_per_kev']:10.1f} {m['ess_per_s']:8.0f} "
                  f"{min(r['taus_long'] for r in rows):6.0f}", flush=True)


if __name__ == "__main__":
    main()
