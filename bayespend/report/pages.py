"""Pages and files of each command: of a fit, a sampling run (report), a sweep and a diagnosis.

:func:`write_report` reads nothing itself;
:meth:`bayespend.app.rundir.RunFolder.write_report` (``bayespend report DIR``)
loads the run from ``DIR`` and calls it.  :func:`write_diagnosis` writes what
``bayespend diagnose`` shows.  Each also writes the folder's page,
``report.html`` (:mod:`bayespend.report.html`), as do :func:`write_fit_page`
(``bayespend fit``), :func:`write_sample_page` (``bayespend sample``),
:func:`write_sweep_page` (``bayespend sweep``), :func:`write_prediction`
(``bayespend predict``), :func:`write_comparison` (``bayespend compare``) and
:func:`write_design` (``bayespend design``).  The pages are made of the
sections of :mod:`bayespend.report.run_sections` (:func:`fit_section`,
:func:`posterior_sections`) and :mod:`bayespend.report.discrepancy_sections`
(:func:`diagnosis_sections`); this module draws the figures, saves them and
writes the files.  Every file is written through :func:`bayespend._io.atomic_write`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..inference.fit import FitResult
from ..analysis.identifiability import analyse, run_length_warning
from ..inference.laplace import fisher_information
from ..inference.likelihood import LogPosterior
from .discrepancy_sections import diagnosis_sections
from .html import Caveat, Image, Section, Table, write_page
from .run_sections import display_unit, fit_section, posterior_sections, scale_note, shown_value
from .._io import atomic_write, make_folder, write_json
from ..inference.saved_model import MODEL_FILE, SavedModel

__all__ = ["write_comparison", "write_design", "write_diagnosis", "write_discrimination", "write_fit_page", "write_partial_diagnosis", "write_prediction",
           "write_report", "write_sample_page", "write_sweep_page"]

#: Posterior draws simulated for the predictive bands.
N_PREDICTIVE = 40


def _predictive(lp, draws, fit_result, rng):
    """Best-fit and posterior-predictive angles of the first experiment.

    A predictive draw is a new measurement: the simulation of a posterior
    draw plus noise drawn from its noise model.  (The simulations alone make
    bands narrower than the noise, which a good fit's measurement leaves.)
    """
    pick = draws[rng.choice(draws.shape[0], size=min(N_PREDICTIVE, draws.shape[0]), replace=False)]
    predictions, ok = lp.predict(pick)
    best, _ = lp.predict(fit_result.theta[None, :])
    sigma, ar1 = lp.noise_model.sigma_and_ar1(lp.to_natural(pick), len(pick))
    measured = predictions[0] + lp.noise_model.draw(rng, lp.experiments[0].record.times, sigma,
                                                    ar1)
    return best[0][0], measured[ok]


def _save_figures(out, figures) -> dict:
    """Save each figure as ``out/<name>.png``; name -> path."""
    written = {}
    for name, fig in figures.items():
        written[name] = out / f"{name}.png"
        with atomic_write(written[name]) as temporary:
            fig.savefig(temporary, dpi=110)
    return written


def _png_bytes(written, names):
    """The saved PNGs as bytes, name -> bytes: the page embeds what was written, drawn once."""
    return {name: Path(written[name]).read_bytes() for name in names}


def _write_text(path, text):
    with atomic_write(path) as temporary:
        temporary.write_text(text)


def _markdown_row(name, row, n_links, scale_reference=None):
    cells = [shown_value(name, row.get(k), n_links) for k in ("mean", "sd", "hdi_3%", "hdi_97%")]
    cells += [row.get(k) for k in ("ess_bulk", "r_hat", "tau")]
    unit = display_unit(name, n_links, scale_reference=scale_reference)[1]
    return (f"| {name} | {unit or '-'} | "
            + " | ".join("-" if v is None else f"{v:.4g}" for v in cells) + " |")


def write_fit_page(out_dir, lp: LogPosterior, fit_result: FitResult, *, identity=None,
                   timings=None) -> Path:
    """Write the page of a fit run: what was run, the fit against the data, the timings.

    Returns
    -------
    pathlib.Path
        ``out_dir/report.html``.
    """
    return write_page(out_dir, [fit_section(lp, fit_result)], identity=identity, timings=timings)


def write_sample_page(out_dir, lp: LogPosterior, fit_result: FitResult, samples, table, *,
                      identity=None, timings=None) -> Path:
    """Write the page of a finished sample run, before ``bayespend report`` adds to it.

    Parameters
    ----------
    out_dir : path-like
    lp : LogPosterior
    fit_result : FitResult
    samples : SampleResult
    table : dict
        ``summary.json``.
    identity, timings : dict, optional

    Returns
    -------
    pathlib.Path
    """
    from .posterior_plots import plot_traces

    names = [f"log {name}" if log else name for name, log in zip(lp.names, lp.log_scale)]
    images = {"traces": plot_traces(samples.chain, names, burn=samples.burn_in)}
    note = (f"emcee: {samples.n_steps} steps of {samples.n_walkers} walkers, "
            f"{samples.stop_reason}; burn-in {samples.burn_in} steps.")
    # What the command warns of (exit code 6): a chain short of its target, or no posterior.
    warned = [] if samples.converged else [f"the chain is not converged: {samples.stop_reason}"]
    sections = [fit_section(lp, fit_result)] + posterior_sections(
        lp, table, None, images, chain_note=note, chain_warnings=warned)
    return write_page(out_dir, sections, identity=identity, timings=timings)


def write_sweep_page(out_dir, sweep, figure, *, identity=None, timings=None) -> Path:
    """Write the page of a bifurcation sweep: the diagram and the table of its points.

    Parameters
    ----------
    out_dir : path-like
    sweep : list of SweepPoint
    figure : matplotlib.figure.Figure or bytes
        The bifurcation diagram.
    identity : dict, optional
        ``kind``, ``command`` and ``settings`` of the sweep (it writes no run.json).
    timings : dict, optional

    Returns
    -------
    pathlib.Path
    """
    rows = [[p.freq, p.lyapunov, p.poincare_points,
             f"period {p.period}" if p.periodic else "not periodic"] for p in sweep]
    section = Section("Periodic or chaotic?", [
        Image(figure, "Poincare section angle of each link (deg) and the largest Lyapunov "
                      "exponent (1/s) against the drive frequency (Hz).  Look for: a few points "
                      "per frequency and a negative exponent where the response is periodic; a "
                      "cloud of points and a positive exponent where it is chaotic."),
        Table(["frequency (Hz)", "Lyapunov exponent (1/s)", "Poincare points", "response"], rows)],
        anchor="sweep")
    return write_page(out_dir, [section], identity=identity, timings=timings,
                      title="bayespend sweep")


def write_report(out_dir, lp: LogPosterior, chain, *, burn, thin, fit_result: FitResult,
                 summary_table=None, tau=None, seed=0, page=True, identity=None,
                 timings=None) -> dict:
    """Write identifiability.json, the diagnostic plots, report.md and report.html into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
    lp : LogPosterior
        The posterior the chain was sampled from.
    chain : ndarray, shape (n_steps, n_walkers, n_dim)
        In the sampling space.
    burn, thin : int
        Kept draws are ``chain[burn::thin]``.
    fit_result : FitResult
        The optimum the run started from (for the Fisher information and the
        best-fit curve).
    summary_table : dict, optional
        The content of summary.json, shown in the report.
    tau : array_like, shape (n_dim,), optional
        emcee autocorrelation times.
    seed : int
        Seed of the choice of draws for the predictive bands.
    page : bool
        Also write ``report.html`` (a page of several runs, the demo's, makes
        its own from these files).
    identity : dict, optional
        Of the run, for the page; ``out_dir/run.json`` by default.
    timings : dict, optional
        Stage -> seconds, for the page.

    Returns
    -------
    dict
        What was written: name -> path.
    """
    import time

    from .identifiability_plots import plot_correlation, plot_eigenspectrum, plot_identifiability
    from .posterior_plots import plot_autocorrelation, plot_corner, plot_traces
    from .record_plots import plot_predictive

    clock = time.perf_counter()
    out = Path(out_dir)
    make_folder(out)  # in a run folder, a subfolder bayespend writes (its manifest says so)
    draws = chain[burn::thin].reshape(-1, chain.shape[-1])
    fisher = fisher_information(lp, fit_result.theta)
    ident = analyse(draws, lp, fisher=fisher)
    ident_dict = ident.to_dict()
    written = {"identifiability": out / "identifiability.json"}
    write_json(written["identifiability"], ident_dict)

    names = list(lp.names)
    n = lp.n_links
    # Shown in the unit of its label: the noise sd in degrees, as everywhere else.
    shown = [display_unit(name, n, scale_reference=lp.scale_reference) for name in names]
    natural = np.where(lp.log_scale, np.exp(draws), draws) * np.array([s for s, _ in shown])
    labels = [f"{name} ({unit})" if unit else name for name, (_, unit) in zip(names, shown)]
    directions = ident_dict["directions"]
    figures = {
        "corner": plot_corner(natural, labels),
        # The chain is in the sampling space: say which axes are logarithms.
        "traces": plot_traces(chain, [f"log {name}" if log else name
                                      for name, log in zip(names, lp.log_scale)],
                              burn=burn),
        "autocorrelation": plot_autocorrelation(chain, names),
        "correlation": plot_correlation(np.corrcoef(draws, rowvar=False), names),
        # Numbered as in the page's table of directions, which writes each
        # combination out: as tick labels they were formulas 400 px long.
        "eigenspectrum": plot_eigenspectrum([d["rel_sd"] for d in directions],
                                            [f"#{k}" for k in range(1, len(directions) + 1)]),
        "classes": plot_identifiability(
            names, ident.classes, ident.rel_sd, ident.conditional_rel_sd,
            threshold=ident.thresholds["rel_sd"]),
    }
    best, bands = _predictive(lp, draws, fit_result, np.random.default_rng(seed))
    record = lp.experiments[0].record
    t_end = record.times[-1]
    window = (max(record.times[0], t_end - 20.0), t_end)
    figures["predictive"] = plot_predictive(record, best=best, bands=bands, t_window=window,
                                            about_best=True)
    written.update(_save_figures(out, figures))

    lines = ["# bayespend report", ""]
    warning = run_length_warning(np.asarray(tau, dtype=float), chain.shape[0]) if tau is not None else None
    kept = "every step" if thin == 1 else f"every {thin}th step"
    chain_note = (f"Chain: {chain.shape[0]} steps of {chain.shape[1]} walkers; kept {kept} after "
                  f"the first {burn}.")
    lines += [chain_note, ""]
    scale = scale_note(lp)
    if scale:
        lines += [scale, ""]
    if warning:
        lines += [f"**Warning:** {warning}", ""]
    if summary_table:
        lines += ["| parameter | unit | mean | sd | hdi 3% | hdi 97% | ess bulk | r_hat | tau |",
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += [_markdown_row(name, row, n, lp.scale_reference)
                  for name, row in summary_table.items()]
        lines += ["", "The noise sd is in degrees.  "
                  "`r_hat` is ArviZ's rank-normalised split R-hat with every walker taken as a "
                  "chain.  Walkers of one ensemble are not independent chains, so it mainly "
                  "catches a stuck walker; compare independent runs with "
                  "`bayespend.sampling.rhat.rhat_independent` (nested R-hat).  `tau` is emcee's "
                  "integrated autocorrelation time in steps.", ""]
    lines += ident.summary_lines()
    lines += ["", "## Plots", ""]
    lines += [f"![{name}]({name}.png)" for name in figures]
    written["report"] = out / "report.md"
    _write_text(written["report"], "\n".join(lines) + "\n")
    if page:
        images = _png_bytes(written, figures)
        sections = [fit_section(lp, fit_result)] + posterior_sections(
            lp, summary_table, ident_dict, images, chain_note=chain_note,
            chain_warnings=[warning] if warning else [])
        timings = {**(timings or {}), "report": time.perf_counter() - clock}
        written["page"] = write_page(out, sections, identity=identity, timings=timings)
    return written


def write_diagnosis(out_dir, lp: LogPosterior, diagnosis, *, page=True, identity=None,
                    timings=None) -> dict:
    """Write diagnosis.json, diagnosis.md, the fits, the final model, the residual plots and report.html into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
    lp : LogPosterior
        The baseline posterior that was diagnosed.
    diagnosis : Diagnosis
        From :func:`bayespend.analysis.discrepancy.diagnose`.
    page : bool
        Also write ``report.html``.
    identity : dict, optional
        Of the run, for the page; ``out_dir/run.json`` by default.
    timings : dict, optional
        Stage -> seconds for the page; the diagnosis's own by default.

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from .diagnosis_plots import plot_causes, plot_heldout, plot_path
    from .residual_plots import plot_residual_analysis, plot_residuals

    out = Path(out_dir)
    make_folder(out)
    written = {"diagnosis": out / "diagnosis.json", "fit_baseline": out / "fit_baseline.json"}
    with atomic_write(written["diagnosis"]) as temporary:
        diagnosis.save(temporary)
    with atomic_write(written["fit_baseline"]) as temporary:
        diagnosis.baseline.save(temporary)
    figures = {"causes": plot_causes([c.to_dict() for c in diagnosis.ranked])}
    g = diagnosis.gain
    if g.get("heldout_rms_before") is not None:
        figures["heldout"] = plot_heldout(g["heldout_rms_before"], g["heldout_rms_after"],
                                          noise_floor=diagnosis.noise_floor,
                                          labels=("baseline", f"{g['extension']} free"))
    path = diagnosis.to_dict().get("path")
    if path and all(isinstance(s, dict) and "misfit" in s for s in path):
        figures["path"] = plot_path(path, noise_floor=diagnosis.noise_floor)
    models = [("baseline", lp, diagnosis.baseline.theta, diagnosis.analyses)]
    final = ((diagnosis.extended, diagnosis.extended_fit) if diagnosis.extended_fit is not None
             else (lp, diagnosis.baseline))
    written["model"] = SavedModel.from_posterior(*final, source="diagnose").save(out / MODEL_FILE)
    if diagnosis.extended_fit is not None:
        # The final model of the path (every kept term), or the best single refit.
        written["fit_extended"] = out / "fit_extended.json"
        with atomic_write(written["fit_extended"]) as temporary:
            diagnosis.extended_fit.save(temporary)
        models.append(("extended", diagnosis.extended, diagnosis.extended_fit.theta,
                       diagnosis.extended_analyses))
    for label, model, theta, analyses in models:
        for e, r, analysis in zip(model.experiments, model.residuals(theta), analyses):
            suffix = label if len(model.experiments) == 1 else f"{label}_{e.name}"
            figures[f"residuals_{suffix}"] = plot_residuals(
                e.record, r, noise_floor=analysis.noise_floor)
            figures[f"residual_analysis_{suffix}"] = plot_residual_analysis(
                e.record.times, r, analysis)
    written.update(_save_figures(out, figures))
    lines = diagnosis.summary_lines() + ["", "## Plots", ""]
    lines += [f"![{name}]({name}.png)" for name in figures]
    written["summary"] = out / "diagnosis.md"
    _write_text(written["summary"], "\n".join(lines) + "\n")
    if page:
        sections = [fit_section(lp, diagnosis.baseline, title="Does the baseline fit match "
                                                               "the data?")]
        sections += diagnosis_sections(lp, diagnosis, _png_bytes(written, figures))
        written["page"] = write_page(out, sections, identity=identity,
                                     timings=timings if timings is not None else diagnosis.timings)
    return written


def write_partial_diagnosis(out_dir, lp: LogPosterior, partial, *, identity=None,
                            timings=None) -> dict:
    """Write diagnosis.json (``"partial": true``), diagnosis.md, report.html and the model so far of a stopped diagnosis.

    Parameters
    ----------
    out_dir : path-like
    lp : LogPosterior
        The baseline posterior.
    partial : PartialDiagnosis
        What :class:`bayespend.analysis.discrepancy.DiagnosisInterrupted` carries.
    identity, timings : dict, optional

    Returns
    -------
    dict
        What was written: name -> path.
    """
    out = Path(out_dir)
    written = {"diagnosis": out / "diagnosis.json", "summary": out / "diagnosis.md"}
    write_json(written["diagnosis"], partial.to_dict())
    if len(partial.path) > 1:
        # The model of the last finished step, to predict with: the baseline's otherwise
        # (written with the baseline fit).  Its source says it is not a finished diagnosis.
        last = partial.path[-1]
        written["model"] = SavedModel.from_posterior(
            last.model, last.fit, source="diagnose (stopped)").save(out / MODEL_FILE)
    lines = partial.summary_lines()
    _write_text(written["summary"], "\n".join(lines) + "\n")
    blocks = [Caveat(f"the diagnosis stopped before its end ({partial.reason}), in the stage: "
                     f"{partial.stage}; nothing is named yet.  Run the same command with "
                     "`--resume`: it takes every fit that finished from `fits/` and goes on "
                     "from there.")]
    if partial.ranked:
        blocks.append(Table(["candidate", "score"],
                            [[f"`{c.parameter}`", c.score] for c in partial.ranked[:12]],
                            caption="Candidates by the score test at the baseline (the drop in "
                                    "the noise-weighted sum of squares one step along each buys)."))
    if partial.path:
        rows = []
        for step in partial.path:
            d = step.to_dict(partial.interval_prob)
            rows.append(["baseline" if d["parameter"] is None else f"`{d['parameter']}`",
                         d["delta_bic"], d["misfit"]])
        blocks.append(Table(["step", "delta BIC", "misfit (x noise floor)"], rows,
                            caption="The steps of the path that finished."))
    sections = [Section("A partial diagnosis", blocks, anchor="partial")]
    if partial.baseline is not None:
        sections.insert(0, fit_section(lp, partial.baseline,
                                       title="Does the baseline fit match the data?"))
    written["page"] = write_page(out, sections, identity=identity,
                                 timings=timings if timings is not None else partial.timings)
    return written


def write_prediction(out_dir, model, predictions, *, model_dir, identity=None,
                     timings=None) -> dict:
    """Write prediction.json, a figure per record and report.html: what ``bayespend predict`` shows.

    Parameters
    ----------
    out_dir : path-like
        The folder; it must exist.
    model : SavedModel
    predictions : sequence of Prediction
        One per record (:func:`bayespend.predict`).
    model_dir : path-like
        The run folder the model came from (its provenance).
    identity, timings : dict, optional
        Of the run, for the page.

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from .record_plots import plot_prediction

    out = Path(out_dir)
    names = [f"prediction_{p.name}" for p in predictions]
    written = _save_figures(out, {name: plot_prediction(p) for name, p in zip(names, predictions)})
    records = [{**p.to_dict(), "fitted_on": model.was_fitted_on(p.path)} for p in predictions]
    written["prediction"] = out / "prediction.json"
    write_json(written["prediction"], {
        "model": {"run_folder": str(Path(model_dir).resolve()), "source": model.source,
                  "n_links": model.n_links, "names": list(model.names),
                  "free_extensions": list(model.free_extensions),
                  "fitted_on": [r.get("path") for r in model.fitted_on]},
        "records": records})
    n = model.n_links
    channels = [f"psi{i + 1}" for i in range(n)]
    rows = [[p.name + (" (fitted on)" if r["fitted_on"] else ""), p.n_samples, p.initial_state,
             *r["rms_deg"], *([100 * c for c in r["coverage"]] if r["coverage"] else [None] * n)]
            for p, r in zip(predictions, records)]
    caveats = [Caveat(f"{p.name} is a record the model was fitted on: its rms is no prediction.")
               for p, r in zip(predictions, records) if r["fitted_on"]]
    band = (f"the share of the samples inside the {100 * predictions[0].band_level:g} % band of "
            "a new measurement (posterior draws simulated, plus their noise)"
            if model.draws is not None else "no band: the model holds no posterior draws")
    section = Section("Does the model predict the records?", anchor="prediction", blocks=[
        f"The model of `{Path(model_dir).resolve()}` ({model.source}; free extensions: "
        + (", ".join(f"`{name}`" for name in model.free_extensions) or "none")
        + ") simulated from each record's start, which is read off the record or estimated "
          "with every model parameter held.",
        *caveats,
        Table(["record", "samples", "start", *[f"rms {c} (deg)" for c in channels],
               *[f"in band {c} (%)" for c in channels]], rows,
              caption=f"Residual rms per channel of the model at its optimum; {band}."),
        *[Image(png, f"Record {p.name}: the measurement (grey) with the model's prediction "
                     "(black) and the residual beside it; the band, where there is one, shaded. "
                     "Look for: a residual inside the noise, without a pattern in time; the "
                     "record inside the band.")
          for p, png in zip(predictions, _png_bytes(written, names).values())]])
    written["page"] = write_page(out, [section], identity=identity, timings=timings,
                                 title="bayespend predict")
    return written


def write_comparison(out_dir, comparison, *, run_dirs, identity=None, timings=None) -> dict:
    """Write comparison.json, comparison.png and report.html: what ``bayespend compare`` shows.

    Parameters
    ----------
    out_dir : path-like
        The folder; it must exist.
    comparison : Comparison
        Of :func:`bayespend.analysis.model_comparison.compare_models`.
    run_dirs : sequence of path-like
        The run folder of each model, in ``comparison.labels`` order.
    identity, timings : dict, optional

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from .comparison_plots import plot_comparison

    out = Path(out_dir)
    figure = _png_bytes(_save_figures(out, {"comparison": plot_comparison(comparison)}),
                        ["comparison"])["comparison"]
    written = {"figure": out / "comparison.png"}
    data = comparison.to_dict()
    for model, folder in zip(data["models"], run_dirs):
        model["run_folder"] = str(Path(folder).resolve())
    written["comparison"] = out / "comparison.json"
    write_json(written["comparison"], data)
    order = comparison.ranking()
    held = comparison.heldout_rms

    def elpd(m):
        loo = comparison.loo[m]
        return (None, None) if loo is None else (loo["elpd_loo"], loo["se"])

    def pareto(m):
        loo = comparison.loo[m]
        return None if loo is None else f"{loo['n_high_pareto_k']} of {loo['n_data_points']}"

    rows = [[rank + 1, comparison.labels[m], int(comparison.n_parameters[m]),
             None if not np.isfinite(held[m]) else float(np.rad2deg(held[m])),
             float(comparison.bic[m]), *elpd(m), pareto(m)] for rank, m in enumerate(order)]
    blocks = [
        "Each model predicts each record from the record's own start; the BIC is of the "
        "model at its optimum on all the records; the ELPD is PSIS-LOO over the time samples "
        "(ArviZ), for models with posterior draws. The time samples of one trajectory are not "
        "exchangeable: the ELPD ranks how well a model explains the samples, the held-out rms "
        "how well it predicts records it was not fitted on.",
        Table(["rank", "model", "parameters", "held-out rms (deg)", "BIC", "ELPD (LOO)",
               "ELPD se", "Pareto k > 0.7"], rows,
              caption="Best first: by ELPD where every model has one, else by held-out rms, "
                      "else by BIC. Held-out rms: over the records a model was not fitted on. "
                      "Samples with a Pareto k above 0.7 make that model's ELPD unreliable."),
    ]
    record_rows = [[comparison.labels[m], name + (" (fitted on)" if fitted else ""),
                    *np.rad2deg(rms).tolist()]
                   for m in order for name, fitted, rms in zip(
                       comparison.records, comparison.fitted_on[m], comparison.rms[m])]
    n = comparison.rms.shape[-1]
    blocks.append(Table(["model", "record", *[f"rms psi{i + 1} (deg)" for i in range(n)]],
                        record_rows, caption="Residual rms per record and channel."))
    blocks.append(Image(figure, "Residual rms of each model on each record; hatched bars are records "
                        "the model was fitted on. Look for: the model whose plain bars are "
                        "lowest, near the noise."))
    if comparison.shared:
        shared_rows = [[f"`{name}`", comparison.labels[m], *values]
                       for name, per_model in comparison.shared.items()
                       for m, values in enumerate(per_model)]
        blocks.append(Table(["parameter", "model", "optimum", "3 %", "97 %"], shared_rows,
                            caption="The parameters every model shares: optimum and 94 % "
                                    "interval (posterior draws, else the Laplace "
                                    "approximation). Free swings' mu are relative to their "
                                    "scale entry."))
    section = Section("Which model is best on these records?", anchor="comparison", blocks=blocks)
    written["page"] = write_page(out, [section], identity=identity, timings=timings,
                                 title="bayespend compare")
    return written


def write_design(out_dir, design, *, model_dir, identity=None, timings=None, top=15) -> dict:
    """Write design.json, design.png and report.html: what ``bayespend design`` shows.

    Parameters
    ----------
    out_dir : path-like
        The folder; it must exist.
    design : Design
        Of :func:`bayespend.analysis.design.design`.
    model_dir : path-like
        The run folder the model came from (its provenance).
    identity, timings : dict, optional
        Of the run, for the page.
    top : int
        Candidates listed on the page (design.json holds every one).

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from ..analysis.design import CHAOTIC_GROWTH
    from .design_plots import plot_design

    out = Path(out_dir)
    figure = _png_bytes(_save_figures(out, {"design": plot_design(design)}), ["design"])["design"]
    written = {"figure": out / "design.png", "result": design.save(out / "design.json")}
    targets = list(design.targets)
    best = design.recommended
    n_chaotic = sum(s.chaotic for s in design.scores)
    blocks = [
        f"The model of `{Path(model_dir).resolve()}` (its current sd from its "
        f"{design.current_from}); targets {', '.join(f'`{t}`' for t in targets)}: "
        f"{design.targets_reason}. Each candidate was simulated at the optimum with the "
        "planned noise ("
        + ", ".join(f"{np.rad2deg(s):.3g}" for s in design.noise_sd)
        + " deg per channel); its Fisher information added to the current precision gives "
          "the expected sd after a joint fit of the run's records with the new one "
          "(docs/design.md §4.5). The prediction is linear: a real record whose fit ends "
          "elsewhere, or a model that is wrong, gives other numbers.",
        Table(["", *[f"sd {t}" for t in targets], *[f"rel sd {t}" for t in targets]],
              [["now", *[design.current_sd[t] for t in targets],
                *[design.current_rel_sd[t] for t in targets]],
               [f"recommended: {best.candidate.label}, {best.candidate.duration:g} s at "
                f"{best.candidate.rate:g} Hz", *[best.expected_sd[t] for t in targets],
                *[best.expected_rel_sd[t] for t in targets]],
               *([] if design.repeat is None else [[
                   "the run's own experiment again", *[design.repeat.expected_sd[t] for t in targets],
                   *[design.repeat.expected_rel_sd[t] for t in targets]]])],
              caption="Posterior sd of each target now and expected after the next run "
                      "(natural units; relative: sd / |value|)."),
    ]
    if best.chaotic:
        blocks.append(Caveat("Every candidate is chaotic: the expected sd assumes a fit in "
                             f"windows of {best.window:.3g} s, each from an estimated state."))
    elif n_chaotic:
        blocks.append(f"{n_chaotic} of {len(design.scores)} candidates are chaotic (their "
                      "start-state sensitivity grows more than "
                      f"{np.exp(CHAOTIC_GROWTH):.0f}-fold, beyond the linear prediction): "
                      "ranked last, scored as a fit in windows would see them.")
    rows = [[rank + 1, s.candidate.label, s.candidate.duration, s.candidate.rate,
             *[s.expected_sd[t] for t in targets], float(np.exp(s.criterion)), s.lyapunov,
             "yes" if s.chaotic else ""]
            for rank, s in enumerate(design.scores[:top])]
    blocks.append(Table(["rank", "candidate", "duration (s)", "rate (Hz)",
                         *[f"expected sd {t}" for t in targets], "sd ratio", "Lyapunov (1/s)",
                         "chaotic"], rows,
                        caption=f"The best {min(top, len(design.scores))} of "
                                f"{len(design.scores)} candidates (all in design.json). sd "
                                "ratio: the geometric mean over the targets of expected over "
                                "current sd."))
    blocks.append(Image(figure, "Expected sd of each target after the next run, relative to "
                                "now, over the candidate space. Look for: where the colour is "
                                "lightest (yellow: the lowest sd), away from the crosses "
                                "(chaotic: beyond the linear prediction)."))
    section = Section("Which run pins the targets down?", anchor="design", blocks=blocks)
    written["page"] = write_page(out, [section], identity=identity, timings=timings,
                                 title="bayespend design")
    return written


def write_discrimination(out_dir, discrimination, *, model_dir, identity=None, timings=None,
                         top=15) -> dict:
    """Write discrimination.json, design.png and report.html: ``bayespend design --discriminate``.

    Parameters
    ----------
    out_dir : path-like
        The folder; it must exist.
    discrimination : Discrimination
        Of :func:`bayespend.analysis.discrimination.discriminate`.
    model_dir : path-like
    identity, timings : dict, optional
    top : int
        Candidates listed on the page (the JSON holds every one).

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from .design_plots import plot_discrimination

    out = Path(out_dir)
    figure = _png_bytes(_save_figures(out, {"design": plot_discrimination(discrimination)}),
                        ["design"])["design"]
    written = {"figure": out / "design.png",
               "result": discrimination.save(out / "discrimination.json")}
    a, b = discrimination.labels
    best = discrimination.recommended
    blocks = [
        f"Two hypotheses about the model of `{Path(model_dir).resolve()}`: `{a}` and `{b}`, "
        "each fitted on the run's records (a coefficient the records cannot see taken at two "
        "sd from zero, the size they cannot exclude). For each candidate, the delta BIC a "
        "joint fit of the run's records with the candidate's would show, were either true: "
        "to first order, what the other hypothesis cannot reach of the true one's "
        "prediction (docs/design.md §4.5). A delta BIC above 10 is decisive.",
        Table(["", f"delta BIC were {a} true", f"delta BIC were {b} true"],
              [["the run's records now", discrimination.current_delta_bic,
                -discrimination.current_delta_bic],
               [f"recommended: {best.candidate.label}, {best.candidate.duration:g} s at "
                f"{best.candidate.rate:g} Hz", *best.delta_bic]],
              caption="Now: BIC of the other hypothesis minus that of the one said true, on "
                      "the run's records; recommended: expected after the joint fit."),
    ]
    if best.criterion < 10:
        blocks.append(Caveat("No candidate is expected to separate the hypotheses decisively "
                             "(delta BIC above 10 whichever is true): a longer run, another "
                             "drive, or both."))
    rows = [[rank + 1, s.candidate.label, s.candidate.duration, s.candidate.rate, *s.delta_bic,
             s.lyapunov, "yes" if s.chaotic else ""]
            for rank, s in enumerate(discrimination.scores[:top])]
    blocks.append(Table(["rank", "candidate", "duration (s)", "rate (Hz)",
                         f"delta BIC, {a} true", f"delta BIC, {b} true", "Lyapunov (1/s)",
                         "chaotic"], rows,
                        caption=f"The best {min(top, len(discrimination.scores))} of "
                                f"{len(discrimination.scores)} candidates, by the smaller "
                                "delta BIC (all in discrimination.json)."))
    blocks.append(Image(figure, "Expected delta BIC (the smaller direction) over the candidate "
                                "space. Look for: the lightest colour (the most decisive), "
                                "away from the crosses (chaotic)."))
    section = Section("Which run tells the hypotheses apart?", anchor="discrimination",
                      blocks=blocks)
    written["page"] = write_page(out, [section], identity=identity, timings=timings,
                                 title="bayespend design --discriminate")
    return written
