"""Guidance-rate study and the P-SITL-like table (docs/guidance_rate.md).

    python -m benchmarks.guidance_rate            # both tables (~2-4 min on CPU)
    python -m benchmarks.guidance_rate --only sitl      # or: --only sensors, --only sweep
    python -m benchmarks.guidance_rate --only conventions [--scenarios CVT] [--holds inertial]
    python -m benchmarks.guidance_rate --only orbit     # ε deviation against orbit height

1. P-SITL-like: ST, CVT, MT on the quadrotor plant (jaxguide.sim.hifi) at
   20 Hz ZOH guidance, phi = 0.5 m/s, a_lat_max = g tan(45°); ε range, the
   excursions after convergence (t > 50 s: peak-to-peak, RMS, dominant period)
   against the period of the orbit's vertical motion (z_P − z_T).
2. Guidance-rate sweep: plants {kinematic, lagged (τ = 0.1 s), quadrotor} ×
   scenarios {ST, CVT, MT} × settings {paper: φ = 0, no limit; φ = 0.5;
   φ = 0.5 + a_lat_max = 10; φ = 1.5 + a_lat_max = 10} × ZOH guidance period
   {0.01, 0.02, 0.05, 0.1, 0.2} s, 100 s, dt = 0.01 s.  "ok" = no violation,
   finite, and converged: |ε| < 1 m from some time t_conv to the end.

3. Conventions (issue 15): ``studies/guidance_rate_conventions.toml`` once per scenario ×
   hold convention (static settings); per cell the exact interval on the failure rate
   (:func:`jaxguide.analysis.cells.cell_table`) and the median ε_ss; writes
   guidance_rate_conventions.csv.

Writes benchmarks/results/guidance_rate_{sitl,sweep,conventions}.csv and prints
markdown tables.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxguide.analysis.cells import cell_table
from jaxguide.model import scenarios
from jaxguide.study import parse, runner, table
from jaxguide.sim import simulate as integrate
from jaxguide.sim.sitl import sitl_scenario
from jaxguide.model.params import Gains, Limits, PlantSpec, SimConfig

OUT = Path(__file__).parent / "results"
DT, TF, STRIDE = 0.01, 100.0, 2
PERIODS = (0.01, 0.02, 0.05, 0.1, 0.2)
SETTINGS = {"paper": (0.0, np.inf), "phi0.5": (0.5, np.inf), "phi0.5+amax10": (0.5, 10.0),
            "phi1.5+amax10": (1.5, 10.0)}
PLANT_SPECS = {"kinematic": PlantSpec.make(), "lagged": PlantSpec.make(tau=0.1),
               "quadrotor": PlantSpec.make()}


def _stack(plist):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *plist)


def run(plist, plant):
    cfg = SimConfig.from_duration(TF, DT, plant=plant, save_stride=STRIDE)
    keys = jax.random.split(jax.random.PRNGKey(0), len(plist))
    m, traj = integrate.simulate_batch(keys, _stack(plist), cfg)
    m = {k: np.asarray(v) for k, v in m.items()}
    traj = {k: np.asarray(v) for k, v in traj.items()}
    return m, traj


def eps_series(traj, r_d):
    r = np.linalg.norm(traj["p_T"] - traj["p_P"], axis=-1)
    return r - np.asarray(r_d)[:, None]


def t_converge(t, eps, tol=1.0):
    """First time after which |ε| < tol until the end (NaN if it never settles)."""
    out = []
    for e in eps:
        bad = np.nonzero(~(np.abs(e) < tol))[0]
        if len(bad) == 0:
            out.append(0.0)
        elif bad[-1] >= len(e) - 1:
            out.append(np.nan)
        else:
            out.append(float(t[bad[-1] + 1]))
    return np.asarray(out)


def dominant_period(t, x):
    x = x - x.mean()
    f = np.fft.rfftfreq(len(x), t[1] - t[0])
    p = np.abs(np.fft.rfft(x))
    i = 1 + int(np.argmax(p[1:]))
    return 1.0 / f[i]


def sitl_table():
    plist = [sitl_scenario(n, dt=DT) for n in scenarios.SCENARIOS]
    m, traj = run(plist, "quadrotor")
    t = traj["t"][0]
    r_d = [float(p.bounds.r_d) for p in plist]
    eps = eps_series(traj, r_d)
    tc = t_converge(t, eps)
    late = t > 50.0
    rows = []
    for i, name in enumerate(scenarios.SCENARIOS):
        e = eps[i, late]
        zrel = (traj["p_P"][i, :, 2] - traj["p_T"][i, :, 2])[late]
        # where the excursions happen: ε against the orbit's height, at top/bottom vs mid-height
        zn = np.abs(zrel - zrel.mean()) / max(np.abs(zrel - zrel.mean()).max(), 1e-9)
        ext = np.abs(e - e.mean())
        rows.append(dict(
            scenario=name, eps_min=float(m["eps_min"][i]), eps_max=float(m["eps_max"][i]),
            in_safe_set=bool(~m["violated"][i] & ~m["nonfinite"][i]),
            margin_min=float(m["margin_min"][i]), t_conv_1m=float(tc[i]),
            late_eps_mean=float(e.mean()), late_p2p=float(e.max() - e.min()),
            late_rms=float(np.sqrt(np.mean((e - e.mean()) ** 2))),
            eps_period=dominant_period(t[late], e), z_period=dominant_period(t[late], zrel),
            dev_top_bottom=float(ext[zn > 0.8].mean()), dev_mid=float(ext[zn < 0.2].mean()),
            v_err_final=float(m["v_err_final"][i]),
            peak_lat=float(max(m["a_gamma_peak"][i], m["a_chi_peak"][i]))))
    return pd.DataFrame(rows)


def sitl_ensemble(n=32, jitter_deg=0.5):
    """Each SITL case repeated with the initial heading jittered by ±jitter_deg (uniform):
    at 20 Hz the loop is far beyond the fast mode's sampling limit, so last-bit differences
    grow to O(1) and single runs are not representative."""
    rng = np.random.default_rng(0)
    rows = []
    plist, meta = [], []
    for name in scenarios.SCENARIOS:
        base = sitl_scenario(name, dt=DT)
        for j in range(n):
            dg, dc = np.deg2rad(rng.uniform(-jitter_deg, jitter_deg, 2))
            ic = dataclasses.replace(base.init, gamma_P0=base.init.gamma_P0 + dg,
                                     chi_P0=base.init.chi_P0 + dc)
            plist.append(base.replace(init=ic))
            meta.append(name)
    m, traj = run(plist, "quadrotor")
    eps = eps_series(traj, [float(p.bounds.r_d) for p in plist])
    tc = t_converge(traj["t"][0], eps)
    meta = np.asarray(meta)
    for name in scenarios.SCENARIOS:
        i = meta == name
        safe = ~m["violated"][i] & ~m["nonfinite"][i]
        rows.append(dict(scenario=name, runs=int(i.sum()), in_safe_set=float(safe.mean()),
                         converged_1m=float(np.isfinite(tc[i]).mean()),
                         eps_min=float(m["eps_min"][i].min()), eps_max=float(m["eps_max"][i].max()),
                         margin_min=float(m["margin_min"][i].min()),
                         median_t_conv=float(np.nanmedian(tc[i])) if np.isfinite(tc[i]).any() else np.nan,
                         median_eps_ss=float(np.median(m["eps_ss"][i]))))
    return pd.DataFrame(rows)


def sensors_table():
    """P-SITL-like cases with the sensor model: truth; alpha-beta filter (clean); filter with
    bounded noise 0.1 m / 0.5°; and the same plus one guidance period (50 ms) of delay."""
    cases = [("truth", PlantSpec.make()), ("filtered", PlantSpec.make()),
             ("filtered", PlantSpec.make(noise_r=0.1, noise_ang=np.deg2rad(0.5))),
             ("filtered", PlantSpec.make(noise_r=0.1, noise_ang=np.deg2rad(0.5), delay=1))]
    rows = []
    for sens, spec in cases:
        cfg = SimConfig.from_duration(TF, DT, plant="quadrotor", sensors=sens,
                                      delay_max=1 if sens == "filtered" else 0)
        plist = [sitl_scenario(n, dt=DT, spec=spec) for n in scenarios.SCENARIOS]
        m, _ = integrate.simulate_batch(jax.random.split(jax.random.PRNGKey(0), 3), _stack(plist), cfg)
        for i, n in enumerate(scenarios.SCENARIOS):
            rows.append(dict(sensors=sens, noise=float(spec.noise_r) > 0, delay_periods=int(spec.delay),
                             scenario=n, eps_min=float(m["eps_min"][i]), eps_max=float(m["eps_max"][i]),
                             violated=bool(m["violated"][i]), eps_ss=float(m["eps_ss"][i])))
    return pd.DataFrame(rows)


def rate_sweep():
    rows = []
    for plant, spec in PLANT_SPECS.items():
        plist, meta = [], []
        for name in scenarios.SCENARIOS:
            for sname, (phi, amax) in SETTINGS.items():
                for h in PERIODS:
                    plist.append(scenarios.paper_scenario(
                        name, gains=Gains.make(phi=phi), limits=Limits.make(a_lat_max=amax),
                        guidance_period_steps=int(round(h / DT)), plant_spec=spec))
                    meta.append((plant, name, sname, h))
        t0 = time.perf_counter()
        m, traj = run(plist, plant)
        t = traj["t"][0]
        eps = eps_series(traj, [float(p.bounds.r_d) for p in plist])
        tc = t_converge(t, eps)
        print(f"{plant}: {len(plist)} runs in {time.perf_counter() - t0:.1f} s")
        for i, (pl, name, sname, h) in enumerate(meta):
            ok = bool(~m["violated"][i] & ~m["nonfinite"][i] & np.isfinite(tc[i]))
            rows.append(dict(plant=pl, scenario=name, setting=sname, guidance_dt=h,
                             violated=bool(m["violated"][i]), nonfinite=bool(m["nonfinite"][i]),
                             eps_min=float(m["eps_min"][i]), eps_max=float(m["eps_max"][i]),
                             margin_min=float(m["margin_min"][i]), eps_ss=float(m["eps_ss"][i]),
                             t_conv_1m=float(tc[i]), ok=ok))
    return pd.DataFrame(rows)


def slowest_ok(df):
    """Per plant × setting: the largest guidance period at which all three scenarios are ok
    (and every faster period is ok too)."""
    out = []
    for (plant, sname), g in df.groupby(["plant", "setting"], sort=False):
        best = None
        for h in PERIODS:
            if g[g.guidance_dt == h].ok.all():
                best = h
            else:
                break
        sel = g[g.guidance_dt == best] if best else g.iloc[:0]
        out.append(dict(plant=plant, setting=sname, slowest_ok_dt=best,
                        rate_hz=(1.0 / best) if best else None,
                        max_t_conv=float(sel.t_conv_1m.max()) if best else None,
                        min_margin=float(sel.margin_min.min()) if best else None))
    return pd.DataFrame(out)


def md(df, index=False) -> str:
    """A markdown table without the optional ``tabulate`` dependency."""
    if index:
        df = df.reset_index()

    def f(v):
        if isinstance(v, (bool, np.bool_)):
            return "yes" if v else "no"
        if isinstance(v, (float, np.floating)):
            return "—" if np.isnan(v) else f"{v:.3g}"
        return str(v)

    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(f(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines)


def orbit_phase(n=16, jitter_deg=0.5, t_late=50.0):
    """Where in the orbit ε deviates: the P-SITL cases (20 Hz, inertial hold, PX4 defaults), an
    ensemble of n runs with the initial heading jittered ±jitter_deg.  Per run, after t_late:
    the pursuer's height above the target h = z_P − z_T, normalized to [−1, 1] over its range;
    mean |ε − ε̄| at the bottom (ĥ < −0.6), mid-height (|ĥ| < 0.2) and top (ĥ > 0.6), pooled over
    the ensemble and every orbit of the window.  An orbit whose height range is below 0.5 m
    (ST: horizontal) has no top and bottom (NaN)."""
    rng = np.random.default_rng(15)
    rows = []
    for name in scenarios.SCENARIOS:
        plist = [sitl_scenario(name, dt=DT) for _ in range(n)]
        plist = [dataclasses.replace(p, init=dataclasses.replace(
            p.init, chi_P0=p.init.chi_P0 + np.deg2rad(rng.uniform(-jitter_deg, jitter_deg))))
            for p in plist]
        m, traj = run(plist, "quadrotor")
        t = traj["t"][0]
        late = t > t_late
        eps = eps_series(traj, [float(p.bounds.r_d) for p in plist])[:, late]
        h = (traj["p_P"][:, :, 2] - traj["p_T"][:, :, 2])[:, late]
        span = h.max(axis=1) - h.min(axis=1)
        hn = (h - h.min(axis=1, keepdims=True)) / np.maximum(span, 1e-9)[:, None] * 2 - 1
        dev = np.abs(eps - eps.mean(axis=1, keepdims=True))
        flat = bool(np.median(span) < 0.5)
        pick = (lambda mask: float("nan") if flat else float(dev[mask].mean()))
        rows.append(dict(scenario=name, runs=n, height_range_m=float(np.median(span)),
                         z_period_s=dominant_period(t[late], h[0]),
                         dev_bottom=pick(hn < -0.6), dev_mid=pick(np.abs(hn) < 0.2),
                         dev_top=pick(hn > 0.6), dev_all=float(dev.mean()),
                         in_safe_set=int((~m["violated"] & ~m["nonfinite"]).sum())))
    return pd.DataFrame(rows)


CONVENTIONS = Path(__file__).resolve().parents[1] / "studies" / "guidance_rate_conventions.toml"
CONVENTION_AXES = ["guidance_dt", "phi", "att_p", "att_rate_max"]


def conventions(scenarios_=("ST", "CVT", "MT"), holds=("inertial", "turning", "body"),
                samples=None):
    """The conventions study per scenario × hold: one row per cell with n, failures k, the
    exact two-sided 95 % interval, the median ε_ss and the median final |ε|."""
    raw0 = tomllib.loads(CONVENTIONS.read_text())
    out = []
    for sc in scenarios_:
        for hold in holds:
            raw = {**raw0, "sim": {**raw0["sim"], "hold": hold}, "base": {**raw0["base"], "scenario": sc}}
            if samples:
                raw["samples"] = samples
            t0 = time.perf_counter()
            df = runner.run_plan(table.expand(parse.parse_study(raw, raw0["name"])))
            df["abs_eps_final"] = df["eps_final"].abs()
            cells = cell_table(df, by=CONVENTION_AXES,
                               extra={"eps_final_abs_med": lambda d: float(d["abs_eps_final"].median())})
            cells.insert(0, "hold", hold)
            cells.insert(0, "scenario", sc)
            out.append(cells[["scenario", "hold", *CONVENTION_AXES, "n", "k", "ci_lo", "ci_hi",
                              "eps_ss_median", "eps_final_abs_med"]])
            print(f"conventions: {sc} {hold}: {len(df)} engagements, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    return pd.concat(out, ignore_index=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=("sitl", "sensors", "sweep", "conventions", "orbit"))
    ap.add_argument("--scenarios", default="ST,CVT,MT")
    ap.add_argument("--holds", default="inertial,turning,body")
    ap.add_argument("--samples", type=int, default=None)
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    pd.set_option("display.width", 200)
    if a.only in (None, "sitl"):
        s = sitl_table()
        s.to_csv(OUT / "guidance_rate_sitl.csv", index=False)
        print(md(s))
        e = sitl_ensemble()
        e.to_csv(OUT / "guidance_rate_sitl_ensemble.csv", index=False)
        print("\nheading-jitter ensemble (±0.5°, 32 runs each):\n" + md(e))
    if a.only in (None, "sensors"):
        t = sensors_table()
        t.to_csv(OUT / "guidance_rate_sensors.csv", index=False)
        print(md(t))
    if a.only in (None, "sweep"):
        d = rate_sweep()
        d.to_csv(OUT / "guidance_rate_sweep.csv", index=False)
        print(md(slowest_ok(d)))
        piv = d.pivot_table(index=["plant", "setting"], columns="guidance_dt", values="ok",
                            aggfunc="sum", sort=False)
        print("\nscenarios ok (of 3):\n" + md(piv, index=True))
    if a.only == "orbit":
        o = orbit_phase()
        o.to_csv(OUT / "guidance_rate_orbit_phase.csv", index=False)
        print(md(o))
    if a.only == "conventions":
        c = conventions(a.scenarios.split(","), a.holds.split(","), a.samples)
        c.to_csv(OUT / "guidance_rate_conventions.csv", index=False)
        print(md(c))


if __name__ == "__main__":
    main()
