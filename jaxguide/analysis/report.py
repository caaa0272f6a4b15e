"""Statistical safety report of a sweep run: ``report.html``, ``report.md``, ``summary.json``.

Input: a run directory written by ``jaxguide sweep`` (``study.toml``,
``meta.json``, ``results.parquet``).  Output (``--out``, default
``RUN_DIR/report``):

* ``report.html`` — self-contained (PNGs embedded as base64 ``data:`` URIs,
  inline CSS, no scripts): opens offline;
* ``report.md`` with the PNGs beside it in ``figures/``;
* ``summary.json`` — the numbers of the report, machine-readable.

What it computes (:func:`build_report`):

* **Failure** of an engagement: ``status != "ok"``, i.e. the range error left
  the safe set (``violated``) *or* the state became non-finite
  (``nonfinite``; safety unknown, counted as a failure — conservative).
  The count of each is reported separately.
* **Violation probability**, overall and per grid cell, with the exact
  two-sided Clopper–Pearson 95 % interval and the exact one-sided 95 % upper
  bound; for zero failures also the closed form 1 − 0.05^(1/n) and the rule
  of three 3/n (:mod:`jaxguide.analysis.stats`).  The overall figure pools
  engagements of different cells: it is the probability for an engagement
  drawn uniformly from the study's grid, not a property of any one gain.
* **Zero-failure sample size** to certify a target probability (default
  1e-3 at 95 %).
* **Grid figures** over the two main grid axes (the first two of the study;
  a third gives one panel per value; more are pooled — the marginal over the
  rest; one axis gives line plots).
* **Steady-state bound verdict**: fraction of finite engagements (where the
  bound is defined; the corrected one is not where |Δ| ≥ K2) in which the
  printed and the corrected bound hold, and the cells where either fails in
  some engagement.
* **Worst engagements** (smallest ``margin_min``; non-finite first), each
  re-simulated with its trajectory and plotted, with the exact
  ``jaxguide rerun`` command.
* **Gain recommendation**: Pareto set of grid cells over (violation upper
  bound ↓, worst margin ↑, median effort ↓, convergence time ↓).
  *Convergence time* is not a streamed metric; it is computed here by
  re-simulating ``conv_samples`` engagements per cell with their trajectory:
  the first time after which |ε| stays below ``conv_tol`` · min(a, b) to the
  end of the run (∞ if it never settles); a cell is rated by the 90th
  percentile over its re-simulated engagements.  *Recommended*: the Pareto
  cells without any observed failure (else those with the smallest upper
  bound), ranked by upper bound, convergence time, worst margin, effort.
  They are chosen on the same samples that rate them (optimistic);
  ``--holdout N`` re-runs the top recommended cells with N fresh samples (a
  new seed) and reports those intervals separately.
"""

from __future__ import annotations

import base64
import dataclasses
import html
import json
import math
import platform
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from jaxguide.analysis import report_plots as rp
from jaxguide.analysis import stats

FAILURE_NOTE = ("failure = violated (ε left (−a, b)) or non-finite (state became NaN/Inf; "
                "counted as a failure)")
OBJECTIVES = {"upper": "min", "margin_worst": "max", "effort_median": "min", "t_conv_p90": "min"}
OBJECTIVE_LABELS = {
    "upper": "violation probability, one-sided 95 % upper bound (↓)",
    "margin_worst": "worst margin min(b − ε, ε + a) over the cell (m, ↑)",
    "effort_median": "median effort ∫J dt (↓)",
    "t_conv_p90": "90th-percentile convergence time (s; ∞ if > 10 % never settle; ↓)",
}


# ====================================================================== loading

@dataclasses.dataclass
class Run:
    """A sweep run directory, loaded."""

    dir: Path
    study: dict
    meta: dict
    df: pd.DataFrame
    axes: list[str]

    @property
    def name(self) -> str:
        return str(self.study.get("name") or self.meta.get("study") or self.dir.name)


def load_run(run_dir) -> Run:
    """Read ``study.toml``, ``meta.json`` and ``results.parquet`` of a run directory."""
    from jaxguide.sim.validation import InputError

    d = Path(run_dir)
    res = d / "results.parquet"
    if not res.is_file():
        raise InputError(f"RUN_DIR: {str(d)!r} has no results.parquet; "
                         "allowed: a directory written by 'jaxguide sweep'")
    df = pd.read_parquet(res)
    study = {}
    if (d / "study.toml").is_file():
        with open(d / "study.toml", "rb") as fh:
            study = tomllib.load(fh)
    meta = {}
    if (d / "meta.json").is_file():
        with open(d / "meta.json") as fh:
            meta = json.load(fh)
    return Run(d, study, meta, df, grid_axes(meta, df, study))


def _axis_names_from(obj) -> list[str]:
    """Axis names from a meta / study entry: list of str, list of dicts, or dict name → values."""
    if obj is None:
        return []
    if isinstance(obj, dict):
        if "axes" in obj:
            return _axis_names_from(obj["axes"])
        return [str(k) for k in obj]
    if isinstance(obj, (list, tuple)):
        out = []
        for item in obj:
            if isinstance(item, str):
                out.append(item)
            elif isinstance(item, dict):
                for key in ("column", "name", "param", "path", "field"):
                    if key in item:
                        out.append(str(item[key]))
                        break
        return out
    return []


def _match_column(name: str, columns) -> str | None:
    cols = list(columns)
    if name in cols:
        return name
    for cand in (name.replace(".", "_"), name.split(".")[-1], "grid_" + name,
                 "grid." + name, "grid_" + name.split(".")[-1]):
        if cand in cols:
            return cand
    ends = [c for c in cols if c.endswith("." + name) or c.endswith("_" + name)]
    return ends[0] if len(ends) == 1 else None


def grid_axes(meta: dict, df: pd.DataFrame, study: dict | None = None) -> list[str]:
    """Column names of the grid axes, in the study's order.

    Read from ``meta.json`` (``grid_axes``/``axes``/``grid``), else the
    study's ``[grid]`` table; each name is matched to a results column.
    Fallback: numeric columns constant within every cell and varying
    between cells.
    """
    names: list[str] = []
    for key in ("grid_columns", "grid_axes", "axes", "grid"):
        if key in meta:
            names = _axis_names_from(meta[key])
            if names:
                break
    if not names and study:
        names = _axis_names_from(study.get("grid"))
    cols = [c for c in (_match_column(n, df.columns) for n in names) if c]
    if cols or names:
        return list(dict.fromkeys(cols))
    return _infer_axes(df)


def _infer_axes(df: pd.DataFrame) -> list[str]:
    if "cell" not in df or df["cell"].nunique() <= 1:
        return []
    skip = {"id", "cell", "sample", "seed"}
    out = []
    g = df.groupby("cell")
    for c in df.columns:
        if c in skip or not pd.api.types.is_numeric_dtype(df[c]) or df[c].dtype == bool:
            continue
        if df[c].nunique(dropna=True) > 1 and (g[c].nunique(dropna=False) <= 1).all():
            out.append(c)
    return out


# ====================================================================== statistics

def failure_mask(df: pd.DataFrame) -> np.ndarray:
    """True where an engagement failed (status not ok; else violated or non-finite)."""
    if "status" in df:
        return (df["status"].astype(str) != "ok").to_numpy()
    bad = np.zeros(len(df), bool)
    for c in ("violated", "nonfinite"):
        if c in df:
            bad |= df[c].fillna(True).astype(bool).to_numpy()
    return bad


def _bool_col(df, name) -> pd.Series:
    if name not in df:
        return pd.Series(np.nan, index=df.index)
    return df[name].astype("float")


