"""The main job: the whole workflow on the shipped records, into one folder.

``bayespend demo --out DIR`` (or :func:`run_demo`) takes the synthetic
stand-in for the reference experiment (0.4, 0.6 and 0.8 Hz, see
``data/README.md``) and

1. fits the 12 parameters jointly to the three records from a rough start
   (every entry of the reference mu off by up to 25 %);
2. samples the posterior with emcee from the optimum;
3. writes the identifiability report (``DIR/posterior/``);
4. diagnoses the misfit (``DIR/diagnosis/``): the stand-in has a Coulomb
   friction in joint 2 that the baseline model lacks;
5. samples the extended model, when a cause is named, for the posterior of
   its coefficient;
6. redraws the reference study's response figure at 0.6 Hz over [200, 300] s;

and writes ``DIR/report.html``, one self-contained page with every figure
and table of the run (:mod:`bayespend.report.html`), and ``DIR/summary.md``,
a Markdown summary that links the files of the subfolders.  Because the
stand-in is synthetic, the pages compare every estimate with the truth.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np

from ..data.datasets import REFERENCE_FREQUENCIES, reference_record
from ..analysis.discrepancy import diagnose
from ..inference.fit import fit
from ..model.forcing import SquareWave
from ..inference.experiment import Experiment
from ..inference.likelihood import LogPosterior
from ..model.parameters import PAPER_PARAMS, PARAM_NAMES, params_to_dict
from ..report.chaos_plots import plot_reference_response
from ..report.discrepancy_sections import diagnosis_sections
from ..report.pages import write_diagnosis, write_report
from ..report.run_sections import display_unit, fit_section, posterior_sections
from ..report.html import Bullets, Image, Section, write_page
from .._io import atomic_write
from .identity import run_identity
from .rundir import RunFolder
from ..sampling.sample import ShortChainWarning
from ..simulation.simulate import COMPILING_NOTICE, prepare_kernels, simulate

__all__ = ["PLANTED", "QUICK", "run_demo"]

#: The stand-in's drive: square, q = 2 N m in joint 1, phase 0.163 rad.
Q, PHASE = 2.0, 0.163
#: What data/reference was made with (scripts/make_reference_data.py), for
#: comparing the estimates with the truth.
PLANTED = {"coulomb_friction[2]": 0.01}
#: ``bayespend demo --quick``: every stage, on 20 s of each record with short
#: chains (about a minute after the compilation).  CI runs the demo so before
#: its tests (.ci/run), and tests/test_demo.py runs it so when CI has not.
QUICK = {"duration": 20.0, "n_steps": 40, "extended_steps": 20}
#: Spread of the rough start: each entry of mu off by a factor up to 1.25.
START_SPREAD = 0.25


def _say(progress, text):
    if progress:
        print(text, file=sys.stderr, flush=True)


def _records(duration):
    out = []
    for freq in REFERENCE_FREQUENCIES:
        out.append((freq, reference_record(freq).select(end=duration)))
    return out


def _sample(folder, lp, fit_result, n_steps, seed, progress, notes):
    with warnings.catch_warnings(record=True) as caught:
        # A demo's chain is short on purpose; the warning goes on the page.
        warnings.simplefilter("always", ShortChainWarning)
        samples, table = folder.sample(lp, fit_result, seed=seed, n_steps=n_steps,
                                       progress=progress)
    if table is None:  # interrupted: the chain is kept, nothing after it makes sense
        raise KeyboardInterrupt
    notes += [f"{folder.path.name}: {w.message}" for w in caught
              if issubclass(w.category, ShortChainWarning)]
    return samples, table


def run_demo(out_dir="bayespend-demo", *, duration=60.0, n_steps=300, extended_steps=80,
             seed=0, progress=True, force=False, command=None) -> dict:
    """Fit, sample, report and diagnose the shipped stand-in records.

    Parameters
    ----------
    out_dir : path-like
        Created if missing; an earlier demo's files in it are replaced.  A
        folder that holds another kind of run is refused.
    duration : float
        Seconds of each record used (the records hold 300 s).
    n_steps : int
        emcee steps of the baseline posterior.
    extended_steps : int
        emcee steps of the extended model; 0 skips it.
    seed : int
        Of the rough start, the walkers and the Laplace draws.
    progress : bool
        Stage messages and progress bars on stderr.
    force : bool
        Write into a folder that holds another kind of run all the same.
    command : sequence of str, optional
        The command line, for the page's record of what was run.

    Returns
    -------
    dict
        What was written, name -> path; ``"page"`` is the page to open,
        ``"summary"`` the Markdown summary.
    """
    if not duration > 2.0:
        raise ValueError(f"duration must exceed 2 s, got {duration!r}")
    if int(n_steps) != n_steps or n_steps < 10:
        raise ValueError(f"n_steps must be an integer of at least 10, got {n_steps!r}")
    out = Path(out_dir)
    timings = {}
    clock = time.perf_counter()
    records = _records(duration)
    lp = LogPosterior([Experiment(r, SquareWave(Q, f, PHASE), name=f"{f:.1f}Hz")
                       for f, r in records])
    folder = RunFolder(out)
    identity = run_identity("demo", lp, settings={
        "duration": float(duration), "n_steps": int(n_steps),
        "extended_steps": int(extended_steps), "seed": seed}, command=command)
    folder.prepare(identity, force=force)
    folder.write_identity(identity)
    prepare_kernels(notice=lambda: _say(progress, COMPILING_NOTICE))
    rng = np.random.default_rng(seed)
    start = PAPER_PARAMS * np.exp(rng.uniform(-1, 1, PAPER_PARAMS.size) * np.log1p(START_SPREAD))
    _say(progress, f"[1/5] fitting 12 parameters to {len(records)} records of {duration:g} s "
                   "from a rough start ...")
    fit_result = fit(lp, params_to_dict(start), progress=progress)
    folder.save_fit(fit_result, lp)
    timings["fit"] = time.perf_counter() - clock

    clock = time.perf_counter()
    _say(progress, f"[2/5] sampling the posterior ({n_steps} steps) ...")
    notes = []
    samples, table = _sample(folder, lp, fit_result, n_steps, seed, progress, notes)
    timings["sample"] = time.perf_counter() - clock

    clock = time.perf_counter()
    _say(progress, "[3/5] identifiability report ...")
    written = write_report(out / "posterior", lp, samples.chain, burn=samples.burn_in,
                           thin=samples.thin, fit_result=fit_result, summary_table=table,
                           tau=samples.tau, page=False)
    timings["report"] = time.perf_counter() - clock

    clock = time.perf_counter()
    _say(progress, "[4/5] diagnosing the misfit ...")
    diagnosis = diagnose(lp, fit_result, seed=seed, progress=progress)
    written.update({f"diagnosis_{k}": v
                    for k, v in write_diagnosis(out / "diagnosis", lp, diagnosis,
                                                page=False).items()})
    timings["diagnosis"] = time.perf_counter() - clock

    extended_table = None
    cause = diagnosis.named
    if cause is not None and extended_steps:
        clock = time.perf_counter()
        _say(progress, f"[5/5] sampling the model with {cause.parameter} free "
                       f"({extended_steps} steps) ...")
        extended = RunFolder(out / "extended")
        extended_identity = run_identity("sample", diagnosis.extended,
                                         settings={"demo": str(out.resolve())})
        # The demo's own subfolder: an earlier demo's chain there is replaced.
        extended.prepare(extended_identity, force=True)
        extended.save_fit(cause.refit, diagnosis.extended)
        extended.write_identity(extended_identity)
        _, extended_table = _sample(extended, diagnosis.extended, cause.refit,
                                    int(extended_steps), seed, progress, notes)
        timings["extended_sample"] = time.perf_counter() - clock

    # The reference study's figure: the fitted model over the full 0.6 Hz record.
    full = reference_record(0.6)
    sim = simulate(fit_result.mu, SquareWave(Q, 0.6, PHASE), full.times)
    figure = plot_reference_response(full, sim.angles, title="0.6 Hz: baseline fit (black) "
                                                             "over the stand-in record (grey)")
    written["response"] = out / "response_0.6Hz.png"
    with atomic_write(written["response"]) as temporary:
        figure.savefig(temporary, dpi=110)

    written["summary"] = out / "summary.md"
    page = _summary_page(lp, fit_result, samples, table, diagnosis, extended_table, duration,
                         timings, notes)
    with atomic_write(written["summary"]) as temporary:
        temporary.write_text("\n".join(page) + "\n")
    written["page"] = write_page(
        out, _page_sections(lp, fit_result, samples, table, diagnosis, extended_table, written,
                            duration, notes),
        title="bayespend demo", identity=identity, timings=timings)
    return written


def _pngs(written, prefix=""):
    """name -> PNG bytes of the figures ``written`` holds (``prefix`` stripped from the name)."""
    return {name[len(prefix):]: Path(path).read_bytes() for name, path in written.items()
            if name.startswith(prefix) and str(path).endswith(".png")}


def _page_sections(lp, fit_result, samples, table, diagnosis, extended_table, written, duration,
                   notes):
    """The sections of ``report.html``: the figures are those the subfolders hold."""
    import json

    truth = {**dict(zip(PARAM_NAMES, PAPER_PARAMS)), **PLANTED, "sigma": float(np.deg2rad(0.1))}
    intro = Section("The records", [
        f"The synthetic stand-in for the reference experiment (data/README.md): square drive "
        f"q = {Q} N m in joint 1, phase {PHASE} rad, at "
        + ", ".join(f"{f} Hz" for f in REFERENCE_FREQUENCIES)
        + f"; the first {duration:g} s of each record, fitted jointly.  The stand-in was made "
          "with the reference mu plus a Coulomb friction of 0.01 N m in joint 2 and 0.1 deg "
          "noise, so every estimate below can be checked against the truth.  The baseline "
          "model lacks the friction: the diagnosis should find it."], anchor="records")
    fit = fit_section(lp, fit_result, title="Does the baseline fit match the data?")
    fit.blocks.insert(0, f"Fit from a rough start (each entry of mu off by up to "
                         f"{100 * START_SPREAD:.0f} %).")
    ident = json.loads(Path(written["identifiability"]).read_text())
    images = {name: data for name, data in _pngs(written).items()
              if not name.startswith("diagnosis_") and name != "response"}
    note = (f"emcee: {samples.n_steps} steps of {samples.chain.shape[1]} walkers, "
            f"{samples.stop_reason}.  The baseline lacks the friction, so some entries (c2 above "
            "all) are pulled away from the truth to make up for it: a posterior this narrow is "
            "only as right as the model.")
    posterior = posterior_sections(lp, table, ident, images, chain_note=note, truth=truth)
    sections = [intro, fit] + posterior[:3]
    sections += diagnosis_sections(lp, diagnosis, _pngs(written, "diagnosis_"))
    named = diagnosis.named_cause
    if named is not None:
        (name, _), = named["parameters"].items()
        sections[-2].blocks.insert(1, f"Planted in the stand-in: {name} = "
                                      f"{PLANTED.get(name, 'nothing')} (the interval is "
                                      f"Laplace, at {100 * diagnosis.interval_prob:.0f} %).")
    if extended_table is not None and named is not None:
        (name, _), = named["parameters"].items()
        extended = posterior_sections(diagnosis.extended, extended_table, None, {}, truth=truth,
                                      chain_note=f"The model with {name} free, sampled with "
                                                 "emcee from its refit.")[0]
        extended.blocks = extended.blocks[:2]  # the table: identifiability is the baseline's
        sections.append(Section("The extended model's posterior", extended.blocks,
                                anchor="extended"))
    sections.append(Section("The reference study's response", [Image(
        Path(written["response"]).read_bytes(),
        "The baseline fit (black) over the full 0.6 Hz stand-in record (grey), angles in "
        "degrees over [200, 300] s, far beyond the fitted stretch.  Look for: the simulated "
        "swing staying in phase with the record.")], anchor="response"))
    if len(posterior) > 3:
        sections.append(posterior[3])  # the chain in detail, last
    if notes:
        sections.append(Section("Chain length", [
            "The demo's chains are short to keep it to minutes; for results, sample until "
            "the stopping rule holds (`bayespend sample`).", Bullets(notes)], anchor="notes"))
    return sections


def _summary_page(lp, fit_result, samples, table, diagnosis, extended_table, duration, timings,
                  notes):
    truth = dict(zip(PARAM_NAMES, PAPER_PARAMS))
    lines = ["# bayespend demo", "",
             f"Records: the synthetic stand-in for the reference experiment (data/README.md), "
             f"square drive q = {Q} N m, phase {PHASE}, at "
             + ", ".join(f"{f} Hz" for f in REFERENCE_FREQUENCIES)
             + f", first {duration:g} s of each, fitted jointly.  The stand-in was made with "
             "the reference mu plus a Coulomb friction of 0.01 N m in joint 2 and 0.1 deg "
             "noise, so every estimate below can be checked against the truth.", "",
             "## Baseline model: fit and posterior", "",
             f"Fit from a rough start (each entry off by up to {100 * START_SPREAD:.0f} %): "
             f"{fit_result.n_evaluations} simulations, sigma = "
             f"{np.rad2deg(fit_result.sigma.mean()):.4f} deg.  emcee: {samples.n_steps} steps of "
             f"{samples.chain.shape[1]} walkers, {samples.stop_reason}.", "",
             "| parameter | unit | truth | posterior mean | sd | (mean - truth) / sd |",
             "|---|---|---|---|---|---|"]
    for name in lp.names:
        row = table[name]
        true = truth.get(name)
        z = "" if true is None else f"{(row['mean'] - true) / row['sd']:+.1f}"
        # Shown in the unit of the row: the noise sd in degrees, as in the fit line above.
        scale, unit = display_unit(name, lp.n_links, scale_reference=lp.scale_reference)
        lines.append(f"| {name} | {unit or '-'} | {'' if true is None else f'{true:.5g}'} | "
                     f"{scale * row['mean']:.5g} | {scale * row['sd']:.2g} | {z} |")
    lines += ["", "The baseline lacks the friction, so some entries (c2 above all) are pulled "
              "away from the truth to make up for it: a posterior this narrow is only as "
              "right as the model.", "",
              "Everything on one page, figures included: [report.html](report.html).  "
              "Identifiability, convergence and plots: [posterior/report.md](posterior/report.md).",
              "", "## Diagnosis", ""]
    lines += diagnosis.verdict_lines()
    named = diagnosis.named_cause
    if named is not None:
        (name, _), = named["parameters"].items()
        lines.append(f"Planted in the stand-in: {name} = {PLANTED.get(name, 'nothing')} "
                     f"(the interval is Laplace, at {100 * diagnosis.interval_prob:.0f} %).")
    g = diagnosis.gain
    if g["extension"] is not None:
        lines += ["", f"Gain of the model with {g['extension']} free: delta log-likelihood "
                  f"{g['delta_log_likelihood']:.1f}, delta BIC {g['delta_bic']:.1f}, delta ELPD "
                  + ("n/a" if g["delta_elpd"] is None else f"{g['delta_elpd']:.1f}")
                  + "; held-out rms (deg) before "
                  + ", ".join(f"{np.rad2deg(x):.4f}" for x in g["heldout_rms_before"])
                  + ", after " + ", ".join(f"{np.rad2deg(x):.4f}" for x in g["heldout_rms_after"])
                  + "."]
    if extended_table is not None and named is not None:
        row = extended_table[name]
        lines += ["", f"Posterior of {name} in the extended model (emcee): mean {row['mean']:.4g}, "
                  f"sd {row['sd']:.2g}, 94 % HDI [{row['hdi_3%']:.4g}, {row['hdi_97%']:.4g}]; "
                  f"c2 there: {extended_table['c2']['mean']:.3g} (truth {truth['c2']})."]
    lines += ["", "Ranking, residual tests and plots: [diagnosis/diagnosis.md]"
              "(diagnosis/diagnosis.md).", "",
              "## The reference study's response", "",
              "![response at 0.6 Hz](response_0.6Hz.png)", "",
              "Timings (s): " + ", ".join(f"{k} {v:.0f}" for k, v in timings.items())]
    if notes:
        lines += ["", "Chain length: the demo's chains are short to keep it to minutes; "
                  "for results, sample until the stopping rule holds (`bayespend sample`)."]
        lines += [f"- {note}" for note in notes]
    return lines
