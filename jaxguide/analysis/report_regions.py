"""The report's failure regions (:mod:`jaxguide.analysis.failure_regions`): a line in the summary
box and a section with the rules, their held-out rates and exact intervals."""

from __future__ import annotations

import math

import pandas as pd

from jaxguide.analysis import report_plots as rp
from jaxguide.analysis.document import Doc
from jaxguide.analysis.failure_regions import CONCENTRATION, MAX_DEPTH, MAX_LEAVES


def pct(v) -> str:
    """A rate as the report writes it: ``61 %``, ``0.4 %`` (2 significant digits); '—' if NaN."""
    return "—" if v is None or not math.isfinite(v) else f"{100 * v:.2g} %"


def _interval(rule) -> str:
    return f"[{pct(rule.ci_lo)}, {pct(rule.ci_hi)}]"


def summary_item(s) -> str | None:
    """``**Where failures happen** …: failures: 61 % where …, [55 %, 67 %]; elsewhere 0.4 %,
    […]`` (a note instead when no region stands out; None when there are too few failures)."""
    fr = s.failure_regions
    if fr is None or not fr.rules:
        return None if fr is None or "too few" in fr.note else \
            f"**Where failures happen**: {fr.note}."
    parts = [f"{pct(r.p_hat)} where {r.text}, {_interval(r)}" for r in fr.rules]
    rest = fr.elsewhere
    return (f"**Where failures happen** (held-out rates, {rp.fmt_level(fr.confidence)} "
            f"intervals): failures: {'; '.join(parts)}; elsewhere {pct(rest.p_hat)}, "
            f"{_interval(rest)}.")


def section(doc: Doc, s) -> None:
    """The rules and how they were found (nothing if the summary has no regions computed)."""
    fr = s.failure_regions
    if fr is None:
        return
    doc.h(1, "Where failures happen")
    doc.p(f"A decision tree (CART, depth ≤ {MAX_DEPTH}, ≤ {MAX_LEAVES} leaves) on the dispersed "
          f"inputs and grid axes ({', '.join(f'`{f}`' for f in fr.features) or 'none'}) against "
          f"the failure flag, fitted on one half of the engagements ({fr.n_fit}) and rated on the "
          f"other ({fr.n_holdout}). A region is a leaf (or merged sibling leaves) whose fit-half "
          f"failure rate is, at {rp.fmt_level(fr.confidence)} confidence (exact one-sided lower "
          f"bound), at least {CONCENTRATION:g} times the half's overall rate; `rate` and "
          f"its {rp.fmt_level(fr.confidence)} interval are from the held-out half only "
          f"({fr.interval_note}). The study has no requirements beyond the safe set, so this "
          "is the one failure flag.")
    if not fr.rules:
        doc.p(f"No rules: {fr.note}.")
        return
    rows = [dict(region=name, rule=r.text, n=r.n, k=r.k, rate=pct(r.p_hat), ci_lo=pct(r.ci_lo),
                 ci_hi=pct(r.ci_hi), **{"fit half": f"{r.fit_k}/{r.fit_n}"})
            for name, r in [*((str(i), r) for i, r in enumerate(fr.rules, 1)),
                            ("elsewhere", fr.elsewhere)]]
    doc.table(pd.DataFrame(rows))
