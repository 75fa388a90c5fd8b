"""report.html: one self-contained page per run folder, with what each command must show."""

import json
import re

import html5lib
import numpy as np
import pytest
from matplotlib.figure import Figure

import bayespend as bp
from bayespend.report.diagnosis_plots import plot_heldout, plot_path
from bayespend.report.identifiability_plots import plot_identifiability
from bayespend.report.record_plots import plot_fit
from bayespend.app.cli import main
from bayespend.report.run_sections import display_unit
from bayespend.report.html import (
    COLUMN_PX,
    Bullets,
    Caveat,
    Code,
    Image,
    Section,
    Table,
    render_page,
    write_page,
)

from cli_runner import run_bayespend

# What is written and where, not numbers.
pytestmark = pytest.mark.files


#: B, N and M held at the reference values: the tests of the pages and of the
#: flags need a posterior, not the 12-parameter fit (which tests/test_cli.py covers).
FIX_BNM = ("B1=0.2705,B2=0.1547,B3=0.048,N12=0.1176,N13=0.0776,N23=0.0452,"
           "M1=11.02,M2=5.6508,M3=3.7383")


def parse_page(path_or_text):
    """The page parsed by html5lib, with what a test looks for.

    Returns
    -------
    dict
        ``images`` (src of every img), ``references`` (every src and href),
        ``sections`` (h2 texts), ``captions`` (figcaption texts), ``headers``
        (every th text), ``text`` (all text).
    """
    text = path_or_text if isinstance(path_or_text, str) else path_or_text.read_text()
    tree = html5lib.parse(text, treebuilder="etree", namespaceHTMLElements=False)
    elements = list(tree.iter())
    return {
        "images": [e.get("src") for e in elements if e.tag == "img"],
        "references": [(e.tag, e.get(a)) for e in elements for a in ("src", "href")
                       if e.get(a) is not None],
        "sections": ["".join(e.itertext()) for e in elements if e.tag == "h2"],
        "captions": ["".join(e.itertext()) for e in elements if e.tag == "figcaption"],
        "headers": ["".join(e.itertext()) for e in elements if e.tag == "th"],
        "text": "".join(tree.itertext()),
        "tags": {e.tag for e in elements},
        # The box of warnings at the top, and where it stands among the body's elements.
        "caveats": ["".join(li.itertext()) for e in elements
                    if e.tag == "div" and e.get("class") == "caveats" for li in e.iter("li")],
        "body_order": [(e.tag, e.get("class")) for e in tree.find("body")],
        "alts": [e.get("alt") for e in elements if e.tag == "img"],
        "style": "".join("".join(e.itertext()) for e in elements if e.tag == "style"),
        # Every table: its rows, each a list of (text, class) of its cells.
        "tables": [[[("".join(c.itertext()), c.get("class") or "") for c in row
                     if c.tag in ("td", "th")] for row in table.iter("tr")]
                   for table in tree.iter("table")],
    }


#: CSS px a character of a table's text takes: 0.9 rem of 16 px at about
#: 0.6 em a glyph, a monospace glyph's width (sans-serif glyphs are narrower),
#: and the padding of a cell, 0.6 rem either side.
TABLE_CHAR_PX, CELL_PADDING_PX = 0.9 * 16 * 0.6, 2 * 0.6 * 16


def table_min_width_px(rows):
    """The narrowest a table can be laid out, in CSS px.

    A column is as wide as its widest cell's longest run that cannot break:
    the whole text of a cell of class ``num`` or ``short`` (``white-space:
    nowrap``), one character of any other (``overflow-wrap: anywhere``, as
    :func:`assert_readable` checks the page's style says).
    """
    widths = {}
    for row in rows:
        for j, (text, css) in enumerate(row):
            run = len(text) if css in ("num", "short") else 1
            widths[j] = max(widths.get(j, 0.0), CELL_PADDING_PX + TABLE_CHAR_PX * run)
    return sum(widths.values())


