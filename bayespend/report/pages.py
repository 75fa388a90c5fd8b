"""Reports: of a fit, of a sampling run (identifiability, plots, summary) and of a diagnosis.

:func:`write_report` reads nothing itself;
:meth:`bayespend.app.rundir.RunFolder.write_report` (``bayespend report DIR``)
loads the run from ``DIR`` and calls it.  :func:`write_diagnosis` writes what
``bayespend diagnose`` shows.  Each also writes the folder's page,
``report.html`` (:mod:`bayespend.report.html`), as do :func:`write_fit_page`
(``bayespend fit``), :func:`write_sample_page` (``bayespend sample``) and
:func:`write_sweep_page` (``bayespend sweep``).  The sections of those pages
(:func:`fit_section`, :func:`posterior_sections`, :func:`diagnosis_sections`)
are public, so that a page of several runs (the demo's) is made of the same
parts.  Every file is written through :func:`bayespend._io.atomic_write`.

Units: every value is shown in the unit its table or axis names; angles and
the noise sd in degrees (:func:`display_unit`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..model.extensions import get_effect, parse_extension_parameter
from ..inference.fit import FitResult, fit_warnings
from ..analysis.identifiability import analyse, fisher_information, run_length_warning
from ..inference.likelihood import LogPosterior
from .html import Bullets, Image, Section, Table, write_page
from .._io import atomic_write, make_folder, write_json

__all__ = ["diagnosis_sections", "display_unit", "fit_section", "posterior_sections",
           "scale_note", "write_diagnosis", "write_fit_page", "write_report",
           "write_sample_page", "write_sweep_page"]

#: Posterior draws simulated for the predictive bands.
N_PREDICTIVE = 40

_DEG = float(np.rad2deg(1.0))
_MU_UNITS = {"B": "kg m²", "N": "kg m²", "M": "kg m²/s²", "c": "kg m²/s"}


def display_unit(name: str, n_links: int = 3) -> tuple[float, str]:
    """How a parameter is shown: the factor from its internal value, and the unit.

    Parameters
    ----------
    name : str
        A parameter name of a :class:`~bayespend.inference.likelihood.LogPosterior`.
    n_links : int

    Returns
    -------
    scale : float
        Shown value = ``scale`` * internal value (180/pi for angles in rad).
    unit : str
        ``""`` for a dimensionless parameter.
    """
    if re.fullmatch(r"[BMc]\d+|N\d\d", name):
        return 1.0, _MU_UNITS[name[0]]
    if re.fullmatch(r"sigma\d*", name):
        return _DEG, "deg"
    if name == "ar1":
        return 1.0, ""
    state = re.fullmatch(r".+:(psi|omega)\d+@.+", name)
    if state:
        return _DEG, "deg" if state.group(1) == "psi" else "deg/s"
    try:
        effect = get_effect(parse_extension_parameter(name, n_links)[0])
    except (KeyError, ValueError):
        return 1.0, ""
    if effect.unit == "rad":
        return _DEG, "deg"
    return 1.0, effect.unit


def _shown(name, value, n_links):
    if value is None:
        return None
    scale, _ = display_unit(name, n_links)
    return float(value) * scale


def _unit_label(name, n_links):
    unit = display_unit(name, n_links)[1]
    return unit if unit else "-"


def scale_note(lp: LogPosterior) -> str | None:
    """How the scale of mu was fixed by convention, as one paragraph; None if it was not.

    A free swing's equations are homogeneous in mu (docs/design.md §1.4):
    without a drive, :func:`bayespend.inference.start.start_from_data` fixes the scale
    by the convention of its ``scale_convention`` (``B1 = 1``), unless the
    user fixed an entry of mu.  Every report of such a run says so, since
    every other entry is then relative to that one.

    Parameters
    ----------
    lp : LogPosterior

    Returns
    -------
    str or None
    """
    estimate = lp.start_estimate
    if estimate is None or not estimate.scale_convention or not estimate.fixed:
        return None
    if any(lp.fixed.get(name) != value for name, value in estimate.fixed.items()):
        return None  # the user fixed the scale another way
    names = ", ".join(estimate.fixed)
    return (f"Scale fixed by convention: {estimate.scale_convention}.  A free swing cannot "
            f"tell the scale, so every entry of mu is relative to {names}; to get physical "
            "units, fix one entry you know with `--fix` (e.g. `--fix M1=...`).")


# --------------------------------------------------------------------------
# Sections of the pages
# --------------------------------------------------------------------------


def fit_section(lp: LogPosterior, fit_result: FitResult, *, title="Does the fit match the data?",
                anchor="fit") -> Section:
    """The records with the fit and its residuals, the estimates and the continuation stages.

    Parameters
    ----------
    lp : LogPosterior
        The posterior that was fitted.
    fit_result : FitResult
    title, anchor : str
        Of the section.

    Returns
    -------
    Section
    """
    from . import plots

    n = lp.n_links
    sigma = np.asarray(fit_result.sigma, dtype=float)
    rms = np.sqrt(fit_result.F / lp.n_observations)
    # The CLI's warnings, said here too: a fit 52x above the noise floor was
    # shown as "converged" while the terminal warned of it.
    problems = fit_warnings(lp, fit_result)
    verdict = ("converged." if fit_result.converged and not problems
               else f"**not converged**: {fit_result.message}." if not fit_result.converged
               else "the optimiser converged, **but see the warnings below**.")
    blocks = [f"Least-squares optimum: F = {fit_result.F:.4g} rad² over {lp.n_observations} "
              f"residuals (rms {np.rad2deg(rms):.4g} deg), noise sd sigma = "
              f"{np.rad2deg(sigma.mean()):.4g} deg, {fit_result.n_evaluations} simulations, "
              + verdict]
    if problems:
        blocks.append(Bullets([f"**Warning**: {line}" for line in problems]))
    scale = scale_note(lp)
    if scale:
        blocks.append(scale)
    predictions, ok = lp.predict(fit_result.theta[None, :])
    for e, prediction in zip(lp.experiments, predictions):
        residuals = e.record.angles - prediction[0]
        figure = plots.plot_fit(e.record, prediction[0], residuals, noise_sd=sigma,
                                title=None if len(lp.experiments) == 1 else f"record {e.name}")
        blocks.append(Image(figure, (f"Record {e.name}: " if len(lp.experiments) > 1 else "")
                            + "left, the measured angles (grey) and the fitted model (black); "
                              "right, the residuals with dashed lines at twice the fitted noise "
                              "sd.  Look for: the black curve on the grey one everywhere, and "
                              "residuals that stay within the dashed band with no pattern in "
                              "time; a drift or a repeating shape is something the model "
                              "lacks."))
    sd = fit_result.sd
    rows = []
    for name in lp.names:
        value = fit_result.values[name]
        rows.append([f"`{name}`", _shown(name, value, n), _shown(name, sd[name], n),
                     _unit_label(name, n)])
    blocks.append(Table(["parameter", "estimate", "Laplace sd", "unit"], rows,
                        caption="Estimates at the optimum with the sd of the Laplace "
                                "approximation there."))
    if fit_result.stages:
        blocks.append(Table(
            ["stage", "records up to (s)", "method", "F (rad²)", "simulations"],
            [[k, s["horizon"], s["method"], s["F"], s["n_evaluations"]]
             for k, s in enumerate(fit_result.stages, 1)],
            caption="The continuation in time: each stage fits a longer stretch of the records, "
                    "started from the stage before (docs/design.md §3.2)."))
    return Section(title, blocks, anchor=anchor)


#: The usual checks of a chain (Vehtari et al. 2021, "Rank-normalization,
#: folding, and localization"): r_hat below 1.01 and a bulk ESS of 400 or
#: more before its quantiles are read as settled.
R_HAT_LIMIT, ESS_BULK_LIMIT = 1.01, 400


def convergence_caveat(table: dict) -> str | None:
    """A line saying which parameters fail the usual checks of a chain; None when all pass.

    Parameters
    ----------
    table : dict
        ``summary.json``: per parameter ``r_hat`` and ``ess_bulk``.
    """
    high = {name: row["r_hat"] for name, row in table.items()
            if row.get("r_hat") is not None and row["r_hat"] > R_HAT_LIMIT}
    low = {name: row["ess_bulk"] for name, row in table.items()
           if row.get("ess_bulk") is not None and row["ess_bulk"] < ESS_BULK_LIMIT}
    if not (high or low):
        return None
    parts = []
    if high:
        parts.append(f"r_hat up to {max(high.values()):.3g} (above {R_HAT_LIMIT}) for "
                     f"{len(high)} of {len(table)} parameters")
    if low:
        parts.append(f"ess_bulk down to {min(low.values()):.0f} (below {ESS_BULK_LIMIT}) for "
                     f"{len(low)} of {len(table)}")
    return ("**The chain has not converged by the usual checks**: " + "; ".join(parts)
            + ".  Means are rough and intervals may be too narrow; run it longer "
              "(`bayespend sample ... --resume`).")


def _posterior_table(lp, table, truth=None):
    n = lp.n_links
    columns = ["parameter", "unit", "mean", "sd", "hdi 3%", "hdi 97%", "ess bulk", "r_hat",
               "tau (steps)"]
    if truth:
        columns[2:2] = ["truth"]
        columns.append("(mean - truth) / sd")
    rows = []
    for name, row in table.items():
        cells = [f"`{name}`", _unit_label(name, n)]
        if truth:
            cells.append(_shown(name, truth.get(name), n))
        cells += [_shown(name, row.get(k), n) for k in ("mean", "sd", "hdi_3%", "hdi_97%")]
        cells += [row.get("ess_bulk"), row.get("r_hat"), row.get("tau")]
        if truth:
            true = truth.get(name)
            z = (None if true is None or not row.get("sd")
                 else f"{(row['mean'] - true) / row['sd']:+.1f}")
            cells.append(z)
        rows.append(cells)
    return Table(columns, rows, caption="Posterior mean, sd and 94 % highest-density interval "
                                        "in the unit of each row (the noise sd in degrees); "
                                        "ess bulk and r_hat from ArviZ with every walker as a "
                                        "chain, tau emcee's autocorrelation time.")


#: Captions of the figures of a sampling run: what each shows and what to look for.
CAPTIONS = {
    "classes": "Which parameters are pinned down?  The relative posterior sd of each "
                       "parameter (bars, coloured by class) and with all others held fixed "
                       "(black ticks); the dashed line is the 10 % at which a parameter counts "
                       "as determined.  Look for: green bars left of the line are known on "
                       "their own; orange ones have a tick left of the line but a bar right "
                       "of it, known only in combination with others; red ones the data "
                       "leave open.",
    "predictive": "The measurement (grey), the best fit (black) and the 50 % and 90 % bands of "
                  "the posterior predictive over the last 20 s of the first record, angles in "
                  "degrees.  Look for: the measurement inside the bands.",
    "eigenspectrum": "Posterior sd along each eigen-direction of the covariance of log mu, "
                     "stiffest to sloppiest (a relative sd).  Look for: a jump of orders of "
                     "magnitude, which separates the combinations the data fix from those "
                     "they leave open.",
    "correlation": "Posterior correlation matrix.  Look for: entries near +1 or -1, pairs the "
                   "data determine only together.",
    "corner": "Pairwise marginals of the posterior draws, each in the unit of its label.  Look "
              "for: narrow diagonal ridges (strong correlations) and several islands "
              "(multimodality).",
    "traces": "Every walker's value over the steps (sampling space: log for log-scale "
              "parameters); the dashed line ends the burn-in.  Look for: walkers that mix as "
              "one band after it, with no drift and no stuck walker.",
    "autocorrelation": "Autocorrelation of each parameter's chain against the lag in steps.  "
                       "Look for: a fall to zero well within the chain's length.",
}


def posterior_sections(lp: LogPosterior, table: dict | None, ident: dict | None, images: dict, *,
                       chain_note: str | None = None, truth: dict | None = None) -> list:
    """The posterior table, identifiability classes, the physical reading and the chain's figures.

    Parameters
    ----------
    lp : LogPosterior
    table : dict or None
        ``summary.json``.
    ident : dict or None
        ``identifiability.json`` (:meth:`Identifiability.to_dict`); None
        before ``bayespend report``.
    images : dict
        Figure name (the keys of :data:`CAPTIONS`) -> matplotlib figure or
        PNG bytes; names missing are left out.
    chain_note : str, optional
        A line on the chain (its length, a warning).
    truth : dict, optional
        True values by name (a synthetic record), shown beside the posterior.

    Returns
    -------
    list of Section
    """
    sections = []
    blocks = [chain_note] if chain_note else []
    caveat = convergence_caveat(table) if table else None
    if caveat:
        blocks.append(caveat)
    if table:
        blocks.append(_posterior_table(lp, table, truth))
    if "predictive" in images:
        blocks.append(Image(images["predictive"], CAPTIONS["predictive"]))
    sections.append(Section("The posterior", blocks, anchor="posterior"))
    # The chain's own figures are long and for checking the sampler: last.
    extra = [Image(images[name], CAPTIONS[name]) for name in ("traces", "corner", "autocorrelation")
             if name in images]
    chain = Section("The chain in detail", extra, anchor="chain")
    if ident is None:
        sections[0].blocks.append("Identifiability and the physical reading: run "
                                  "`bayespend report` on this folder.")
        return sections + ([chain] if extra else [])

    blocks = []
    if "classes" in images:
        blocks.append(Image(images["classes"], CAPTIONS["classes"]))
    t = ident.get("thresholds", {})
    blocks.append(f"Classes: **well determined** = contraction >= {t.get('contraction', 0.9):g} "
                  f"and relative sd <= {t.get('rel_sd', 0.1):g}; **combination only** = known "
                  "to that precision only with the other parameters held fixed; **not "
                  "determined** otherwise.  Contraction = 1 - posterior variance / prior "
                  f"variance; from {ident.get('n_draws')} draws.")
    rows = [[f"`{name}`", row["class"].replace("_", " "), row["contraction"], row["rel_sd"],
             row["conditional_rel_sd"]] for name, row in ident["parameters"].items()]
    blocks.append(Table(["parameter", "class", "contraction", "relative sd",
                         "relative sd, others fixed"], rows))
    directions = ident.get("directions") or []
    if directions:
        blocks.append(Table(["#", "combination of log mu", "relative sd"],
                            [[k, f"`{d['label']}`", d["rel_sd"]]
                             for k, d in enumerate(directions, 1)],
                            caption="Directions of the posterior of log mu, stiffest first: "
                                    "`a X + b Y` is the product X^a Y^b."))
    for name in ("eigenspectrum", "correlation"):
        if name in images:
            blocks.append(Image(images[name], CAPTIONS[name]))
    sections.append(Section("Which parameters are pinned down?", blocks, anchor="identifiability"))

    blocks = []
    scale = ident.get("scale", {})
    if ident.get("scale_degenerate"):
        blocks.append(f"**Scale degenerate**: {scale.get('reason')}.  Remedy: {ident.get('remedy')}.")
    else:
        blocks.append(f"Not scale degenerate: {scale.get('reason')}.")
    c = ident.get("constraint")
    if c:
        verdict = ("covers 0: consistent with a physical rig" if c.get("covers_zero") else
                   "**excludes 0**: these mu cannot belong to a rigid physical rig of this model")
        blocks.append(f"Physical constraint `{c['expression']}` = {c['mean']:.3g} s², 94 % HDI "
                      f"[{c['hdi_3%']:.3g}, {c['hdi_97%']:.3g}]: {verdict}.")
    physical = ident.get("physical") or {}
    if physical:
        blocks.append(Table(["quantity", "mean", "hdi 3%", "hdi 97%", "unit"],
                            [[f"`{name}`", row.get("mean"), row.get("hdi_3%"), row.get("hdi_97%"),
                              _physical_unit(name)] for name, row in physical.items()],
                            caption="What mu determines physically (94 % HDI): joint spacings "
                                    "l from g N_ij / M_j, static moments S = M / g, inertias "
                                    "about the joints B and the damping c."))
    if ident.get("cannot_determine"):
        blocks.append("What these data cannot determine:")
        blocks.append(Bullets(ident["cannot_determine"]))
    sections.append(Section("The physical reading", blocks, anchor="physical"))

    return sections + ([chain] if extra else [])


def _physical_unit(name):
    return {"l": "m", "S": "kg m", "B": "kg m²", "c": "kg m²/s"}.get(name[:1], "")


def _verdict_blocks(lines):
    """Markdown verdict lines as page blocks: paragraphs, and '- ' lines as one list."""
    blocks, items = [], []
    for line in lines + [""]:
        if line.startswith("- "):
            items.append(line[2:])
            continue
        if items:
            blocks.append(Bullets(items))
            items = []
        if line.strip():
            blocks.append(line)
    return blocks


#: Columns of the path table: key in a path step, header, and how to show it.
_PATH_COLUMNS = (("parameter", "extension added", None), ("value", "value", None),
                 ("interval", "interval", "interval"), ("delta_bic", "delta BIC", None),
                 ("explained_fraction", "explained", None),
                 ("misfit", "residual rms / noise floor", None),
                 ("heldout_rms", "held-out rms (deg)", "degrees"),
                 ("reaches_noise_floor", "to noise floor", None))


def _path_cell(value, how):
    if value is None:
        return None
    if how == "interval":
        return "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
    if how == "degrees":
        return ", ".join(f"{np.rad2deg(v):.3g}" for v in np.atleast_1d(value))
    return value


def _path_blocks(path):
    """A diagnosis's multi-step path: its known columns as a table, anything else as listed."""
    steps = list(path) if isinstance(path, (list, tuple)) else [path]
    if steps and all(isinstance(s, dict) and "parameter" in s for s in steps):
        columns = [c for c in _PATH_COLUMNS if any(c[0] in s for s in steps)]
        rows = [[s.get("step", k)] + [
            "baseline" if key == "parameter" and s.get(key) is None
            else _path_cell(s.get(key), how) for key, _, how in columns]
            for k, s in enumerate(steps)]
        blocks = [Table(["step"] + [header for _, header, _ in columns], rows,
                        caption="The path: the extensions added one after another (a term is "
                                "kept only when it gains delta BIC > 10 over the model before "
                                "it), with the misfit and the held-out residuals after each.")]
        formulas = [f"step {s.get('step', k)}: `{s['formula']}`" for k, s in enumerate(steps)
                    if s.get("formula")]
        if formulas:
            blocks.append(Bullets(formulas))
        return blocks
    if steps and all(isinstance(s, dict) for s in steps):
        keys = list(dict.fromkeys(k for s in steps for k in s))
        rows = []
        for k, step in enumerate(steps, 1):
            cells = [k]
            for key in keys:
                value = step.get(key)
                cells.append(value if isinstance(value, (int, float, str)) or value is None
                             else str(value))
            rows.append(cells)
        return [Table(["step"] + [key.replace("_", " ") for key in keys], rows,
                      caption="The path: the extensions added one after another, with what "
                              "each step gained.")]
    return [Bullets([str(s) for s in steps])]


