"""The numbers of issue 28 in the README: failure regions, correlations, the recommendation
ranked on point estimates and on tolerance bounds.

    jaxguide sweep studies/default.toml --out runs/default
    jaxguide sensitivity studies/sensitivity_mt.toml --out runs/sensitivity_mt
    python -m benchmarks.regions_and_bounds runs/default runs/sensitivity_mt \\
        > benchmarks/results/regions_and_bounds.md

Prints Markdown: the failure rules of each run with their held-out rates
(:mod:`jaxguide.analysis.failure_regions`, as the report computes them), the achieved vs
requested rank correlations of ``studies/correlated_maneuver.toml`` (its engagement table:
no simulation), and the main job's failure-free Pareto cells ranked as before issue 28 (on the
point estimates: the tolerance columns dropped, which is what the recommendation does when
they are undefined) and as now (on the tolerance bounds).
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats as sps

from jaxguide.analysis import cells as C
from jaxguide.analysis import report_regions, tolerance
from jaxguide.analysis.failure_regions import parsed_study, run_regions
from jaxguide.study import parse, table
from jaxguide.study.rundir import load_run

ROOT = Path(__file__).resolve().parents[1]
SHOWN = ["cell", "grid.K1", "grid.K2", "k", "upper", "t_conv_p90", "t_conv_tol", "margin_worst",
         "margin_tol", "effort_median", "effort_tol"]


def regions(run_dir: str) -> None:
    run = load_run(run_dir)
    design = C.Design.of(run.study, run.meta)
    fr = run_regions(run, parsed_study(run), run.df, design.sampler)
    print(f"### Failure regions of `{run.name}` ({len(run.df)} engagements, "
          f"{int(C.status_counts(run.df)[0] + C.status_counts(run.df)[1])} failures; fit "
          f"{fr.n_fit}, held out {fr.n_holdout}; {fr.interval_note or fr.note})\n")
    print("| region | rule | held-out k / n | rate | 95 % interval | fit half |\n|---|---|---|---|---|---|")
    for name, r in [*((str(i), r) for i, r in enumerate(fr.rules, 1)), ("elsewhere", fr.elsewhere)]:
        if r is not None:
            print(f"| {name} | {r.text if name != 'elsewhere' else '—'} | {r.k} / {r.n} | "
                  f"{report_regions.pct(r.p_hat)} | [{report_regions.pct(r.ci_lo)}, "
                  f"{report_regions.pct(r.ci_hi)}] | {r.fit_k} / {r.fit_n} |")
    print()


def correlations() -> None:
    study = parse.load_study(ROOT / "studies" / "correlated_maneuver.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = table.expand(study, validate=False).table
    names = list(study.correlation.inputs)
    got = sps.spearmanr(t[names].to_numpy()).statistic
    print(f"### Rank correlations of `correlated_maneuver` ({len(t)} engagements)\n")
    print("| pair | requested | achieved |\n|---|---|---|")
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            print(f"| {names[i]}, {names[j]} | {study.correlation.spearman[i][j]:.2f} | "
                  f"{got[i, j]:.3f} |")
    print()


def recommendation(run_dir: str) -> None:
    run = load_run(run_dir)
    df = run.df.assign(t_conv=pd.to_numeric(run.df["t_settle"], errors="coerce"))
    cells = C.attach_axes(C.cell_table(df, design=C.Design.of(run.study, run.meta)), df, run.axes)
    tol_cols = [*tolerance.METRICS, "tol_note"]
    for title, ct in (("point estimates (before)", cells.drop(columns=tol_cols)),
                      ("tolerance bounds (now)", cells)):
        ranked, rule = C.ranked_recommendation(ct)
        shown = ranked[ranked["recommended"]].reindex(columns=SHOWN)
        print(f"### `{run.name}` recommendation ranked on {title}: {rule}; objectives "
              f"{C.used_objectives(ct)}\n")
        print(shown.to_markdown(index=False, floatfmt=".4g"))
        print()


def main(argv: list[str]) -> int:
    default_dir, sens_dir = argv
    np.set_printoptions(precision=3)
    regions(sens_dir)
    regions(default_dir)
    correlations()
    recommendation(default_dir)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