def assert_readable(page):
    """What a browser test would check, with html5lib: alt text, tables within the column."""
    assert page["alts"] and all(alt and alt.strip() for alt in page["alts"]), page["alts"]
    assert re.search(r"th, td \{[^}]*overflow-wrap: anywhere", page["style"])
    for rows in page["tables"]:
        width = table_min_width_px(rows)
        assert width <= COLUMN_PX, (width, rows[0])


def assert_self_contained(page):
    """Every figure embedded as a PNG data URI; no reference to another file or the network."""
    assert page["images"], "the page holds no figure"
    for src in page["images"]:
        assert src.startswith("data:image/png;base64,") and len(src) > 1000, src[:60]
    for tag, ref in page["references"]:
        # Only embedded data and links within the page itself.
        assert ref.startswith("data:") or ref.startswith("#"), (tag, ref)
    assert "link" not in page["tags"] and "script" not in page["tags"] and "iframe" not in page["tags"]
    assert len(page["captions"]) == len(page["images"]), "every figure needs a caption"
    assert all("Look for" in c for c in page["captions"]), page["captions"]


# --------------------------------------------------------------------------- the page itself

def test_render_page_embeds_figures_and_escapes_text(tmp_path):
    fig = Figure(figsize=(2, 1))
    fig.add_subplot().plot([0, 1], [1, 0])
    sections = [Section("A <section>", ["**bold** and `code` & <b>not html</b>",
                                        Bullets(["one", "two"]), Code("bayespend fit x.csv"),
                                        Table(["name", "value (deg)"], [["a", 1.23456], ["b", None]]),
                                        Image(fig, "A line.  Look for: it falls.")])]
    text = render_page(sections, title="t")
    page = parse_page(text)
    assert_self_contained(page)
    assert "<b>not html</b>" in page["text"] and "<strong>bold</strong>" in text
    assert "1.235" in page["text"] and "@media print" in text
    path = write_page(tmp_path, sections, title="t", timings={"fit": 1.5})
    page = parse_page(path)
    assert page["sections"] == ["What was run", "A <section>", "Timings"]
    assert "no run.json" in page["text"]


def test_display_units():
    assert display_unit("sigma") == pytest.approx((np.rad2deg(1.0), "deg"))
    assert display_unit("sigma2")[1] == "deg"
    assert display_unit("B1")[1] == "kg m²" and display_unit("N12")[1] == "kg m²"
    assert display_unit("M3")[1] == "kg m²/s²" and display_unit("c2")[1] == "kg m²/s"
    assert display_unit("coulomb_friction[2]") == (1.0, "N m")
    assert display_unit("sensor_offset[1]")[1] == "deg"
    assert display_unit("record:omega1@0")[1] == "deg/s"


def test_new_plots_return_figures_and_label_their_axes():
    times = np.arange(200) * 0.01
    record = bp.Record(times=times, angles=np.zeros((200, 3)) + 0.01)
    fig = plot_fit(record, np.zeros((200, 3)), np.full((200, 3), 0.01), noise_sd=0.002,
                   title="r")
    assert len(fig.axes) == 6 and plot_fit(record, np.zeros((200, 3)), np.zeros((200, 3)),
                                           fig=fig) is fig
    fig = plot_identifiability(["a", "b"], {"a": "well_determined", "b": "not_determined"},
                               {"a": 0.01, "b": 2.0}, {"a": 0.005, "b": 0.05})
    fig2 = plot_heldout([0.003, 0.002], [0.0018, 0.0017], noise_floor=[0.0017, 0.0017])
    fig3 = plot_path([{"parameter": None, "misfit": 1.3, "heldout_rms": [0.002, 0.002]},
                      {"parameter": "x[1]", "misfit": 1.0, "heldout_rms": [0.0017, 0.0017]}],
                     noise_floor=0.0017)
    fit_fig = plot_fit(record, np.zeros((200, 3)), np.zeros((200, 3)))
    assert all("(deg)" in ax.get_ylabel() for ax in fit_fig.axes)
    assert [ax.get_xlabel() for ax in fit_fig.axes[-2:]] == ["t (s)", "t (s)"]
    assert "relative posterior sd" in fig.axes[0].get_xlabel()
    assert fig2.axes[0].get_ylabel() == "held-out residual rms (deg)"
    assert [ax.get_ylabel() for ax in fig3.axes] == ["residual rms / noise floor",
                                                     "held-out residual rms (deg)"]


