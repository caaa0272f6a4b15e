"""jaxguide sweep: a Monte Carlo study from the command line.

sweep STUDY.toml --out DIR [--chunk N] [--resume] [--samples N] [--devices N] [--x64]
      [--scheduler tcp://HOST:PORT] [--no-refine]
    Validate the whole study, expand it into its engagement table and run it
    in fixed-shape chunks (one compile), writing DIR/chunks/*.parquet as it
    goes and DIR/results.parquet, DIR/meta.json, DIR/study.toml.  A progress
    line on stderr between chunks; a summary on stdout at the end.
    ``--resume`` continues an interrupted run (even after kill -9),
    computing only the missing chunks.  Chunks are split over every local
    device (``--devices N``: the first N; on a CPU, one host device per core
    by default); ``--scheduler`` spreads them over a Dask distributed cluster
    instead (one task per missing chunk, same files, same resume).
    Verdicts are converged by default: engagements the step does not resolve
    are re-simulated at finer steps (jaxguide.study.refine) and a random
    subsample is checked at dt/10 in float64; ``--no-refine`` skips both
    (speed studies: the verdicts are then marked unconverged).
"""

from __future__ import annotations

import os
import sys
import time

from jaxguide.cli import args as checks
from jaxguide.cli.progress import SweepBar, configure_devices


def cmd_sweep(args) -> int:
    if args.samples is not None:
        checks.check_min("--samples", args.samples)
    checks.check_chunk_options(args)
    checks.check_study("STUDY", args.study)
    checks.check_run_out("--out", args.out)
    # a finished or foreign --out is refused here, before JAX is imported
    checks.errors.sweep_out(args.out, args.resume, again=(
        f" (jaxguide sweep {args.study} --out {args.out} --resume: a finished sweep is kept as "
        f"it is) or report it (jaxguide report {args.out})"))
    configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.study import rundir, runner  # lazy: keeps --help fast (imports JAX)
    from jaxguide.study.parse import load_study  # lazy: keeps --help fast
    from jaxguide.study.table import expand  # lazy: keeps --help fast

    st = load_study(args.study, samples=args.samples, refine=False if args.no_refine else None)
    plan = expand(st)
    rundir.check_run_dir(rundir.RunDir(args.out), plan, args.chunk, args.resume)
    if not args.quiet:
        print(f"sweep: {st.name}: {st.n_cells} cells x {st.samples} samples = {len(plan.table)} "
              f"engagements, {plan.config.n_steps} steps of {plan.config.dt:g} s", file=sys.stderr)
    t0 = time.perf_counter()
    df = runner.run_plan(plan, out=args.out, chunk=args.chunk, resume=args.resume,
                        progress=None if args.quiet else SweepBar(), devices=args.devices,
                        scheduler=args.scheduler)
    wall = time.perf_counter() - t0
    run = df.attrs.get("run", {})
    print(runner.format_summary(runner.summarize(df)))
    rate = run.get("engagement_steps_per_s")
    print(f"wall time:          {wall:.1f} s"
          + (f" ({run['engagements_per_s']:.1f} eng/s, {rate:.3g} engagement-steps/s, "
             f"{run['chunks_computed']} chunks computed)" if rate else " (nothing to compute)"))
    print(f"results:            {os.path.join(args.out, 'results.parquet')}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="run a Monte Carlo study file",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("study", help="study TOML file (see studies/)")
    p.add_argument("--out", required=True, metavar="DIR", help="run directory (created)")
    p.add_argument("--samples", type=int, default=None, help="override samples per grid cell (default: the study's samples)")
    checks.add_chunk_options(p, "the study's chunk, else 256")
    p.add_argument("--x64", action="store_true", help="float64 (set before JAX starts)")
    p.add_argument("--no-refine", action="store_true",
                   help="keep the verdicts of the study's step: no refinement of unresolved "
                        "engagements, no convergence check (sets sim.refine = false)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar or header on stderr (the summary is still printed)")
    p.set_defaults(func=cmd_sweep)
