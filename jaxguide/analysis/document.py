"""A tiny document model: headings, text, lists, code, tables and figures, written as
self-contained HTML (PNGs embedded as base64 ``data:`` URIs, inline CSS, no scripts)
and as Markdown with the PNGs beside it.

Text may hold `code` and **bold** spans (rendered in both formats).  Table cells
are formatted by :meth:`Doc._cell` (or a per-column formatter): NaN as '—', ±∞ as
'∞' / '−∞', floats with 4 significant digits, booleans as yes / no.
"""

from __future__ import annotations

import base64
import dataclasses
import html
from pathlib import Path

import numpy as np
import pandas as pd


@dataclasses.dataclass
class _Figure:
    name: str
    fig: object
    caption: str


class Doc:
    """A tiny document (headings, text, tables, code, figures) rendered to HTML and Markdown."""

    def __init__(self, title: str):
        self.title = title
        self.blocks: list[tuple[str, object]] = []

    def h(self, level: int, text: str):
        self.blocks.append(("h", (level, text)))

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
        cols = list(df.columns)
        rows = [[self._cell(r[c], fmt.get(c)) for c in cols] for _, r in df.iterrows()]
        return cols, rows

    def write(self, out: Path, png_dir: Path) -> tuple[Path, Path]:
        png_dir.mkdir(parents=True, exist_ok=True)
        pngs = {}
        for kind, obj in self.blocks:
            if kind == "fig":
                path = png_dir / f"{obj.name}.png"
                obj.fig.savefig(path, dpi=110, bbox_inches="tight")
                pngs[obj.name] = path
        md_path, html_path = out / "report.md", out / "report.html"
        md_path.write_text(self.to_markdown(pngs, png_dir.relative_to(out)), encoding="utf-8")
        html_path.write_text(self.to_html(pngs), encoding="utf-8")
        return md_path, html_path

    def to_markdown(self, pngs, rel: Path) -> str:
        lines = [f"# {self.title}", ""]
        for kind, obj in self.blocks:
            if kind == "h":
                lines += ["#" * (obj[0] + 1) + " " + obj[1], ""]
            elif kind == "p":
                lines += [obj, ""]
            elif kind == "ul":
                lines += [f"- {it}" for it in obj] + [""]
            elif kind == "code":
                lines += [f"```{obj[1]}", obj[0], "```", ""]
            elif kind == "table":
                cols, rows = self._table_rows(*obj)
                esc = (lambda s: str(s).replace("|", "\\|"))
                lines.append("| " + " | ".join(esc(c) for c in cols) + " |")
                lines.append("|" + "|".join("---" for _ in cols) + "|")
                lines += ["| " + " | ".join(esc(c) for c in r) + " |" for r in rows]
                lines.append("")
            elif kind == "fig":
                lines += [f"![{obj.caption}]({(rel / pngs[obj.name].name).as_posix()})", "",
                          f"*{obj.caption}*", ""]
        return "\n".join(lines)

    def to_html(self, pngs) -> str:
        e = html.escape
        parts = ["<!DOCTYPE html>", "<html lang=\"en\"><head><meta charset=\"utf-8\">",
                 f"<title>{e(self.title)}</title>", f"<style>{_CSS}</style></head><body>",
                 f"<h1>{e(self.title)}</h1>"]
        for kind, obj in self.blocks:
            if kind == "h":
                lvl = min(obj[0] + 1, 6)
                parts.append(f"<h{lvl}>{e(obj[1])}</h{lvl}>")
            elif kind == "p":
                parts.append(f"<p>{_inline_md(obj)}</p>")
            elif kind == "ul":
                parts.append("<ul>" + "".join(f"<li>{_inline_md(it)}</li>" for it in obj) + "</ul>")
            elif kind == "code":
                parts.append(f"<pre><code>{e(obj[0])}</code></pre>")
            elif kind == "table":
                cols, rows = self._table_rows(*obj)
                head = "".join(f"<th>{_inline_md(str(c))}</th>" for c in cols)
                body = "".join("<tr>" + "".join(f"<td>{_inline_md(c)}</td>" for c in r) + "</tr>"
                               for r in rows)
                parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
            elif kind == "fig":
                data = base64.b64encode(pngs[obj.name].read_bytes()).decode("ascii")
                parts.append(f"<figure><img alt=\"{e(obj.caption)}\" "
                             f"src=\"data:image/png;base64,{data}\">"
                             f"<figcaption>{_inline_md(obj.caption)}</figcaption></figure>")
        parts.append("</body></html>")
        return "\n".join(parts)


_CSS = ("body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;"
        "max-width:1200px;margin:2em auto;padding:0 1em;color:#222;line-height:1.45}"
        "table{border-collapse:collapse;margin:0.6em 0 1.2em;font-size:0.9em}"
        "th,td{border:1px solid #ccc;padding:3px 7px;text-align:right}"
        "th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}"
        "figure{margin:1em 0}img{max-width:100%;height:auto;border:1px solid #ddd}"
        "figcaption{font-size:0.9em;color:#555}pre{background:#f6f6f6;padding:0.6em;"
        "overflow-x:auto}code{background:#f6f6f6;padding:0 2px}h2{border-bottom:1px solid #ddd}")


def _inline_md(text: str) -> str:
    """Escape HTML and render `code` and **bold** spans."""
    s = html.escape(str(text))
    out = []
    for i, chunk in enumerate(s.split("`")):
        if i % 2:   # inside a `code` span
            out.append(f"<code>{chunk}</code>")
        else:
            bold = chunk.split("**")
            out.append("".join(f"<b>{c}</b>" if j % 2 else c for j, c in enumerate(bold)))
    return "".join(out)
