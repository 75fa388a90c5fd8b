"""The page a person opens: ``report.html``, one self-contained file per run folder.

Every command that writes a run folder (``fit``, ``sample``, ``report``,
``diagnose``, ``sweep``, ``demo``) writes ``report.html`` there through
:func:`write_page`.  The page holds everything itself: the figures are PNG
images embedded as base64 ``data:`` URIs, the style sheet is in the page
(with an ``@media print`` part), and nothing refers to another file or to
the network, so the page can be mailed, archived or printed as it is.

A page is a title and a list of :class:`Section`; a section holds blocks:
plain text (a ``str``, with ``**bold**`` and ```code``` marked as in
Markdown), :class:`Caveat` (a warning, repeated in one box at the top of the
page, so that no warning of a run is missed below), :class:`Bullets`,
:class:`Table`, :class:`Image` (a matplotlib
figure and the caption that says what to look for) and :class:`Code`.  The
first section, what was run, is built from the folder's ``run.json``
(:func:`run_section`); the last holds the timings (:func:`timings_section`).
What each command puts in between is built in :mod:`bayespend.report.pages`.

A command of its own (``calibrate``, say) needs only::

    from bayespend.report.html import Image, Section, Table, write_page
    write_page(folder, [Section("Calibration", ["text", Image(fig, "caption")])],
               title="bayespend calibrate", timings={"calibrate": seconds})

The page is written through :func:`bayespend._io.atomic_write`.
"""

from __future__ import annotations

import base64
import datetime
import html
import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

from .._io import atomic_write

__all__ = ["COLUMN_PX", "MIN_TEXT_PX", "PAGE_NAME", "Bullets", "Caveat", "Code", "Image",
           "Section",
           "Table", "render_page", "run_section", "smallest_text", "timings_section",
           "write_page"]

#: File name of the page in its run folder.
PAGE_NAME = "report.html"
#: Resolution of the embedded figures: sharp on a laptop screen and in print,
#: a few hundred kB per figure.
DPI = 110
#: Width of the page's column in CSS px: the body's 64rem of 16 px less its
#: 1.5rem of padding on either side (``_STYLE``, ``box-sizing: border-box``).
#: A wider figure is shown shrunk to it, and its text with it.
COLUMN_PX = 976
#: The smallest text a figure may show at the column's width, in CSS px: 9 pt.
MIN_TEXT_PX = 12.0


# --------------------------------------------------------------------------
# Blocks
# --------------------------------------------------------------------------


@dataclass
class Image:
    """A figure, embedded as a PNG ``data:`` URI.

    Attributes
    ----------
    figure : matplotlib.figure.Figure or bytes
        A figure (saved here as PNG) or the bytes of a PNG file.
    caption : str
        What the figure shows and what to look for.
    alt : str, optional
        Text for readers that cannot see the image; the caption's first
        sentence by default.
    """

    figure: object
    caption: str
    alt: str | None = None

    def png(self) -> bytes:
        """The PNG bytes of the figure, in at most 256 colours (:func:`compact_png`)."""
        if isinstance(self.figure, (bytes, bytearray)):
            return compact_png(bytes(self.figure))
        buffer = io.BytesIO()
        self.figure.savefig(buffer, format="png", dpi=DPI)
        return compact_png(buffer.getvalue())


def compact_png(data: bytes) -> bytes:
    """``data``, a PNG, in a palette of at most 256 colours, if that is smaller.

    A plot has few colours but antialiasing, and a full-colour PNG of a
    corner plot or of many walkers' traces is a megabyte: the demo's page
    was 8 MB.  The palette (octree, not dithered) keeps lines and text as
    they were to within a few levels of 255 and makes the page a third.
    """
    from PIL import Image as PILImage  # matplotlib's own dependency

    with PILImage.open(io.BytesIO(data)) as image:
        rgba = image.convert("RGBA")
    # Onto white, so that a transparent background stays what a page shows.
    flat = PILImage.alpha_composite(PILImage.new("RGBA", rgba.size, "white"), rgba).convert("RGB")
    palette = flat.quantize(colors=256, method=PILImage.Quantize.FASTOCTREE,
                            dither=PILImage.Dither.NONE)
    buffer = io.BytesIO()
    palette.save(buffer, format="PNG")
    return buffer.getvalue() if buffer.tell() < len(data) else data