def _q(x: pd.Series, q: float) -> float:
    v = pd.to_numeric(x, errors="coerce").to_numpy(dtype=float)
    v = v[np.isfinite(v)]
    return float(np.quantile(v, q)) if v.size else math.nan


def _status_counts(df: pd.DataFrame) -> tuple[int, int]:
    """(violated, non-finite) counts; a non-finite engagement is not counted as violated."""
    if "status" in df:
        st = df["status"].astype(str)
        return int((st == "violated").sum()), int((st == "nonfinite").sum())
    nf = df["nonfinite"].astype(bool) if "nonfinite" in df else pd.Series(False, index=df.index)
    v = df["violated"].astype(bool) if "violated" in df else pd.Series(False, index=df.index)
    return int((v & ~nf).sum()), int(nf.sum())


def _agg(sub: pd.DataFrame, confidence: float) -> dict:
    fail = failure_mask(sub)
    n, k = len(sub), int(fail.sum())
    ps = stats.proportion_summary(k, n, confidence)
    clean = sub[~sub["nonfinite"].astype(bool)] if "nonfinite" in sub else sub
    nv, nf = _status_counts(sub)
    out = dict(n=n, k=k, n_violated=nv, n_nonfinite=nf,
               p_hat=ps["p_hat"], ci_lo=ps["ci_lo"], ci_hi=ps["ci_hi"], upper=ps["upper"],
               rule_of_three=ps["rule_of_three"],
               margin_worst=(-math.inf if "nonfinite" in sub and sub["nonfinite"].astype(bool).any()
                             else _q(sub["margin_min"], 0.0)) if "margin_min" in sub else math.nan,
               margin_median=_q(sub["margin_min"], 0.5) if "margin_min" in sub else math.nan,
               eps_ss_median=_q(clean["eps_ss"], 0.5) if "eps_ss" in sub else math.nan,
               eps_ss_p95=_q(clean["eps_ss"], 0.95) if "eps_ss" in sub else math.nan,
               effort_median=_q(clean["effort"], 0.5) if "effort" in sub else math.nan,
               effort_p95=_q(clean["effort"], 0.95) if "effort" in sub else math.nan)
    for col, key in (("ss_bound_printed", "ss_bound_printed_med"),
                     ("ss_bound_corrected", "ss_bound_corrected_med")):
        out[key] = _q(sub[col], 0.5) if col in sub else math.nan
    for col, bcol, key in (("ss_bound_holds", "ss_bound_printed", "ss_printed_holds"),
                           ("ss_bound_corrected_holds", "ss_bound_corrected", "ss_corrected_holds"),
                           ("k2_condition_met", None, "k2_met")):
        base = sub if bcol is None else clean
        if bcol is not None and bcol in base:
            base = base[pd.to_numeric(base[bcol], errors="coerce").notna()]
        v = _bool_col(base, col)
        out[key] = float(v.mean()) if v.notna().any() else math.nan
    if "t_conv" in sub:
        t = pd.to_numeric(sub["t_conv"], errors="coerce").dropna().to_numpy(float)
        out["t_conv_n"] = int(t.size)
        out["t_conv_settled"] = float(np.isfinite(t).mean()) if t.size else math.nan
        # inverted_cdf picks a sample (∞ allowed) instead of interpolating (∞ − ∞ = NaN)
        out["t_conv_median"] = float(np.quantile(t, 0.5, method="inverted_cdf")) if t.size else math.nan
        out["t_conv_p90"] = float(np.quantile(t, 0.9, method="inverted_cdf")) if t.size else math.nan
    return out


