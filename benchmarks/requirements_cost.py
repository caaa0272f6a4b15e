"""What streaming requirements costs: the same sweep with and without its [[requirement]]s.

    python -m benchmarks.requirements_cost studies/requirements_mt.toml --rows 512

Runs ``--rows`` engagements of a study (its samples overridden) (in memory, ``refine = false`` so that
only the simulation is timed) with the study's requirements and with none (the default
barrier verdict, derived from the metrics), interleaved ``--repeats`` times in the same
process after a warm-up that compiles both; prints the best wall time of each and the ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import time


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study")
    ap.add_argument("--rows", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    from jaxguide.study import runner
    from jaxguide.study.parse import load_study
    from jaxguide.study.table import Plan, expand

    plan = expand(load_study(args.study, samples=args.rows, refine=False), warn=False)
    rows = plan.table
    with_reqs = Plan(plan.study, rows, plan.config)
    bare = Plan(dataclasses.replace(plan.study, requirements=()), rows,
                dataclasses.replace(plan.config, requirements=()))
    plans = {"requirements": with_reqs, "none": bare}
    best = {}
    for name, p in plans.items():
        runner.run_plan(p)                                   # compile
    for _ in range(args.repeats):
        for name, p in plans.items():
            t0 = time.perf_counter()
            runner.run_plan(p)
            best[name] = min(best.get(name, float("inf")), time.perf_counter() - t0)
    n_req = len(plan.config.requirements)
    print(f"{args.study}: {len(rows)} engagements x {plan.config.n_steps} steps, "
          f"{n_req} requirements, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    for name, t in best.items():
        print(f"  {name:13s} {t:7.2f} s")
    print(f"  ratio         {best['requirements'] / best['none']:.3f}")


if __name__ == "__main__":
    main()
