"""Guidance rate, plant conventions and the P-SITL-like case (docs/guidance_rate.md).

Every table of docs/guidance_rate.md comes from one of these named commands (each writes
benchmarks/results/guidance_rate_NAME.csv and prints it as markdown):

    python -m benchmarks.guidance_rate                    # sitl, phi, orbit, sensors, sweep
    python -m benchmarks.guidance_rate --only sitl        # P-SITL nominal runs + 32-run ensemble
    python -m benchmarks.guidance_rate --only phi         # the SITL default φ from evidence
    python -m benchmarks.guidance_rate --only orbit       # ε deviation against orbit height
    python -m benchmarks.guidance_rate --only sensors     # α-β filter, noise, delay
    python -m benchmarks.guidance_rate --only sweep       # plants × settings × guidance period
    python -m benchmarks.guidance_rate --only conventions [--scenarios CVT] [--holds inertial]
    python -m benchmarks.guidance_rate --only exact_sign  # φ = 0 / no limit companion study
    python -m benchmarks.guidance_rate --only verdict     # 20 Hz verdict from the stored tables
    python -m benchmarks.guidance_rate --only studies     # autopilot_lag, quadrotor_wind as shipped

``--runs N`` shrinks the phi / orbit ensembles, ``--samples N`` the conventions studies.

* sitl: ST, CVT, MT on the quadrotor plant (jaxguide.sim.hifi) at 20 Hz ZOH guidance,
  φ = SITL_PHI, a_lat_max = g tan(45°): ε range, time to |ε| < 1 m, late limit-cycle
  statistics (:func:`late_stats`); the same with the heading jittered (:func:`sitl_ensemble`).
* phi: :func:`phi_choice`; orbit: :func:`orbit_phase`; sensors: :func:`sensors_table`.
* sweep: plants {kinematic, lagged (τ = 0.1 s), quadrotor} × scenarios × settings {paper:
  φ = 0, no limit; φ = 0.5; φ = 0.5 + a_lat_max = 10; φ = 1.5 + a_lat_max = 10} × ZOH period
  {0.01, 0.02, 0.05, 0.1, 0.2} s, 100 s, dt = 0.01 s; "ok" = not failed
  (:func:`jaxguide.model.metrics.failed`) and |ε| < 1 m from some t_conv to the end.
* conventions / exact_sign: the study files of :data:`STUDIES` once per scenario × hold
  (static settings); per cell the exact interval on the failure rate
  (:func:`jaxguide.analysis.cells.cell_table`) and the median ε_ss; verdict:
  :func:`verdict_at` at 20 Hz.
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

from jaxguide.analysis import stats
from jaxguide.analysis.cells import cell_table
from jaxguide.model import scenarios
from jaxguide.model.metrics import failed
from jaxguide.study import parse, runner, table
from jaxguide.sim import simulate as integrate
from jaxguide.sim.sitl import SITL_PHI, sitl_scenario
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


def crossing_period(t, x):
    """Mean spacing of the upward crossings of x's mean (NaN with fewer than two): the period
    of an oscillation without the 1/window resolution of an FFT bin."""
    x = x - x.mean()
    up = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    return float(np.diff(t[up]).mean()) if len(up) >= 2 else float("nan")


def jittered(base, n, rng, jitter_deg=0.5):
    """n copies of base with the initial heading (γ_P0, χ_P0) jittered uniformly by ±jitter_deg:
    at 20 Hz the loop is beyond the fast mode's sampling limit, so last-bit differences grow to
    O(1) and one run is not representative."""
    out = []
    for _ in range(n):
        dg, dc = np.deg2rad(rng.uniform(-jitter_deg, jitter_deg, 2))
        out.append(base.replace(init=dataclasses.replace(
            base.init, gamma_P0=base.init.gamma_P0 + dg, chi_P0=base.init.chi_P0 + dc)))
    return out


def late_stats(m, traj, plist, t_late=TF - 20.0):
    """Per run, over t > t_late (the ε_ss window): ε peak-to-peak, RMS of the sliding variable
    z, RMS of the lateral command and the fraction of samples with the lateral command at its
    limit (≥ 97 % of a_lat_max): the limit cycle's amplitude in ε, z and authority."""
    late = traj["t"][0] > t_late
    eps = eps_series(traj, [float(p.bounds.r_d) for p in plist])[:, late]
    lat = np.hypot(traj["a_gamma"], traj["a_chi"])[:, late]
    amax = np.asarray([float(p.limits.a_lat_max) for p in plist])[:, None]
    return dict(eps_ss=m["eps_ss"], eps_p2p=eps.max(1) - eps.min(1),
                z_rms=np.sqrt(np.mean(traj["z"][:, late] ** 2, axis=1)),
                a_lat_rms=np.sqrt(np.mean(lat ** 2, axis=1)),
                at_limit=np.mean(lat >= 0.97 * amax, axis=1), failed=failed(m))