def cell_table(df: pd.DataFrame, by: list[str] | None = None,
               confidence: float = stats.DEFAULT_CONFIDENCE) -> pd.DataFrame:
    """Per-cell statistics (one row per value combination of ``by``; default the ``cell`` column).

    Columns: the ``by`` columns (and ``cell``), ``n, k`` (failures),
    ``n_violated, n_nonfinite, p_hat, ci_lo, ci_hi`` (two-sided exact),
    ``upper`` (one-sided exact), ``rule_of_three`` (k = 0 only),
    ``margin_worst`` (−∞ if the cell has a non-finite engagement),
    ``margin_median``, ``eps_ss_median, eps_ss_p95``, ``effort_median,
    effort_p95`` (over finite engagements), ``ss_bound_printed_med, ss_bound_corrected_med``,
    ``ss_printed_holds, ss_corrected_holds`` (fractions among finite
    engagements where the bound is defined), ``k2_met`` (fraction), and
    ``t_conv_n, t_conv_settled`` (fraction), ``t_conv_median, t_conv_p90``
    (∞ counts as never settled) when ``t_conv`` is present (NaN rows: not
    re-simulated).  Passing a subset of the grid axes as ``by`` gives the marginal
    over the others.
    """
    keys = list(by) if by else (["cell"] if "cell" in df else [])
    rows = []
    if not keys:
        rows.append(dict(cell=0, **_agg(df, confidence)))
        return pd.DataFrame(rows)
    for key, sub in df.groupby(keys, sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        row = dict(zip(keys, key))
        if "cell" not in row and "cell" in sub:
            cells = sub["cell"].unique()
            row["cell"] = cells[0] if len(cells) == 1 else f"{len(cells)} cells"
        row.update(_agg(sub, confidence))
        rows.append(row)
    return pd.DataFrame(rows)


def attach_axes(cells: pd.DataFrame, df: pd.DataFrame, axes: list[str]) -> pd.DataFrame:
    """Add the grid-axis values of each cell to a ``cell``-keyed table."""
    if not axes or "cell" not in df:
        return cells
    vals = df.groupby("cell")[axes].first().reset_index()
    return cells.drop(columns=[a for a in axes if a in cells]).merge(vals, on="cell", how="left")


def worst_engagements(df: pd.DataFrame, n: int) -> pd.DataFrame:
    """The n engagements with the smallest ``margin_min`` (non-finite ones first)."""
    if n <= 0 or not len(df):
        return df.iloc[:0]
    key = pd.to_numeric(df["margin_min"], errors="coerce").fillna(-np.inf)
    if "nonfinite" in df:
        key = key.where(~df["nonfinite"].astype(bool), -np.inf)
    order = np.argsort(key.to_numpy(), kind="stable")[:n]
    return df.iloc[order]


def convergence_time(traj: pd.DataFrame, a: float, b: float, tol_frac: float = 0.1) -> float:
    """First time after which |ε| ≤ tol_frac · min(a, b) for the rest of the run (∞ if never;
    NaN samples count as outside the band)."""
    t = traj["t"].to_numpy(dtype=float)
    e = np.abs(traj["eps"].to_numpy(dtype=float))
    if not t.size:
        return math.nan
    tol = tol_frac * min(a, b)
    outside = ~(e <= tol)  # NaN counts as outside
    if outside[-1]:
        return math.inf
    idx = np.nonzero(outside)[0]
    return float(t[0]) if not idx.size else float(t[idx[-1] + 1])


def recommend(cells: pd.DataFrame, objectives: dict[str, str] | None = None) -> np.ndarray:
    """Pareto mask of grid cells over ``objectives`` (default :data:`OBJECTIVES`,
    those present; columns entirely NaN are left out)."""
    obj = dict(objectives or OBJECTIVES)
    obj = {c: d for c, d in obj.items() if c in cells and cells[c].notna().any()}
    if not obj or not len(cells):
        return np.zeros(len(cells), bool)
    return stats.pareto_mask(cells, obj)


def rank_recommended(cells: pd.DataFrame, mask) -> pd.DataFrame:
    """Pareto cells ordered: upper bound ↑, convergence time (p90) ↑, worst margin ↓, effort ↑."""
    sub = cells[np.asarray(mask, bool)].copy()
    keys, asc = [], []
    for c, a in (("upper", True), ("t_conv_p90", True), ("margin_worst", False),
                 ("effort_median", True)):
        if c in sub:
            keys.append(c)
            asc.append(a)
    return sub.sort_values(keys, ascending=asc, na_position="last") if keys else sub


# ====================================================================== re-simulation

def _study(run: Run):
    from jaxguide.study import studies

    if not hasattr(run, "_study_obj"):
        src = run.dir / "study.toml"
        run._study_obj = studies.load_study(src if src.is_file() else run.study)
    return run._study_obj


def run_config(run: Run, save_stride: int | None = None):
    """The SimConfig the run used (random inputs on iff any engagement needs them)."""
    from jaxguide.study import studies

    st = _study(run)
    if "random_inputs" in run.meta:
        ri = bool(run.meta["random_inputs"])
    else:
        ri = bool(np.any(studies.effective(run.df, "target.body_amax") > 0)
                  or np.any(studies.effective(run.df, "disturbance.rand_amp") > 0))
    cfg = st.config(ri)
    return dataclasses.replace(cfg, save_stride=save_stride) if save_stride else cfg


def engagement_keys(seed: int, ids):
    """Per-engagement keys ``fold_in(key(seed), id)`` (the sweep's convention, jaxguide.study.sweep)."""
    import jax
    import jax.numpy as jnp

    root = jax.random.key(int(seed))
    return jax.vmap(lambda i: jax.random.fold_in(root, i))(jnp.asarray(np.asarray(ids), jnp.int32))


RERUN_CHUNK = 32     # fixed batch shape of re-simulations (one compile per report)
RERUN_SAMPLE_DT = 0.02


def simulate_rows(run: Run, rows: pd.DataFrame, sample_dt: float = RERUN_SAMPLE_DT,
                  chunk: int = RERUN_CHUNK):
    """Re-simulate engagements (rows of the results table) with their trajectories.

    Rows run in fixed-shape batches of ``chunk`` (the last one padded), so
    every call with the same ``sample_dt`` reuses one compiled function.

    Returns:
        ``(metrics, trajs)``: a DataFrame of the re-simulated metrics (index of
        ``rows``) and a list of trajectory tables (:func:`jaxguide.sim.trajectory.to_frame`).
    """
    import jax

    from jaxguide.sim import simulate as integrate

    from jaxguide.study import studies

    from jaxguide.sim import trajectory
    from jaxguide.model.metrics import METRIC_NAMES

    if not len(rows):
        return pd.DataFrame(columns=METRIC_NAMES), []
    st = _study(run)
    stride = max(1, int(round(sample_dt / st.dt)))
    cfg = run_config(run, save_stride=stride)
    mparts, trajs = [], []
    for start in range(0, len(rows), chunk):
        part = rows.iloc[start:start + chunk]
        pad = chunk - len(part)
        padded = pd.concat([part, part.iloc[[-1] * pad]]) if pad else part
        params = studies.params_from_table(padded)
        keys = engagement_keys(st.seed, padded["id"].to_numpy())
        m, traj = jax.block_until_ready(integrate.simulate_batch(keys, params, cfg))
        m = {k: np.asarray(v)[: len(part)] for k, v in m.items()}
        mparts.append(pd.DataFrame({k: m[k] for k in METRIC_NAMES}, index=part.index))
        traj = {k: np.asarray(v) for k, v in traj.items()}
        host = studies.params_from_table(part, host=True)
        for i in range(len(part)):
            one = {k: v[i] for k, v in traj.items()}
            p_i = jax.tree_util.tree_map(lambda x: x[i], host)
            trajs.append(trajectory.to_frame(one, p_i, cfg))
    return pd.concat(mparts), trajs


def rerun_command(run_dir, eid: int, out: str | None = None) -> str:
    """The exact shell command that re-runs one engagement."""
    out = out or f"{Path(run_dir) / 'rerun'}/{int(eid)}"
    return f"jaxguide rerun {run_dir} --id {int(eid)} --out {out}"


# ====================================================================== document model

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


# ====================================================================== report

def _fmt_p(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    v = float(v)
    if v == 0:
        return "0"
    return f"{v:.3g}" if v >= 1e-3 else f"{v:.2e}"


def _interval_text(s: dict) -> str:
    return f"[{_fmt_p(s['ci_lo'])}, {_fmt_p(s['ci_hi'])}]"


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, pd.DataFrame):
        return [_jsonable(r) for r in obj.to_dict(orient="records")]
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, Path):
        return str(obj)
    return obj


PROVENANCE_KEYS = ("study", "seed", "device", "devices", "platform", "backend", "n_engagements",
                   "engagements", "chunk", "chunk_size", "wall_s", "wall_time_s",
                   "engagement_steps_per_s", "steps_per_s", "versions", "jax", "jaxlib", "numpy",
                   "python", "jaxguide", "created", "started", "finished", "dtype", "x64")


def _provenance_rows(run: Run) -> pd.DataFrame:
    def flat(d, prefix=""):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f"{prefix}{k}.")
            else:
                yield f"{prefix}{k}", v

    meta = dict(run.meta)
    inv = meta.pop("invocations", None)
    if isinstance(inv, list) and inv:
        meta["invocations"] = len(inv)
        if isinstance(inv[-1], dict):
            meta["last_invocation"] = inv[-1]
    items = dict(flat(meta))
    items.setdefault("engagements (results rows)", len(run.df))
    rows = []
    for k, v in items.items():
        if isinstance(v, (list, tuple)):
            v = ", ".join(str(x) for x in v) if len(v) <= 12 else f"{len(v)} items"
        rows.append(dict(field=k, value=v))
    return pd.DataFrame(rows)


def _axes_for_figures(run: Run, df: pd.DataFrame, confidence):
    """(axes used, cell table for figures, note): at most three axes; more are pooled."""
    axes = run.axes
    if len(axes) <= 3:
        cells = attach_axes(cell_table(df, confidence=confidence), df, axes)
        return axes, cells, ""
    used = axes[:3]
    cells = cell_table(df, by=used, confidence=confidence)
    note = (f"The study has {len(axes)} grid axes; the grid figures show {', '.join(used)} "
            f"and pool the engagements over {', '.join(axes[3:])} (the marginal).")
    return used, cells, note


