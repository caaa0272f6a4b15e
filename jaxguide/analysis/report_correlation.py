"""The report's correlated inputs: a study's requested rank correlations (``[correlation]``,
:mod:`jaxguide.study.copula`) beside those its engagements achieved."""

from __future__ import annotations

import math

import pandas as pd
from scipy import stats as _sps

from jaxguide.analysis.document import Doc


def correlation_table(study, df: pd.DataFrame) -> pd.DataFrame | None:
    """One row per pair of correlated inputs: ``inputs``, ``requested`` and ``achieved``
    Spearman correlation (over the run's engagements), and ``standard error`` ≈ 1/√(n − 1)
    of the latter under the request; None without ``[correlation]``."""
    corr = getattr(study, "correlation", None)
    if corr is None:
        return None
    cols = [study.dispersions[j].source.columns[0] for j in corr.columns]
    if not len(df) or any(c not in df for c in cols):
        return None
    got = _sps.spearmanr(df[cols].to_numpy(dtype=float)).statistic
    rows = []
    for i in range(len(cols)):
        for j in range(i + 1, len(cols)):
            rows.append({"inputs": f"{corr.inputs[i]}, {corr.inputs[j]}",
                         "requested": corr.spearman[i][j], "achieved": float(got[i, j]),
                         "standard error": 1.0 / math.sqrt(max(len(df) - 1, 1))})
    return pd.DataFrame(rows)


def section(doc: Doc, table: pd.DataFrame | None) -> None:
    """The requested and achieved rank correlations (nothing for an uncorrelated study)."""
    if table is None:
        return
    doc.h(1, "Correlated inputs")
    doc.p("The study couples these dispersions by a Gaussian copula (`[correlation]`): each "
          "keeps its own distribution, and their rank (Spearman) correlation is the requested "
          "one up to sampling error (about 1/√(n − 1)).")
    doc.table(table)
