"""``jaxguide simulate`` and ``jaxguide reproduce``: single engagements with files.

simulate
    One paper scenario (ST, CVT, MT) on one plant (kinematic, uncertain),
    optionally with a boundary layer (``--phi``), a lateral-acceleration
    limit (``--amax``) and a zero-order-hold guidance period
    (``--guidance-dt``).  Writes ``metrics.json``, ``trajectory.parquet``
    (decimated to about every 0.01 s, at most ~20k rows) and three PNGs
    (``trajectory_3d.png``, ``errors.png``, ``controls.png``) into ``--out``.

reproduce
    The paper's six runs (ST, CVT, MT × P-Kinematic, P-Uncertain) for one or
    both law variants, each into ``OUT/<law>/<scenario>_<plant>/`` with the
    same files, and ``OUT/summary.md`` / ``OUT/summary.csv``, one row per
    scenario × plant × law.  All runs of a law share one SimConfig, hence one
    compiled function.

Metric JSON: the names of :data:`jaxguide.model.metrics.METRIC_NAMES` (``violated``
and ``nonfinite`` as booleans, undefined values such as ``t_violation``
without a violation as ``null``), then the run's settings.  ``amax: null``
means no limit.  ``wall_s`` is the wall time of the simulation and its
tabulation, compilation included when ``compiled`` is true.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from jaxguide.sim import validation
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.disturbances import PLANTS as PAPER_PLANTS
from jaxguide.sim.hifi import HIFI_PLANTS
from jaxguide.model.scenarios import PAPER_TF, SCENARIOS
from jaxguide.sim.validation import InputError

LAWS = ("corrected", "as_printed")
INTEGRATORS = ("rk4", "euler")
PLANTS = PAPER_PLANTS + HIFI_PLANTS
PLANT_LABEL = {"kinematic": "P-Kinematic", "uncertain": "P-Uncertain", "lagged": "P-Lagged",
               "quadrotor": "P-SITL-like quadrotor"}
FILES = ("metrics.json", "trajectory.parquet", "trajectory_3d.png", "errors.png", "controls.png")
SUMMARY_METRICS = METRIC_NAMES


# ---------------------------------------------------------------- argument checks

def _finite(flag: str, v: float, allowed: str) -> None:
    if not math.isfinite(v):
        raise InputError(f"{flag}: {v!r} is not a finite number; allowed: {allowed}")


def check_dt_tf(dt: float, tf: float) -> None:
    """--dt > 0 and --tf ≥ dt, both finite."""
    _finite("--dt", dt, "dt > 0 s")
    if dt <= 0:
        raise InputError(f"--dt: {dt:g} is out of range; allowed: dt > 0 s")
    _finite("--tf", tf, "tf > 0 s")
    if tf <= 0:
        raise InputError(f"--tf: {tf:g} is out of range; allowed: tf > 0 s")
    if round(tf / dt) < 1:
        raise InputError(f"--tf: {tf:g} s is shorter than one step of dt = {dt:g} s; "
                         "allowed: tf >= dt")


def check_choice(flag: str, value: str, allowed, fold=str.lower) -> str:
    """``value`` matched case-insensitively against ``allowed``; returns the canonical name."""
    for name in allowed:
        if fold(value) == fold(name):
            return name
    raise InputError(f"{flag}: unknown {value!r}; allowed: {', '.join(allowed)}")


def check_phi(phi: float) -> None:
    _finite("--phi", phi, ">= 0 m/s (0 = exact sign)")
    if phi < 0:
        raise InputError(f"--phi: {phi:g} is out of range; allowed: >= 0 m/s (0 = exact sign)")


def check_amax(amax: float | None) -> float:
    """The lateral limit as a float (inf = none)."""
    if amax is None:
        return math.inf
    if math.isnan(amax) or amax <= 0:
        raise InputError(f"--amax: {amax:g} is out of range; allowed: > 0 m/s^2 "
                         "(omit, or inf, for no limit)")
    return float(amax)


def guidance_steps(guidance_dt: float | None, dt: float) -> int:
    """--guidance-dt in steps of dt (omitted or 0: every step)."""
    try:
        return validation.guidance_period_steps(guidance_dt, dt)
    except InputError as exc:
        msg = str(exc)
        msg = msg.split(": ", 1)[1] if msg.startswith("guidance_dt: ") else msg
        raise InputError(f"--guidance-dt: {msg}") from None


# ---------------------------------------------------------------- building and running

def make_config(dt: float, tf: float, law: str = "corrected", integrator: str = "rk4",
                plant: str = "kinematic"):
    """The SimConfig of a CLI run, with the trajectory stride of :func:`trajectory.default_stride`."""
    import dataclasses

    from jaxguide.model.params import SimConfig
    from jaxguide.sim.trajectory import default_stride

    config = SimConfig.from_duration(tf, dt, integrator=integrator, law=law,
                                     plant=plant if plant in HIFI_PLANTS else "kinematic")
    return dataclasses.replace(config, save_stride=default_stride(config))


def make_params(scenario: str, plant: str, phi: float = 0.0, amax: float = math.inf,
                guidance_period_steps: int = 1):
    """EngagementParams of a paper scenario with the CLI's overrides."""
    from jaxguide.model.params import Gains, Limits
    from jaxguide.model.scenarios import paper_scenario

    return paper_scenario(scenario, plant if plant in PAPER_PLANTS else "kinematic",
                          gains=Gains.make(phi=phi),
                          limits=Limits.make(a_lat_max=amax),
                          guidance_period_steps=guidance_period_steps)