def diagnosis_sections(lp: LogPosterior, diagnosis, images: dict) -> list:
    """What was missing (verdict, ranked causes, path) and whether it helped (gains, residuals).

    Parameters
    ----------
    lp : LogPosterior
        The baseline posterior that was diagnosed.
    diagnosis : Diagnosis or dict
        From :func:`bayespend.analysis.discrepancy.diagnose`, or the content of
        ``diagnosis.json``; a ``path`` there is shown when present.
    images : dict
        Figure name -> matplotlib figure or PNG bytes: ``causes``,
        ``heldout`` and the ``residuals_*`` and ``residual_analysis_*`` of
        :func:`write_diagnosis`.

    Returns
    -------
    list of Section
    """
    contents = diagnosis if isinstance(diagnosis, dict) else diagnosis.to_dict()
    deg = np.rad2deg
    blocks = []
    if not isinstance(diagnosis, dict):
        blocks += _verdict_blocks(diagnosis.verdict_lines())
    elif contents.get("named_cause"):
        blocks.append(f"**Named cause: {contents['named_cause']['effect']} at "
                      f"{contents['named_cause']['where']}**.")
    blocks.append(Table(["channel", "residual rms (deg)", "noise floor (deg)"],
                        [[f"psi{i + 1}", float(deg(r)), float(deg(f))] for i, (r, f) in
                         enumerate(zip(contents["residual_rms"], contents["noise_floor"]))],
                        caption="The baseline's residuals against the noise floor estimated "
                                "from the records themselves."))
    findings = contents.get("findings")
    if not isinstance(diagnosis, dict) and len(lp.experiments) > 1:
        # Several records: say which record each finding is about.
        findings = [f"record {e.name}: {f}" for e, a in zip(lp.experiments, diagnosis.analyses)
                    for f in a.findings]
    if findings:
        blocks.append("What the baseline residuals show:")
        blocks.append(Bullets(findings))
    if "causes" in images:
        blocks.append(Image(images["causes"],
                            "What was missing?  Each candidate extension and placement, best "
                            "first: left, the share of the baseline's misfit beyond the noise "
                            "floor it explains (blue: refitted, with its delta BIC); right, its "
                            "score at the baseline (log scale).  Look for: one candidate far "
                            "ahead, with delta BIC > 10."))
    if "path" in images:
        blocks.append(Image(images["path"],
                            "The path, step by step: left, the residual rms over the noise floor "
                            "after each extension is added (1 is the floor); right, the residual "
                            "rms of each channel on the held-out later part of the records "
                            "(deg), the dashed lines the noise floor.  Look for: the misfit "
                            "falling to 1 and the held-out rms with it: what was added is "
                            "what was missing."))
    path = contents.get("path")
    if path:
        blocks += _path_blocks(path)
    rows = []
    for k, c in enumerate(contents.get("ranked_causes", []), 1):
        rows.append([k, c["effect"], c["where"], c["score"], c["explained_fraction"],
                     c.get("delta_bic"),
                     {None: None, True: "yes", False: "no"}[c.get("reaches_noise_floor")]])
    if rows:
        blocks.append(Table(["rank", "effect", "where", "score", "explained", "delta BIC",
                             "to noise floor"], rows,
                            caption=f"Criterion: {contents.get('criterion', '')}."))
    sections = [Section("What was missing?", blocks, anchor="diagnosis")]

    g = contents.get("gain") or {}
    blocks = []
    if g.get("extension") is None:
        blocks.append("No candidate was refitted: there is no extended model to compare.")
    else:
        blocks.append(Table(["measure", f"extended model ({g['extension']} free) - baseline"],
                            [["delta log-likelihood", g["delta_log_likelihood"]],
                             ["delta BIC (baseline - extended; > 10 is decisive)", g["delta_bic"]],
                             ["delta ELPD (PSIS-LOO on Laplace draws)", g.get("delta_elpd")]]))
        if "heldout" in images:
            blocks.append(Image(images["heldout"],
                                "Did it help?  Residual rms per channel on the held-out later "
                                "part of every record, for the baseline (grey) and the extended "
                                "model (blue), both fitted without it; the red dashes are the "
                                "noise floor, and the number over each bar its ratio to the "
                                "floor.  Look for: blue bars down at the floor (1.00x), where "
                                "the grey ones stand above it."))
        after = contents.get("findings_after")
        cause = (None if isinstance(diagnosis, dict) else
                 next((c for c in diagnosis.ranked if c.parameter == g["extension"]), None))
        if cause is not None and cause.analyses and len(lp.experiments) > 1:
            after = [f"record {e.name}: {f}" for e, a in zip(lp.experiments, cause.analyses)
                     for f in a.findings]
        if after:
            blocks.append("What the extended model's residuals still show:")
            blocks.append(Bullets(after))
    for name, image in images.items():
        if name.startswith("residuals_"):
            label = name[len("residuals_"):].replace("_", " ")
            blocks.append(Image(image, f"Residuals of the {label} model over time (deg), dashed "
                                       "at twice the noise floor.  Look for: structure that "
                                       "repeats with the drive, or residuals outside the band."))
    for name, image in images.items():
        if name.startswith("residual_analysis_"):
            label = name[len("residual_analysis_"):].replace("_", " ")
            blocks.append(Image(image, f"Residual tests of the {label} model: autocorrelation "
                                       "against the white-noise band, spectrum against the "
                                       "noise floor with the drive harmonics marked, and the "
                                       "strongest correlations with the states and the drive.  "
                                       "Look for: peaks at the harmonics and correlations "
                                       "beyond the white level."))
    sections.append(Section("Did it help?", blocks, anchor="gain"))
    return sections


