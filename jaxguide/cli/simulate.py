"""jaxguide simulate: one paper scenario on one plant, written to files.

One paper scenario (ST, CVT, MT) on one plant (kinematic, uncertain, lagged,
quadrotor), optionally with a boundary layer (--phi), a lateral-acceleration
limit (--amax) and a zero-order-hold guidance period (--guidance-dt).
Writes metrics.json, trajectory.parquet (decimated to about every 0.01 s, at
most about 20k rows) and three PNGs (trajectory_3d.png, errors.png,
controls.png) into --out (jaxguide.analysis.reproduce.simulate_scenario).
"""

from __future__ import annotations

from jaxguide.cli import args as checks
from jaxguide.model import names


def _check_names(args) -> None:
    """The name flags, each made canonical (case-insensitive match) or refused with the
    allowed names, before the library (and JAX) is imported."""
    args.scenario = checks.check_choice("--scenario", args.scenario, names.SCENARIOS)
    args.plant = checks.check_choice("--plant", args.plant, names.PLANT_CHOICES)
    args.law = checks.check_choice("--law", args.law, names.LAWS)
    args.hold = checks.check_choice("--hold", args.hold, names.HOLD_CHOICES)


def _check_values(args) -> None:
    """The numeric flags given and the names, checked before the library (and JAX) is imported."""
    checks.check_run_values(args)
    _check_names(args)
    if args.phi is not None:
        checks.check_phi(args.phi)
    if args.amax is not None:
        checks.check_amax(args.amax)
    checks.guidance_steps(args.guidance_dt, args.dt)


def cmd_simulate(args) -> int:
    _check_values(args)
    from jaxguide.analysis import reproduce  # lazy: keeps --help fast (imports JAX)
    from jaxguide.sim import sitl  # lazy: keeps --help fast

    tf = checks.paper_tf(args.tf)
    checks.check_dt_tf(args.dt, tf)
    quad = args.plant == "quadrotor"   # P-SITL-like defaults: 20 Hz, phi = 1.0, g tan(tilt_max)
    phi = checks.check_phi((sitl.SITL_PHI if quad else 0.0) if args.phi is None else args.phi)
    amax = checks.check_amax(sitl.sitl_a_lat_max() if (quad and args.amax is None) else args.amax)
    gdt = sitl.SITL_GUIDANCE_DT if (quad and args.guidance_dt is None) else args.guidance_dt
    steps = checks.guidance_steps(gdt, args.dt)
    res = reproduce.simulate_scenario(args.scenario, args.plant, args.out, args.dt, tf, args.law,
                                      args.integrator, phi, amax, steps, hold=args.hold,
                                      fig_format=args.format)
    print(res.line + f" -> {res.out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="one paper scenario; metrics, trajectory and figures",
        description="Simulate one paper scenario and write metrics.json, trajectory.parquet "
                    "and trajectory_3d.png, errors.png, controls.png into --out.")
    p.add_argument("--scenario", required=True, metavar=checks.choices(names.SCENARIOS),
                   help="stationary, constant-velocity or maneuvering target")
    p.add_argument("--plant", default="kinematic", metavar=checks.choices(names.PLANT_CHOICES),
                   help="P-Kinematic, P-Uncertain (d(t) = sin(t) m/s^2), lagged (first-order "
                        "autopilot lag, tau = 0.1 s) or quadrotor (P-SITL-like: thrust + attitude, "
                        "defaults to 20 Hz guidance, phi = 1.0, amax = 9.8) (default kinematic)")
    p.add_argument("--law", default="corrected", metavar=checks.choices(names.LAWS),
                   help="barrier term of eq. (ctrl): corrected (ERRATA item 1, default) or as printed")
    p.add_argument("--phi", type=float, default=None, metavar="W",
                   help="boundary-layer width of sat(z/phi), m/s; 0 = exact sign (default; "
                        "0.5 for the quadrotor)")
    p.add_argument("--amax", type=float, default=None, metavar="A",
                   help="lateral-acceleration limit ||(a^gamma, a^chi)||, m/s^2 (default none)")
    p.add_argument("--guidance-dt", type=float, default=None, metavar="H",
                   help="zero-order-hold guidance period, s, a multiple of --dt (default every step)")
    p.add_argument("--hold", default="inertial", metavar=checks.choices(names.HOLD_CHOICES),
                   help="how the lateral command is held between guidance updates: inertial "
                        "vector (multirotor set-point, default), turning with the velocity "
                        "(constant-bank turn) or body components re-expressed every step")
    p.add_argument("--format", choices=names.FIGURE_FORMATS, default="png",
                   help="format of the three figures (png at 150 dpi, svg or pdf)")
    checks.add_run_options(p)
    p.set_defaults(func=cmd_simulate)

