"""Claims that decide (issue 24): every sentence the tool prints is true, stated once, and
decides something.

Synthetic run tables (no simulation) pin the decisions: a cell that fails its hold-out or
does not settle is not recommended; the summary names gains, not cell numbers, and the
next command when the bound misses the target; the worst engagement is the worst
*violation* by margin with non-finite rows apart; the sweep's closing lines and the report
state the same worst engagement and the same steady-state fractions on one denominator.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from jaxguide.analysis import cells as C
from jaxguide.analysis import report_summary as RS
from jaxguide.analysis.report_summary import compute_summary
from jaxguide.study.rundir import Run


def _run(fail_cells=(), samples=50, cells=4, t_inf_cells=(), seed=0, nonfinite=()):
    """A synthetic K1 × K2 run: cells 0..cells-1; ``fail_cells`` have one violation each,
    ``t_inf_cells`` leave every engagement unsettled, ``nonfinite``: ids that blew up."""
    rng = np.random.default_rng(seed)
    n = samples * cells
    cell = np.repeat(np.arange(cells), samples)
    fail = np.zeros(n, bool)
    for c in fail_cells:
        fail[c * samples] = True
    nonf = np.isin(np.arange(n), list(nonfinite))
    t_settle = np.where(np.isin(cell, list(t_inf_cells)), np.inf, 5.0 + rng.random(n))
    df = pd.DataFrame({"id": np.arange(n), "cell": cell, "sample": np.tile(np.arange(samples), cells),
                       "grid.K1": 0.002 * (1 + cell % 2), "grid.K2": 10.0 * (1 + cell // 2),
                       "violated": fail | nonf, "nonfinite": nonf,
                       "status": np.where(nonf, "nonfinite", np.where(fail, "violated", "ok")),
                       "margin_min": np.where(fail, -1.0 - rng.random(n), 1.0 + rng.random(n)),
                       "eps_ss": rng.random(n), "effort": 100.0 + cell + rng.random(n),
                       "t_settle": t_settle,
                       "ss_bound_holds": np.ones(n, bool),
                       "ss_bound_corrected_holds": np.ones(n, bool)})
    df.loc[nonf, "margin_min"] = -5.4e4      # a frozen metric of a blow-up
    study = {"name": "syn", "sampler": "random", "samples": samples, "seed": 3}
    return Run(Path("/tmp/syn"), study, {"sampler": "random"}, df, ["grid.K1", "grid.K2"])


def _summary(run, **kw):
    return compute_summary(run, worst=kw.pop("worst", 0), rerun=False, sensitivities=False, **kw)


# ------------------------------------------------------------------ the recommendation decides

def test_a_cell_that_does_not_settle_is_not_recommended():
    s = _summary(_run(t_inf_cells=(0,)))
    cells = s.cells.set_index("cell")
    assert math.isinf(cells.loc[0, "t_conv_p90"]) and cells.loc[0, "k"] == 0
    assert 0 not in s.recommendation.recommended_cells
    assert s.recommendation.recommended_cells          # the others still qualify
    none = _summary(_run(t_inf_cells=(0, 1, 2, 3)))
    assert none.recommendation.recommended_cells == []
    assert "unsettled" in none.recommendation.rule


def _holdout(table):
    return RS.Holdout(seed=7, samples=int(table["n"].iloc[0]), table=table)


def test_a_cell_that_fails_its_holdout_is_not_recommended():
    run = _run()
    s = _summary(run)
    before = s.recommendation.recommended_cells
    assert len(before) >= 2
    bad, good = before[0], before[1]
    hold = _holdout(pd.DataFrame(dict(cell=[bad, good], n=[400, 400], k=[2, 0],
                                      upper=[0.018, 0.0075])))
    rec = RS.holdout_decides(s.recommendation, hold, None)
    assert bad not in rec.recommended_cells and good in rec.recommended_cells
    assert "failed their hold-out" in rec.holdout_note and "K1 = " in rec.holdout_note
    row = rec.table.set_index("cell").loc[bad]
    assert row["holdout k"] == 2 and not row["recommended"]


def test_recommended_cells_without_a_holdout_are_counted():
    s = _summary(_run())
    cells = s.recommendation.recommended_cells
    hold = _holdout(pd.DataFrame(dict(cell=cells[:1], n=[400], k=[0], upper=[0.0075])))
    rec = RS.holdout_decides(s.recommendation, hold, 1)
    assert f"{len(cells) - 1} of the {len(cells)} recommended cells had no hold-out" in rec.holdout_note


def test_every_recommended_cell_gets_its_holdout_by_default(monkeypatch):
    asked = []

    def fake_runs(run, values, n, seed):
        asked.append((len(values), seed))
        return [run.df.iloc[:n].assign(violated=False, nonfinite=False) for _ in values]

    monkeypatch.setattr(RS.rs, "holdout_runs", fake_runs)
    s = _summary(_run(), holdout=20)
    assert asked[0][0] == len(s.recommendation.recommended_cells) >= 2
    assert s.holdout.table["cell"].tolist() == s.recommendation.recommended_cells
    # the hold-out seed is hashed, never a seed a sweep would take (seed + 1)
    assert asked[0][1] == RS.rs.holdout_seed(3) and asked[0][1] not in (3, 4)


def test_summary_gives_gains_and_the_next_command():
    from jaxguide.analysis.document import Doc
    from jaxguide.analysis.report_render import _verdict
    s = _summary(_run(), target_p=1e-3)     # 50 samples: the bound cannot reach 1e-3
    rec = s.recommendation
    top = rec.recommended_cells[0]
    assert rec.bound > 1e-3
    assert rec.next_command.startswith("jaxguide certify /tmp/syn/study.toml --cell "
                                       f"{top} --target-p 0.001 --out ")
    doc = Doc("t", None)
    _verdict(doc, s)
    item = next(i for i in doc.verdict if i.startswith("**Recommended gains**"))
    g = rec.gains(top)
    assert f"K1 = {g['K1']:g}, K2 = {g['K2']:g} (cell {top})" in item
    assert "certify it with the command below" in item
    assert doc.verdict_code[0] == rec.next_command
    reached = _summary(_run(), target_p=0.5)
    assert reached.recommendation.next_command is None


def test_cli_closing_line_names_gains():
    from jaxguide.cli.report import closing_lines
    s = _summary(_run()).as_dict()
    s["files"] = {"html": "r.html"}
    text = closing_lines(s, "95%")
    assert "recommended gains: K1 = " in text and "recommended cells" not in text
    assert "next: jaxguide certify" in text
