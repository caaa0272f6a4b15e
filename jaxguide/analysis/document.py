"""A tiny document model: a verdict box, headings, text, lists, code, tables and figures,
written as self-contained HTML (rendered from the autoescaped Jinja2 template
``templates/report.html.j2``: images embedded as base64 ``data:`` URIs, inline CSS, no
scripts) and as Markdown (tables by :meth:`pandas.DataFrame.to_markdown`) with the
figures beside it.

Each level-1 heading opens a section; the HTML lists the sections (and their level-2
headings) in a table of contents, and a section opened with ``collapsed=True`` is a
``<details>`` element.  Text may hold `code` and **bold** spans (rendered in both
formats).  Table cells are formatted by :meth:`Doc._cell` (or a per-column formatter):
NaN as '—', ±∞ as '∞' / '−∞', floats with 4 significant digits, booleans as yes / no.
"""

from __future__ import annotations

import base64
import dataclasses
import re
from pathlib import Path

import jinja2
import numpy as np
import pandas as pd
from markupsafe import Markup, escape

from jaxguide.analysis.plots import DPI as DEFAULT_DPI, save_figures

_MIME = {"png": "image/png", "svg": "image/svg+xml"}
_LOADER = jinja2.PackageLoader("jaxguide.analysis", "templates")
_ENV = jinja2.Environment(loader=_LOADER, autoescape=True, trim_blocks=True, lstrip_blocks=True)
_MD_ENV = jinja2.Environment(loader=_LOADER, autoescape=False, keep_trailing_newline=True)


@dataclasses.dataclass
class _Figure:
    name: str
    fig: object
    caption: str


