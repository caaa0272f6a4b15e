"""``jaxguide bench``: engagement-steps per second of the batch simulator on this machine.

Runs the fixed benchmark workload of jaxguide.sim.workload (paper CVT
geometry, bounded random body-frame target maneuvers, RK4, the corrected law
with the exact sign) on the sweep's own path: tiles of --chunk engagements,
each one call of the sweep's compiled chunk (jaxguide.study.chunks.ChunkRunner:
the whole time scan inside the tile, one thread per device), and prints the
rate; --json prints one JSON object.
"""

from __future__ import annotations

import json

from jaxguide.cli import args as checks
from jaxguide.cli.progress import configure_devices
from jaxguide.sim.errors import check_memory


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="measure the simulator's throughput (engagement-steps/s)",
                              description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=10_000, help="engagements per batch (default 10000)")
    p.add_argument("--tf", type=float, default=10.0, help="simulated duration, s (default 10)")
    p.add_argument("--dt", type=float, default=0.01, help="RK4 step, s (default 0.01)")
    p.add_argument("--chunk", type=int, default=DEFAULT_TILE,
                   help=f"engagements per tile, as a sweep's --chunk (default {DEFAULT_TILE}: "
                        "the main job's chunk, studies/default.toml)")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported (default 3)")
    p.add_argument("--devices", type=int, default=None,
                   help="CPU host devices to shard the batch over (default: one per core)")
    p.add_argument("--flops", action="store_true", help="also report XLA's FLOP count of one step")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


#: Tile of the benchmark (a sweep's chunk): the main job's (studies/default.toml).
DEFAULT_TILE = 1024

# Memory of one engagement of the benchmark batch, float32 (twice that in float64): peak
# RSS grew by 55 MiB from 2,000 to 40,000 engagements (1.5 KiB each), rounded up.
BYTES_PER_ENGAGEMENT = 2048


def run(args) -> int:
    checks.check_min("--batch", args.batch)
    n_steps = checks.check_dt_tf(args.dt, args.tf)
    checks.check_min("--chunk", args.chunk)
    checks.check_min("--repeats", args.repeats)
    checks.check_devices("--devices", args.devices)
    check_memory("--batch", args.batch * BYTES_PER_ENGAGEMENT * (2 if args.x64 else 1),
                 f"a batch of {args.batch} engagements",
                 "a batch that fits in memory (about 2 KiB per engagement)")
    configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.sim import workload as bench  # lazy: keeps --help and argument errors fast
    from jaxguide.study.chunks import ChunkRunner  # lazy: keeps --help fast (imports JAX)

    runner = ChunkRunner(bench.workload_config(n_steps, args.dt), seed=0, devices=args.devices)
    res = bench.measure(runner, args.batch, args.chunk, n_steps, args.dt, repeats=args.repeats)
    if args.flops:
        res["step_cost"] = bench.step_cost(min(args.batch, 1024), args.dt)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"jaxguide bench: {res['batch']} engagements in tiles of {res['chunk']} x {res['steps']} "
              f"steps ({res['dtype']}, "
              f"{res['n_devices']} x {res['device']}): {res['engagement_steps_per_s']:.3e} "
              f"engagement-steps/s (median of {len(res['run_s'])}), compile {res['compile_s']:.2f} s, "
              f"peak RSS {res['peak_rss_mb']:.0f} MiB")
    return 0