def sitl_table():
    """The P-SITL cases (nominal runs): ε range, margin, time to |ε| < 1 m and the late
    limit-cycle statistics of :func:`late_stats`."""
    plist = [sitl_scenario(n, dt=DT) for n in scenarios.SCENARIOS]
    m, traj = run(plist, "quadrotor")
    tc = t_converge(traj["t"][0], eps_series(traj, [float(p.bounds.r_d) for p in plist]))
    ls = late_stats(m, traj, plist)
    return pd.DataFrame(dict(
        scenario=scenarios.SCENARIOS, eps_min=m["eps_min"], eps_max=m["eps_max"],
        in_safe_set=~ls.pop("failed"), margin_min=m["margin_min"], t_conv_1m=tc,
        **ls, v_err_final=m["v_err_final"]))


def sitl_ensemble(n=32, jitter_deg=0.5):
    """Each SITL case repeated n times with the initial heading jittered (:func:`jittered`)."""
    rng = np.random.default_rng(0)
    plist = [p for name in scenarios.SCENARIOS
             for p in jittered(sitl_scenario(name, dt=DT), n, rng, jitter_deg)]
    meta = np.repeat(scenarios.SCENARIOS, n)
    m, traj = run(plist, "quadrotor")
    tc = t_converge(traj["t"][0], eps_series(traj, [float(p.bounds.r_d) for p in plist]))
    rows = []
    for name in scenarios.SCENARIOS:
        i = meta == name
        rows.append(dict(scenario=name, runs=int(i.sum()), in_safe_set=float((~failed(m)[i]).mean()),
                         converged_1m=float(np.isfinite(tc[i]).mean()),
                         eps_min=float(m["eps_min"][i].min()), eps_max=float(m["eps_max"][i].max()),
                         margin_min=float(m["margin_min"][i].min()),
                         median_t_conv=float(np.nanmedian(tc[i])) if np.isfinite(tc[i]).any() else np.nan,
                         median_eps_ss=float(np.median(m["eps_ss"][i]))))
    return pd.DataFrame(rows)


PHI_CHOICES = (0.5, 0.75, 0.8, 1.0, 1.5, 2.0)
OFFSET_PLANTS = {"kinematic": ("kinematic", {}), "quadrotor": ("quadrotor", {}),
                 "quadrotor, drag 0": ("quadrotor", {"drag": 0.0})}


def phi_choice(n=8, phis=PHI_CHOICES, jitter_deg=0.5):
    """The SITL default boundary layer from evidence: the P-SITL cases (20 Hz, a_lat_max 9.8)
    at each φ on the kinematic plant, the quadrotor and the quadrotor without drag, n runs each
    with the heading jittered; per group the medians of :func:`late_stats`.  The rule under
    test: the sampled z-loop is stable for φ > K2 h / 2 = 0.75 m/s (monotone for φ ≥ K2 h)."""
    rng = np.random.default_rng(15)
    rows = []
    for variant, (plant, spec_kw) in OFFSET_PLANTS.items():
        spec = PlantSpec.make(**spec_kw)
        keys = [(sc, phi) for sc in scenarios.SCENARIOS for phi in phis]
        plist = [p for sc, phi in keys
                 for p in jittered(sitl_scenario(sc, dt=DT, spec=spec, phi=phi), n, rng, jitter_deg)]
        t0 = time.perf_counter()
        m, traj = run(plist, plant)
        ls = {k: np.asarray(v).reshape(len(keys), n) for k, v in late_stats(m, traj, plist).items()}
        print(f"phi: {variant}: {len(plist)} runs in {time.perf_counter() - t0:.0f} s", flush=True)
        for j, (sc, phi) in enumerate(keys):
            med = {f"{k}_med": float(np.median(v[j])) for k, v in ls.items() if k != "failed"}
            rows.append(dict(plant=variant, scenario=sc, phi=phi, runs=n,
                             failures=int(ls["failed"][j].sum()), **med))
    return pd.DataFrame(rows)


