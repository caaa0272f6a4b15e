"""The reference verdicts of studies/near_barrier_mt.toml: float64 at dt = 1e-4 and 1e-5 s.

    python -m benchmarks.near_barrier_reference            # writes tests/data/near_barrier_mt_reference.csv

Every engagement of the study re-simulated in float64 at dt/100 and dt/1000 (0.01 s →
1e-4, 1e-5 s; a law evaluated every step, as the study sets no guidance period), with the
status, crossing time, margin and final ε of each.  tests/test_refine.py checks the
sweep's converged verdicts against the dt = 1e-5 s column and reports where the two
references themselves disagree.  Takes a few minutes on 2 cores.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "studies" / "near_barrier_mt.toml"
OUT = ROOT / "tests" / "data" / "near_barrier_mt_reference.csv"


def main() -> None:
    from jaxguide.study import parse, refine, table

    study = parse.load_study(STUDY)
    plan = table.expand(study, warn=False)
    cols = {"id": plan.table["id"].to_numpy()}
    for factor, tag in ((100, "1e-4"), (1000, "1e-5")):
        m = refine.simulate_rows(plan.table, refine.finer(plan.config, factor), study.seed,
                                 x64=True, order=None)
        cols.update({f"status_{tag}": refine.status_of(m), f"t_violation_{tag}": m["t_violation"],
                     f"margin_min_{tag}": m["margin_min"], f"eps_final_{tag}": m["eps_final"]})
    pd.DataFrame(cols).to_csv(OUT, index=False, float_format="%.6g")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
