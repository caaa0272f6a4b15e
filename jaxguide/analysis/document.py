"""A tiny document model (a verdict box, sections of headings, text, lists, code, tables and
figures) written as Markdown and as one self-contained HTML page, both from Jinja2 templates
(``templates/``; the HTML autoescaped, its figures embedded, a table of contents, collapsible
sections).  Text may hold `code` and **bold** spans (rendered in both formats).
"""

from __future__ import annotations

import base64
import re
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd
from markupsafe import Markup, escape

from jaxguide.analysis.plots import DPI, FigureWriter

_MIME = {"png": "image/png", "svg": "image/svg+xml"}
_LOADER = jinja2.PackageLoader("jaxguide.analysis", "templates")
_ENV = jinja2.Environment(loader=_LOADER, autoescape=True, trim_blocks=True, lstrip_blocks=True)
_MD_ENV = jinja2.Environment(loader=_LOADER, autoescape=False, keep_trailing_newline=True)


class FigureFiles(FigureWriter):
    """A document's figures in ``fig_dir`` as ``fmt`` (png at ``dpi``, svg or pdf), each
    drawn once per name by this :class:`jaxguide.analysis.plots.FigureWriter` (``helpers``:
    its); the HTML embeds the PNG or SVG (a PDF figure is also written as PNG)."""

    def __init__(self, fig_dir: Path, fmt: str = "png", dpi: int = DPI,
                 helpers: int | None = 0):
        fig_dir.mkdir(parents=True, exist_ok=True)     # before the helpers start
        super().__init__(dpi, helpers)
        self.dir, self.fmt = fig_dir, fmt
        self.files: dict[str, Path] = {}       # name -> the file report.md links
        self.embed: dict[str, Path] = {}       # name -> the file report.html embeds

    def add(self, name: str, make, *args, **kwargs) -> None:
        """Write figure ``name``: ``make`` (a Figure, or a function made with the arguments,
        here or in a helper process, only when the name is new)."""
        if name in self.files:
            return
        self.files[name] = self.dir / f"{name}.{self.fmt}"
        self.embed[name] = self.files[name] if self.fmt in _MIME else self.dir / f"{name}.png"
        self.submit(make, dict.fromkeys((self.files[name], self.embed[name])), *args, **kwargs)