def phi_summary(df):
    """:func:`phi_choice` in the document's layout: per scenario × φ the median ε_ss on each
    plant variant, then the quadrotor's late fraction at the limit and ε peak-to-peak, and the
    failures over all variants."""
    piv = df.pivot_table(index=["scenario", "phi"], columns="plant", values="eps_ss_med", sort=False)
    piv.columns = [f"eps_ss {c}" for c in piv.columns]
    q = df[df["plant"] == "quadrotor"].set_index(["scenario", "phi"])
    piv["quadrotor at_limit"] = q["at_limit_med"]
    piv["quadrotor eps_p2p"] = q["eps_p2p_med"]
    piv["failures"] = df.groupby(["scenario", "phi"], sort=False)["failures"].sum()
    return piv


def sensors_table(phis=(0.5, SITL_PHI, 2.0)):
    """P-SITL-like cases (nominal runs) with the sensor model at each boundary layer φ: truth;
    alpha-beta filter (clean); filter with bounded noise 0.1 m / 0.5°; and the same plus one
    guidance period (50 ms) of delay."""
    cases = [("truth", PlantSpec.make()), ("filtered", PlantSpec.make()),
             ("filtered", PlantSpec.make(noise_r=0.1, noise_ang=np.deg2rad(0.5))),
             ("filtered", PlantSpec.make(noise_r=0.1, noise_ang=np.deg2rad(0.5), delay=1))]
    rows = []
    for sens, spec in cases:
        cfg = SimConfig.from_duration(TF, DT, plant="quadrotor", sensors=sens,
                                      delay_max=1 if sens == "filtered" else 0)
        keys = [(n, phi) for phi in phis for n in scenarios.SCENARIOS]
        plist = [sitl_scenario(n, dt=DT, spec=spec, phi=phi) for n, phi in keys]
        m, _ = integrate.simulate_batch(jax.random.split(jax.random.PRNGKey(0), len(plist)),
                                        _stack(plist), cfg)
        fail = failed(m)
        for i, (n, phi) in enumerate(keys):
            rows.append(dict(sensors=sens, noise=float(spec.noise_r) > 0, delay_periods=int(spec.delay),
                             phi=phi, scenario=n, eps_min=float(m["eps_min"][i]),
                             eps_max=float(m["eps_max"][i]), failed=bool(fail[i]),
                             eps_ss=float(m["eps_ss"][i])))
    return pd.DataFrame(rows)


def filter_control(cases=(("kinematic", 0.05), ("quadrotor", 0.05), ("quadrotor", 0.01))):
    """The clean α-β filter (no noise, no delay) at φ = SITL_PHI on each (plant, guidance
    period) of cases, truth beside it: which part of the P-SITL setting loses the filtered loop."""
    rows = []
    for plant, gdt in cases:
        plist = [sitl_scenario(n, dt=DT, guidance_dt=gdt) for n in scenarios.SCENARIOS]
        for sens in ("truth", "filtered"):
            cfg = SimConfig.from_duration(TF, DT, plant=plant, sensors=sens)
            m, _ = integrate.simulate_batch(jax.random.split(jax.random.PRNGKey(0), len(plist)),
                                            _stack(plist), cfg)
            fail = failed(m)
            rows += [dict(plant=plant, guidance_dt=gdt, sensors=sens, scenario=n,
                          eps_min=float(m["eps_min"][i]), eps_max=float(m["eps_max"][i]),
                          failed=bool(fail[i]), eps_ss=float(m["eps_ss"][i]))
                     for i, n in enumerate(scenarios.SCENARIOS)]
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
            ok = bool(~failed(m)[i] & np.isfinite(tc[i]))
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