# --------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------


def _predictive(lp, draws, fit_result, rng):
    """Best-fit and posterior-predictive angles of the first experiment."""
    pick = draws[rng.choice(draws.shape[0], size=min(N_PREDICTIVE, draws.shape[0]), replace=False)]
    predictions, ok = lp.predict(pick)
    best, _ = lp.predict(fit_result.theta[None, :])
    return best[0][0], predictions[0][ok]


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


def _markdown_row(name, row, n_links):
    cells = [_shown(name, row.get(k), n_links) for k in ("mean", "sd", "hdi_3%", "hdi_97%")]
    cells += [row.get(k) for k in ("ess_bulk", "r_hat", "tau")]
    unit = display_unit(name, n_links)[1]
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
    from . import plots

    names = [f"log {name}" if log else name for name, log in zip(lp.names, lp.log_scale)]
    images = {"traces": plots.plot_traces(samples.chain, names, burn=samples.burn_in)}
    note = (f"emcee: {samples.n_steps} steps of {samples.n_walkers} walkers, "
            f"{samples.stop_reason}; burn-in {samples.burn_in} steps.")
    sections = [fit_section(lp, fit_result)] + posterior_sections(lp, table, None, images,
                                                                  chain_note=note)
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

    from . import plots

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
    scales = np.array([display_unit(name, n)[0] for name in names])
    natural = np.where(lp.log_scale, np.exp(draws), draws) * scales
    labels = [f"{name} ({display_unit(name, n)[1]})" if display_unit(name, n)[1] else name
              for name in names]
    directions = ident_dict["directions"]
    figures = {
        "corner": plots.plot_corner(natural, labels),
        # The chain is in the sampling space: say which axes are logarithms.
        "traces": plots.plot_traces(chain, [f"log {name}" if log else name
                                            for name, log in zip(names, lp.log_scale)],
                                    burn=burn),
        "autocorrelation": plots.plot_autocorrelation(chain, names),
        "correlation": plots.plot_correlation(np.corrcoef(draws, rowvar=False), names),
        "eigenspectrum": plots.plot_eigenspectrum([d["rel_sd"] for d in directions],
                                                  [d["label"] for d in directions]),
        "classes": plots.plot_identifiability(
            names, ident.classes, ident.rel_sd, ident.conditional_rel_sd,
            threshold=ident.thresholds["rel_sd"]),
    }
    best, bands = _predictive(lp, draws, fit_result, np.random.default_rng(seed))
    record = lp.experiments[0].record
    t_end = record.times[-1]
    window = (max(record.times[0], t_end - 20.0), t_end)
    figures["predictive"] = plots.plot_predictive(record, best=best, bands=bands, t_window=window)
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
        chain_note += f"  **Warning:** {warning}"
    if summary_table:
        lines += ["| parameter | unit | mean | sd | hdi 3% | hdi 97% | ess bulk | r_hat | tau |",
                  "|---|---|---|---|---|---|---|---|---|"]
        lines += [_markdown_row(name, row, n) for name, row in summary_table.items()]
        lines += ["", "The noise sd is in degrees.  "
                  "`r_hat` is ArviZ's rank-normalised split R-hat with every walker taken as a "
                  "chain.  Walkers of one ensemble are not independent chains, so it mainly "
                  "catches a stuck walker; compare independent runs with "
                  "`bayespend.sampling.posterior.rhat_independent` (nested R-hat).  `tau` is emcee's "
                  "integrated autocorrelation time in steps.", ""]
    lines += ident.summary_lines()
    lines += ["", "## Plots", ""]
    lines += [f"![{name}]({name}.png)" for name in figures]
    written["report"] = out / "report.md"
    _write_text(written["report"], "\n".join(lines) + "\n")
    if page:
        images = _png_bytes(written, figures)
        sections = [fit_section(lp, fit_result)] + posterior_sections(
            lp, summary_table, ident_dict, images, chain_note=chain_note)
        timings = {**(timings or {}), "report": time.perf_counter() - clock}
        written["page"] = write_page(out, sections, identity=identity, timings=timings)
    return written


