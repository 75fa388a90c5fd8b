"""The sections of a diagnosis's page: what was missing from the model, and whether it helped.

:func:`diagnosis_sections` turns a diagnosis (of
:func:`bayespend.analysis.discrepancy.diagnose`, or the content of its
``diagnosis.json``) into the verdict, the ranked causes, the path of
extensions and the gain, in the blocks of :mod:`bayespend.report.html`.
Its own module because none of it is shared with the page of a fit or
sampling run (:mod:`bayespend.report.run_sections`);
:func:`bayespend.report.pages.write_diagnosis` writes the files from it.
"""

from __future__ import annotations

import numpy as np

from ..inference.likelihood import LogPosterior
from .html import Bullets, Caveat, Image, Section, Table

__all__ = ["diagnosis_sections"]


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
        :func:`bayespend.report.pages.write_diagnosis`.

    Returns
    -------
    list of Section
    """
    contents = diagnosis if isinstance(diagnosis, dict) else diagnosis.to_dict()
    deg = np.rad2deg
    blocks = []
    if not isinstance(diagnosis, dict):
        blocks += _verdict_blocks(diagnosis.verdict_lines())
    if contents.get("unexplained"):
        # What the command's exit code 4 says, at the top of the page too.
        blocks.insert(0, Caveat("the misfit remains unexplained: no set of candidate terms "
                                "brings the residuals to the noise floor with decisive gains"))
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
