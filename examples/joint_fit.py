"""Joint fit of the three drive frequencies; how much the extra records narrow each parameter.

The three shipped stand-in records of the reference experiment (0.4, 0.6 and
0.8 Hz, same rig) go into one ``LogPosterior`` as three ``Experiment``s: they
share ``mu`` and the noise sd, each has its own drive.  The same is fitted on
one record alone, and the Laplace sd of every parameter is compared::

    python examples/joint_fit.py --out out/joint              # about 1.5 min
    python examples/joint_fit.py --out out/quick --duration 20
    python examples/joint_fit.py a04.csv a06.csv a08.csv --freqs 0.4,0.6,0.8 --out out/mine

Three equally informative records would shrink every sd by 1/sqrt(3) = 0.58.
Records at different frequencies excite the rig differently, so some
parameters gain much more than that and some less.  Watch the residuals too:
one record's best mu can hide an effect the model lacks (the stand-ins have a
small Coulomb friction in joint 2) that a single mu for three drives cannot,
so the joint fit leaves residuals above the noise floor where the single fit
did not.

Writes into --out: joint_fit.json, single_fit.json, comparison.json (the
table printed at the end), sd_comparison.png, and with --steps > 0 also the
emcee chain of the joint posterior (chain.h5, summary.json).
"""

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

import bayespend as bp
from bayespend.data import datasets
from bayespend.data.noise_floor import noise_floor


def drive_of(record, q, freq, phase):
    """The forcing the record says drove it (tau columns or metadata), else a square wave."""
    return bp.forcing_from_record(record) or bp.SquareWave(q=q, freq=freq, phase=phase)


