"""The report's tolerance bounds (:mod:`jaxguide.analysis.tolerance`): a line in the summary box
and a section with the overall bounds, the order statistic each uses and the sample size it
needs (the per-cell bounds are columns of the cell table)."""

from __future__ import annotations

import math

from jaxguide.analysis import report_plots as rp
from jaxguide.analysis.document import Doc
from jaxguide.analysis.tolerance import PROPORTION

#: How the summary box states each bound: (what, relation, unit).
STATEMENTS = {"eps_ss": ("ε_ss", "≤", " m"), "t_conv": ("settle within", "", " s"),
              "margin_min": ("margin", "≥", " m"), "effort": ("effort ∫J dt", "≤", "")}


def _statement(row) -> str:
    what, rel, unit = STATEMENTS[row["metric"]]
    text = f"{what} {rel + ' ' if rel else ''}{rp.fmt_value(row['bound'])}"
    if math.isfinite(row["bound"]):
        return text + unit
    return text + (" (too many never settle)" if row["metric"] == "t_conv" else "")


def summary_item(s) -> str | None:
    """The box's line: what 95 % of engagements do, with the run's confidence (None without
    bounded metrics)."""
    t = s.tolerance
    if t is None or not len(t):
        return None
    pct = rp.fmt_level(s.options.confidence)
    defined = t[t["bound"].notna()]
    if not len(defined):
        return f"**Tolerance bounds**: undefined ({t['note'].iloc[0]})."
    return (f"**Tolerance bounds** (with {pct} confidence, {PROPORTION:.0%} of all engagements): "
            + ", ".join(_statement(r) for _, r in defined.iterrows()) + ".")


def section(doc: Doc, s) -> None:
    """The overall bounds, how each is taken, and the sample size it needs."""
    t = s.tolerance
    if t is None or not len(t):
        return
    pct = rp.fmt_level(s.options.confidence)
    doc.h(1, "Tolerance bounds")
    doc.p(f"Distribution-free (order-statistic) bounds: with {pct} confidence at least "
          f"{PROPORTION:.0%} of engagements lie on the safe side of each bound (upper for ε_ss, "
          "convergence time and effort, lower for the margin). The bound is the k-th smallest "
          f"(lower: largest) of the n values, k the smallest with P(Bin(n, {PROPORTION:g}) ≤ "
          f"k − 1) ≥ {s.options.confidence:g}; it exists only for n ≥ `n_needed` (else undefined, "
          "never a smaller number). `quantile`: the sample "
          f"{PROPORTION:.0%} (margin: {1 - PROPORTION:.0%}) quantile beside it. ε_ss and effort over "
          "the finite engagements, margin and convergence time over all (a non-finite "
          "engagement: margin −∞, never settles). The per-cell bounds are the `*_tol` columns "
          "of the cell table; the recommendation ranks on them.")
    doc.table(t[["metric", "side", "n", "n_needed", "k", "bound", "quantile", "note"]])
