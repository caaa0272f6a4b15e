"""jaxguide rerun: one engagement of a sweep re-simulated with its full trajectory.

rerun DIR --id N --out DIR2
    Re-simulate one engagement with its full trajectory: DIR2/trajectory.parquet,
    metrics.json (with the comparison against the stored row) and the three
    figures (jaxguide.analysis.rerun.rerun_sweep_engagement).  Exits 1 if the
    metrics differ beyond the documented tolerance.
"""

from __future__ import annotations

from jaxguide.cli import args as checks
from jaxguide.model import names


def cmd_rerun(args) -> int:
    checks.check_run_dir("RUN_DIR", args.run_dir)
    checks.check_int("--id", args.id, 0)
    checks.check_out("--out", args.out, reads=args.run_dir)
    from jaxguide.analysis import rerun  # lazy: keeps --help fast (imports JAX)

    doc = rerun.rerun_sweep_engagement(args.run_dir, args.id, args.out, figures=not args.no_figures,
                                       fig_format=args.format)
    cmp = doc["comparison"]
    print(f"rerun: engagement {args.id} ({doc['status']}) -> {args.out}")
    if cmp["equal"] == "bitwise":
        print("metrics: bitwise equal to the stored row")
    else:
        worst = {k: v for k, v in cmp["metrics"].items() if not v["bitwise"]}
        print(f"metrics: {cmp['equal']} (rtol {cmp['rtol']:g}, atol {cmp['atol']:g}); differing: "
              + ", ".join(f"{k} (|d| = {v.get('abs_diff', '?')}, {v.get('ulp_diff')} ulp)"
                          for k, v in worst.items()))
    return 1 if cmp["equal"] == "mismatch" else 0


def register(subparsers) -> None:
    r = subparsers.add_parser("rerun", help="re-simulate one engagement of a sweep with its trajectory",
                              description=__doc__.split("\n\n", 1)[1])
    r.add_argument("run_dir", help="a run directory written by 'jaxguide sweep'")
    r.add_argument("--id", type=int, required=True, help="engagement id")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--no-figures", action="store_true", help="skip the figures")
    r.add_argument("--format", choices=names.FIGURE_FORMATS, default="png",
                   help="format of the three figures (png at 150 dpi, svg or pdf)")
    r.add_argument("--x64", action="store_true", help="float64 (must match the sweep)")
    r.set_defaults(func=cmd_rerun)