def build_report(run_dir, out=None, worst: int = 5, holdout: int = 0, *,
                 confidence: float = stats.DEFAULT_CONFIDENCE, target_p: float = 1e-3,
                 conv_samples: int = 8, conv_tol: float = 0.1, holdout_cells: int = 3,
                 holdout_seed: int | None = None, rerun: bool = True,
                 sensitivities: bool = True, progress=print) -> dict:
    """Write ``report.html``, ``report.md`` (+ ``figures/``) and ``summary.json``.

    Args:
        run_dir: a directory written by ``jaxguide sweep``.
        out: output directory (default ``RUN_DIR/report``).
        worst: number of worst engagements to tabulate and re-simulate.
        holdout: fresh samples per recommended cell (0 = none).
        confidence: level of all intervals.
        target_p: violation probability to certify with zero failures.
        conv_samples: engagements per cell re-simulated for the convergence
            time (0 = leave convergence time out of the recommendation).
        conv_tol: settling band as a fraction of min(a, b).
        holdout_cells: how many of the ranked Pareto cells the hold-out re-runs.
        holdout_seed: seed of the hold-out (default: the run's seed + 1).
        rerun: re-simulate at all (False: no trajectories, no convergence time).
        sensitivities: add the gain sensitivities (reverse mode and finite
            differences) of one engagement of the top recommended cell, over
            min(tf, 20 s); a failure there leaves a note, the report is still written.
        progress: a callable for progress lines (None: silent).

    Returns:
        The summary dict (also written to ``summary.json``).
    """
    say = progress or (lambda *_: None)
    t_start = time.perf_counter()
    run = load_run(run_dir)
    out = Path(out) if out is not None else run.dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    df = run.df.copy()
    pct = f"{confidence:.0%}"
    doc = Doc(f"Safety report: {run.name}")
    summary: dict = dict(study=run.name, run_dir=str(run.dir), grid_axes=run.axes,
                         confidence=confidence, failure_definition=FAILURE_NOTE)

    # ---------------------------------------------------------------- convergence time
    conv_note = "not computed"
    tconv = None
    if rerun and conv_samples > 0 and len(df):
        say(f"report: convergence time from {conv_samples} re-simulated engagement(s) per cell")
        df["t_conv"] = np.nan
        picks = (df.groupby("cell", group_keys=False).head(conv_samples)
                 if "cell" in df else df.head(conv_samples))
        try:
            tconv = _convergence_times(run, picks, conv_tol)
        except Exception as exc:  # noqa: BLE001 - e.g. a run from an older schema
            tconv = None
            conv_note = f"not computed: re-simulation failed ({_short_error(exc)})"
            say(f"report: warning: {conv_note}")
            df = df.drop(columns="t_conv")
    if rerun and conv_samples > 0 and len(df) and tconv is not None:
        df.loc[tconv.index, "t_conv"] = tconv
        conv_note = (f"for {conv_samples} re-simulated engagement(s) per cell (its first "
                     f"samples), the first time after which |ε| ≤ {conv_tol:g}·min(a, b) until "
                     "the end of the run (∞ if it never settles, e.g. a non-finite run); a cell "
                     "is rated by the 90th percentile over its re-simulated engagements")
    summary["convergence_time_definition"] = conv_note

    cells = attach_axes(cell_table(df, confidence=confidence), df, run.axes)
    overall = stats.proportion_summary(int(failure_mask(df).sum()), len(df), confidence)
    nv, nf = _status_counts(df)
    overall.update(n_violated=nv, n_nonfinite=nf)
    n_cert = stats.samples_to_certify(target_p, confidence)
    summary.update(overall=overall, certification=dict(
        target_p=target_p, confidence=confidence, zero_failure_samples=n_cert,
        samples_per_cell=int(cells["n"].min()) if len(cells) else 0,
        cells_meeting=int(((cells["k"] == 0) & (cells["n"] >= n_cert)).sum()) if len(cells) else 0))

    # ---------------------------------------------------------------- study and provenance
    doc.h(1, "Study and provenance")
    doc.p(f"Run directory: `{run.dir}`. Engagements: **{len(df)}** in **{len(cells)}** grid "
          f"cell(s); grid axes: {', '.join(f'`{a}`' for a in run.axes) or 'none'}.")
    doc.table(_provenance_rows(run))
    if run.study:
        doc.p("Study file (`study.toml`):")
        doc.code(_study_text(run), lang="toml")

    # ---------------------------------------------------------------- overall
    doc.h(1, "Violation probability")
    doc.p(f"Definition: {FAILURE_NOTE}. Intervals are exact (Clopper–Pearson): two-sided "
          f"{pct}, and the one-sided {pct} upper bound. The overall figure pools all cells "
          "(an engagement drawn uniformly from the grid), so it describes the study, not one gain.")
    orow = dict(scope="overall", n=overall["n"], failures=overall["k"],
                violated=overall["n_violated"], nonfinite=overall["n_nonfinite"],
                rate=overall["p_hat"], **{f"two-sided {pct} CI": _interval_text(overall),
                                          f"one-sided {pct} upper": overall["upper"]})
    if overall["k"] == 0:
        orow["1 − β^(1/n)"] = stats.upper_bound_zero(overall["n"], confidence)
        orow["rule of three 3/n"] = overall["rule_of_three"]
    doc.table(pd.DataFrame([orow]), fmt={"rate": _fmt_p, f"one-sided {pct} upper": _fmt_p,
                                         "1 − β^(1/n)": _fmt_p, "rule of three 3/n": _fmt_p})
    doc.p(f"To certify a violation probability below **{target_p:g}** at {pct} confidence with "
          f"zero failures needs n = ⌈ln β / ln(1 − ε_p)⌉ = **{n_cert}** engagements per "
          f"configuration (β = {1 - confidence:.3g}). This run has {summary['certification']['samples_per_cell']}"
          f" per cell (fewest); {summary['certification']['cells_meeting']} cell(s) meet it.")
    doc.table(pd.DataFrame([dict(target=f"{p:g}", **{"zero-failure n": stats.samples_to_certify(p, confidence)})
                            for p in (1e-2, 1e-3, 1e-4)]))

    doc.h(2, "Per grid cell")
    show = ["cell", *run.axes, "n", "k", "n_nonfinite", "p_hat", "ci_lo", "ci_hi", "upper",
            "rule_of_three", "margin_worst", "eps_ss_median", "eps_ss_p95", "effort_median"]
    if "t_conv_median" in cells:
        show += ["t_conv_settled", "t_conv_median", "t_conv_p90"]
    pfmt = {c: _fmt_p for c in ("p_hat", "ci_lo", "ci_hi", "upper", "rule_of_three")}
    doc.p(f"k = failures, p_hat = k/n, [ci_lo, ci_hi] two-sided exact {pct}, upper = one-sided "
          f"exact {pct} (for k = 0: 1 − β^(1/n)), rule_of_three = 3/n (k = 0 only); margins, "
          "ε_ss in m; ε_ss over finite engagements; margin_worst = −∞ if a cell has a non-finite "
          "engagement (its metrics froze at the last finite sample).")
    doc.table(cells[[c for c in show if c in cells]], fmt=pfmt)
    summary["cells"] = cells

    # ---------------------------------------------------------------- grid figures
    say("report: figures")
    fig_axes, fcells, pool_note = _axes_for_figures(run, df, confidence)
    doc.h(1, "Grid maps")
    if pool_note:
        doc.p(pool_note)
    if fig_axes:
        doc.p("Main grid axes: " + ", ".join(f"`{a}`" for a in fig_axes[:2])
              + (f"; one panel per value of `{fig_axes[2]}`" if len(fig_axes) > 2 else "") + ".")
    _grid_figures(doc, fcells, fig_axes, confidence)
    if sensitivities and len(df):
        doc.h(2, "Gain sensitivities")
        try:
            summary["sensitivities"] = _sensitivity_section(doc, run, df, cells, say)
        except Exception as exc:  # noqa: BLE001 - report what failed, keep the rest
            doc.p(f"**Gain sensitivities failed** ({_short_error(exc)}); the rest of the report "
                  "is unaffected.")
            say(f"report: warning: gain sensitivities failed ({_short_error(exc)})")
            summary["sensitivities"] = dict(error=_short_error(exc))
    else:
        summary["sensitivities"] = None

    # ---------------------------------------------------------------- distributions
    doc.h(1, "Distributions over all engagements")
    doc.figure("ecdf_eps", rp.plot_eps_ecdf(df), "Empirical CDFs of ε_min and ε_max over each "
               "engagement; dashed lines at −a and b (the safe set).")
    doc.figure("margin_hist", rp.plot_margin_hist(df), "Histogram of the worst margin "
               "min over time of min(b − ε, ε + a); ≤ 0 m is a violation (log counts).")

    # ---------------------------------------------------------------- steady-state bound
    doc.h(1, "Steady-state bound verdict")
    window = _window_start(run)
    ss = _ss_verdict(df, cells, run.axes, window)
    summary["ss_bound"] = ss
    doc.p("The paper's bound (|Δ| / (max(a, b)² K1 K2))^(1/3) (printed) and the corrected bound "
          "(`jaxguide.model.theory.ss_bound_corrected`: sliding residual of the sampled sign or the "
          "boundary layer, min(a, b) instead of max(a, b); undefined where |Δ| ≥ K2 or no "
          "equilibrium exists), checked against ε_ss = mean |ε| over the final window, among "
          "finite engagements where the bound is defined (violated engagements included: the "
          "claim is about the steady state).")
    pctf = lambda v: f"{v:.1%}" if v == v else "—"  # noqa: E731
    doc.table(pd.DataFrame(ss["table"]), fmt={"fraction holds": pctf, "fraction holds there": pctf})
    if window is not None:
        doc.p(f"`reached before window`: engagements whose estimated reaching phase "
              f"|α(ε(0))| / (K2 − sup|Δ|) ends before the ε_ss window starts (t = {window:g} s); "
              f"{ss['not_reached']} finite engagement(s) are still reaching the sliding surface "
              "then (large K1 and ε(0) give |α(ε(0))| of 10²–10³ m/s, closed at only K2 − |Δ| "
              "m/s²), so their ε_ss is not a steady-state error.")
    for key, label, frac in (("printed_fail_cells", "printed", "ss_printed_holds"),
                             ("corrected_fail_cells", "corrected", "ss_corrected_holds")):
        bad = ss[key]
        if bad:
            doc.p(f"Cells where the **{label}** bound fails in some engagement ({len(bad)} of "
                  f"{len(cells)}, worst first): " + _cell_list(bad, cells, run.axes, frac))
        elif ss["table"]:
            doc.p(f"The {label} bound holds in every engagement of every cell (where defined).")
    if ss.get("zero_bound"):
        doc.p(f"{ss['zero_bound']} engagement(s) have a printed bound of 0 (|Δ| = 0: no target "
              "acceleration and no disturbance); any nonzero ε_ss (e.g. from chattering of the "
              "exact sign at a fixed step) then counts as a failure of that bound.")
    if ss.get("corrected_undefined"):
        doc.p(f"The corrected bound is undefined (no sliding mode, |Δ| ≥ K2, or no quasi-static "
              f"equilibrium inside the safe set) for {ss['corrected_undefined']} finite "
              "engagement(s); they are left out of its fraction.")
    doc.figure("ss_scatter", rp.plot_ss_scatter(df), "Measured ε_ss against the predicted bound "
               "(log–log). Points above y = x break the bound.")

    # ---------------------------------------------------------------- worst cases
    doc.h(1, "Worst engagements")
    summary["worst"] = _worst_section(doc, run, df, worst, rerun, say)

    # ---------------------------------------------------------------- recommendation
    doc.h(1, "Gain recommendation")
    summary["recommendation"] = _recommend_section(doc, run, cells, conv_note)

    # ---------------------------------------------------------------- holdout
    if holdout > 0 and summary["recommendation"]["recommended_cells"]:
        doc.h(1, f"Hold-out check ({holdout} fresh samples per recommended cell)")
        try:
            summary["holdout"] = _holdout_section(doc, run, summary["recommendation"], holdout,
                                                  holdout_cells, holdout_seed, confidence, say,
                                                  cells)
        except Exception as exc:  # noqa: BLE001 - report what failed, keep the rest
            doc.p(f"**Hold-out run failed** ({_short_error(exc)}).")
            say(f"report: warning: hold-out failed ({_short_error(exc)})")
            summary["holdout"] = dict(error=_short_error(exc))
    else:
        summary["holdout"] = None

    summary["report_wall_s"] = round(time.perf_counter() - t_start, 3)
    doc.p(f"Report generated in {summary['report_wall_s']:.1f} s by jaxguide "
          f"{_version()} (Python {platform.python_version()}).")
    md, htm = doc.write(out, out / "figures")
    with open(out / "summary.json", "w") as fh:
        json.dump(_jsonable(summary), fh, indent=2)
        fh.write("\n")
    summary["files"] = dict(html=str(htm), md=str(md), json=str(out / "summary.json"))
    say(f"report: {htm}, {md}, {out / 'summary.json'}")
    return summary


