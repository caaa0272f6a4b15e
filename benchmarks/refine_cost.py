"""What converged verdicts cost: the sweep with and without refinement, and a uniform dt/10.

    python -m benchmarks.refine_cost studies/default.toml --rows 2048
    python -m benchmarks.refine_cost studies/sensitivity_mt.toml --rows 2048

Runs the first ``--rows`` engagements of a study (in memory, no run directory) three
ways in the same process, each after a warm-up that compiles it: the sweep as it ships
(``sim.refine = true``: refinement of flagged rows and the convergence subsample), the
sweep with ``refine = false`` (the unconverged verdicts of a single step), and every row
at dt/10 in the study's precision (the uniform alternative).  Prints wall times, the
ratios to the unrefined sweep, the verdict counts of each, and how the refined rows
were decided (``verdict_source``), with the machine and its load.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import numpy as np


def _sub_plan(plan, rows: int, refine: bool):
    from jaxguide.study.table import Plan

    study = dataclasses.replace(plan.study, refine=refine)
    return Plan(study, plan.table.iloc[:rows].reset_index(drop=True), plan.config)


def _timed(fn):
    fn()                                  # compile (and warm caches)
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study")
    ap.add_argument("--rows", type=int, default=2048)
    args = ap.parse_args(argv)

    from jaxguide.study import parse, refine, runner, table

    plan = table.expand(parse.load_study(args.study), warn=False)
    rows = min(args.rows, len(plan.table))
    load0 = os.getloadavg()[0]
    t_off, off = _timed(lambda: runner.run_plan(_sub_plan(plan, rows, False)))
    t_on, on = _timed(lambda: runner.run_plan(_sub_plan(plan, rows, True)))
    fine_cfg = refine.finer(plan.config, 10)
    sub = plan.table.iloc[:rows]
    keep = plan.study.sets_guidance_period
    t_fine, fine = _timed(lambda: refine.simulate_rows(
        refine.finer_rows(sub, 10, keep), fine_cfg, plan.study.seed))
    print(f"{args.study}: first {rows} of {len(plan.table)} engagements, dt = {plan.config.dt} s, "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"load {load0:.1f} -> {os.getloadavg()[0]:.1f}")
    print("| sweep | wall s | x unrefined | ok / violated / nonfinite |")
    print("|---|---|---|---|")
    for name, t, st in (("refine = false (one step)", t_off, off["status"]),
                        ("refine = true (converged, default)", t_on, on["status"]),
                        ("uniform dt/10", t_fine, refine.status_of(fine))):
        vals = [int(np.sum(np.asarray(st) == s)) for s in refine.STATUSES]
        print(f"| {name} | {t:.1f} | {t / t_off:.2f} | {' / '.join(map(str, vals))} |")
    src = on["verdict_source"].value_counts().to_dict()
    checked = on["check_status"].astype(str) != ""
    changed = int((on.loc[checked, "check_status"] != on.loc[checked, "status"]).sum())
    print(f"verdict_source: {src}; convergence subsample: {changed} of {int(checked.sum())} "
          "changed at dt/10 (float64)")


if __name__ == "__main__":
    main()