# --------------------------------------------------------------------------- the commands' pages

@pytest.fixture(scope="module")
def record_10s(tmp_path_factory):
    """10 s of the reference experiment at 0.4 Hz with 0.2 deg noise, written by the CLI."""
    path = tmp_path_factory.mktemp("records") / "ref10.csv"
    assert main(["simulate", "--t-end", "10", "--noise-deg", "0.2", "--seed", "8",
                 "--out", str(path)]) == 0
    return path


def test_every_warning_of_a_page_is_in_one_box_at_its_top():
    page = parse_page(render_page([
        Section("First", ["text", Caveat("a poor fit"), "more"]),
        Section("Second", [Caveat("a chain too short")]), Section("Third", ["fine"])],
        title="t", subtitle="s"))
    assert page["caveats"] == ["a poor fit (there)", "a chain too short (there)"]
    # Under the title and its line, above the contents and every section.
    assert page["body_order"][:4] == [("h1", None), ("p", "meta"), ("div", "caveats"),
                                      ("nav", None)]
    assert page["text"].count("a poor fit") == 2  # in its section too
    assert parse_page(render_page([Section("A", ["fine"])], title="t"))["caveats"] == []


def test_a_poor_fit_page_says_what_the_command_warned_of(record_10s, tmp_path, capsys):
    # Issue 27: the page of a fit 52x above its noise floor said "converged"
    # and none of the CLI's warnings.  Held at 2.5 times its value, the
    # joint-1 damping makes a poor fit.
    out = tmp_path / "poor"
    code = main(["fit", str(record_10s), "--fix", "c1=0.3", "--quiet", "--out", str(out)])
    warned = [line.removeprefix("warning: ") for line in capsys.readouterr().err.splitlines()
              if line.startswith("warning: ")]
    assert code == 4 and any("poor fit" in line for line in warned)
    page = parse_page(out / "report.html")
    # Each warning the command printed, in the box (markup aside: compare the words).
    boxed = " ".join(page["caveats"]).replace("`", "")
    for line in warned:
        assert " ".join(line.replace("`", "").split()[:8]) in boxed, line
    assert "converged." not in page["text"]
    assert_readable(page)
    # And fit.json says the same.
    stored = json.loads((out / "fit.json").read_text())
    assert stored["verdict"] == "poor" and stored["warnings"] == warned
    assert bp.FitResult.load(out / "fit.json").F == stored["F"]  # still a fit.json


def test_a_free_swing_page_gives_units_relative_to_the_entry_that_fixes_the_scale(tmp_path,
                                                                                    capsys):
    # Issue 27: with B1 = 1 fixed for a free swing, M1 and c1 were labelled
    # kg m²/s² and kg m²/s while the page said they were relative to B1.
    times = np.arange(501) * 0.01
    mu = bp.PAPER_PARAMS[[0, 1, 3, 6, 7, 9, 10]]  # B1 B2 N12 M1 M2 c1 c2: the double's
    record = bp.synthetic_record(mu, bp.NoForcing(), times, y0=[0.5, 0.2, 0, 0],
                                 noise_sd=np.deg2rad(0.05), seed=2)
    path = tmp_path / "swing.csv"
    bp.write_record(path, record)
    out = tmp_path / "fit"
    main(["fit", str(path), "--forcing", "none", "--quiet", "--out", str(out)])
    printed = capsys.readouterr().out
    assert "scale: B1 = 1" in printed
    expected = {"M1": "B1/s²", "M2": "B1/s²", "c1": "B1/s", "c2": "B1/s", "B2": "B1",
                "N12": "B1", "sigma": "rad",
                # The start state, estimated (its unit does not scale with mu).
                "record:psi1@0": "rad", "record:psi2@0": "rad",
                "record:omega1@0": "rad/s", "record:omega2@0": "rad/s"}
    stored = json.loads((out / "fit.json").read_text())["units"]
    assert stored == expected
    # The command line and the page: each value with its unit, angles in degrees.
    people = {name: unit.replace("rad", "deg") for name, unit in expected.items()}
    for name, unit in people.items():
        line = next(line for line in printed.splitlines() if line.split()[:1] == [name])
        assert line.endswith(f" {unit}"), line
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    assert_readable(page)
    table = next(rows for rows in page["tables"] if rows[0][0][0] == "parameter")
    shown = {row[0][0]: row[3][0] for row in table[1:]}
    assert shown == people
    assert "relative to B1" in page["text"]


