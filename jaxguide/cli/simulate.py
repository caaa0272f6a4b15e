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


def cmd_simulate(args) -> int:
    from jaxguide.analysis import reproduce  # lazy: keeps --help fast (imports JAX)
    from jaxguide.model.params import HOLD_CHOICES  # lazy: keeps --help fast
    from jaxguide.model.plants import PLANT_CHOICES  # lazy: keeps --help fast
    from jaxguide.model.scenarios import SCENARIOS  # lazy: keeps --help fast
    from jaxguide.sim import sitl  # lazy: keeps --help fast

    tf = checks.paper_tf(args.tf)
    checks.check_dt_tf(args.dt, tf)
    checks.check_out("--out", args.out)
    scenario = checks.check_choice("--scenario", args.scenario, SCENARIOS)
    plant = checks.check_choice("--plant", args.plant, PLANT_CHOICES)
    law = checks.check_choice("--law", args.law, reproduce.LAWS)
    integrator = checks.check_choice("--integrator", args.integrator, reproduce.INTEGRATORS)
    hold = checks.check_choice("--hold", args.hold, HOLD_CHOICES)
    quad = plant == "quadrotor"   # P-SITL-like defaults: 20 Hz, phi = 0.5, g tan(tilt_max)
    phi = checks.check_phi((sitl.SITL_PHI if quad else 0.0) if args.phi is None else args.phi)
    amax = checks.check_amax(sitl.sitl_a_lat_max() if (quad and args.amax is None) else args.amax)
    gdt = sitl.SITL_GUIDANCE_DT if (quad and args.guidance_dt is None) else args.guidance_dt
    steps = checks.guidance_steps(gdt, args.dt)
    res = reproduce.simulate_scenario(scenario, plant, args.out, args.dt, tf, law, integrator,
                                      phi, amax, steps, hold=hold, fig_format=args.format)
    print(res.line + f" -> {res.out}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="one paper scenario; metrics, trajectory and figures",
        description="Simulate one paper scenario and write metrics.json, trajectory.parquet "
                    "and trajectory_3d.png, errors.png, controls.png into --out.")
    p.add_argument("--scenario", required=True, metavar="{ST,CVT,MT}",
                   help="stationary, constant-velocity or maneuvering target")
    p.add_argument("--plant", default="kinematic", metavar="{kinematic,uncertain,lagged,quadrotor}",
                   help="P-Kinematic, P-Uncertain (d(t) = sin(t) m/s^2), lagged (first-order "
                        "autopilot lag, tau = 0.1 s) or quadrotor (P-SITL-like: thrust + attitude, "
                        "defaults to 20 Hz guidance, phi = 0.5, amax = 9.8) (default kinematic)")
    p.add_argument("--law", default="corrected", metavar="{corrected,as_printed}",
                   help="barrier term of eq. (ctrl): corrected (ERRATA item 1, default) or as printed")
    p.add_argument("--phi", type=float, default=None, metavar="W",
                   help="boundary-layer width of sat(z/phi), m/s; 0 = exact sign (default; "
                        "0.5 for the quadrotor)")
    p.add_argument("--amax", type=float, default=None, metavar="A",
                   help="lateral-acceleration limit ||(a^gamma, a^chi)||, m/s^2 (default none)")
    p.add_argument("--guidance-dt", type=float, default=None, metavar="H",
                   help="zero-order-hold guidance period, s, a multiple of --dt (default every step)")
    p.add_argument("--hold", default="inertial", metavar="{inertial,turning,body}",
                   help="how the lateral command is held between guidance updates: inertial "
                        "vector (multirotor set-point, default), turning with the velocity "
                        "(constant-bank turn) or body components re-expressed every step")
    p.add_argument("--format", choices=("png", "svg", "pdf"), default="png",
                   help="format of the three figures (png at 150 dpi, svg or pdf)")
    checks.add_run_options(p)
    p.set_defaults(func=cmd_simulate)