def _short_error(exc: BaseException) -> str:
    msg = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {msg[0][:200] if msg else ''}"


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("jaxguide")
    except Exception:  # noqa: BLE001
        return "unknown"


def _study_text(run: Run) -> str:
    p = run.dir / "study.toml"
    if p.is_file():
        text = p.read_text(encoding="utf-8")
        return text if len(text) < 6000 else text[:6000] + "\n# … (truncated)"
    return json.dumps(run.study, indent=2)


def _cell_list(cell_ids, cells: pd.DataFrame, axes, frac_col: str | None = None) -> str:
    sub = cells[cells["cell"].isin(cell_ids)]
    if frac_col in sub:
        sub = sub.sort_values(frac_col)
    parts = []
    for _, r in sub.head(40).iterrows():
        vals = ", ".join(f"{_axis_name(a)} = {rp.fmt_value(r[a])}" for a in axes if a in r)
        if frac_col in r and pd.notna(r[frac_col]):
            vals += f"{': ' if vals else ''}holds in {r[frac_col]:.0%}"
        parts.append(f"cell {int(r['cell'])}" + (f" ({vals})" if vals else ""))
    more = len(sub) - 40
    return "; ".join(parts) + (f"; … and {more} more" if more > 0 else "") + "."


def reaching_time_estimate(df: pd.DataFrame) -> np.ndarray:
    """Estimated length of the sliding-mode reaching phase, |α(ε(0))| / (K2 − sup|Δ|), in s.

    The range law starts far off its sliding surface: z(0) = ṙ(0) − α(ε(0)) with
    α = −(c² − ε²) K1 ε³ (c the active bound), e.g. α ≈ −1.5·10³ m/s for
    K1 = 0.011, ε(0) = 11.5 m, b = 15 m, and ż = −K2 sign(z) + Δ closes it at
    no more than K2 − |Δ| m/s².  Until then ε is not in steady state.  (|ṙ(0)|
    ≤ V_P + V_T is neglected against |α|.)  ∞ where K2 ≤ sup|Δ|.
    """
    need = {"r0", "r_d", "a", "b", "K1", "K2"}
    if not need <= set(df):
        return np.full(len(df), np.nan)
    eps0 = df["r0"].to_numpy(float) - df["r_d"].to_numpy(float)
    c = np.where(eps0 > 0, df["b"].to_numpy(float), df["a"].to_numpy(float))
    alpha0 = np.abs((c * c - eps0 * eps0) * df["K1"].to_numpy(float) * eps0**3)
    delta = df["delta_bound"].to_numpy(float) if "delta_bound" in df else 0.0
    rate = df["K2"].to_numpy(float) - delta
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(rate > 0, alpha0 / np.where(rate > 0, rate, 1.0), np.inf)