class Doc:
    """A tiny document (verdict, headings, text, tables, code, figures) → HTML and Markdown."""

    def __init__(self, title: str):
        self.title = title
        self.blocks: list[tuple[str, object]] = []
        self.verdict: list[str] = []        # the summary box's items (inline markup)
        self.warnings: list[str] = []       # shown in the box, highlighted
        self.verdict_code: list[str] = []   # commands shown in the box
        self.footer = ""                    # the last line, after every (collapsed) section

    def summary(self, items, warnings=(), code=()):
        """The box at the top: what a reader acts on (items, warnings, commands)."""
        self.verdict, self.warnings, self.verdict_code = list(items), list(warnings), list(code)

    def h(self, level: int, text: str, collapsed: bool = False):
        self.blocks.append(("h", (level, text, collapsed)))

    def p(self, text: str):
        self.blocks.append(("p", text))

    def ul(self, items):
        self.blocks.append(("ul", list(items)))

    def code(self, text: str, lang: str = "bash"):
        self.blocks.append(("code", (text, lang)))

    def table(self, df: pd.DataFrame, fmt=None):
        self.blocks.append(("table", (df, fmt or {})))

    def figure(self, name: str, fig, caption: str):
        self.blocks.append(("fig", _Figure(name, fig, caption)))

    # ---------------- rendering
    @staticmethod
    def _cell(v, f=None) -> str:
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
            if np.isinf(v):
                return "∞" if v > 0 else "−∞"
            return f"{float(v):.4g}"
        return "—" if v is None else str(v)

    def _table_rows(self, df, fmt):
        cols = [str(c) for c in df.columns]
        rows = [[self._cell(r[c], fmt.get(c)) for c in df.columns] for _, r in df.iterrows()]
        return cols, rows

    def write(self, out: Path, fig_dir: Path, fmt: str = "png", dpi: int = DEFAULT_DPI,
              figure_helpers: int | None = 0) -> tuple[Path, Path]:
        """``report.md`` (figures in ``fig_dir`` as ``fmt``) and ``report.html`` (embedded:
        PNG or SVG; a PDF figure is embedded as a PNG of the same figure)."""
        fig_dir.mkdir(parents=True, exist_ok=True)
        files, embed, jobs = {}, {}, []
        for kind, obj in self.blocks:
            if kind == "fig":
                files[obj.name] = fig_dir / f"{obj.name}.{fmt}"
                embed[obj.name] = (files[obj.name] if fmt in _MIME else
                                   fig_dir / f"{obj.name}.png")
                jobs += [(obj.fig, path) for path in dict.fromkeys((files[obj.name], embed[obj.name]))]
        save_figures(jobs, dpi, figure_helpers)
        rel = fig_dir.relative_to(out)
        md_path, html_path = out / "report.md", out / "report.html"
        md_path.write_text(self.to_markdown({k: rel / v.name for k, v in files.items()}),
                           encoding="utf-8")
        html_path.write_text(self.to_html(embed), encoding="utf-8")
        return md_path, html_path

    def _block_dicts(self) -> list[dict]:
        """The blocks as the templates' dicts: raw text for Markdown, inline markup for HTML."""
        out = []
        for kind, obj in self.blocks:
            if kind == "h":
                out.append(dict(kind="h", level=obj[0], text=obj[1], collapsed=obj[2]))
            elif kind == "p":
                out.append(dict(kind="p", text=obj, html=inline_md(obj)))
            elif kind == "ul":
                out.append(dict(kind="ul", entries=obj, html=[inline_md(it) for it in obj]))
            elif kind == "code":
                out.append(dict(kind="code", text=obj[0], lang=obj[1]))
            elif kind == "table":
                cols, rows = self._table_rows(*obj)
                md = pd.DataFrame([[v.replace("|", "\\|") for v in r] for r in rows],
                                  columns=[c.replace("|", "\\|") for c in cols])
                out.append(dict(kind="table", cols=[inline_md(c) for c in cols],
                                rows=[[inline_md(v) for v in r] for r in rows],
                                md=md.to_markdown(index=False, tablefmt="github",
                                                  disable_numparse=True)))
            elif kind == "fig":
                out.append(dict(kind="fig", name=obj.name, caption=obj.caption,
                                html=inline_md(obj.caption)))
        return out

    def _context(self) -> dict:
        return dict(title=self.title, verdict=self.verdict, warnings=self.warnings,
                    verdict_code=self.verdict_code, footer=self.footer)

    def to_markdown(self, files) -> str:
        """The Markdown document; ``files``: figure name -> path relative to the document."""
        blocks = self._block_dicts()
        for b in blocks:
            if b["kind"] == "fig":
                b["file"] = Path(files[b["name"]]).as_posix()
        return _MD_ENV.get_template("report.md.j2").render(blocks=blocks, **self._context())

    def to_html(self, embed) -> str:
        """The HTML page; ``embed``: figure name -> the PNG / SVG file embedded."""
        intro, sections, ids = [], [], set()
        for b in self._block_dicts():
            if b["kind"] == "fig":
                path = embed[b["name"]]
                data = base64.b64encode(path.read_bytes()).decode("ascii")
                b["src"] = f"data:{_MIME[path.suffix[1:]]};base64,{data}"
            if b["kind"] == "h":
                b["id"], b["tag"] = _anchor(b["text"], ids), min(b["level"] + 1, 6)
            if b["kind"] == "h" and b["level"] == 1:
                sections.append(dict(id=b["id"], title=b["text"], collapsed=b["collapsed"],
                                     blocks=[], subs=[]))
            elif sections:
                sections[-1]["blocks"].append(b)
                if b["kind"] == "h" and b["level"] == 2:
                    sections[-1]["subs"].append((b["id"], b["text"]))
            else:
                intro.append(b)
        ctx = self._context()
        ctx.update(verdict=[inline_md(v) for v in self.verdict],
                   warnings=[inline_md(w) for w in self.warnings])
        return _ENV.get_template("report.html.j2").render(
            intro=intro, sections=sections, **ctx)


def _anchor(text: str, taken: set) -> str:
    """A unique HTML id from a heading."""
    base = "sec-" + (re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "x")
    aid, i = base, 2
    while aid in taken:
        aid, i = f"{base}-{i}", i + 1
    taken.add(aid)
    return aid


def inline_md(text) -> Markup:
    """Escape HTML and render `code` and **bold** spans (safe markup for the template)."""
    out = []
    for i, chunk in enumerate(str(text).split("`")):
        if i % 2:   # inside a `code` span
            out.append(Markup("<code>%s</code>") % chunk)
        else:
            bold = chunk.split("**")
            out.append(Markup("").join(Markup("<b>%s</b>") % c if j % 2 else escape(c)
                                       for j, c in enumerate(bold)))
    return Markup("").join(out)
