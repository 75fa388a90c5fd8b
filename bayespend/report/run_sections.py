"""The sections of the page of a fit or sampling run: the fit, the posterior, what it determines.

:func:`fit_section` (the records with the fit, the estimates), and
:func:`posterior_sections` (the posterior table, the identifiability
classes, the physical reading and the chain's figures), with how each
parameter is shown (:func:`display_unit`).  They are public, so that a page
of several runs (the demo's) is made of the same parts as the page of one;
:mod:`bayespend.report.pages` writes the files of each command from them.
The sections of a diagnosis are in :mod:`bayespend.report.discrepancy_sections`.

Units: every value is shown in the unit its table or axis names; angles and
the noise sd in degrees (:func:`display_unit`).
"""

from __future__ import annotations

import numpy as np

from ..inference.fit import FitResult
from ..inference.verdict import fit_warnings
from ..inference.likelihood import LogPosterior
from ..inference.units import parameter_unit, relative_unit, shown_in
from .html import Bullets, Caveat, Image, Section, Table

__all__ = ["convergence_caveat", "display_unit", "fit_section", "posterior_sections", "scale_note",
           "shown_value"]

def display_unit(name: str, n_links: int = 3, *, scale_reference: str | None = None
                 ) -> tuple[float, str]:
    """How a parameter is shown: the factor from its internal value, and the unit.

    Parameters
    ----------
    name : str
        A parameter name of a :class:`~bayespend.inference.likelihood.LogPosterior`.
    n_links : int
    scale_reference : str, optional
        The entry of mu that fixes the scale (``lp.scale_reference``): units
        that scale with mu are shown relative to it (``B1/s²``).

    Returns
    -------
    scale : float
        Shown value = ``scale`` * internal value (180/pi for angles in rad).
    unit : str
        ``""`` for a dimensionless parameter.
    """
    return shown_in(parameter_unit(name, n_links, scale_reference=scale_reference))


def shown_value(name, value, n_links):
    """``value`` of parameter ``name`` shown in its unit (:func:`display_unit`).

    Used by every table of values, here and in the report's ``report.md``
    (:mod:`bayespend.report.pages`); None stays None.
    """
    if value is None:
        return None
    scale, _ = display_unit(name, n_links)
    return float(value) * scale


def _unit_label(name, n_links, scale_reference=None):
    unit = display_unit(name, n_links, scale_reference=scale_reference)[1]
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
    reference = lp.scale_reference
    if reference is None:
        return None
    return (f"Scale fixed by convention: {lp.start_estimate.scale_convention}.  A free swing "
            f"cannot tell the scale, so every entry of mu, and every torque, is relative to "
            f"{reference}, and the units say so (a torque in "
            f"{relative_unit('N m', reference)}); to get "
            "physical units, fix one entry you know "
            "with `--fix` (e.g. `--fix M1=...`).")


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
    from .record_plots import plot_fit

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
    blocks += [Caveat(line) for line in problems]
    scale = scale_note(lp)
    if scale:
        blocks.append(scale)
    predictions, ok = lp.predict(fit_result.theta[None, :])
    for e, prediction in zip(lp.experiments, predictions):
        residuals = e.record.angles - prediction[0]
        figure = plot_fit(e.record, prediction[0], residuals, noise_sd=sigma,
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
        rows.append([f"`{name}`", shown_value(name, value, n), shown_value(name, sd[name], n),
                     _unit_label(name, n, lp.scale_reference)])
    blocks.append(Table(["parameter", "estimate", "Laplace sd", "unit"], rows,
                        caption="Estimates at the optimum with the sd of the Laplace "
                                "approximation there."))
    if fit_result.stages:
        blocks.append(Table(
            ["stage", "records up to (s)", "method", "F (rad²)", "simulations"],
            [[k, f"{s['horizon']:g} of every window" if s.get("within_windows") else s["horizon"],
              s["method"], s["F"], s["n_evaluations"]]
             for k, s in enumerate(fit_result.stages, 1)],
            caption="The continuation in time: each stage fits a longer stretch of the records "
                    "(or of every window, where the windows' start states are estimated), "
                    "started from the stage before (docs/design.md §3.2)."))
    search = lp.start_estimate.search if lp.start_estimate is not None else None
    if search and search["candidates"]:
        blocks.append(Table(
            ["start tried", f"rms / floor, {search['window_s']:g}-s windows",
             "rms / floor, whole records", "chosen"],
            [[c["name"], f"{c['window_excess']:.3g}", f"{c['record_excess']:.3g}",
              "yes" if c["name"] == search["chosen"] else ""] for c in search["candidates"]],
            caption="How the start of the fit was found (docs/design.md §3.3): the "
                    "equation-error estimate, simulated on short windows of the records from "
                    "their own states, refined there and then on the whole records; residual rms "
                    "over the records' noise floor (1 at the floor).  The candidates differ by up "
                    f"to {search['spread']:.3g}x in an entry of mu."))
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
        cells = [f"`{name}`", _unit_label(name, n, lp.scale_reference)]
        if truth:
            cells.append(shown_value(name, truth.get(name), n))
        cells += [shown_value(name, row.get(k), n) for k in ("mean", "sd", "hdi_3%", "hdi_97%")]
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
    "predictive": "The measurement less the best fit (grey points) over the last 20 s of the "
                  "first record, with the 50 % and 90 % bands of the posterior predictive less "
                  "the best fit (new measurements: the simulations of posterior draws plus "
                  "noise drawn from their noise model), in degrees; the best fit is the black "
                  "zero line.  Look for: about half the points inside the dark band and nine "
                  "in ten inside the light one, with no stretch of points outside.",
    "eigenspectrum": "Posterior sd along each eigen-direction of the covariance of log mu, "
                     "stiffest to sloppiest (a relative sd), numbered as in the table of "
                     "directions above.  Look for: a jump of orders of "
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
                       chain_note: str | None = None, chain_warnings=(),
                       truth: dict | None = None) -> list:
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
        A line on the chain (its length, how it stopped).
    chain_warnings : sequence of str
        What the command warned of the chain (too short for its tau, not a
        posterior): :class:`~bayespend.report.html.Caveat` blocks.
    truth : dict, optional
        True values by name (a synthetic record), shown beside the posterior.

    Returns
    -------
    list of Section
    """
    sections = []
    blocks = [chain_note] if chain_note else []
    blocks += [Caveat(line) for line in chain_warnings]
    caveat = convergence_caveat(table) if table else None
    if caveat:
        blocks.append(Caveat(caveat))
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
                              _physical_unit(name, lp.scale_reference)]
                             for name, row in physical.items()],
                            caption="What mu determines physically (94 % HDI): joint spacings "
                                    "l from g N_ij / M_j, static moments S = M / g, inertias "
                                    "about the joints B and the damping c."))
    if ident.get("cannot_determine"):
        blocks.append("What these data cannot determine:")
        blocks.append(Bullets(ident["cannot_determine"]))
    sections.append(Section("The physical reading", blocks, anchor="physical"))

    return sections + ([chain] if extra else [])


def _physical_unit(name, scale_reference=None):
    """The unit of a physical combination (l, S, B, c), relative to the scale's entry if one fixes it."""
    if scale_reference is None:
        return {"l": "m", "S": "kg m", "B": "kg m²", "c": "kg m²/s"}.get(name[:1], "")
    inertia = relative_unit("kg m²", scale_reference)
    return {"l": "m", "S": f"{inertia}/m", "B": inertia,
            "c": relative_unit("kg m²/s", scale_reference)}.get(name[:1], "")