def _ss_verdict(df, cells, axes, window_start: float | None = None) -> dict:
    """Where the steady-state bounds hold: among finite engagements where the bound is defined,
    and among those whose estimated reaching phase ends before the averaging window starts."""
    finite = ~df["nonfinite"].astype(bool) if "nonfinite" in df else pd.Series(True, index=df.index)
    settled = pd.Series(True, index=df.index)
    if window_start is not None:
        settled = pd.Series(reaching_time_estimate(df) < window_start, index=df.index)
    table, out = [], {}
    for col, bcol, label, key in (("ss_bound_holds", "ss_bound_printed", "printed", "printed_fail_cells"),
                                  ("ss_bound_corrected_holds", "ss_bound_corrected", "corrected",
                                   "corrected_fail_cells")):
        if col not in df:
            out[key] = []
            continue
        bound = pd.to_numeric(df[bcol], errors="coerce") if bcol in df else pd.Series(0.0, index=df.index)
        applicable = finite & bound.notna()
        holds = df.loc[applicable, col].astype(bool)
        row = {"bound": label, "finite engagements": int(finite.sum()),
               "bound defined": int(applicable.sum()),
               "fraction holds": float(holds.mean()) if len(holds) else math.nan,
               "fails": int((~holds).sum())}
        if window_start is not None:
            h2 = df.loc[applicable & settled, col].astype(bool)
            row["reached before window"] = int(len(h2))
            row["fraction holds there"] = float(h2.mean()) if len(h2) else math.nan
            out[f"{label}_holds_fraction_reached"] = row["fraction holds there"]
        table.append(row)
        bad = df.loc[applicable][~holds]
        out[key] = sorted(int(c) for c in bad["cell"].unique()) if "cell" in bad else []
        out[f"{label}_holds_fraction"] = float(holds.mean()) if len(holds) else None
    out["table"] = table
    if window_start is not None:
        out["window_start_s"] = window_start
        out["not_reached"] = int((finite & ~settled).sum())
    if "ss_bound_printed" in df:
        out["zero_bound"] = int((pd.to_numeric(df.loc[finite, "ss_bound_printed"],
                                               errors="coerce") == 0).sum())
    if "ss_bound_corrected" in df:
        out["corrected_undefined"] = int(df.loc[finite, "ss_bound_corrected"].isna().sum())
    return out


SS_REFS = (("ss_bound_printed_med", "printed bound (cell median)"),
           ("ss_bound_corrected_med", "corrected bound (cell median)"))


def _grid_figures(doc: Doc, cells: pd.DataFrame, axes, confidence):
    pct = f"{confidence:.0%}"
    doc.figure("grid_violation", rp.plot_violation_grid(cells, axes, confidence=confidence),
               f"Violation probability per cell: observed k/n and the exact one-sided {pct} "
               "upper bound (Clopper–Pearson).")
    specs = [
        ("grid_margin", "margin_worst", "worst margin min(b − ε, ε + a) (m)",
         dict(cmap="RdYlGn", center=0.0, vmin=-_margin_span(cells), vmax=_margin_span(cells)),
         "Worst margin in each cell (≤ 0: some engagement violated the safe set; the colour "
         "scale is clipped, the text gives the value; −∞: a non-finite engagement)."),
        ("grid_eps_ss_median", "eps_ss_median", r"median $\epsilon_{ss}$ (m)",
         dict(cmap="viridis", text="{eps_ss_median:.2g}\nvs {ss_bound_printed_med:.2g}",
              text_cols=["ss_bound_printed_med"], refs=SS_REFS),
         "Median steady-state error per cell; the text gives it beside the printed bound "
         "(median over the cell)."),
        ("grid_eps_ss_p95", "eps_ss_p95", r"95th-percentile $\epsilon_{ss}$ (m)",
         dict(cmap="viridis", text="{eps_ss_p95:.2g}\nvs {ss_bound_printed_med:.2g}",
              text_cols=["ss_bound_printed_med"], refs=SS_REFS),
         "95th percentile of the steady-state error per cell, beside the printed bound."),
        ("grid_effort", "effort_median", r"median effort $\int J\,dt$", dict(cmap="magma_r"),
         "Median control effort per cell."),
    ]
    cells = cells.copy()
    if {"eps_ss_p95", "ss_bound_printed_med"} <= set(cells):
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = cells["eps_ss_p95"] / cells["ss_bound_printed_med"]
        cells["ss_ratio_log10"] = np.log10(ratio.where(ratio > 0))
        specs.insert(3, ("grid_ss_ratio", "ss_ratio_log10",
                         r"log$_{10}$(p95 $\epsilon_{ss}$ / printed bound)",
                         dict(cmap="coolwarm", center=0.0),
                         "Ratio of the 95th-percentile ε_ss to the printed bound (log10; > 0: "
                         "the bound is exceeded by at least 5 % of the cell). Grey: bound 0 or ε_ss 0."))
    if "t_conv_median" in cells and cells["t_conv_median"].notna().any():
        specs.append(("grid_t_conv", "t_conv_median", "median convergence time (s)",
                      dict(cmap="viridis_r"), "Median convergence time of the re-simulated "
                      "engagements per cell (grey: not settled)."))
    for name, col, label, kw, caption in specs:
        if col not in cells or not cells[col].notna().any():
            continue
        hline = 0.0 if col == "margin_worst" else None
        fig = rp.plot_grid_metric(cells, axes, col, label=label, hline=hline,
                                  hline_label="boundary" if hline is not None else None, **kw)
        doc.figure(name, fig, caption)


def _window_start(run: Run) -> float | None:
    """Start of the ε_ss averaging window, (1 − ss_fraction)·tf, from meta.json or the study."""
    tf = run.meta.get("tf", (run.study.get("sim") or {}).get("tf"))
    frac = run.meta.get("ss_fraction", (run.study.get("sim") or {}).get("ss_fraction", 0.2))
    try:
        return (1.0 - float(frac)) * float(tf)
    except (TypeError, ValueError):
        return None


def _margin_span(cells: pd.DataFrame) -> float:
    """Half-range of the margin colour scale: the largest positive margin (≥ 1 m)."""
    v = pd.to_numeric(cells.get("margin_worst", pd.Series(dtype=float)), errors="coerce").to_numpy(float)
    v = v[np.isfinite(v)]
    return float(max(1.0, np.max(np.abs(v[v > 0])) if (v > 0).any() else 1.0))


def _convergence_times(run: Run, picks: pd.DataFrame, tol_frac: float) -> pd.Series:
    """Convergence time of each picked engagement (re-simulated in one batch)."""
    _, trajs = simulate_rows(run, picks)
    out = [convergence_time(tr, float(r["a"]), float(r["b"]), tol_frac)
           for tr, (_, r) in zip(trajs, picks.iterrows())]
    return pd.Series(out, index=picks.index, dtype=float)


