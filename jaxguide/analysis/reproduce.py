"""Single paper engagements written to files, and the paper's six simulations with a summary.

simulate_scenario runs one paper scenario (ST, CVT, MT) on one plant with the
command line's overrides (boundary layer, lateral limit, guidance period) and
writes its engagement directory (jaxguide.analysis.rerun.write_engagement_dir).

reproduce runs the paper's six simulations (ST, CVT, MT on P-Kinematic and
P-Uncertain) for each law variant asked for, each into OUT/<law>/<scenario>_<plant>/,
optionally the three P-SITL-like quadrotor cases, and writes OUT/summary.md and
OUT/summary.csv with one row per scenario, plant and law.  All runs of a law
share one SimConfig, hence one compiled function.

The metrics.json of a case holds the names of jaxguide.model.metrics.METRIC_NAMES
(violated and nonfinite as booleans, undefined values such as t_violation
without a violation as null), then the run's settings.  amax null means no
limit.  wall_s is the wall time of the simulation and its tabulation,
compilation included when compiled is true.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import pandas as pd

from jaxguide.analysis.rerun import write_engagement_dir
from jaxguide.model.disturbances import DISTURBANCE_PRESETS
from jaxguide.model.metrics import METRIC_NAMES
from jaxguide.model.names import LAWS
from jaxguide.model.params import EngagementParams, Gains, Limits, SimConfig
from jaxguide.model.plants import resolve_plant
from jaxguide.model.scenarios import SCENARIOS, paper_scenario
from jaxguide.sim import simulate as integrate
from jaxguide.sim import sitl
from jaxguide.sim import validation
from jaxguide.sim.trajectory import default_stride, jsonable, run_single
from jaxguide.sim.validation import InputError

PLANT_LABEL = {"kinematic": "P-Kinematic", "uncertain": "P-Uncertain", "lagged": "P-Lagged",
               "quadrotor": "P-SITL-like quadrotor"}
SUMMARY_COLUMNS = ["law", "scenario", "plant", *METRIC_NAMES, "wall_s"]


class CaseResult(NamedTuple):
    """One simulated case: its metrics.json record, its summary line and its directory."""
    record: dict
    line: str
    out: Path


# ---------------------------------------------------------------- building

def make_config(dt: float, tf: float, law: str = "corrected", integrator: str = "rk4",
                plant: str = "kinematic") -> SimConfig:
    """The SimConfig of a command-line run, with the trajectory stride of default_stride."""
    config = SimConfig.from_duration(tf, dt, integrator=integrator, law=law,
                                     plant=resolve_plant(plant)[0])
    return dataclasses.replace(config, save_stride=default_stride(config))


def make_params(scenario: str, plant: str, phi: float = 0.0, amax: float = math.inf,
                guidance_period_steps: int = 1) -> EngagementParams:
    """EngagementParams of a paper scenario with the command line's overrides."""
    return paper_scenario(scenario, plant, gains=Gains.make(phi=phi),
                          limits=Limits.make(a_lat_max=amax),
                          guidance_period_steps=guidance_period_steps)


def case_title(scenario: str, plant: str, law: str) -> str:
    """The figures' title of a case, e.g. "MT / P-Uncertain (corrected)"."""
    return f"{scenario} / {PLANT_LABEL.get(plant, plant)} ({law})"


def out_dir(path) -> Path:
    """The directory path, created; an InputError naming --out if that is impossible."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {str(out)!r} exists and is not a directory; allowed: a directory path")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"--out: cannot create {str(out)!r} ({exc.strerror}); "
                         "allowed: a writable directory path") from None
    return out


# ---------------------------------------------------------------- running one case

def _cache_size():
    size = getattr(integrate.simulate_jit, "_cache_size", None)
    return size() if callable(size) else None


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def summary_line(rec: dict, a: float, b: float) -> str:
    """One line of a case's metrics, as printed by simulate and reproduce."""
    def g(name):
        return _fmt(rec[name])

    return (f"{rec['scenario']} {PLANT_LABEL.get(rec['plant'], rec['plant'])} {rec['law']}: "
            f"eps in [{g('eps_min')}, {g('eps_max')}] m (safe set ({-a:g}, {b:g})), "
            f"violated={g('violated')}, eps_ss={g('eps_ss')} m, v_err_final={g('v_err_final')} m/s, "
            f"peak lateral {_fmt(max(rec['a_gamma_peak'] or 0.0, rec['a_chi_peak'] or 0.0))} m/s^2, "
            f"nonfinite={g('nonfinite')}, wall {rec['wall_s']:.2f} s")


def run_case(params: EngagementParams, config: SimConfig, out, info: dict, title: str,
             fig_format: str = "png") -> CaseResult:
    """Simulate one engagement and write its engagement directory into out.

    info holds the case's settings (scenario, plant, phi, amax, guidance_dt,
    guidance_period_steps); the record adds the configuration, the row count,
    the dtype, the wall time, whether it compiled and the JAX version.
    """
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
    a, b = float(params.bounds.a), float(params.bounds.b)
    write_engagement_dir(out, df, (a, b), title, record, fig_format=fig_format)
    return CaseResult(record, summary_line(record, a, b), Path(out))