def report_fit(label, lp, result):
    print(f"{label}: F = {result.F:.5g} rad^2 over {lp.n_observations} residuals, noise sd "
          f"{np.rad2deg(result.sigma[0]):.4f} deg, {result.n_evaluations} simulations")
    for e, r in zip(lp.experiments, lp.residuals(result.theta)):
        rms = np.rad2deg(np.sqrt(np.mean(r**2, axis=0)))
        floor = np.rad2deg(noise_floor(e.record.angles, e.record.times))
        print(f"  {e.name:>6}: residual rms {np.array2string(rms, precision=4)} deg, "
              f"noise floor {np.array2string(floor, precision=4)} deg")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="*", type=Path,
                        help="records of one rig (CSV); default: the three shipped stand-ins")
    parser.add_argument("--freqs", default="0.4,0.6,0.8",
                        help="drive frequencies, one per record (used where a record's metadata "
                             "do not give its drive; default: 0.4,0.6,0.8)")
    parser.add_argument("--q", type=float, default=2.0, help="drive amplitude, N m (default: 2)")
    parser.add_argument("--phase", type=float, default=0.163, help="drive phase, rad (default: 0.163)")
    parser.add_argument("--single", type=int, default=2,
                        help="which record (1-based) to fit alone for the comparison (default: 2)")
    parser.add_argument("--duration", type=float, help="use only the first SECONDS of each record")
    parser.add_argument("--start-factor", type=float, default=1.2,
                        help="rough start = reference values times this (default: 1.2)")
    parser.add_argument("--steps", type=int, default=0,
                        help="also run emcee on the joint posterior for N steps (default: 0)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("out/joint_fit"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    clock = time.perf_counter()

    freqs = [float(f) for f in args.freqs.split(",")]
    if args.data:
        if len(freqs) != len(args.data):
            parser.error(f"--freqs gives {len(freqs)} frequencies for {len(args.data)} records")
        records = [bp.read_record(path) for path in args.data]
    else:
        records = [datasets.reference_record(f) for f in freqs]
    records = [r.select(end=args.duration) for r in records]
    drives = [drive_of(r, args.q, f, args.phase) for r, f in zip(records, freqs)]
    names = [f"{d.freq:g}Hz" if hasattr(d, "freq") else f"record{k + 1}"
             for k, d in enumerate(drives)]
    experiments = [bp.Experiment(r, d, name=n) for r, d, n in zip(records, drives, names)]
    for e in experiments:
        print(f"{e.name}: {e.record.n_samples} samples, {e.record.duration:g} s, {e.forcing!r}")
    start = bp.PAPER_PARAMS * args.start_factor

    # -- the joint fit: one mu, one noise sd, three drives ------------------------------------
    joint_lp = bp.LogPosterior(experiments)
    joint = bp.fit(joint_lp, start=start)
    joint.save(args.out / "joint_fit.json")
    report_fit("\njoint fit", joint_lp, joint)

    # -- one record alone ------------------------------------------------------------------------
    k = args.single - 1
    single_lp = bp.LogPosterior(experiments[k])
    single = bp.fit(single_lp, start=start)
    single.save(args.out / "single_fit.json")
    report_fit(f"single-record fit ({names[k]})", single_lp, single)

    # -- the comparison --------------------------------------------------------------------------
    sd_joint, sd_single = joint.sd, single.sd
    rows = {}
    print(f"\n{'':>6} {'joint':>10} {'sd joint':>10} {'sd ' + names[k]:>10} {'ratio':>7}")
    for name in joint_lp.names:
        ratio = sd_joint[name] / sd_single[name]
        rows[name] = {"joint": joint.values[name], "single": single.values[name],
                      "sd_joint": sd_joint[name], "sd_single": sd_single[name], "ratio": ratio}
        print(f"{name:>6} {joint.values[name]:10.4g} {sd_joint[name]:10.3g} "
              f"{sd_single[name]:10.3g} {ratio:7.3f}")
    ratios = np.array([rows[n]["ratio"] for n in joint_lp.mu_names])
    print(f"sd ratio joint / single over the 12 entries of mu: median {np.median(ratios):.2f}, "
          f"from {ratios.min():.2f} ({joint_lp.mu_names[int(np.argmin(ratios))]}) to "
          f"{ratios.max():.2f} ({joint_lp.mu_names[int(np.argmax(ratios))]}); "
          f"{len(records)} equally informative records would give {1 / np.sqrt(len(records)):.2f}")
    print("These are Laplace sds: they measure how well the records pin mu down under the "
          "model, not how far the model is from the rig (a missing effect biases mu by more "
          "than its sd).")

    result = {"records": [str(r.source) for r in records], "names": names,
              "single": names[k], "parameters": rows}

    # -- optional: emcee on the joint posterior --------------------------------------------------
    if args.steps > 0:
        from bayespend.sampling.posterior import summary
        from bayespend.sampling.sample import ShortChainWarning

        chain_path = args.out / "chain.h5"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ShortChainWarning)
            samples = bp.sample_from_fit(joint_lp, joint, seed=args.seed, n_steps=args.steps,
                                         backend_path=str(chain_path), progress=False)
        table = summary(bp.inference_data(joint_lp, samples, loglik_draws=50), tau=samples.tau)
        (args.out / "summary.json").write_text(json.dumps(table, indent=2))
        print(f"\nemcee on the joint posterior, {samples.n_steps} steps (max tau "
              f"{np.nanmax(samples.tau):.1f}): emcee sd / Laplace sd")
        for name in joint_lp.names:
            rows[name]["sd_emcee"] = table[name]["sd"]
            print(f"{name:>6} {table[name]['sd'] / sd_joint[name]:7.2f}")

    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 3.5), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(len(joint_lp.names))
    ax.bar(x, [rows[n]["ratio"] for n in joint_lp.names], color="tab:blue")
    ax.axhline(1 / np.sqrt(len(records)), color="k", ls="--", lw=0.8,
               label=f"1/sqrt({len(records)})")
    ax.axhline(1.0, color="0.6", lw=0.8)
    ax.set_xticks(x, joint_lp.names)
    ax.set_yscale("log")
    ax.set_ylabel(f"sd joint / sd {names[k]}")
    ax.legend(frameon=False)
    fig.savefig(args.out / "sd_comparison.png", dpi=100)

    result["seconds"] = time.perf_counter() - clock
    (args.out / "comparison.json").write_text(json.dumps(result, indent=2))
    print(f"\nwrote {args.out}/: joint_fit.json single_fit.json comparison.json sd_comparison.png"
          f"{' chain.h5 summary.json' if args.steps > 0 else ''} ({result['seconds']:.0f} s in all)")


if __name__ == "__main__":
    main()