class Doc:
    """A document → HTML and Markdown: the templates read its attributes, the blocks as stored
    (``kind`` and its fields); text is raw, the HTML template marks it up (:func:`inline_md`)."""

    def __init__(self, title: str, figures: FigureFiles):
        self.title, self.figures = title, figures
        self.blocks: list[dict] = []
        self.verdict: list[str] = []        # the summary box's items (inline markup)
        self.warnings: list[str] = []       # shown in the box, highlighted
        self.verdict_code: list[str] = []   # commands shown in the box
        self.footer = ""                    # the last line, after every (collapsed) section

    def summary(self, items, warnings=(), code=()):
        """The box at the top: what a reader acts on (items, warnings, commands)."""
        self.verdict, self.warnings, self.verdict_code = list(items), list(warnings), list(code)

    def h(self, level: int, text: str, collapsed: bool = False):
        """A heading; level 1 opens a section (in HTML collapsed, ``<details>``, if asked)."""
        self.blocks.append(dict(kind="h", level=level, text=text, collapsed=collapsed))

    def p(self, text: str):
        self.blocks.append(dict(kind="p", text=text))

    def ul(self, items):
        self.blocks.append(dict(kind="ul", entries=list(items)))

    def code(self, text: str, lang: str = "bash"):
        self.blocks.append(dict(kind="code", text=text, lang=lang))

    def table(self, df: pd.DataFrame, fmt=None, collapsed: str | None = None):
        """A table, its cells formatted now (:func:`format_cell`, or ``fmt[column]``);
        ``collapsed``: its title, shown collapsed in HTML (``<details>``)."""
        fmt = fmt or {}
        cols = [str(c) for c in df.columns]
        rows = [[format_cell(v, fmt.get(c)) for c, v in zip(df.columns, r)]
                for r in df.itertuples(index=False)]
        md = pd.DataFrame([[v.replace("|", "\\|") for v in r] for r in rows],
                          columns=[c.replace("|", "\\|") for c in cols])
        self.blocks.append(dict(kind="table", cols=cols, rows=rows, collapsed=collapsed,
                                md=md.to_markdown(index=False, tablefmt="github",
                                                  disable_numparse=True)))

    def figure(self, name: str, caption: str, make, *args, **kwargs):
        """Figure ``name`` (:meth:`FigureFiles.add`: ``make`` and its arguments) and its caption."""
        self.figures.add(name, make, *args, **kwargs)
        self.blocks.append(dict(kind="fig", name=name, caption=caption))

    def write(self, out: Path) -> tuple[Path, Path]:
        """``report.md`` (linking the figures) and ``report.html`` (embedding them), once
        every figure is written."""
        self.figures.close()
        md_path, html_path = out / "report.md", out / "report.html"
        md_path.write_text(self.to_markdown(self.figures.dir.relative_to(out)), encoding="utf-8")
        html_path.write_text(self.to_html(), encoding="utf-8")
        return md_path, html_path

    def to_markdown(self, fig_dir: Path) -> str:
        """The Markdown document; its figures linked in ``fig_dir`` (relative to it)."""
        files = {k: (fig_dir / v.name).as_posix() for k, v in self.figures.files.items()}
        return _MD_ENV.get_template("report.md.j2").render(files=files, blocks=self.blocks,
                                                           **self._box())

    def to_html(self) -> str:
        """The HTML page: the verdict, a table of contents, a ``<section>`` (or collapsed
        ``<details>``) per level-1 heading; figures embedded as ``data:`` URIs."""
        ids, sections = set(), [dict(blocks=[], subs=[])]     # first: the blocks before any section
        for b in self.blocks:
            if b["kind"] == "h":
                b = dict(b, id=_anchor(b["text"], ids), tag=min(b["level"] + 1, 6))
            elif b["kind"] == "fig":
                path = self.figures.embed[b["name"]]
                b = dict(b, src=f"data:{_MIME[path.suffix[1:]]};base64,"
                                f"{base64.b64encode(path.read_bytes()).decode('ascii')}")
            if b["kind"] == "h" and b["level"] == 1:
                sections.append(dict(id=b["id"], title=b["text"], collapsed=b["collapsed"],
                                     blocks=[], subs=[]))
                continue
            sections[-1]["blocks"].append(b)
            if b["kind"] == "h" and b["level"] == 2:
                sections[-1]["subs"].append((b["id"], b["text"]))
        intro, *sections = sections
        return _ENV.get_template("report.html.j2").render(intro=intro["blocks"], sections=sections,
                                                          **self._box())

    def _box(self) -> dict:
        """What both templates show around the blocks: the title, the summary box, the footer."""
        return dict(title=self.title, verdict=self.verdict, warnings=self.warnings,
                    verdict_code=self.verdict_code, footer=self.footer)


def format_cell(v, f=None) -> str:
    """A table cell: ``f(v)`` if given (and it accepts v); else NaN '—', ±∞ '∞' / '−∞',
    floats with 4 significant digits, booleans yes / no."""
    if f is not None:
        try:
            return f(v)
        except (TypeError, ValueError):
            pass
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if np.isnan(v):
            return "—"
        return ("∞" if v > 0 else "−∞") if np.isinf(v) else f"{float(v):.4g}"
    return "—" if v is None else str(v)


def _anchor(text: str, taken: set) -> str:
    """A unique HTML id from a heading (``taken``: the ids so far; it gets the new one)."""
    base = "sec-" + (re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "x")
    aid, i = base, 2
    while aid in taken:
        aid, i = f"{base}-{i}", i + 1
    taken.add(aid)
    return aid


def inline_md(text) -> Markup:
    """Escape HTML and render `code` and **bold** spans (safe markup for the template)."""
    out = Markup("")
    for i, chunk in enumerate(str(text).split("`")):
        if i % 2:   # inside a `code` span
            out += Markup("<code>%s</code>") % chunk
        else:
            for j, part in enumerate(chunk.split("**")):
                out += Markup("<b>%s</b>") % part if j % 2 else escape(part)
    return out


_ENV.filters["inline"] = inline_md      # the HTML template marks up text with it
