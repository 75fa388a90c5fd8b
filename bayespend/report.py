"""Reports: of a sampling run (identifiability, plots, summary) and of a diagnosis.

:func:`write_report` reads nothing itself;
:meth:`bayespend.rundir.RunFolder.write_report` (``bayespend report DIR``)
loads the run from ``DIR`` and calls it.  :func:`write_diagnosis` writes what
``bayespend diagnose`` shows.  Every file is written through
:func:`bayespend.rundir.atomic_write`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .fit import FitResult
from .identifiability import analyse, fisher_information, run_length_warning
from .likelihood import LogPosterior
from .rundir import atomic_write, write_json

__all__ = ["write_diagnosis", "write_report"]

#: Posterior draws simulated for the predictive bands.
N_PREDICTIVE = 40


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


def _write_text(path, text):
    with atomic_write(path) as temporary:
        temporary.write_text(text)


def write_report(out_dir, lp: LogPosterior, chain, *, burn, thin, fit_result: FitResult,
                 summary_table=None, tau=None, seed=0) -> dict:
    """Write identifiability.json, the diagnostic plots and report.md into ``out_dir``.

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

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from . import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    draws = chain[burn::thin].reshape(-1, chain.shape[-1])
    fisher = fisher_information(lp, fit_result.theta)
    ident = analyse(draws, lp, fisher=fisher)
    written = {"identifiability": out / "identifiability.json"}
    write_json(written["identifiability"], ident.to_dict())

    names = list(lp.names)
    natural = np.where(lp.log_scale, np.exp(draws), draws)
    figures = {
        "corner": plots.plot_corner(natural, names),
        "traces": plots.plot_traces(chain, names, burn=burn),
        "autocorrelation": plots.plot_autocorrelation(chain, names),
        "correlation": plots.plot_correlation(np.corrcoef(draws, rowvar=False), names),
        "eigenspectrum": plots.plot_eigenspectrum([d["rel_sd"] for d in ident.to_dict()["directions"]],
                                                  [d["label"] for d in ident.to_dict()["directions"]]),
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
    lines += [f"Chain: {chain.shape[0]} steps of {chain.shape[1]} walkers; kept {kept} after "
              f"the first {burn}.", ""]
    if warning:
        lines += [f"**Warning:** {warning}", ""]
    if summary_table:
        lines += ["| parameter | mean | sd | hdi 3% | hdi 97% | ess bulk | r_hat | tau |",
                  "|---|---|---|---|---|---|---|---|"]
        for name, row in summary_table.items():
            cells = [row.get(k) for k in ("mean", "sd", "hdi_3%", "hdi_97%", "ess_bulk", "r_hat", "tau")]
            lines.append(f"| {name} | " + " | ".join("-" if v is None else f"{v:.4g}" for v in cells) + " |")
        lines += ["", "`r_hat` is ArviZ's rank-normalised split R-hat with every walker taken as a "
                  "chain.  Walkers of one ensemble are not independent chains, so it mainly "
                  "catches a stuck walker; compare independent runs with "
                  "`bayespend.posterior.rhat_independent` (nested R-hat).  `tau` is emcee's "
                  "integrated autocorrelation time in steps.", ""]
    lines += ident.summary_lines()
    lines += ["", "## Plots", ""]
    lines += [f"![{name}]({name}.png)" for name in figures]
    written["report"] = out / "report.md"
    _write_text(written["report"], "\n".join(lines) + "\n")
    return written


def write_diagnosis(out_dir, lp: LogPosterior, diagnosis) -> dict:
    """Write diagnosis.json, diagnosis.md, the fits and the residual plots into ``out_dir``.

    Parameters
    ----------
    out_dir : path-like
    lp : LogPosterior
        The baseline posterior that was diagnosed.
    diagnosis : Diagnosis
        From :func:`bayespend.discrepancy.diagnose`.

    Returns
    -------
    dict
        What was written: name -> path.
    """
    from . import plots

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = {"diagnosis": out / "diagnosis.json", "fit_baseline": out / "fit_baseline.json"}
    with atomic_write(written["diagnosis"]) as temporary:
        diagnosis.save(temporary)
    with atomic_write(written["fit_baseline"]) as temporary:
        diagnosis.baseline.save(temporary)
    figures = {"causes": plots.plot_causes([c.to_dict() for c in diagnosis.ranked])}
    models = [("baseline", lp, diagnosis.baseline.theta, diagnosis.analyses)]
    cause = next((c for c in diagnosis.ranked if c.parameter == diagnosis.gain["extension"]), None)
    if cause is not None:
        written["fit_extended"] = out / "fit_extended.json"
        with atomic_write(written["fit_extended"]) as temporary:
            cause.refit.save(temporary)
        models.append(("extended", diagnosis.extended, cause.refit.theta, cause.analyses))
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
    return written