def _worst_section(doc: Doc, run: Run, df: pd.DataFrame, n: int, rerun: bool, say) -> dict:
    """Tables, rerun commands and re-simulated figures of the worst engagements.

    The worst ``n`` by ``margin_min`` (non-finite first).  If some of those
    are non-finite (a numerical blow-up, typically K1 too large for dt), the
    worst ``n`` *finite* engagements follow too: those are the safety failures
    of the law itself.
    """
    from jaxguide.analysis import plots

    groups = [("smallest margin_min (non-finite first)", worst_engagements(df, n))]
    nonf = df["nonfinite"].astype(bool) if "nonfinite" in df else pd.Series(False, index=df.index)
    if groups[0][1].get("nonfinite", pd.Series(dtype=bool)).astype(bool).any() and (~nonf).any():
        groups.append(("finite engagements with the smallest margin_min", worst_engagements(df[~nonf], n)))
    if not len(groups[0][1]):
        doc.p("No engagements.")
        return dict(groups=[])
    union = pd.concat([g for _, g in groups])
    union = union[~union.index.duplicated()]
    trajs, mdf = {}, None
    if rerun:
        say(f"report: re-simulating the {len(union)} worst engagement(s)")
        try:
            mdf, tr = simulate_rows(run, union)
            trajs = dict(zip(union.index, tr))
        except Exception as exc:  # noqa: BLE001 - e.g. a run from an older schema
            doc.p(f"**Re-simulation failed** ({_short_error(exc)}): no trajectories. A run "
                  "written by an older jaxguide may lack input columns the current code needs.")
            say(f"report: warning: re-simulation failed ({_short_error(exc)})")
    cols = ["id", "cell", *run.axes, "status", "margin_min", "eps_min", "eps_max", "t_violation",
            "eps_ss", "effort"]
    out_groups, plotted = [], set()
    for title, wdf in groups:
        doc.h(2, f"Worst {len(wdf)}: {title}")
        table = wdf[[c for c in cols if c in wdf]].copy()
        records = [dict(id=int(r["id"]), cell=int(r["cell"]) if "cell" in r else None,
                        status=r.get("status"), margin_min=float(r["margin_min"]),
                        command=rerun_command(run.dir, int(r["id"]))) for _, r in wdf.iterrows()]
        if mdf is not None:
            rm = mdf.loc[wdf.index, "margin_min"].to_numpy(float)
            table["rerun margin_min"] = rm
            stored = table["margin_min"].to_numpy(float)
            diff = np.abs(rm - stored)
            tol = 1e-3 * np.maximum(1.0, np.abs(stored))
            for rec, v, d, t_ in zip(records, rm, diff, tol):
                rec["rerun_margin_min"] = float(v)
                rec["rerun_matches"] = bool(d <= t_) if np.isfinite(d) else bool(np.isnan(v) == np.isnan(d))
            n_bad = sum(1 for rec in records if rec["rerun_matches"] is False)
        doc.table(table)
        if mdf is not None:
            doc.p("`rerun margin_min`: the engagement re-simulated for this report (same "
                  "parameters and key, trajectory recorded); it should equal `margin_min`."
                  + (f" **{n_bad} of {len(table)} differ by more than 0.1 %**: the code, "
                     "precision or CPU code generation differs from the run's, and the sliding "
                     "mode amplifies rounding; the plots show the re-simulation." if n_bad else ""))
        doc.p("Re-run one exactly (same parameters, same key; full trajectory, figures and a "
              "comparison with the stored metrics) with:")
        doc.code("\n".join(rec["command"] for rec in records))
        out_groups.append(dict(title=title, engagements=records))
        if mdf is None:
            continue
        overlay = []
        for rec, (idx, row) in zip(records, wdf.iterrows()):
            traj = trajs[idx]
            overlay.append((f"id {rec['id']} ({rec['status']}, margin {rp.fmt_value(rec['margin_min'])} m)",
                            traj))
            if rec["id"] in plotted:
                continue
            plotted.add(rec["id"])
            a, b = float(row["a"]), float(row["b"])
            axes_txt = ", ".join(f"{_axis_name(c)} = {rp.fmt_value(row[c])}" for c in run.axes)
            label = f"id {rec['id']}" + (f" ({axes_txt})" if axes_txt else "")
            doc.h(3, f"Engagement {rec['id']} (cell {rec['cell']}, {rec['status']})")
            doc.figure(f"worst_{rec['id']}_errors", plots.plot_errors(traj, (a, b), title=label),
                       f"Engagement {rec['id']}: range error with −a and b, and speed error.")
            doc.figure(f"worst_{rec['id']}_traj3d", plots.plot_trajectory_3d(traj, title=label),
                       f"Engagement {rec['id']}: 3D trajectories of pursuer and target.")
        a_vals, b_vals = wdf["a"].unique(), wdf["b"].unique()
        a = float(a_vals[0]) if len(a_vals) == 1 else None
        b = float(b_vals[0]) if len(b_vals) == 1 else None
        doc.figure(f"worst_overlay_{len(out_groups)}", rp.plot_error_overlay(overlay, a, b),
                   f"Range error of the worst engagements ({title}), overlaid.")
    return dict(groups=out_groups)


def _ranked_recommendation(cells: pd.DataFrame, mask=None) -> tuple[pd.DataFrame, str]:
    """The ranked Pareto cells with a ``recommended`` column, and the rule used."""
    mask = recommend(cells) if mask is None else mask
    ranked = rank_recommended(cells, mask)
    safe = ranked["k"] == 0
    if safe.any():
        rule = "Pareto cells with no failure observed (k = 0)"
        ranked["recommended"] = safe.to_numpy()
    else:
        best = ranked["upper"].min()
        rule = "no cell is failure-free: the Pareto cells with the smallest upper bound"
        ranked["recommended"] = (ranked["upper"] == best).to_numpy()
    return ranked, rule


def _recommend_section(doc: Doc, run: Run, cells: pd.DataFrame, conv_note: str) -> dict:
    mask = recommend(cells)
    used = [c for c in OBJECTIVES if c in cells and cells[c].notna().any()]
    doc.p("Pareto set of grid cells over: " + "; ".join(OBJECTIVE_LABELS[c] for c in used)
          + f". Convergence time: {conv_note}.")
    doc.p("**Chosen on the same samples that rate it**: the intervals of these cells are "
          "optimistic (selection bias). Use `--holdout N` for an independent check.")
    ranked, rule = _ranked_recommendation(cells, mask)
    doc.p(f"**Recommended**: {rule}, ranked by upper bound, then convergence time "
          "(p90), worst margin and effort (the order of the table). The rest of the Pareto set trades safety "
          "for effort or speed.")
    show = ["recommended", "cell", *run.axes, "n", "k", "upper", "margin_worst", "effort_median",
            "t_conv_settled", "t_conv_median", "t_conv_p90"]
    doc.table(ranked[[c for c in show if c in ranked]], fmt={"upper": _fmt_p})
    if len(cells) > 1 and {"upper", "margin_worst"} <= set(cells):
        doc.figure("pareto", rp.plot_pareto(cells, "upper", "margin_worst", mask=mask,
                                            x_label=OBJECTIVE_LABELS["upper"],
                                            y_label=OBJECTIVE_LABELS["margin_worst"]),
                   "Grid cells in the (upper bound, worst margin) plane; red: the Pareto set "
                   "over all objectives (so a red point may look dominated in this projection).")
    return dict(objectives={c: OBJECTIVES[c] for c in used}, pareto_cells=ranked["cell"].tolist(),
                recommended_cells=ranked.loc[ranked["recommended"], "cell"].tolist(), rule=rule,
                table=ranked[[c for c in show if c in ranked]], selection_note="chosen on the same samples")


SENS_TF_MAX = 20.0      # s: the sensitivities use min(tf, this) of flight


def sensitivity_engagement(run: Run, df: pd.DataFrame, cells: pd.DataFrame,
                           tf_max: float = SENS_TF_MAX):
    """(row, params, config, cell, recommended) of the engagement whose gain sensitivities the
    report shows: the first engagement (lowest id) of the top recommended cell (else of
    the first cell), one engagement's parameters (scalar leaves, the current float dtype)
    and the run's config shortened to min(tf, tf_max), without trajectory recording."""
    import jax

    from jaxguide.study import studies

    recommended = False
    cell = None
    if "cell" in df and len(cells):
        ranked, _ = _ranked_recommendation(cells)
        rec = ranked.loc[ranked["recommended"], "cell"].tolist() if len(ranked) else []
        if rec:
            cell, recommended = rec[0], True
        else:
            cell = sorted(df["cell"].unique())[0]
        sub = df[df["cell"] == cell]
    else:
        sub = df
    row = sub.sort_values("id").iloc[[0]] if "id" in sub else sub.iloc[[0]]
    params = jax.tree_util.tree_map(lambda x: x[0], studies.params_from_table(row))
    cfg = run_config(run)
    n = max(1, int(round(min(cfg.tf, float(tf_max)) / cfg.dt)))
    cfg = dataclasses.replace(cfg, n_steps=n, save_stride=None)
    return row.iloc[0], params, cfg, cell, recommended


