"""Fit one record of the driven triple pendulum: optimum, Laplace sd, a short emcee run.

By default the shipped synthetic stand-in of the reference experiment at 0.6 Hz
(``bayespend.data.datasets.reference_record(0.6)``: square drive q = 2 N m, phase
0.163 rad, 300 s at 100 Hz, angle noise 0.1 deg).  Any record in the bayespend
CSV format can be given instead::

    python examples/fit_one_record.py --out out/fit_one                 # about 6 min
    python examples/fit_one_record.py --out out/quick --duration 20 --steps 40
    python examples/fit_one_record.py my_run.csv --freq 0.5 --out out/my_run

Steps: read the record (and, where its metadata say, the drive), build the
log posterior (Gaussian angle noise with one shared sd, log-uniform priors a
factor of 10 either side of the reference values), find the optimum of
F(mu) = sum of squared angle deviations from a rough start, read the Laplace
(curvature) sd there, run emcee from the optimum, summarise the chain, plot.

Writes into --out: fit.json, chain.h5, posterior.nc, summary.json,
result.json (the table printed at the end), corner.png, predictive.png,
residuals.png.
"""

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.data import datasets
from bayespend.analysis.identifiability import run_length_warning
from bayespend.sampling.posterior import save, summary
from bayespend.analysis.residuals import analyse_residuals
from bayespend.sampling.sample import ShortChainWarning


def drive_of(record, q, freq, phase):
    """The forcing the record says drove it (tau columns or metadata), else a square wave."""
    return bp.forcing_from_record(record) or bp.SquareWave(q=q, freq=freq, phase=phase)