def _orbit_rows(m, traj, plist, t_late):
    """Per run over t > t_late: the orbit's inclination (angle of the mean relative angular
    momentum from the vertical), height range and period of h = z_P − z_T, and mean |ε − ε̄|
    at the bottom (ĥ < −0.6), mid-height (|ĥ| < 0.2) and top (ĥ > 0.6) of ĥ = h normalized
    to [−1, 1] over the run's range."""
    t = traj["t"][0]
    late = t > t_late
    eps = eps_series(traj, [float(p.bounds.r_d) for p in plist])[:, late]
    rel_p = (traj["p_P"] - traj["p_T"])[:, late]
    rel_v = (traj["v_P"] - traj["v_T"])[:, late]
    L = np.cross(rel_p, rel_v).mean(axis=1)
    incl = np.degrees(np.arccos(np.abs(L[:, 2]) / np.linalg.norm(L, axis=1)))
    h = rel_p[:, :, 2]
    span = h.max(axis=1) - h.min(axis=1)
    hn = (h - h.min(axis=1, keepdims=True)) / np.maximum(span, 1e-9)[:, None] * 2 - 1
    dev = np.abs(eps - eps.mean(axis=1, keepdims=True))
    bins = {"bottom": hn < -0.6, "mid": np.abs(hn) < 0.2, "top": hn > 0.6}
    per_run = {k: np.asarray([d[w].mean() for d, w in zip(dev, mask)]) for k, mask in bins.items()}
    period = np.asarray([crossing_period(t[late], x) for x in h])
    return incl, span, period, dev, per_run


ORBIT_PLANTS = (("quadrotor", 1.0), ("quadrotor", 0.0), ("kinematic", None))


def orbit_phase(n=16, phis=(0.5, 1.0, 2.0), plants=ORBIT_PLANTS, jitter_deg=0.5, t_late=50.0):
    """Where in the orbit ε deviates, per scenario × φ × MPC_ACC_DECOUPLE (the candidate
    cause: it scales the horizontal acceleration by 1 + a_up/g, largest at the top and bottom
    of an inclined orbit), and on the kinematic plant as the control without any vehicle.  The
    P-SITL cases (20 Hz, a_lat_max 9.8, inertial hold, PX4 defaults), n runs each with the
    heading jittered, after t_late (:func:`_orbit_rows`).  The deviations are pooled
    over the ensemble and every orbit of the window; ``bottom_gt_top`` counts the runs whose
    own bottom deviation exceeds their top deviation (a sign test across the ensemble).  An
    orbit with a height range below 0.5 m has no top and bottom (NaN)."""
    rng = np.random.default_rng(15)
    rows = []
    for name in scenarios.SCENARIOS:
        for plant, dec in plants:
            spec = PlantSpec.make() if dec is None else PlantSpec.make(acc_decouple=dec)
            plist = [p for phi in phis
                     for p in jittered(sitl_scenario(name, dt=DT, spec=spec, phi=phi), n, rng, jitter_deg)]
            m, traj = run(plist, plant)
            incl, span, period, dev, per_run = _orbit_rows(m, traj, plist, t_late)
            fail = failed(m)
            for j, phi in enumerate(phis):
                i = slice(j * n, (j + 1) * n)
                flat = bool(np.median(span[i]) < 0.5)
                pooled = {f"dev_{k}": float("nan") if flat else float(np.nanmean(v[i]))
                          for k, v in per_run.items()}
                rows.append(dict(scenario=name, plant=plant, phi=phi,
                                 acc_decouple=float("nan") if dec is None else dec, runs=n,
                                 incl_deg=float(np.median(incl[i])),
                                 height_range_m=float(np.median(span[i])),
                                 height_period_s=float(np.nanmedian(period[i])), **pooled,
                                 dev_all=float(dev[i].mean()),
                                 bottom_gt_top=int((per_run["bottom"][i] > per_run["top"][i]).sum()),
                                 failures=int(fail[i].sum())))
    return pd.DataFrame(rows)


STUDIES_DIR = Path(__file__).resolve().parents[1] / "studies"
CONVENTION_AXES = ["guidance_dt", "phi", "att_p", "att_rate_max"]
# study name -> (file, its grid axes); each run once per scenario x hold (static settings)
STUDIES = {"conventions": ("guidance_rate_conventions.toml", CONVENTION_AXES),
           "exact_sign": ("guidance_rate_exact_sign.toml", [*CONVENTION_AXES, "a_lat_max"])}


