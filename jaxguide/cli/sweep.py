"""jaxguide sweep: a Monte Carlo study from the command line.

sweep STUDY.toml --out DIR [--chunk N] [--resume] [--samples N] [--devices N] [--x64]
      [--scheduler tcp://HOST:PORT]
    Validate the whole study, expand it into its engagement table and run it
    in fixed-shape chunks (one compile), writing DIR/chunks/*.parquet as it
    goes and DIR/results.parquet, DIR/meta.json, DIR/study.toml.  A progress
    line on stderr between chunks; a summary on stdout at the end.
    ``--resume`` continues an interrupted run (even after kill -9),
    computing only the missing chunks.  Chunks are split over every local
    device (``--devices N``: the first N; on a CPU, one host device per core
    by default); ``--scheduler`` spreads them over a Dask distributed cluster
    instead (one task per missing chunk, same files, same resume).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time

from jaxguide.cli import args as checks


def _configure_devices(n: int | None) -> None:
    """One host device per core (XLA's CPU client runs a fused loop on one thread).

    Must run before JAX starts its backend; silently a no-op afterwards.
    """
    import jax  # lazy: keeps --help fast

    n = checks.check_min("--devices", int(n or os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except Exception:
        pass


class _SweepBar:
    """The sweep's progress on stderr (tqdm): a bar in place on a terminal, else a plain line
    at the start, every ``every_s`` seconds and at the end; "compiling…" until the first
    chunk is back (it compiles the program)."""

    LINE = "{desc}: {n_fmt}/{total_fmt} engagements ({percentage:.1f}%), {rate_noinv_fmt}, ETA {remaining}"
    BAR = "{desc}: {n_fmt}/{total_fmt} engagements ({percentage:.1f}%) |{bar:20}| {rate_noinv_fmt}, ETA {remaining}"

    def __init__(self, stream=None, every_s: float = 10.0):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", None) and self.stream.isatty())
        self.every_s, self.last, self.bar = every_s, -math.inf, None

    def __call__(self, p) -> None:
        from tqdm import tqdm  # lazy: keeps --help fast

        desc = "sweep (compiling…)" if p.phase == "compiling" else "sweep"
        final = p.done >= p.total
        if self.tty:
            if self.bar is None:
                self.bar = tqdm(total=p.total, initial=p.done, desc=desc, unit=" eng",
                                file=self.stream, bar_format=self.BAR,
                                ncols=min(shutil.get_terminal_size().columns, 120))
            self.bar.set_description_str(desc, refresh=False)
            self.bar.update(p.done - self.bar.n)
            if final:
                self.bar.close()
            return
        now = time.monotonic()
        if final or p.phase == "compiling" or now - self.last >= self.every_s:
            self.last = now
            rate = p.rate if 0 < p.rate < math.inf else None
            self.stream.write(tqdm.format_meter(p.done, p.total, p.elapsed_s, prefix=desc,
                                                unit=" eng", rate=rate, bar_format=self.LINE)
                              + "\n")
            self.stream.flush()


def cmd_sweep(args) -> int:
    for flag in ("chunk", "samples"):
        if getattr(args, flag) is not None:
            checks.check_min(f"--{flag}", getattr(args, flag))
    checks.check_devices("--devices", args.devices)
    checks.check_file("STUDY", args.study)
    checks.check_out("--out", args.out)
    _configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.study import rundir, runner  # lazy: keeps --help fast (imports JAX)
    from jaxguide.study.parse import load_study  # lazy: keeps --help fast
    from jaxguide.study.table import expand  # lazy: keeps --help fast

    st = load_study(args.study, samples=args.samples)
    plan = expand(st)
    rundir.check_run_dir(rundir.RunDir(args.out), plan, args.chunk, args.resume)
    if not args.quiet:
        print(f"sweep: {st.name}: {st.n_cells} cells x {st.samples} samples = {len(plan.table)} "
              f"engagements, {plan.config.n_steps} steps of {plan.config.dt:g} s", file=sys.stderr)
    t0 = time.perf_counter()
    df = runner.run_plan(plan, out=args.out, chunk=args.chunk, resume=args.resume,
                        progress=None if args.quiet else _SweepBar(), devices=args.devices,
                        scheduler=getattr(args, "scheduler", None))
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
    p.add_argument("--chunk", type=int, default=None,
                   help="engagements per compiled chunk (default: the study's chunk, else 256)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--samples", type=int, default=None, help="override samples per grid cell (default: the study's samples)")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split chunks over (default: all local devices; on a CPU "
                        "one host device per core)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the chunks on this Dask distributed scheduler's workers "
                        "(pip install 'jaxguide[dask]')")
    p.add_argument("--x64", action="store_true", help="float64 (set before JAX starts)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar or header on stderr (the summary is still printed)")
    p.set_defaults(func=cmd_sweep)