def test_fit_writes_its_page(record_10s, tmp_path, capsys):
    out = tmp_path / "fit"
    assert main(["fit", str(record_10s), "--fix", FIX_BNM, "--out", str(out), "--quiet"]) == 0
    assert "report.html" in capsys.readouterr().out
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    assert page["sections"][:2] == ["What was run", "Does the fit match the data?"]
    assert page["sections"][-1] == "Timings"
    identity = json.loads((out / "run.json").read_text())
    assert identity["records"][0]["sha256"] in page["text"]
    assert "bayespend fit" in page["text"]
    assert {"estimate", "Laplace sd", "unit"} <= set(page["headers"])
    assert "deg" in page["text"] and "kg m²" in page["text"]


def test_sample_then_report_fill_the_page(record_10s, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sample", str(record_10s), "--fix", FIX_BNM, "--out", str(out), "--walkers", "10",
                 "--steps", "30", "--seed", "1", "--quiet"]) == 0
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    assert "The posterior" in page["sections"]
    assert "Which parameters are pinned down?" not in page["sections"]
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    assert_readable(page)
    # 30 steps of 10 walkers cannot pass the usual checks of a chain: the box says so.
    assert any("has not converged by the usual checks" in line for line in page["caveats"])
    for title in ("What was run", "Does the fit match the data?", "The posterior",
                  "Which parameters are pinned down?", "The physical reading", "Timings"):
        assert title in page["sections"], title
    assert {"mean", "sd", "hdi 3%", "hdi 97%", "unit", "class"} <= set(page["headers"])
    # Every figure of the report is on the page (and its PNG beside it).
    assert len(page["images"]) >= 8
    # sigma in degrees in the posterior table, as in the fit line: 0.2 deg planted.
    summary = json.loads((out / "summary.json").read_text())
    shown = f"{np.rad2deg(summary['sigma']['mean']):.4g}"
    assert shown in page["text"]
    assert "| sigma | deg |" in (out / "report.md").read_text()


def test_diagnose_page_shows_cause_path_and_gain(tmp_path, capsys):
    record = tmp_path / "ref06.csv"
    bp.write_record(record, bp.reference_record(0.6).select(end=10.0))
    out = tmp_path / "diag"
    assert main(["diagnose", str(record), "--freq", "0.6", "--candidates",
                 "coulomb_friction[2],torque_bias[1]", "--confirm", "1", "--quiet",
                 "--out", str(out)]) == 0
    capsys.readouterr()
    page = parse_page(out / "report.html")
    assert_self_contained(page)
    assert_readable(page)
    for title in ("Does the baseline fit match the data?", "What was missing?", "Did it help?",
                  "Timings"):
        assert title in page["sections"], title
    captions = " ".join(page["captions"])
    assert "What was missing?" in captions and "Did it help?" in captions
    assert "Residuals of the baseline" in captions
    diagnosis = json.loads((out / "diagnosis.json").read_text())
    if diagnosis.get("path"):
        assert "The path" in page["text"]
    assert "delta BIC" in page["text"]


