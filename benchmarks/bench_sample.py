"""Wall time from a data file to a posterior with ess_bulk >= 1000 for every parameter.

Two set-ups on the same synthetic reference record (100 s at 0.01 s, square
drive 2 N m at 0.4 Hz, 0.2 deg angle noise), in the same process:

- bayespend: read the file, fit from a start 25 % off every parameter
  (continuation + Nelder-Mead), walkers drawn from the Laplace covariance,
  the default moves, run in chunks until every parameter has ess_bulk >= 1000
  after the burn-in the autocorrelation time asks for;
- naive: the same optimum (its cost counted too), emcee's defaults (stretch
  move), 2 n_dim + 2 walkers started in a tiny ball (1e-4 in the sampling
  space) around the optimum, run in the same chunks to the same target.

Both use the same vectorised log posterior (batched simulation over the
cores), so the difference is the start and the moves.  The ratio of the two
times is what to compare across machines.

    python benchmarks/bench_sample.py [--target 1000] [--naive-cap 600] [--json FILE]
"""

import argparse
import json
import os
import tempfile
import time
import warnings

import numpy as np

import bayespend as bp
from bayespend.inference.fit import fit
from bayespend.inference.experiment import Experiment
from bayespend.inference.likelihood import LogPosterior
from bayespend.sampling.posterior import summary, to_inference_data
from bayespend.sampling.sample import ShortChainWarning, sample
from bayespend.sampling.workflow import sample_from_fit

CHUNK = 200


def min_ess(chain, log_prob, names, log_scale):
    """Smallest ess_bulk over the parameters after a burn-in of 2 max(tau)."""
    import emcee

    tau = emcee.autocorr.integrated_time(chain, tol=0)
    burn = min(int(np.ceil(2 * np.nanmax(tau))), chain.shape[0] // 2)
    idata = to_inference_data(chain, log_prob, names=names, burn=burn, thin=1,
                              log_scale=log_scale)
    table = summary(idata)
    return min(row["ess_bulk"] or 0.0 for row in table.values()), float(np.nanmax(tau)), burn


def run_bayespend(path, start, target):
    t0 = time.perf_counter()
    record = bp.read_record(path)
    lp = LogPosterior(Experiment(record, bp.SquareWave(2.0, 0.4, 0.163)))
    result = fit(lp, start)
    t_fit = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        backend = os.path.join(tmp, "chain.h5")
        samples = sample_from_fit(lp, result, seed=1, n_steps=CHUNK, backend_path=backend,
                                  progress=False)
        while True:
            ess, tau, burn = min_ess(samples.chain, samples.log_prob, lp.names, lp.log_scale)
            if ess >= target:
                break
            samples = sample(lp, None, n_steps=samples.n_steps + CHUNK, backend_path=backend, resume=True,
                             progress=False)
    return {"seconds": time.perf_counter() - t0, "fit_seconds": t_fit, "steps": samples.n_steps,
            "walkers": samples.chain.shape[1], "min_ess_bulk": ess, "max_tau": tau,
            "burn": burn, "moves": samples.moves, "fit": result, "lp": lp, "reached": True}


def run_naive(lp, result, fit_seconds, target, cap_seconds):
    import emcee

    t0 = time.perf_counter()
    rng = np.random.default_rng(2)
    n_walkers = 2 * lp.n_dim + 2
    initial = result.theta + 1e-4 * rng.standard_normal((n_walkers, lp.n_dim))
    sampler = emcee.EnsembleSampler(n_walkers, lp.n_dim, lp, vectorize=True)
    state = initial
    reached = False
    while time.perf_counter() - t0 < cap_seconds:
        state = sampler.run_mcmc(state, CHUNK, progress=False)
        ess, tau, burn = min_ess(sampler.get_chain(), sampler.get_log_prob(), lp.names,
                                 lp.log_scale)
        if ess >= target:
            reached = True
            break
    return {"seconds": time.perf_counter() - t0 + fit_seconds, "fit_seconds": fit_seconds,
            "steps": sampler.iteration, "walkers": n_walkers, "min_ess_bulk": ess,
            "max_tau": tau, "burn": burn, "moves": "emcee default (StretchMove a=2)",
            "reached": reached}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--target", type=float, default=1000.0, help="ess_bulk to reach")
    parser.add_argument("--naive-cap", type=float, default=600.0,
                        help="give up on the naive set-up after this many seconds")
    parser.add_argument("--json", help="also write the numbers here")
    args = parser.parse_args()
    warnings.simplefilter("ignore", ShortChainWarning)

    times = np.arange(10001) * 0.01
    drive = bp.SquareWave(2.0, 0.4, 0.163)
    record = bp.synthetic_record(bp.PAPER_PARAMS, drive, times, noise_sd=np.deg2rad(0.2), seed=1)
    start = bp.PAPER_PARAMS * (1 + 0.25 * np.random.default_rng(0).choice([-1.0, 1.0], 12))
    # Compile the kernels outside the timed region.
    bp.simulate_batch(np.stack([bp.PAPER_PARAMS] * 2), drive, times[:10])
    bp.simulate(bp.PAPER_PARAMS, drive, times[:10])
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "reference.csv")
        bp.write_record(path, record)
        ours = run_bayespend(path, start, args.target)
    print(f"bayespend: {ours['seconds']:.1f} s to min ess_bulk {ours['min_ess_bulk']:.0f} "
          f"({ours['steps']} steps); now the naive set-up (capped at {args.naive_cap:g} s) ...",
          flush=True)
    naive = run_naive(ours["lp"], ours["fit"], ours["fit_seconds"], args.target, args.naive_cap)
    print(f"Synthetic reference record (100 s, 0.2 deg noise), target ess_bulk >= {args.target:g} "
          f"for all {ours['lp'].n_dim} parameters; {os.cpu_count()} cores")
    print(f"{'set-up':<12}{'seconds':>9}{'fit s':>7}{'steps':>7}{'walkers':>8}{'max tau':>9}"
          f"{'min ess':>9}  moves")
    for label, r in (("bayespend", ours), ("naive", naive)):
        flag = "" if r["reached"] else "  (target not reached: capped)"
        print(f"{label:<12}{r['seconds']:9.1f}{r['fit_seconds']:7.1f}{r['steps']:7d}"
              f"{r['walkers']:8d}{r['max_tau']:9.1f}{r['min_ess_bulk']:9.0f}  {r['moves']}{flag}")
    ratio = naive["seconds"] / ours["seconds"]
    bound = "" if naive["reached"] else " at least"
    print(f"naive / bayespend:{bound} {ratio:.1f}x")
    checks = [("bayespend within 3 minutes", ours["seconds"] <= 180.0),
              ("at least 2x faster than naive", ratio >= 2.0)]
    for label, ok in checks:
        print(f"  {'PASS' if ok else 'FAIL'}  {label}")
    if args.json:
        keep = ("seconds", "fit_seconds", "steps", "walkers", "max_tau", "min_ess_bulk", "burn",
                "moves", "reached")
        with open(args.json, "w") as handle:
            json.dump({"bayespend": {k: ours[k] for k in keep},
                       "naive": {k: naive[k] for k in keep}, "ratio": ratio}, handle, indent=2)
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