def reference_values(record):
    """The mu a synthetic record was made with (its metadata), else None."""
    try:
        return bp.params_from_dict(json.loads(record.metadata["mu"]))
    except (KeyError, ValueError, TypeError):
        return None


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", type=Path,
                        help="record (CSV); default: the shipped stand-in at --freq Hz")
    parser.add_argument("--freq", type=float, default=0.6,
                        help="which shipped stand-in (0.4, 0.6, 0.8), and the drive frequency "
                             "of a record whose metadata do not give its drive (default: 0.6)")
    parser.add_argument("--q", type=float, default=2.0, help="drive amplitude, N m (default: 2)")
    parser.add_argument("--phase", type=float, default=0.163, help="drive phase, rad (default: 0.163)")
    parser.add_argument("--duration", type=float, help="fit only the first SECONDS of the record")
    parser.add_argument("--start-factor", type=float, default=1.2,
                        help="rough start = reference values times this (default: 1.2)")
    parser.add_argument("--steps", type=int, default=500, help="emcee steps (default: 500)")
    parser.add_argument("--walkers", type=int, help="emcee walkers (default: 4 per parameter)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/fit_one_record"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()

    # -- the data ------------------------------------------------------------------------
    record = bp.read_record(args.data) if args.data else datasets.reference_record(args.freq)
    record = record.select(end=args.duration)
    drive = drive_of(record, args.q, args.freq, args.phase)
    truth = reference_values(record)
    print(f"record: {record.source or 'shipped stand-in'}")
    print(f"  {record.n_samples} samples, {record.duration:g} s, drive {drive!r}")

    # -- the optimum and the Laplace approximation ---------------------------------------
    lp = bp.LogPosterior(bp.Experiment(record, drive))
    start = bp.PAPER_PARAMS * args.start_factor
    result = bp.fit(lp, start=start)
    result.save(args.out / "fit.json")
    sd = result.sd
    print(f"\noptimum: F = {result.F:.5g} rad^2 over {lp.n_observations} residuals, noise sd "
          f"{np.rad2deg(result.sigma[0]):.4f} deg, {result.n_evaluations} simulations "
          f"({'converged' if result.converged else result.message}), "
          f"{time.perf_counter() - clock:.0f} s")

    # -- emcee from the optimum -----------------------------------------------------------
    chain_path = args.out / "chain.h5"  # a new run overwrites it; resume=True would continue it
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ShortChainWarning)  # said below, in one line
        samples = bp.sample_from_fit(lp, result, n_walkers=args.walkers, seed=args.seed,
                                     n_steps=args.steps, backend_path=str(chain_path),
                                     progress=False)
    idata = bp.inference_data(lp, samples)
    save(idata, args.out / "posterior.nc")
    table = summary(idata, tau=samples.tau)
    (args.out / "summary.json").write_text(json.dumps(table, indent=2))
    print(f"emcee: {samples.n_steps} steps of {samples.n_walkers} walkers, acceptance "
          f"{np.mean(samples.acceptance_fraction):.2f}, max tau {np.nanmax(samples.tau):.1f} steps, "
          f"{time.perf_counter() - clock:.0f} s")
    note = run_length_warning(samples.tau, samples.n_steps, names=lp.names)
    if note:
        print(f"  note: {note}")

    # -- the table -------------------------------------------------------------------------
    rows = {}
    print(f"\n{'':>6} {'reference':>10} {'optimum':>10} {'Laplace sd':>10} {'emcee mean':>10} "
          f"{'emcee sd':>10} {'(opt-ref)/sd':>12}")
    for i, name in enumerate(lp.names):
        ref = truth[i] if truth is not None and i < truth.size else None
        row = {"reference": ref, "optimum": result.values[name], "laplace_sd": sd[name],
               "emcee_mean": table[name]["mean"], "emcee_sd": table[name]["sd"]}
        row["z"] = None if ref is None else (row["optimum"] - ref) / row["laplace_sd"]
        rows[name] = row
        cells = [ref, row["optimum"], row["laplace_sd"], row["emcee_mean"], row["emcee_sd"]]
        text = " ".join("         -" if v is None else f"{v:10.4g}" for v in cells)
        print(f"{name:>6} {text} {'' if row['z'] is None else format(row['z'], '12.1f')}")
    if truth is not None:
        worst = max((abs(rows[n]["z"]), n) for n in lp.mu_names)
        print(f"largest distance of the optimum from the values the record was made with: "
              f"{worst[0]:.1f} Laplace sd ({worst[1]}).  Several sd means the model misses "
              "something the record has (or the noise is not white): the optimum is then the "
              "best mu of this model, not the true one.")

    # -- residuals against the noise floor ---------------------------------------------------
    predicted, _ = lp.predict(result.theta[None, :])
    residual = record.angles - predicted[0][0]
    torque = (None if isinstance(drive, bp.NoForcing)
              else drive.joint_torques(record.times, record.n_links)[:, 0])
    res = analyse_residuals(record.times, residual, record_angles=record.angles,
                            angles_sim=predicted[0][0], drive=torque,
                            drive_freq=getattr(drive, "freq", None))
    print("\nresiduals against the noise floor (estimated from the record alone):")
    for line in res.findings:
        print(f"  {line}")

    # -- plots -----------------------------------------------------------------------------------
    from bayespend.report.posterior_plots import plot_corner
    from bayespend.report.record_plots import plot_predictive
    from bayespend.report.residual_plots import plot_residuals

    draws = samples.flat_samples()
    natural = np.where(lp.log_scale, np.exp(draws), draws)
    truths = None
    if truth is not None:
        truths = [truth[lp.mu_names.index(n)] if n in lp.mu_names else None for n in lp.names]
    plot_corner(natural, lp.names, truths=truths).savefig(args.out / "corner.png", dpi=80)
    rng = np.random.default_rng(args.seed)
    pick = draws[rng.choice(draws.shape[0], size=min(40, draws.shape[0]), replace=False)]
    bands, ok = lp.predict(pick)
    window = (max(record.times[0], record.times[-1] - 20.0), record.times[-1])
    plot_predictive(record, best=predicted[0][0], bands=bands[0][ok],
                    t_window=window).savefig(args.out / "predictive.png", dpi=100)
    plot_residuals(record, residual, noise_floor=res.noise_floor).savefig(
        args.out / "residuals.png", dpi=100)

    out = {"record": str(record.source), "duration": record.duration, "drive": drive.to_dict(),
           "F": result.F, "sigma": float(result.sigma[0]), "converged": bool(result.converged),
           "n_steps": int(samples.n_steps), "n_walkers": int(samples.n_walkers),
           "discrepancy_detected": bool(res.discrepancy_detected),
           "residual_rms": res.residual_rms.tolist(), "noise_floor": res.noise_floor.tolist(),
           "parameters": rows, "seconds": time.perf_counter() - clock}
    (args.out / "result.json").write_text(json.dumps(out, indent=2))
    print(f"\nwrote {args.out}/: fit.json chain.h5 posterior.nc summary.json result.json "
          f"corner.png predictive.png residuals.png ({out['seconds']:.0f} s in all)")


if __name__ == "__main__":
    main()