def simulate_scenario(scenario: str, plant: str, out, dt: float, tf: float, law: str = "corrected",
                      integrator: str = "rk4", phi: float = 0.0, amax: float = math.inf,
                      guidance_period_steps: int = 1, fig_format: str = "png",
                      hold: str = "inertial") -> CaseResult:
    """One paper scenario on one plant into out (created only once the inputs are valid).

    The arguments are the command line's, already checked one by one; the
    engagement as a whole is validated before any file is created.
    """
    config = dataclasses.replace(make_config(dt, tf, law, integrator, plant), hold=hold)
    params = make_params(scenario, plant, phi, amax, guidance_period_steps)
    validation.validate(params, config, warn=False)
    out = out_dir(out)
    info = dict(scenario=scenario, plant=plant, phi=float(phi), amax=amax, hold=hold,
                guidance_dt=guidance_period_steps * dt, guidance_period_steps=guidance_period_steps)
    return run_case(params, config, out, info, case_title(scenario, plant, law), fig_format)


# ---------------------------------------------------------------- the paper's runs

def _paper_cases(out: Path, dt: float, tf: float, laws, integrator: str):
    """(params, config, directory, info, title) of the six paper runs of each law."""
    for law in laws:
        config = make_config(dt, tf, law, integrator)  # one config -> one compile
        for scenario in SCENARIOS:
            for plant in DISTURBANCE_PRESETS:
                info = dict(scenario=scenario, plant=plant, phi=0.0, amax=math.inf,
                            guidance_dt=dt, guidance_period_steps=1)
                yield (make_params(scenario, plant), config, out / law / f"{scenario}_{plant}",
                       info, case_title(scenario, plant, law))


def _sitl_cases(out: Path, dt: float, tf: float, integrator: str):
    """The P-SITL-like quadrotor cases (corrected law), as _paper_cases."""
    config = make_config(dt, tf, "corrected", integrator, "quadrotor")
    steps = max(1, int(round(sitl.SITL_GUIDANCE_DT / dt)))
    for scenario in SCENARIOS:
        params = sitl.sitl_scenario(scenario, dt=dt)
        info = dict(scenario=scenario, plant="quadrotor", phi=sitl.SITL_PHI,
                    amax=float(params.limits.a_lat_max), guidance_dt=steps * dt,
                    guidance_period_steps=steps)
        yield (params, config, out / "corrected" / f"{scenario}_quadrotor", info,
               case_title(scenario, "quadrotor", "corrected"))


def _fmt_table(rows: list[dict], columns: list[str]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in columns) + " |")
    return "\n".join(lines)


def summary_markdown(rows: list[dict], config: SimConfig, sitl_rows: bool) -> str:
    """summary.md: what was run, the units, then one table row per case."""
    head = [
        "# Paper scenarios (Section IV): ST, CVT, MT × P-Kinematic, P-Uncertain",
        "",
        f"dt = {config.dt:g} s, tf = {config.tf:g} s ({config.n_steps} steps, {config.integrator}), "
        f"dtype {jnp.result_type(float)}, exact sign (phi = 0), no actuator limits, "
        "guidance every step.  Safe set: -a < eps < b with a = 5 m, b = 15 m; "
        "r_d = 8 m, V_d = 5 m/s (ST, CVT) and r_d = 12 m, V_d = 8 m/s (MT).",
        "eps in m, v_err in m/s, accelerations in m/s^2, effort = ∫J dt, "
        "eps_ss = mean |eps| over the last 20 % of the run; — = undefined (NaN); "
        "wall_s includes compilation for the first run of each law.",
        *(["quadrotor rows (--sitl): P-SITL-like, jaxguide.sim.hifi quadrotor plant, guidance "
           f"at 20 Hz (ZOH), phi = {sitl.SITL_PHI:g} m/s, a_lat_max = g tan(45 deg) = 9.8 m/s^2."]
          if sitl_rows else []),
        "",
    ]
    return "\n".join(head) + "\n" + _fmt_table(rows, SUMMARY_COLUMNS) + "\n"


def reproduce(out, dt: float, tf: float, laws=LAWS, integrator: str = "rk4", with_sitl: bool = False,
              report: Callable[[str], None] | None = None) -> dict:
    """The paper's runs of each law in laws (and the SITL-like cases) with their summary.

    Args:
        out: the output directory (created).
        dt, tf, integrator: the simulation settings of every run.
        laws: the law variants to run, each a member of LAWS.
        with_sitl: also the three P-SITL-like quadrotor cases (corrected law).
        report: called with each case's summary line as it finishes.

    Returns:
        a dict with rows (the metrics.json records), wall_s (all runs and the
        summary), summary_md and summary_csv (the paths written).
    """
    out = out_dir(out)
    rows = []
    t_all = time.perf_counter()
    cases = _paper_cases(out, dt, tf, laws, integrator)
    if with_sitl:
        cases = itertools.chain(cases, _sitl_cases(out, dt, tf, integrator))
    for params, config, case_dir, info, title in cases:
        res = run_case(params, config, out_dir(case_dir), info, title)
        if report is not None:
            report(res.line)
        rows.append(res.record)
    pd.DataFrame(rows)[SUMMARY_COLUMNS].to_csv(out / "summary.csv", index=False)
    md = summary_markdown(rows, make_config(dt, tf, laws[0], integrator), with_sitl)
    (out / "summary.md").write_text(md)
    return dict(rows=rows, wall_s=time.perf_counter() - t_all, summary_md=out / "summary.md",
                summary_csv=out / "summary.csv")