# --------------------------------------------------------------------------- extensions

@pytest.fixture(scope="module")
def friction_record(tmp_path_factory):
    """The first 25 s of the shipped 0.6 Hz stand-in (planted 0.01 N m friction in joint 2)."""
    path = tmp_path_factory.mktemp("records") / "ref06_25s.csv"
    bp.write_record(path, bp.reference_record(0.6).select(end=25.0))
    return path


@pytest.mark.slow
def test_sample_with_every_parameter_free_covers_the_planted_friction(friction_record, tmp_path,
                                                                      capsys):
    out = tmp_path / "ext"
    code = main(["sample", str(friction_record), "--freq", "0.6", "--free", "coulomb_friction[2]",
                 "--walkers", "30", "--steps", "60", "--seed", "2", "--quiet", "--out", str(out)])
    assert code == 0
    row = json.loads((out / "summary.json").read_text())["coulomb_friction[2]"]
    # Planted 0.01 N m; 25 s fix it to a few per cent, and the 94 % HDI must hold it.
    assert row["hdi_3%"] < 0.01 < row["hdi_97%"], row


def test_sample_with_free_friction_covers_the_planted_value(friction_record, tmp_path, capsys):
    out = tmp_path / "ext"
    # B, N and M at the values the stand-in was made with (scripts/make_reference_data.py);
    # the damping, the friction and sigma free: the friction trades off against c2.
    code = main(["sample", str(friction_record), "--freq", "0.6", "--free", "coulomb_friction[2]",
                 "--fix", FIX_BNM, "--walkers", "12", "--steps", "30", "--seed", "2", "--quiet",
                 "--out", str(out)])
    assert code == 0
    capsys.readouterr()
    row = json.loads((out / "summary.json").read_text())["coulomb_friction[2]"]
    # Planted 0.01 N m (scripts/make_reference_data.py); the 94 % HDI of a short
    # chain started from the Laplace approximation must hold it.
    assert row["hdi_3%"] < 0.01 < row["hdi_97%"], row
    identity = json.loads((out / "run.json").read_text())
    assert identity["settings"]["free"] == ["coulomb_friction[2]"]
    assert identity["posterior"]["free_extensions"] == ["coulomb_friction[2]"]
    # The default step: the kernel sub-steps the friction's reversals itself.
    assert identity["posterior"]["max_step"] is None
    page = parse_page(out / "report.html")
    assert "coulomb_friction[2]" in page["text"] and "N m" in page["text"]
    # Resuming or reporting with another model is refused, naming the difference.
    code = main(["sample", str(friction_record), "--freq", "0.6", "--free", "forcing_lag",
                 "--fix", FIX_BNM, "--resume", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "free differs" in err
    code = main(["report", str(out), "--free", "forcing_lag"])
    err = capsys.readouterr().err
    assert code == 2 and "--free differs" in err


@pytest.mark.parametrize("flags, fragment", [
    (["--free", "coulomb_friction[7]"], "coulomb_friction[7]"),
    (["--free", "friction"], "is no model extension"),
    (["--extensions", "coulomb_friction[2]"], "--extensions: expected NAME=VALUE"),
    (["--free", "coulomb_friction[2]", "--extensions", "coulomb_friction=0.01"],
     "both free (--free) and held (--extensions)"),
])
def test_extension_flags_are_checked(record_10s, tmp_path, capsys, flags, fragment):
    code = main(["fit", str(record_10s), *flags, "--quiet", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err, err
    assert not (tmp_path / "x" / "fit.json").exists()


def test_held_extensions_are_recorded(record_10s, tmp_path, capsys):
    out = tmp_path / "held"
    assert main(["fit", str(record_10s), "--extensions", "coulomb_friction[2]=0.001",
                 "--fix", FIX_BNM, "--quiet", "--out", str(out)]) == 0
    capsys.readouterr()
    identity = json.loads((out / "run.json").read_text())
    assert identity["settings"]["extensions"] == {"coulomb_friction[2]": 0.001}
    assert identity["posterior"]["extensions"]["coulomb_friction"] == [0.0, 0.001, 0.0]


# --------------------------------------------------------------------------- progress

def test_fit_reports_progress_unless_quiet(tmp_path):
    record = tmp_path / "long.csv"
    assert main(["simulate", "--t-end", "40", "--noise-deg", "0.1", "--seed", "3",
                 "--out", str(record)]) == 0
    # Most of mu held at the truth: the stages are what is tested, not the optimum.
    command = ["fit", record, "--fix", FIX_BNM]
    loud = run_bayespend(*command, "--out", tmp_path / "a", cwd=tmp_path)
    assert loud.returncode == 0, loud.stderr
    stages = [line for line in loud.stderr.splitlines() if line.startswith("fit: stage")]
    assert len(stages) >= 5, loud.stderr  # 1, 2, 5, 10, 20 s, the whole record, Nelder-Mead
    assert "the first 20 s" in loud.stderr and "Laplace" in loud.stderr
    quiet = run_bayespend(*command, "--out", tmp_path / "b", "--quiet", cwd=tmp_path)
    assert quiet.returncode == 0, quiet.stderr
    assert "fit:" not in quiet.stderr, quiet.stderr


def test_a_chain_that_fails_the_usual_checks_is_said_to_on_the_page():
    # The demo's extended posterior had converged: false (r_hat up to 1.086,
    # ess_bulk 507-699) and its page showed no caveat.
    from bayespend.report.run_sections import ESS_BULK_LIMIT, R_HAT_LIMIT, convergence_caveat

    good = {"B1": {"r_hat": 1.004, "ess_bulk": 1200.0}, "c1": {"r_hat": 1.0, "ess_bulk": 900.0}}
    assert convergence_caveat(good) is None
    slow = {**good, "c2": {"r_hat": 1.086, "ess_bulk": 507.0}}
    line = convergence_caveat(slow)
    assert "r_hat up to 1.09 (above 1.01) for 1 of 3" in line and "ess_bulk" not in line
    short = {**good, "c3": {"r_hat": 1.0, "ess_bulk": ESS_BULK_LIMIT - 1.0}}
    assert f"ess_bulk down to {ESS_BULK_LIMIT - 1:.0f}" in convergence_caveat(short)
    assert R_HAT_LIMIT == 1.01


def test_embedded_figures_are_palette_pngs_that_look_as_drawn():
    # The demo's page was 8 MB of full-colour PNGs; a palette keeps a plot
    # as drawn.  The bound: antialiased grey levels move to the nearest of
    # 256 palette colours, a few levels of 255 at most on average.
    import io

    from PIL import Image as PILImage

    rng = np.random.default_rng(4)
    fig = Figure(figsize=(6, 3))
    ax = fig.add_subplot()
    for k in range(40):  # many translucent lines: thousands of distinct colours
        ax.plot(np.cumsum(rng.normal(size=300)), lw=0.5, alpha=0.3, color=f"C{k % 10}")
    full = io.BytesIO()
    fig.savefig(full, format="png", dpi=110)
    compact = Image(fig, "Lines.").png()
    assert len(compact) < 0.6 * len(full.getvalue())
    with PILImage.open(io.BytesIO(compact)) as image:
        assert image.mode == "P"
        drawn = np.asarray(image.convert("RGB"), dtype=float)
    with PILImage.open(full) as image:
        original = np.asarray(image.convert("RGB"), dtype=float)
    assert drawn.shape == original.shape
    assert np.mean(np.abs(drawn - original)) < 3.0
    # Bytes given already: compacted alike; bytes that would grow are kept.
    assert Image(full.getvalue(), "Lines.").png() == compact
    tiny = Figure(figsize=(0.2, 0.2))
    small = io.BytesIO()
    tiny.savefig(small, format="png", dpi=10)
    assert len(Image(small.getvalue(), "Tiny.").png()) <= len(small.getvalue())