def smallest_text(figure):
    """The smallest text `figure` shows on a page, as the reader sees it.

    A figure is embedded at :data:`DPI` and shown at its own size, or shrunk
    to :data:`COLUMN_PX` if it is wider: a text of ``s`` points is then
    ``s * DPI / 72 * min(1, COLUMN_PX / (width * DPI))`` CSS px tall.

    Parameters
    ----------
    figure : matplotlib.figure.Figure

    Returns
    -------
    size : float
        In CSS px (compare with :data:`MIN_TEXT_PX`); ``inf`` if the figure
        shows no text.
    text : str
        That text.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.text import Text

    canvas = figure.canvas if isinstance(figure.canvas, FigureCanvasAgg) else FigureCanvasAgg(figure)
    canvas.draw()  # tick labels get their text, and layouts their places, at a draw
    renderer = canvas.get_renderer()
    shrink = min(1.0, COLUMN_PX / (figure.get_figwidth() * DPI))
    shown = figure.bbox
    sizes = [(text.get_fontsize() * DPI / 72.0 * shrink, text.get_text())
             for text in figure.findobj(Text)
             if text.get_visible() and text.get_text().strip()
             and text.get_window_extent(renderer).overlaps(shown)]
    return min(sizes, default=(float("inf"), ""), key=lambda size_text: size_text[0])


@dataclass
class Table:
    """A table of text cells.

    Attributes
    ----------
    columns : sequence of str
        Header cells (with units, e.g. ``"sd (deg)"``).
    rows : sequence of sequence
        Cells: str (inline markup allowed), numbers (shown with 4
        significant digits) or None (shown as a dash).
    caption : str, optional
    """

    columns: list
    rows: list
    caption: str | None = None


@dataclass
class Caveat:
    """A warning about the run: said where it belongs, and again in the box at the page's top.

    What the command printed as a warning (a poor fit, a bound, a chain that
    has not converged, a misfit left unexplained) is a Caveat on its page:
    the page says what the terminal said.
    """

    text: str


@dataclass
class Bullets:
    """A list of short items (str, inline markup allowed)."""

    items: list


@dataclass
class Code:
    """Preformatted text: a command line, a JSON value."""

    text: str


@dataclass
class Section:
    """A titled part of the page.

    Attributes
    ----------
    title : str
    blocks : list
        ``str`` (a paragraph), :class:`Caveat`, :class:`Bullets`, :class:`Table`,
        :class:`Image` or :class:`Code`, in page order.
    anchor : str, optional
        The section's id (for the contents at the top); made from the title
        by default.
    """

    title: str
    blocks: list = field(default_factory=list)
    anchor: str | None = None


# --------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------

_STYLE = """
:root { --ink: #1b1b1b; --muted: #555; --rule: #d0d0d0; --band: #f4f6f8; --accent: #1f5f99; }
* { box-sizing: border-box; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif;
       color: var(--ink); line-height: 1.45; margin: 0 auto; padding: 1.2rem 1.5rem 3rem;
       max-width: 64rem; font-size: 16px; }
h1 { font-size: 1.7rem; margin: 0.2rem 0 0.3rem; }
h2 { font-size: 1.3rem; margin: 2.2rem 0 0.6rem; padding-bottom: 0.2rem;
     border-bottom: 2px solid var(--rule); }
p { margin: 0.5rem 0; }
.meta { color: var(--muted); font-size: 0.9rem; margin-bottom: 0.8rem; }
nav { background: var(--band); padding: 0.5rem 0.9rem; border-radius: 4px; font-size: 0.92rem; }
nav a { color: var(--accent); text-decoration: none; margin-right: 1.1rem; white-space: nowrap; }
code, pre { font-family: ui-monospace, "DejaVu Sans Mono", Menlo, Consolas, monospace;
            font-size: 0.86em; }
pre { background: var(--band); padding: 0.5rem 0.7rem; border-radius: 4px;
      white-space: pre-wrap; word-break: break-all; }
.table-wrap { overflow-x: auto; margin: 0.7rem 0; }
table { border-collapse: collapse; font-size: 0.9rem; }
caption { caption-side: top; text-align: left; color: var(--muted); padding-bottom: 0.3rem; }
th, td { border-bottom: 1px solid var(--rule); padding: 0.22rem 0.6rem; text-align: left;
         vertical-align: top; overflow-wrap: anywhere; }
th { background: var(--band); font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
td.short { white-space: nowrap; }
td.hash { font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: 0.78rem;
          word-break: break-all; }
.caveats { border: 2px solid #b3261e; background: #fdf0ef; border-radius: 4px;
           padding: 0.5rem 0.9rem; margin: 0.8rem 0; }
.caveats ul { margin: 0.3rem 0 0; padding-left: 1.2rem; }
p.caveat { border-left: 4px solid #b3261e; padding-left: 0.6rem; }
figure { margin: 1.1rem 0 1.5rem; }
figure img { display: block; max-width: 100%; height: auto; margin: 0 auto; }
figcaption { color: var(--muted); font-size: 0.9rem; margin-top: 0.35rem; max-width: 52rem; }
@media print {
  body { max-width: none; padding: 0; font-size: 10pt; }
  nav { display: none; }
  h2 { break-after: avoid; }
  figure, table, pre { break-inside: avoid; }
  figure img { max-height: 24cm; }
  a { color: inherit; text-decoration: none; }
  @page { margin: 1.6cm; }
}
"""


def _inline(text) -> str:
    """Escaped text with ``**bold**`` and ```code``` as in Markdown."""
    out = html.escape(str(text), quote=False)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    return re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)


def _cell(value) -> tuple[str, str]:
    """(html, css class) of one table cell."""
    if value is None:
        return "&ndash;", "num"
    if isinstance(value, bool):
        return ("yes" if value else "no"), ""
    if isinstance(value, int):
        return str(value), "num"
    if isinstance(value, float):
        return (f"{value:.4g}" if value == value else "n/a"), "num"
    text = str(value)
    if re.fullmatch(r"[0-9a-f]{40,}", text):
        return text, "hash"  # a digest: small, and broken anywhere
    # A short cell (a unit, a name) is not broken across lines; a long one
    # (a path) breaks anywhere, so that no table is wider than the column.
    return _inline(value), ("short" if len(text) <= 18 and "`" not in text else "")


def _anchor(section, used):
    base = section.anchor or re.sub(r"[^a-z0-9]+", "-", section.title.lower()).strip("-")
    base = base or "section"
    anchor, k = base, 2
    while anchor in used:
        anchor, k = f"{base}-{k}", k + 1
    used.add(anchor)
    return anchor


def _block(block) -> str:
    if isinstance(block, str):
        return f"<p>{_inline(block)}</p>"
    if isinstance(block, Caveat):
        return f'<p class="caveat"><strong>Warning:</strong> {_inline(block.text)}</p>'
    if isinstance(block, Bullets):
        return "<ul>" + "".join(f"<li>{_inline(item)}</li>" for item in block.items) + "</ul>"
    if isinstance(block, Code):
        return f"<pre>{html.escape(block.text, quote=False)}</pre>"
    if isinstance(block, Table):
        parts = ['<div class="table-wrap"><table>']
        if block.caption:
            parts.append(f"<caption>{_inline(block.caption)}</caption>")
        parts.append("<thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in block.columns)
                     + "</tr></thead><tbody>")
        for row in block.rows:
            cells = []
            for value in row:
                text, css = _cell(value)
                cells.append(f'<td class="{css}">{text}</td>' if css else f"<td>{text}</td>")
            parts.append("<tr>" + "".join(cells) + "</tr>")
        parts.append("</tbody></table></div>")
        return "".join(parts)
    if isinstance(block, Image):
        data = base64.b64encode(block.png()).decode("ascii")
        alt = block.alt or block.caption.split(". ")[0]
        return (f'<figure><img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'
                f"<figcaption>{_inline(block.caption)}</figcaption></figure>")
    raise TypeError(f"a page block must be str, Caveat, Bullets, Code, Table or Image, "
                    f"got {type(block).__name__}")


def render_page(sections, *, title, subtitle=None) -> str:
    """The HTML text of a page.

    Parameters
    ----------
    sections : sequence of Section
    title : str
    subtitle : str, optional
        A line under the title (what the run was, when).

    Returns
    -------
    str
        A complete HTML5 document with no reference to any other file.
    """
    used = set()
    anchors = [_anchor(s, used) for s in sections]
    body = [f"<h1>{_inline(title)}</h1>"]
    if subtitle:
        body.append(f'<p class="meta">{_inline(subtitle)}</p>')
    caveats = [(anchor, block) for anchor, section in zip(anchors, sections)
               for block in section.blocks if isinstance(block, Caveat)]
    if caveats:
        body.append('<div class="caveats" role="alert"><strong>Warnings of this run</strong><ul>'
                    + "".join(f'<li>{_inline(c.text)} (<a href="#{a}">there</a>)</li>'
                              for a, c in caveats) + "</ul></div>")
    if len(sections) > 1:
        body.append("<nav>" + "".join(f'<a href="#{a}">{html.escape(s.title)}</a>'
                                      for a, s in zip(anchors, sections)) + "</nav>")
    for anchor, section in zip(anchors, sections):
        body.append(f'<section id="{anchor}"><h2>{_inline(section.title)}</h2>')
        body += [_block(block) for block in section.blocks]
        body.append("</section>")
    return ("<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{html.escape(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
            + "\n".join(body) + "\n</body>\n</html>\n")


# --------------------------------------------------------------------------
# The sections every page has
# --------------------------------------------------------------------------


def _json_value(value) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(value)


def _forcing_text(forcing) -> str:
    if not isinstance(forcing, dict):
        return str(forcing)
    kind = forcing.get("type")
    if kind in ("square", "sine"):
        return (f"{kind}, q = {forcing.get('q'):g} N m, {forcing.get('freq'):g} Hz, "
                f"phase {forcing.get('phase'):g} rad, joint {forcing.get('joint', 1)}")
    return _json_value(forcing)


def run_section(identity: dict | None) -> Section:
    """What was run: the command, the records and their sha256, the settings, the model.

    Parameters
    ----------
    identity : dict or None
        The content of ``run.json`` (:func:`bayespend.app.identity.run_identity`),
        or a dict of the same keys for a run without one (``sweep``).

    Returns
    -------
    Section
    """
    section = Section("What was run", anchor="run")
    if not identity:
        section.blocks.append("This folder holds no run.json: what was run is not recorded.")
        return section
    blocks = section.blocks
    blocks.append(f"Kind of run: **{identity.get('kind', 'unknown')}**, bayespend "
                  f"{identity.get('bayespend_version', '?')}.")
    command = identity.get("command")
    blocks.append(Code(" ".join(command) if command else "(not run from the command line)"))
    records = identity.get("records") or []
    if records:
        blocks.append(Table(["record", "sha256"],
                            [[r.get("path") or "(in memory)", r.get("sha256")] for r in records],
                            caption="Records, with the sha256 of each file: a resumed run or a "
                                    "report refuses a record that has changed."))
    settings = identity.get("settings")
    if isinstance(settings, dict) and settings:
        blocks.append(Table(["setting", "value"],
                            [[f"`{k}`", _json_value(v)] for k, v in settings.items()
                             if k != "data"],
                            caption="Settings of the run."))
    posterior = identity.get("posterior")
    if isinstance(posterior, dict):
        items = [f"free parameters ({len(posterior.get('names', []))}): "
                 + ", ".join(f"`{n}`" for n in posterior.get("names", []))]
        if posterior.get("fixed"):
            items.append("held fixed: " + ", ".join(f"`{k}` = {v:g}"
                                                    for k, v in posterior["fixed"].items()))
        if posterior.get("free_extensions"):
            items.append("model extensions estimated: "
                         + ", ".join(f"`{n}`" for n in posterior["free_extensions"]))
        if posterior.get("extensions"):
            items.append("model extensions held at given values: "
                         + ", ".join(f"`{k}` = {_json_value(v)}"
                                     for k, v in posterior["extensions"].items()))
        noise = posterior.get("noise", "?")
        items.append(f"noise model: {noise}" + (", AR(1)" if posterior.get("ar1") else ""))
        if posterior.get("max_step") is not None:
            items.append(f"simulator step at most {posterior['max_step']:g} s")
        blocks.append(Bullets(items))
        experiments = posterior.get("experiments") or []
        if experiments:
            blocks.append(Table(
                ["experiment", "samples", "from (s)", "to (s)", "forcing", "initial state",
                 "window (s)"],
                [[e.get("name"), e.get("n_samples"), e.get("t_start"), e.get("t_end"),
                  _forcing_text(e.get("forcing")),
                  _json_value(e.get("initial_state")), e.get("window")] for e in experiments],
                caption="The experiments the posterior is built from."))
    return section


def timings_section(timings: dict | None) -> Section:
    """Seconds per stage, and the total."""
    section = Section("Timings", anchor="timings")
    if not timings:
        section.blocks.append("No timings recorded.")
        return section
    rows = [[name.replace("_", " "), float(seconds)] for name, seconds in timings.items()]
    rows.append(["**total**", float(sum(timings.values()))])
    section.blocks.append(Table(["stage", "seconds"], rows,
                                caption="Wall-clock time of each stage of this command."))
    return section


def write_page(folder, sections, *, title=None, identity=None, timings=None) -> Path:
    """Write ``folder/report.html``: what was run, ``sections``, the timings.

    Parameters
    ----------
    folder : path-like
        The run folder; it must exist.
    sections : sequence of Section
        The content between what was run and the timings.
    title : str, optional
        ``"bayespend <kind>"`` by default.
    identity : dict, optional
        The run's identity; by default read from ``folder/run.json`` (none
        if there is none).
    timings : dict, optional
        Stage -> seconds.

    Returns
    -------
    pathlib.Path
        The page.
    """
    folder = Path(folder)
    if identity is None and (folder / "run.json").is_file():
        try:
            identity = json.loads((folder / "run.json").read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            identity = None
    kind = (identity or {}).get("kind", "run")
    title = title or f"bayespend {kind}"
    written = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z")
    subtitle = f"Run folder `{folder.resolve()}`, page written {written}."
    page = render_page([run_section(identity), *sections, timings_section(timings)],
                       title=title, subtitle=subtitle)
    path = folder / PAGE_NAME
    with atomic_write(path) as temporary:
        temporary.write_text(page, encoding="utf-8")
    return path