def case_title(scenario: str, plant: str, law: str) -> str:
    return f"{scenario} / {PLANT_LABEL.get(plant, plant)} ({law})"


def _out_dir(path) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {str(out)!r} exists and is not a directory; allowed: a directory path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot create {str(out)!r} ({exc.strerror}); "
                         "allowed: a writable directory path") from None
    return out


def _cache_size():
    from jaxguide.sim import simulate as integrate

    size = getattr(integrate.simulate_jit, "_cache_size", None)
    return size() if callable(size) else None


def run_case(params, config, out: Path, info: dict, title: str) -> dict:
    """Simulate one engagement and write :data:`FILES` into ``out``; returns the JSON record."""
    import jax
    import jax.numpy as jnp

    from jaxguide.analysis import plots
    from jaxguide.sim.trajectory import jsonable, run_single

    before = _cache_size()
    t0 = time.perf_counter()
    metrics, df = run_single(params, config)
    wall = time.perf_counter() - t0
    after = _cache_size()
    record = dict(metrics)
    record.update(info)
    record.update(dt=config.dt, tf=config.tf, n_steps=int(config.n_steps),
                  integrator=config.integrator, law=config.law,
                  save_stride=int(config.save_stride), rows=int(len(df)),
                  dtype=str(jnp.result_type(float)), wall_s=round(wall, 4),
                  compiled=None if before is None else bool(after > before),
                  jax_version=jax.__version__)
    record = jsonable(record)
    with open(out / "metrics.json", "w") as fh:
        json.dump(record, fh, indent=2)
        fh.write("\n")
    df.to_parquet(out / "trajectory.parquet", index=False)
    a, b = float(params.bounds.a), float(params.bounds.b)
    plots.plot_trajectory_3d(df, title=title, path=out / "trajectory_3d.png")
    plots.plot_errors(df, (a, b), title=title, path=out / "errors.png")
    plots.plot_controls(df, title=title, path=out / "controls.png")
    return record


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def summary_line(rec: dict, a: float, b: float) -> str:
    def g(name):
        return _fmt(rec[name])

    return (f"{rec['scenario']} {PLANT_LABEL.get(rec['plant'], rec['plant'])} {rec['law']}: "
            f"eps in [{g('eps_min')}, {g('eps_max')}] m (safe set ({-a:g}, {b:g})), "
            f"violated={g('violated')}, eps_ss={g('eps_ss')} m, v_err_final={g('v_err_final')} m/s, "
            f"peak lateral {_fmt(max(rec['a_gamma_peak'] or 0.0, rec['a_chi_peak'] or 0.0))} m/s^2, "
            f"nonfinite={g('nonfinite')}, wall {rec['wall_s']:.2f} s")


# ---------------------------------------------------------------- sub-commands

def cmd_simulate(args) -> int:
    check_dt_tf(args.dt, args.tf)
    scenario = check_choice("--scenario", args.scenario, SCENARIOS)
    plant = check_choice("--plant", args.plant, PLANTS)
    law = check_choice("--law", args.law, LAWS)
    integrator = check_choice("--integrator", args.integrator, INTEGRATORS)
    quad = plant == "quadrotor"   # P-SITL-like defaults: 20 Hz, phi = 0.5, g tan(tilt_max)
    from jaxguide.sim import hifi as plants_hifi
    if args.phi is None:
        args.phi = plants_hifi.SITL_PHI if quad else 0.0
    check_phi(args.phi)
    amax = check_amax(plants_hifi.sitl_a_lat_max() if (quad and args.amax is None) else args.amax)
    gdt = plants_hifi.SITL_GUIDANCE_DT if (quad and args.guidance_dt is None) else args.guidance_dt
    steps = guidance_steps(gdt, args.dt)
    config = make_config(args.dt, args.tf, law, integrator, plant)
    params = make_params(scenario, plant, args.phi, amax, steps)
    validation.validate(params, config, warn=False)  # fail before creating any file
    out = _out_dir(args.out)
    info = dict(scenario=scenario, plant=plant, phi=float(args.phi), amax=amax,
                guidance_dt=steps * args.dt, guidance_period_steps=steps)
    rec = run_case(params, config, out, info, case_title(scenario, plant, law))
    print(summary_line(rec, float(params.bounds.a), float(params.bounds.b)) + f" -> {out}")
    return 0


