"""jaxguide reproduce: the paper's six runs per law, with a summary table.

The paper's six runs (ST, CVT, MT on P-Kinematic and P-Uncertain) for one or
both law variants, each into OUT/<law>/<scenario>_<plant>/ with the files of
jaxguide simulate, and OUT/summary.md and OUT/summary.csv, one row per
scenario, plant and law (jaxguide.analysis.reproduce.reproduce).
"""

from __future__ import annotations

from jaxguide.cli import args as checks
from jaxguide.model import names

#: --law: one law variant or both.
LAW_CHOICES = names.LAWS + ("both",)


def cmd_reproduce(args) -> int:
    checks.check_run_values(args)   # before the library (and JAX) is imported
    law = checks.check_choice("--law", args.law, LAW_CHOICES)
    from jaxguide.analysis import reproduce  # lazy: keeps --help fast (imports JAX)

    tf = checks.paper_tf(args.tf)
    checks.check_dt_tf(args.dt, tf)
    laws = names.LAWS if law == "both" else (law,)
    res = reproduce.reproduce(args.out, args.dt, tf, laws, args.integrator, with_sitl=args.sitl,
                              report=print)
    print(f"reproduce: {len(res['rows'])} runs in {res['wall_s']:.1f} s -> "
          f"{res['summary_md']}, {res['summary_csv']}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce", help="all six paper runs, per law, with a summary table",
        description="Run ST, CVT, MT on P-Kinematic and P-Uncertain into OUT/<law>/<scenario>_<plant>/ "
                    "and write OUT/summary.md and OUT/summary.csv.")
    p.add_argument("--law", default="both", metavar=checks.choices(LAW_CHOICES),
                   help="law variant(s) to run (default both)")
    p.add_argument("--sitl", action="store_true",
                   help="also run ST, CVT, MT on the P-SITL-like quadrotor plant (20 Hz guidance, "
                        "corrected law) into OUT/corrected/<scenario>_quadrotor/")
    checks.add_run_options(p)
    p.set_defaults(func=cmd_reproduce)