def _sensitivity_section(doc: Doc, run: Run, df: pd.DataFrame, cells: pd.DataFrame, say,
                         tf_max: float = SENS_TF_MAX, temperature: float = 0.05) -> dict:
    """∂(margin_min, eps_ss)/∂θ of one engagement (reverse mode, float64) with central
    differences (:func:`jaxguide.analysis.falsify.gain_sensitivities`)."""
    import jax

    from jaxguide.analysis import falsify

    t0 = time.perf_counter()
    with jax.enable_x64(True):   # params built inside: float64 leaves, FD meaningful
        row, params, cfg, cell, recommended = sensitivity_engagement(run, df, cells, tf_max)
        phi = float(np.asarray(params.gains.phi))
        say(f"report: gain sensitivities of engagement {int(row['id'])} (cell {cell}), "
            f"{cfg.tf:g} s")
        # forward mode: the same pathwise derivative as reverse mode, for 7 parameters
        # cheaper to compile (the section's runtime is mostly compilation)
        sens = falsify.gain_sensitivities(params, cfg, temperature=temperature, mode="fwd",
                                          checkpoint=False)
    piv = {met: sens[sens["metric"] == met].set_index("param") for met in
           ("margin_min", "soft_margin", "eps_ss")}
    rows = []
    for k in sens["param"].unique():
        mm, ee, so = piv["margin_min"].loc[k], piv["eps_ss"].loc[k], piv["soft_margin"].loc[k]
        err = max(float(mm["rel_err"]), float(ee["rel_err"]))
        ok = all(float(r["abs_err"]) <= 1e-6 or float(r["rel_err"]) <= 1e-2 for r in (mm, ee))
        rows.append({"parameter": k, "value": float(mm["value"]),
                     "d margin_min/dθ": float(mm["grad"]), "d eps_ss/dθ": float(ee["grad"]),
                     "d soft margin/dθ": float(so["grad"]),
                     "FD d margin_min/dθ": float(mm["fd"]), "FD d eps_ss/dθ": float(ee["fd"]),
                     "FD rel. error": err,
                     "FD check": "ok" if ok else "differs"})
    table = pd.DataFrame(rows)
    where = (f"cell {cell} ({'top recommended' if recommended else 'no recommended cell: the first'})"
             if cell is not None else "the run's only cell")
    axes_txt = ", ".join(f"{_axis_name(a)} = {rp.fmt_value(row[a])}" for a in run.axes if a in row)
    doc.p(f"Derivatives of the worst margin `margin_min`, the soft margin (soft-min, "
          f"T = {temperature:g} m) and `eps_ss` with respect to the gains and bounds, by automatic "
          f"differentiation through the simulator (forward mode, `jax.jacfwd`; float64), for engagement {int(row['id'])} of "
          f"{where}{f' ({axes_txt})' if axes_txt else ''}, over the first {cfg.tf:g} s of flight "
          f"(the run's dt = {cfg.dt:g} s; `eps_ss` is the mean |ε| over the last "
          f"{cfg.ss_fraction:.0%} of that shortened run). `FD check`: central finite differences "
          "(relative step 1e-5); `FD rel. error` is the larger relative error of the two derivatives, "
          "`ok` if each agrees within 1 % (or 1e-6 absolute). "
          "`margin_min` is a minimum over time: its derivative is that of the argmin sample.")
    notes = []
    if phi == 0.0:
        notes.append("**phi = 0 (exact sign, no boundary layer)**: the sliding law switches "
                     "discontinuously (grad of sign(z) is 0), and the derivative describes the *chattering "
                     "sequence* (the fixed sequence of sign values of this run); it is not the derivative of "
                     "the averaged sliding motion, and finite differences across a sign switch "
                     "disagree with it (see docs/differentiation.md). A boundary layer phi > 0 "
                     "gives a smooth, meaningful derivative.")
    if cfg.random_inputs:
        notes.append("The run has random target / disturbance inputs: the sensitivities use "
                     "the draw of key 0, not this engagement's own key.")
    for n in notes:
        doc.p(n)
    doc.table(table[["parameter", "value", "d margin_min/dθ", "d eps_ss/dθ", "d soft margin/dθ",
                     "FD rel. error", "FD check"]])
    wall = round(time.perf_counter() - t0, 3)
    return dict(id=int(row["id"]), cell=None if cell is None else int(cell),
                recommended_cell=recommended, tf=float(cfg.tf), dt=float(cfg.dt), phi=phi,
                temperature=temperature, chattering_note=phi == 0.0, notes=notes,
                table=table, long=sens, wall_s=wall)


def _holdout_section(doc: Doc, run: Run, rec: dict, n: int, n_cells: int, seed, confidence,
                     say, run_cells: pd.DataFrame) -> dict:
    cells = rec["recommended_cells"][:n_cells]
    seed = seed if seed is not None else _run_seed(run) + 1
    say(f"report: hold-out, {n} fresh samples (seed {seed}) for cell(s) {cells}")
    rows = []
    for cell in cells:
        vals = run.df.loc[run.df["cell"] == cell, run.axes].iloc[0].to_dict() if run.axes else {}
        hdf = holdout_run(run, vals, n, seed)
        a = _agg(hdf, confidence)
        same = run_cells.loc[run_cells["cell"] == cell]
        rows.append(dict(cell=cell, **vals, n=a["n"], k=a["k"], n_nonfinite=a["n_nonfinite"],
                         p_hat=a["p_hat"], ci_lo=a["ci_lo"], ci_hi=a["ci_hi"], upper=a["upper"],
                         margin_worst=a["margin_worst"],
                         **{"upper (selection run)": float(same["upper"].iloc[0]) if len(same) else math.nan}))
    table = pd.DataFrame(rows)
    doc.p(f"Independent samples (seed {seed}, not used to choose the cells; the same fresh "
          f"initial conditions for every cell, i.e. common random numbers). Exact intervals at "
          f"{confidence:.0%}; `upper (selection run)` is the bound the cell had in the run that "
          "chose it.")
    doc.table(table, fmt={c: _fmt_p for c in ("p_hat", "ci_lo", "ci_hi", "upper",
                                              "upper (selection run)")})
    return dict(seed=seed, samples=n, table=table)


def _run_seed(run: Run) -> int:
    for src in (run.meta, run.study):
        try:
            return int(src["seed"])
        except (KeyError, TypeError, ValueError):
            continue
    return 0


def pin_study(raw: dict, axis_values: dict, samples: int, seed: int) -> dict:
    """A copy of a study dict with every grid axis pinned to one value, new samples and seed.

    ``axis_values`` maps grid-axis columns (``grid.K1``) or names (``K1``) to values.
    """
    import copy

    s = copy.deepcopy(raw)
    s["grid"] = {_axis_name(k): [float(v)] for k, v in axis_values.items()}
    if not s["grid"]:
        s.pop("grid")
    s["samples"] = int(samples)
    s["seed"] = int(seed)
    return s


def _axis_name(col: str) -> str:
    return col[len("grid."):] if str(col).startswith("grid.") else str(col)


def holdout_run(run: Run, axis_values: dict, n: int, seed: int) -> pd.DataFrame:
    """Fresh samples of one grid cell (the study pinned to it), run in memory by
    :func:`jaxguide.api.run_study`."""
    from jaxguide import api

    return api.run_study(pin_study(run.study, axis_values, n, seed), out=None)
