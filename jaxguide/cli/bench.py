"""``jaxguide bench``: engagement-steps per second of the batch simulator on this machine.

Runs the fixed benchmark workload of jaxguide.sim.workload (paper CVT
geometry, bounded random body-frame target maneuvers, RK4, the corrected law
with the exact sign) and prints the rate; --json prints one JSON object.
"""

from __future__ import annotations

import json

from jaxguide.cli import args as checks


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="measure the simulator's throughput (engagement-steps/s)",
                              description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=10_000, help="engagements per batch (default 10000)")
    p.add_argument("--tf", type=float, default=10.0, help="simulated duration, s (default 10)")
    p.add_argument("--dt", type=float, default=0.01, help="RK4 step, s (default 0.01)")
    p.add_argument("--x64", action="store_true", help="float64 (default float32)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported (default 3)")
    p.add_argument("--devices", type=int, default=None,
                   help="CPU host devices to shard the batch over (default: one per core)")
    p.add_argument("--flops", action="store_true", help="also report XLA's FLOP count of one step")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


# Memory of one engagement of the benchmark batch, float32 (twice that in float64): peak
# RSS grew by 55 MiB from 2,000 to 40,000 engagements (1.5 KiB each), rounded up.
BYTES_PER_ENGAGEMENT = 2048


def run(args) -> int:
    checks.check_min("--batch", args.batch)
    n_steps = checks.check_dt_tf(args.dt, args.tf)
    checks.check_min("--repeats", args.repeats)
    checks.check_devices("--devices", args.devices)
    from jaxguide.sim import validation  # lazy: keeps --help and argument errors fast

    validation.check_memory("--batch", args.batch * BYTES_PER_ENGAGEMENT * (2 if args.x64 else 1),
                            f"a batch of {args.batch} engagements",
                            "a batch that fits in memory (about 2 KiB per engagement)")
    from jaxguide.sim import workload as bench  # lazy: keeps --help and argument errors fast

    bench.configure_cpu_devices(args.devices)  # no effect once the backend is up
    import jax  # lazy: after configure_cpu_devices, which must precede JAX's backend

    devices = jax.local_devices()
    if args.devices is not None:
        devices = devices[: args.devices]
    res = bench.measure(args.batch, n_steps, args.dt, repeats=args.repeats, devices=devices)
    if args.flops:
        res["step_cost"] = bench.step_cost(min(args.batch, 1024), args.dt)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"jaxguide bench: {res['batch']} engagements x {res['steps']} steps ({res['dtype']}, "
              f"{res['n_devices']} x {res['device']}): {res['engagement_steps_per_s']:.3e} "
              f"engagement-steps/s (median of {len(res['run_s'])}), compile {res['compile_s']:.2f} s, "
              f"peak RSS {res['peak_rss_mb']:.0f} MiB")
    return 0
