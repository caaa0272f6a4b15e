"""The report's "What drives failures" section (:func:`section`) and the ``sensitivity`` entry
of ``summary.json`` (:func:`sensitivity_summary`), when the run samples a sensitivity design
(``jaxguide sensitivity``): per output, the inputs ranked by total Sobol index (or Morris μ*),
from the run's :func:`indices`, read or computed once per report.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from jaxguide.analysis import sensitivity as sens
from jaxguide.analysis.document import Doc
from jaxguide.study.parse import load_study
from jaxguide.study.rundir import RunDir, load_results

#: the outputs the section shows a figure of
FIGURE_OUTPUTS = ("failed", "margin_min")
_EXPLAIN = {     # by the ranking's key
    "ST": "Sobol indices from a Saltelli design: S1 is the share of the output's variance "
          "explained by the input alone, ST the share it takes part in, interactions "
          "included (Saltelli 2010 and Jansen estimators); ± is the bootstrap half-width. "
          "ST ≫ S1 means the input acts through interactions; ST ≈ 0, that fixing it "
          "changes nothing.",
    "mu_star": "Morris elementary effects: μ* is the mean absolute change of the output when the "
               "input moves by Δ of its range (a screening measure), σ their spread (non-linearity "
               "or interactions).",
}


def indices(run_dir) -> pd.DataFrame | None:
    """The run's indices table: ``DIR/indices.csv`` if the command wrote it, else computed from
    the results; None if the run is not a sensitivity study."""
    if not sens.is_sensitivity_run(run_dir):
        return None
    path = Path(run_dir) / sens.INDICES_FILE
    if path.is_file():
        return sens.read_indices(path)
    study = load_study(RunDir(run_dir).study)
    return sens.indices_table(study, load_results(run_dir))


def _key(table: pd.DataFrame) -> str:
    return "ST" if "ST" in table else "mu_star"


def _ranking(table: pd.DataFrame) -> dict:
    """Per output: inputs ordered by ST (mu_star), largest first, or the reason there is none."""
    key, out = _key(table), {}
    first = table if "cell" not in table else table[table["cell"] == table["cell"].min()]
    for name, sub in first.groupby("output", sort=False):
        ok = sub.dropna(subset=[key]).sort_values(key, ascending=False)
        note = str(sub["note"].iloc[0]) if "note" in sub and len(sub) else ""
        conf = ok[f"{key}_conf"] if f"{key}_conf" in ok else pd.Series(float("nan"), index=ok.index)
        out[str(name)] = {"inputs": ok["input"].tolist(), key: ok[key].round(4).tolist(),
                          f"{key}_conf": conf.round(4).tolist(), "note": note}
    return out


def sensitivity_summary(table: pd.DataFrame | None, run_dir) -> dict | None:
    """The method, file and ranking of the :func:`indices` ``table`` (None: not a sensitivity run)."""
    if table is None:
        return None
    method = "sobol" if "ST" in table else "morris"
    path = Path(run_dir) / sens.INDICES_FILE      # None: computed from the results, not written
    return {"method": method, "indices_file": str(path) if path.is_file() else None,
            "ranking": _ranking(table)}


def _top_line(rank: dict, key: str) -> str:
    if not rank["inputs"]:
        return rank["note"] or "undefined"
    def one(i, v, c):       # an index above 1 (or below 0) is sampling error: say how much
        return f"{i} ({v:.2f} ± {c:.2f})" if c == c else f"{i} ({v:.2f})"

    return ", ".join(one(*t) for t in list(zip(rank["inputs"], rank[key], rank[f"{key}_conf"]))[:3])


def section(doc: Doc, table: pd.DataFrame | None) -> None:
    """Add "What drives failures" to ``doc`` from the :func:`indices` ``table`` (None: nothing)."""
    if table is None:
        return
    key = _key(table)
    doc.h(1, "What drives failures")
    doc.p(_EXPLAIN[key] + (" With a grid: the indices of the first cell; "
                           "indices.csv holds every cell." if "cell" in table else ""))
    doc.ul([f"**{out}**: {_top_line(r, key)}" for out, r in _ranking(table).items()])
    first = table if "cell" not in table else table[table["cell"] == table["cell"].min()]
    for out in FIGURE_OUTPUTS:
        sub = first[first["output"] == out]
        if len(sub):
            doc.figure(f"sensitivity_{out}", f"{out}: {key} per input (bars: bootstrap "
                       "half-widths)", sens.bar_chart, sub, out)
    cols = [c for c in (sens.SOBOL_COLUMNS if key == "ST" else sens.MORRIS_COLUMNS) if c in first]
    doc.table(first.sort_values(["output", key], ascending=[True, False])[cols].reset_index(drop=True))