def conventions(study="conventions", scenarios_=("ST", "CVT", "MT"),
                holds=("inertial", "turning", "body"), samples=None):
    """A conventions study (:data:`STUDIES`) per scenario × hold: one row per cell with n,
    failures k, the exact two-sided 95 % interval, the median ε_ss and the median final |ε|."""
    fname, axes = STUDIES[study]
    raw0 = tomllib.loads((STUDIES_DIR / fname).read_text())
    out = []
    for sc in scenarios_:
        for hold in holds:
            raw = {**raw0, "sim": {**raw0["sim"], "hold": hold}, "base": {**raw0["base"], "scenario": sc}}
            if samples:
                raw["samples"] = samples
            t0 = time.perf_counter()
            df = runner.run_plan(table.expand(parse.parse_study(raw, raw0["name"])))
            df["abs_eps_final"] = df["eps_final"].abs()
            cells = cell_table(df, by=axes,
                               extra={"eps_final_abs_med": lambda d: float(d["abs_eps_final"].median())})
            cells.insert(0, "hold", hold)
            cells.insert(0, "scenario", sc)
            out.append(cells[["scenario", "hold", *axes, "n", "k", "ci_lo", "ci_hi",
                              "eps_ss_median", "eps_final_abs_med"]])
            print(f"{study}: {sc} {hold}: {len(df)} engagements, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    return pd.concat(out, ignore_index=True)


SHIPPED = {"autopilot_lag": ["tau"], "quadrotor_wind": ["guidance_dt", "wind_x"]}


def shipped_studies():
    """The plant studies as shipped (``studies/NAME.toml`` of :data:`SHIPPED`): per value of
    their first axes n, failures k with the exact interval, the fraction converged
    (ε_ss < 1 m) and the median ε_ss."""
    out = []
    for name, by in SHIPPED.items():
        raw = tomllib.loads((STUDIES_DIR / f"{name}.toml").read_text())
        df = runner.run_plan(table.expand(parse.parse_study(raw, name)))
        cells = cell_table(df, by=by, extra={"converged_1m": lambda d: float((d["eps_ss"] < 1.0).mean())})
        cells.insert(0, "study", name)
        out.append(cells[["study", *by, "n", "k", "ci_lo", "ci_hi", "converged_1m", "eps_ss_median"]])
    return pd.concat(out, ignore_index=True)


ATT_SETS = {12.5: "fast", 6.5: "PX4", 3.25: "slow"}


def _labelled(c):
    """A conventions table with the attitude-loop set as one label (fast / PX4 / slow, +220°/s)."""
    c = c.copy()
    c["att"] = c["att_p"].map(ATT_SETS) + np.where(np.isfinite(c["att_rate_max"]), "+220°/s", "")
    return c


def verdict_at(c, dt=0.05):
    """The 20 Hz verdict from a conventions table (:func:`conventions`): per value of each
    convention (hold, attitude set, φ, a_lat_max when swept) the engagements, failures with
    the exact one-sided 95 % upper bound, and the median of the cell medians of ε_ss; then,
    per convention, the spread of a cell's median ε_ss when only that convention changes
    and of its failure fraction k/n (mean and largest over the cells of the other conventions
    and the scenario)."""
    c = _labelled(c[np.isclose(c["guidance_dt"], dt)])
    convs = [x for x in ("hold", "att", "phi", "a_lat_max") if x in c and c[x].nunique() > 1]
    rows = []
    for conv in convs:
        for v, g in c.groupby(conv, sort=False):
            n, k = int(g["n"].sum()), int(g["k"].sum())
            rows.append(dict(convention=conv, value=str(v), engagements=n, failures=k,
                             upper_95=float(stats.upper_bound(k, n)),
                             cells_failing=int((g["k"] > 0).sum()), cells=len(g),
                             eps_ss_median=float(g["eps_ss_median"].median())))
    spread = []
    for conv in convs:
        others = ["scenario", *[x for x in convs if x != conv]]
        g = c.assign(p_fail=c["k"] / c["n"]).groupby(others)
        sp, fp = (g[col].agg(lambda x: x.max() - x.min()) for col in ("eps_ss_median", "p_fail"))
        spread.append(dict(convention=conv, mean_spread=float(sp.mean()), max_spread=float(sp.max()),
                           mean_fail_spread=float(fp.mean()), max_fail_spread=float(fp.max())))
    return pd.DataFrame(rows), pd.DataFrame(spread)


def by_rate(c):
    """A conventions table per guidance rate × scenario (and a_lat_max, φ = 0 or not when
    swept): cells, engagements, failures, and the median and largest cell median of ε_ss."""
    keys = ["guidance_dt", "scenario"]
    if "a_lat_max" in c:
        c = c.assign(exact_sign=c["phi"] == 0)
        keys += ["exact_sign", "a_lat_max"]
    g = c.groupby(keys, sort=False)
    return pd.DataFrame(dict(cells=g.size(), engagements=g["n"].sum(), failures=g["k"].sum(),
                             cells_failing=g["k"].agg(lambda k: int((k > 0).sum())),
                             eps_ss_median=g["eps_ss_median"].median(),
                             eps_ss_worst_cell=g["eps_ss_median"].max())).reset_index()


def law_by_convention(c, dt=0.05):
    """At 20 Hz, per law setting (φ, a_lat_max when swept) × scenario: failures / engagements
    under each hold convention and each attitude-loop set."""
    c = _labelled(c[np.isclose(c["guidance_dt"], dt)])
    law = ["phi", "a_lat_max"] if "a_lat_max" in c else ["phi"]
    cols = {}
    for conv in ("hold", "att"):
        g = c.groupby([*law, "scenario", conv], sort=False)[["k", "n"]].sum()
        cols.update({v: (g["k"].astype(str) + "/" + g["n"].astype(str)).xs(v, level=conv)
                     for v in c[conv].unique()})
    return pd.DataFrame(cols).reset_index()


def verdict():
    """The 20 Hz verdict of both conventions studies from their stored tables."""
    out = []
    for study in STUDIES:
        path = OUT / f"guidance_rate_{study}.csv"
        if path.exists():
            c = pd.read_csv(path)
            out.append((study, by_rate(c), law_by_convention(c), *verdict_at(c)))
    return out


def _save(df, name):
    df.to_csv(OUT / f"guidance_rate_{name}.csv", index=False)
    print(f"\n{name} (benchmarks/results/guidance_rate_{name}.csv):\n" + md(df), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=("sitl", "sensors", "sweep", "conventions", "exact_sign",
                                       "orbit", "phi", "verdict", "studies"))
    ap.add_argument("--scenarios", default="ST,CVT,MT")
    ap.add_argument("--holds", default="inertial,turning,body")
    ap.add_argument("--samples", type=int, default=None)
    ap.add_argument("--runs", type=int, default=None, help="ensemble size of phi / orbit")
    a = ap.parse_args(argv)
    OUT.mkdir(exist_ok=True)
    ens = {} if a.runs is None else {"n": a.runs}
    if a.only in (None, "sitl"):
        _save(sitl_table(), "sitl")
        _save(sitl_ensemble(), "sitl_ensemble")
    if a.only in (None, "phi"):
        ph = phi_choice(**ens)
        _save(ph, "phi")
        print("\n" + md(phi_summary(ph), index=True))
    if a.only in (None, "orbit"):
        _save(orbit_phase(**ens), "orbit_phase")
    if a.only in (None, "sensors"):
        _save(sensors_table(), "sensors")
        _save(filter_control(), "filter_control")
    if a.only in (None, "sweep"):
        d = rate_sweep()
        _save(d, "sweep")
        print(md(slowest_ok(d)))
        piv = d.pivot_table(index=["plant", "setting"], columns="guidance_dt", values="ok",
                            aggfunc="sum", sort=False)
        print("\nscenarios ok (of 3):\n" + md(piv, index=True))
    if a.only == "studies":
        _save(shipped_studies(), "studies")
    for study in ("conventions", "exact_sign"):
        if a.only == study:
            _save(conventions(study, a.scenarios.split(","), a.holds.split(","), a.samples), study)
    if a.only in (None, "conventions", "exact_sign", "verdict"):
        for study, rates, by_conv, per_value, spread in verdict():
            print(f"\n{study} per rate:\n" + md(rates))
            print(f"\n{study} at 20 Hz, failures / engagements:\n" + md(by_conv))
            print(f"\n20 Hz verdict, {study}:\n" + md(per_value) + "\n\n" + md(spread))


if __name__ == "__main__":
    main()
