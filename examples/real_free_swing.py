"""Fit the real triple pendulum's free swing and ask what the recording determines.

The recording (``bayespend.data.datasets.real_record(3)``, MultiArm-Pendulum
benchmark, MIT licence) is a real three-link pendulum released and left to
swing, angles logged at 1 kHz by optical encoders.  No torque acts on it::

    python examples/real_free_swing.py --out out/real               # about 15 s
    python examples/real_free_swing.py --out out/quick --duration 2 --second-start -1
    python examples/real_free_swing.py --out out/real10 --duration 10 --fix B1=0.0165

Why one parameter must be fixed: with no forcing the equations of motion

    M(psi) psi'' + N(psi) psi'^2 + C psi' + p(psi) = 0

are homogeneous in mu = [B, N, M, c]: multiplying every entry by the same
factor s leaves the motion unchanged.  A free swing therefore determines mu
only up to a common factor (only ratios such as B1/M1, in s^2, are
measured).  A known forcing amplitude would fix the scale; here it is fixed
by holding one entry at a chosen value (M1 = 1 by default, so every entry is
"in units of M1").  Ratios such as the joint spacings l1 = g N12/M2 =
g N13/M3 and l2 = g N23/M3 do not depend on that choice.

Steps: subsample (every 10th sample = 100 Hz), keep the first seconds, read
the initial state (angles and the recording's denoised rates) off the record,
fit, identifiability from draws of the Laplace approximation, the physical
reading, the residuals against the encoder noise floor, and the same fit on a
later stretch of the swing (how far the values move is a better measure of
what is known than the Laplace sd, which assumes the model is right).

Writes into --out: fit.json, identifiability.json, identifiability.md,
result.json, fit.png, residuals.png.
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.data import datasets
from bayespend.inference.laplace import fisher_information
from bayespend.analysis.identifiability import analyse, laplace_draws
from bayespend.analysis.residuals import analyse_residuals


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0,
                        help="seconds of the recording to fit (default: 5)")
    parser.add_argument("--every", type=int, default=10,
                        help="keep every N-th sample of the 1 kHz recording (default: 10)")
    parser.add_argument("--fix", default="M1=1.0", metavar="NAME=VALUE",
                        help="the entry of mu held fixed to set the scale (default: M1=1.0)")
    parser.add_argument("--second-start", type=float, default=10.0, metavar="SECONDS",
                        help="also fit the stretch starting here, to see how much the fitted "
                             "values move between stretches of one swing (negative: skip; "
                             "default: 10)")
    parser.add_argument("--draws", type=int, default=20000,
                        help="draws from the Laplace approximation (default: 20000)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/real_free_swing"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()
    fix_name, _, fix_value = args.fix.partition("=")
    fix_name, fix_value = fix_name.strip(), float(fix_value)
    if fix_name not in bp.PARAM_NAMES:
        parser.error(f"--fix: {fix_name!r} is not one of {', '.join(bp.PARAM_NAMES)}")

    # -- the recording ---------------------------------------------------------------------------
    full = datasets.real_record(3)
    record = full.select(0.0, args.duration, every=args.every)
    print(f"recording: {full.n_samples} samples at {1 / full.sample_interval:.0f} Hz, "
          f"{full.duration:.1f} s; fitting {record.n_samples} samples "
          f"({1 / record.sample_interval:.0f} Hz), the first {record.duration:g} s")
    swing = np.rad2deg(np.ptp(record.angles, axis=0))
    print(f"  peak-to-peak swing of the links: {np.array2string(swing, precision=1)} deg")

    # -- the scale degeneracy, shown by simulation --------------------------------------------
    experiment = bp.Experiment(record, bp.NoForcing(), initial_state="record")
    y0 = bp.inference.experiment.state_from_record(record)
    base = bp.simulate(bp.PAPER_PARAMS, None, record.times, y0=y0)
    scaled = bp.simulate(3.0 * bp.PAPER_PARAMS, None, record.times, y0=y0)
    gap = np.rad2deg(np.max(np.abs(base.angles - scaled.angles)))
    print(f"free swing with mu and with 3 mu: largest difference {gap:.2g} deg -- the same "
          "motion, so one entry of mu is fixed: "
          f"{fix_name} = {fix_value:g} (everything else is then in units set by it)")

    # -- the fit ----------------------------------------------------------------------------------
    # A rough start: the reference rig's mu rescaled so that the fixed entry has its value.
    # It also centres the default log-uniform priors (a factor 10 either side).
    start = bp.PAPER_PARAMS * fix_value / bp.PAPER_PARAMS[bp.PARAM_NAMES.index(fix_name)]
    lp = bp.LogPosterior(experiment, start=start, fixed={fix_name: fix_value})
    result = bp.fit(lp)
    result.save(args.out / "fit.json")
    sd = result.sd
    print(f"\nfit: F = {result.F:.4g} rad^2, residual sd {np.rad2deg(result.sigma[0]):.3f} deg, "
          f"{result.n_evaluations} simulations, {time.perf_counter() - clock:.0f} s")
    for name in lp.names:
        low, high = lp.priors[name].bounds()
        edge = ""
        if not (low * 1.01 < result.values[name] < high / 1.01):
            edge = "  (at an edge of its prior: the data want it further out, or cannot see it)"
        print(f"  {name:>5} = {result.values[name]:.4g} +- {sd[name]:.2g}{edge}")
    print(f"  {bp.check_realisable(result.mu).message}")

    # -- identifiability ---------------------------------------------------------------------------
    draws = laplace_draws(result, args.draws, seed=args.seed)
    ident = analyse(draws, lp, fisher=fisher_information(lp, result.theta))
    (args.out / "identifiability.json").write_text(json.dumps(ident.to_dict(), indent=2))
    (args.out / "identifiability.md").write_text("\n".join(ident.summary_lines()) + "\n")
    print("\nidentifiability (draws from the Laplace approximation):")
    for kind in bp.analysis.identifiability.CLASSES:
        members = [n for n in ident.names if ident.classes[n] == kind]
        print(f"  {kind.replace('_', ' '):>16}: {', '.join(members) or '-'}")
    print(f"  stiffest combination: {ident.directions[0].label} (sd {ident.directions[0].rel_sd:.2g})")
    print(f"  sloppiest combination: {ident.sloppiest.label} (sd {ident.sloppiest.rel_sd:.2g})")
    print(f"  scale: {'DEGENERATE' if ident.scale_degenerate else 'fixed'} -- {ident.scale_reason}")

    # -- the physical reading ----------------------------------------------------------------------
    phys = ident.physical
    print("\nphysical reading (94 % intervals; independent of the fixed scale):")
    for key, what in (("l1[12]", "l1 = g N12/M2"), ("l1[13]", "l1 = g N13/M3"),
                      ("l2[23]", "l2 = g N23/M3")):
        row = phys[key]
        print(f"  {what}: {100 * row['mean']:.2f} cm [{100 * row['hdi_3%']:.2f}, "
              f"{100 * row['hdi_97%']:.2f}]")
    c = ident.constraint
    print(f"  the two values of l1 differ by {100 * abs(1 - phys['l1[12]']['mean'] / phys['l1[13]']['mean']):.1f} %; "
          f"{c['expression']} = {c['mean']:.3g} s^2 [{c['hdi_3%']:.3g}, {c['hdi_97%']:.3g}]"
          f"{'' if c['covers_zero'] else ' (excludes 0 at these sds -- see the caveat below)'}")
    for i in (1, 2, 3):
        print(f"  B{i}/M{i} = {result.mu[i - 1] / result.mu[5 + i]:.4g} s^2 "
              f"(equivalent simple-pendulum length g B{i}/M{i} = "
              f"{100 * bp.GRAVITY * result.mu[i - 1] / result.mu[5 + i]:.1f} cm)")
    print("  not given by any mu: the masses, centre-of-mass positions and inertias one by one.")

    # -- residuals against the noise floor ---------------------------------------------------------
    predicted, _ = lp.predict(result.theta[None, :])
    residual = record.angles - predicted[0][0]
    res = analyse_residuals(record.times, residual, record_angles=record.angles,
                            angles_sim=predicted[0][0])
    print("\nresiduals against the encoder noise floor (estimated from the record alone):")
    for i in range(3):
        print(f"  psi{i + 1}: rms {np.rad2deg(res.residual_rms[i]):.3f} deg, noise floor "
              f"{np.rad2deg(res.noise_floor[i]):.4f} deg ({res.excess[i]:.0f}x)")
    print(f"  {res.findings[-1]}")
    print("caveat: the likelihood treats that misfit as white noise, but it is smooth model "
          "error; the Laplace sds above are therefore far too small as error bars.  They say "
          "which directions the data pin down, not how close this mu is to the rig.")

    # -- a second stretch of the same swing ---------------------------------------------------------
    second = None
    if args.second_start >= 0:
        later = full.select(args.second_start, args.second_start + args.duration, every=args.every)
        lp_later = bp.LogPosterior(bp.Experiment(later, bp.NoForcing(), initial_state="record"),
                                   start=start, fixed={fix_name: fix_value})
        result_later = bp.fit(lp_later)
        print(f"\nthe stretch from {later.times[0]:g} to {later.times[-1]:g} s, fitted the same way "
              f"(residual sd {np.rad2deg(result_later.sigma[0]):.3f} deg):")
        second = {"start": float(later.times[0]), "mu": bp.params_to_dict(result_later.mu)}
        for key in ("l1[12]", "l1[13]", "l2[23]"):
            a = bp.recoverable_combinations(result.mu)[key]
            b = bp.recoverable_combinations(result_later.mu)[key]
            second[key] = b
            print(f"  {key}: {100 * a:.2f} cm from the first stretch, {100 * b:.2f} cm from this one")
        moved = max(abs(result_later.values[n] - result.values[n]) / np.hypot(sd[n], result_later.sd[n])
                    for n in lp.mu_names if n in lp.names)
        print(f"  the entries of mu move by up to {moved:.0f} combined Laplace sd between the stretches: "
              "the spread between stretches, not the sd, measures what is known")

    # -- plots -------------------------------------------------------------------------------------
    from bayespend.report.record_plots import plot_record
    from bayespend.report.residual_plots import plot_residuals

    fitted = bp.simulate(result.mu, None, record.times, y0=y0)
    plot_record(record, simulation=fitted).savefig(args.out / "fit.png", dpi=100)
    plot_residuals(record, residual, noise_floor=res.noise_floor).savefig(
        args.out / "residuals.png", dpi=100)

    out = {"duration": record.duration, "n_samples": record.n_samples, "fixed": {fix_name: fix_value},
           "mu": bp.params_to_dict(result.mu), "sd": sd, "F": result.F,
           "l1_from_N12_M2": phys["l1[12]"]["mean"], "l1_from_N13_M3": phys["l1[13]"]["mean"],
           "l2_from_N23_M3": phys["l2[23]"]["mean"], "classes": ident.classes,
           "scale_degenerate": ident.scale_degenerate, "scale_gap_deg": gap,
           "residual_rms": res.residual_rms.tolist(), "noise_floor": res.noise_floor.tolist(),
           "second_stretch": second, "seconds": time.perf_counter() - clock}
    (args.out / "result.json").write_text(json.dumps(out, indent=2))
    print(f"\nwrote {args.out}/: fit.json identifiability.json identifiability.md result.json "
          f"fit.png residuals.png ({out['seconds']:.0f} s in all)")


if __name__ == "__main__":
    main()