def write_diagnosis(out_dir, lp: LogPosterior, diagnosis, *, page=True, identity=None,
                    timings=None) -> dict:
    """Write diagnosis.json, diagnosis.md, the fits, the residual plots and report.html into ``out_dir``.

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
    from . import plots

    out = Path(out_dir)
    make_folder(out)
    written = {"diagnosis": out / "diagnosis.json", "fit_baseline": out / "fit_baseline.json"}
    with atomic_write(written["diagnosis"]) as temporary:
        diagnosis.save(temporary)
    with atomic_write(written["fit_baseline"]) as temporary:
        diagnosis.baseline.save(temporary)
    figures = {"causes": plots.plot_causes([c.to_dict() for c in diagnosis.ranked])}
    g = diagnosis.gain
    if g.get("heldout_rms_before") is not None:
        figures["heldout"] = plots.plot_heldout(g["heldout_rms_before"], g["heldout_rms_after"],
                                                noise_floor=diagnosis.noise_floor,
                                                labels=("baseline", f"{g['extension']} free"))
    path = diagnosis.to_dict().get("path")
    if path and all(isinstance(s, dict) and "misfit" in s for s in path):
        figures["path"] = plots.plot_path(path, noise_floor=diagnosis.noise_floor)
    models = [("baseline", lp, diagnosis.baseline.theta, diagnosis.analyses)]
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
            figures[f"residuals_{suffix}"] = plots.plot_residuals(
                e.record, r, noise_floor=analysis.noise_floor)
            figures[f"residual_analysis_{suffix}"] = plots.plot_residual_analysis(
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