def _markdown_table(rows: list[dict], columns: list[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    return "\n".join(lines)


def cmd_reproduce(args) -> int:
    import jax.numpy as jnp
    import pandas as pd

    check_dt_tf(args.dt, args.tf)
    law_arg = check_choice("--law", args.law, LAWS + ("both",))
    laws = LAWS if law_arg == "both" else (law_arg,)
    integrator = check_choice("--integrator", args.integrator, INTEGRATORS)
    out = _out_dir(args.out)
    rows = []
    t_all = time.perf_counter()
    for law in laws:
        config = make_config(args.dt, args.tf, law, integrator)  # one config → one compile
        for scenario in SCENARIOS:
            for plant in PAPER_PLANTS:
                params = make_params(scenario, plant)
                case_dir = _out_dir(out / law / f"{scenario}_{plant}")
                info = dict(scenario=scenario, plant=plant, phi=0.0, amax=math.inf,
                            guidance_dt=args.dt, guidance_period_steps=1)
                rec = run_case(params, config, case_dir, info, case_title(scenario, plant, law))
                print(summary_line(rec, float(params.bounds.a), float(params.bounds.b)))
                rows.append(rec)
    if getattr(args, "sitl", False):   # the P-SITL-like quadrotor cases (corrected law)
        from jaxguide.sim import hifi as plants_hifi
        config = make_config(args.dt, args.tf, "corrected", integrator, "quadrotor")
        steps = max(1, int(round(plants_hifi.SITL_GUIDANCE_DT / args.dt)))
        for scenario in SCENARIOS:
            params = plants_hifi.sitl_scenario(scenario, dt=args.dt)
            case_dir = _out_dir(out / "corrected" / f"{scenario}_quadrotor")
            info = dict(scenario=scenario, plant="quadrotor", phi=plants_hifi.SITL_PHI,
                        amax=float(params.limits.a_lat_max), guidance_dt=steps * args.dt,
                        guidance_period_steps=steps)
            rec = run_case(params, config, case_dir, info, case_title(scenario, "quadrotor", "corrected"))
            print(summary_line(rec, float(params.bounds.a), float(params.bounds.b)))
            rows.append(rec)
    columns = ["law", "scenario", "plant", *SUMMARY_METRICS, "wall_s"]
    pd.DataFrame(rows)[columns].to_csv(out / "summary.csv", index=False)
    cfg = make_config(args.dt, args.tf, laws[0], integrator)
    head = [
        "# Paper scenarios (Section IV): ST, CVT, MT × P-Kinematic, P-Uncertain",
        "",
        f"dt = {cfg.dt:g} s, tf = {cfg.tf:g} s ({cfg.n_steps} steps, {integrator}), "
        f"dtype {jnp.result_type(float)}, exact sign (phi = 0), no actuator limits, "
        "guidance every step.  Safe set: -a < eps < b with a = 5 m, b = 15 m; "
        "r_d = 8 m, V_d = 5 m/s (ST, CVT) and r_d = 12 m, V_d = 8 m/s (MT).",
        "eps in m, v_err in m/s, accelerations in m/s^2, effort = ∫J dt, "
        "eps_ss = mean |eps| over the last 20 % of the run; — = undefined (NaN); "
        "wall_s includes compilation for the first run of each law.",
        *(["quadrotor rows (--sitl): P-SITL-like, jaxguide.sim.hifi quadrotor plant, guidance "
           "at 20 Hz (ZOH), phi = 0.5 m/s, a_lat_max = g tan(45 deg) = 9.8 m/s^2."]
          if getattr(args, "sitl", False) else []),
        "",
    ]
    with open(out / "summary.md", "w") as fh:
        fh.write("\n".join(head) + "\n" + _markdown_table(rows, columns) + "\n")
    print(f"reproduce: {len(rows)} runs in {time.perf_counter() - t_all:.1f} s -> "
          f"{out / 'summary.md'}, {out / 'summary.csv'}")
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dt", type=float, default=0.01, help="integration step, s (default 0.01)")
    p.add_argument("--tf", type=float, default=PAPER_TF, help="simulated time, s (default 100)")
    p.add_argument("--integrator", default="rk4", metavar="{rk4,euler}",
                   help="fixed-step integrator (default rk4)")
    p.add_argument("--x64", action="store_true", help="double precision (jax_enable_x64)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")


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
    _common(p)
    p.set_defaults(func=cmd_simulate)

    p = subparsers.add_parser(
        "reproduce", help="all six paper runs, per law, with a summary table",
        description="Run ST, CVT, MT on P-Kinematic and P-Uncertain into OUT/<law>/<scenario>_<plant>/ "
                    "and write OUT/summary.md and OUT/summary.csv.")
    p.add_argument("--law", default="both", metavar="{corrected,as_printed,both}",
                   help="law variant(s) to run (default both)")
    p.add_argument("--sitl", action="store_true",
                   help="also run ST, CVT, MT on the P-SITL-like quadrotor plant (20 Hz guidance, "
                        "corrected law) into OUT/corrected/<scenario>_quadrotor/")
    _common(p)
    p.set_defaults(func=cmd_reproduce)
