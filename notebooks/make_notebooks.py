"""Write the example notebooks (outputs empty) from the cell sources below.

    python notebooks/make_notebooks.py          # rewrites notebooks/*.ipynb

Edit the sources here, not the .ipynb files, and re-run; the committed
notebooks carry no outputs (tests/test_notebooks.py checks it).  Each
notebook reads ``JAXGUIDE_NB_QUICK=1`` to shrink its sizes (the tests use
it) and writes files only under ``JAXGUIDE_NB_OUT`` (default ``runs/``
next to the notebook; ignored by git).
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = '''\
%matplotlib inline
import os
import warnings
from pathlib import Path

from tqdm.std import tqdm   # a text bar: no widget, so no ipywidgets warning

# warnings as one plain line, as the command line prints them (no source path)
warnings.formatwarning = lambda msg, cat, *a, **k: f"jaxguide: warning: {{msg}}\\n"

QUICK = os.environ.get("JAXGUIDE_NB_QUICK", "") not in ("", "0")   # reduced sizes (tests)
OUT = Path(os.environ.get("JAXGUIDE_NB_OUT", "runs")) / "{name}"
OUT.mkdir(parents=True, exist_ok=True)
print("quick mode" if QUICK else "default sizes", "- files under", OUT)'''

# --------------------------------------------------------------------------- 01

NB01 = [
    ("md", """\
# 01 — Reproduce the paper's simulations (Section IV, Figs. 3–5)

The six runs of the paper — stationary (ST), constant-velocity (CVT) and maneuvering (MT)
target, each on the pure kinematics (P-Kinematic) and with the disturbance
d(t) = 1·sin(t) m/s² (P-Uncertain) — with `jaxguide.model.scenarios`, `trajectory.run_single`
and the paper-style figures of `jaxguide.analysis.plots`; then the errata
(`docs/errata.md`) demonstrated: the barrier term **as printed** in eq. (ctrl)
against the **corrected** one the proof of Theorem 2 needs.

Reading choices (`docs/errata.md`): r(0) = √288 = 16.97 m, γ_P = χ_P = 10° relative to the LOS,
K_v = 1 s⁻¹, 100 s, dt = 0.01 s (RK4), exact sign."""),
    ("code", SETUP.format(name="01_reproduce_paper")),
    ("code", '''\
import numpy as np
import pandas as pd
from IPython.display import display

from jaxguide.analysis import plots
from jaxguide.model import scenarios
from jaxguide.model import theory
from jaxguide.sim import trajectory
from jaxguide.analysis.reproduce import make_config
from jaxguide.model.disturbances import DISTURBANCE_PRESETS

TF = scenarios.PAPER_TF   # 100 s; single runs are cheap, so QUICK keeps it (one compile per law)
DT = 0.01
LABEL = {"kinematic": "P-Kinematic", "uncertain": "P-Uncertain"}


def run(scenario, plant, law="corrected", tf=TF):
    """One paper run: (metrics dict, trajectory table, params)."""
    params = scenarios.paper_scenario(scenario, plant)
    metrics, df = trajectory.run_single(params, make_config(DT, tf, law), warn=False)
    return metrics, df, params'''),
    ("md", "## The six runs with the corrected law"),
    ("code", '''\
runs, rows = {}, []
for sc in scenarios.SCENARIOS:
    for plant in DISTURBANCE_PRESETS:
        m, df, p = run(sc, plant)
        runs[sc, plant] = (df, p)
        rows.append(dict(scenario=sc, plant=LABEL[plant], **{k: m[k] for k in (
            "eps_min", "eps_max", "eps_final", "eps_ss", "violated", "v_err_final",
            "a_gamma_peak", "a_chi_peak", "effort")}))
summary = pd.DataFrame(rows)
summary.round(4)'''),
    ("md", """\
Safe set −a < ε < b with a = 5 m, b = 15 m: no run leaves it, and ε → 0 (the steady-state
ε_ss is the mean |ε| over the last 20 % of the run).  The first command is a spike of order
10³ m/s² (α ≈ −830 m/s at ε(0) ≈ 9 m, `docs/errata.md`, "Numerics")."""),
    ("md", "### Fig. 3 — trajectories"),
    ("code", '''\
from matplotlib.figure import Figure

fig = Figure(figsize=(16, 10), layout="constrained")
for i, sc in enumerate(scenarios.SCENARIOS):
    for j, plant in enumerate(DISTURBANCE_PRESETS):
        ax = fig.add_subplot(2, 3, 1 + i + 3 * j, projection="3d")
        plots.plot_trajectory_3d(runs[sc, plant][0], title=f"{sc} / {LABEL[plant]}", ax=ax)
fig.savefig(OUT / "fig3_trajectories.png", dpi=90)
fig'''),
    ("md", "### Fig. 4 — range and speed errors"),
    ("code", '''\
fig = Figure(figsize=(16, 9), layout="constrained")
grid = fig.subplots(2, 3, sharex=True)
for i, sc in enumerate(scenarios.SCENARIOS):
    for plant, style in zip(DISTURBANCE_PRESETS, ("-", "--")):
        df, p = runs[sc, plant]
        grid[0, i].plot(df.t, df.eps, style, lw=1.2, label=LABEL[plant])
        grid[1, i].plot(df.t, df.v_err, style, lw=1.2, label=LABEL[plant])
    a, b = float(p.bounds.a), float(p.bounds.b)
    grid[0, i].axhline(b, color="k", ls=":", label=f"b = {b:g} m")
    grid[0, i].axhline(-a, color="tab:red", ls=":", label=f"−a = {-a:g} m")
    grid[0, i].set_title(f"{sc}: range error")
    grid[1, i].set_title(f"{sc}: speed error")
    grid[0, i].set_ylabel("ε = r − r_d (m)")
    grid[1, i].set_ylabel("V_P − V_d (m/s)")
    grid[1, i].set_xlabel("t (s)")
    for ax in grid[:, i]:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=9)
fig.savefig(OUT / "fig4_errors.png", dpi=90)
fig'''),
    ("md", "### Fig. 5 — guidance commands (MT, P-Uncertain; symmetric-log axis for the initial spike)"),
    ("code", '''\
plots.plot_controls(runs["MT", "uncertain"][0], title="MT / P-Uncertain", path=OUT / "fig5_controls.png")'''),
    ("md", """\
## Errata demonstrated: the barrier term as printed vs corrected (`docs/errata.md` item 1)

Printed: `[q/(a²−ε²) + (1−q)/(b²−ε²)] ε`, corrected: `[q/(b²−ε²) + (1−q)/(a²−ε²)] ε`
(q = 1 for ε > 0).  With ε(0) ≈ 9 m > a = 5 m, the printed term has a **pole at ε = +a**
inside the safe set: the printed law drives ε down to the pole and stays there — it gets
stuck at ε ≈ +a = 5 m in ST and CVT, never reaching r_d.  (MT starts at ε(0) = 4.97 m < a,
below the pole, so both variants converge.)"""),
    ("code", '''\
rows, traces = [], {}
for sc in scenarios.SCENARIOS:
    for law in ("corrected", "as_printed"):
        m, df, p = run(sc, "kinematic", law)
        traces[sc, law] = df
        rows.append(dict(scenario=sc, law=law, eps_min=m["eps_min"], eps_final=m["eps_final"],
                         eps_ss=m["eps_ss"], violated=m["violated"]))
errata = pd.DataFrame(rows)
display(errata.round(4))
stuck = errata[(errata.law == "as_printed") & errata.scenario.isin(["ST", "CVT"])]
assert np.allclose(stuck.eps_final, 5.0, atol=0.1), "as printed should be stuck at eps = +a"
print("as printed, ST and CVT: eps_final =", stuck.eps_final.round(3).tolist(), "m (a = 5 m)")'''),
    ("code", '''\
fig = Figure(figsize=(15, 4.5), layout="constrained")
axes = fig.subplots(1, 3, sharey=True)
for ax, sc in zip(axes, scenarios.SCENARIOS):
    for law, colour in (("corrected", "tab:blue"), ("as_printed", "tab:orange")):
        df = traces[sc, law]
        ax.plot(df.t, df.eps, color=colour, lw=1.4, label=law)
    ax.axhline(5.0, color="tab:orange", ls=":", lw=1, label="+a = 5 m (pole of the printed term)")
    ax.axhline(-5.0, color="tab:red", ls="--", lw=1, label="−a")
    ax.axhline(15.0, color="k", ls="--", lw=1, label="b")
    ax.set_title(f"{sc} / P-Kinematic")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
axes[0].set_ylabel("ε (m)")
axes[0].legend(fontsize=9)
fig.savefig(OUT / "errata_barrier.png", dpi=90)
fig'''),
    ("md", """\
## P-SITL-like: the three scenarios on the quadrotor plant at 20 Hz

The paper's third plant ran the law on a PX4/Gazebo quadrotor with a 20 Hz guidance loop.
`jaxguide.sim.hifi` models it without Gazebo: thrust and attitude with a second-order
attitude loop, tilt and thrust limits, drag, a PX4-style acceleration → thrust/attitude chain,
guidance held for 0.05 s.  At 20 Hz the paper's exact-sign law is beyond its fast-mode limit
(`docs/guidance_rate.md`), so these cases use the boundary layer φ = 0.5 m/s and the
lateral limit g·tan(45°) the airframe can fly (`jaxguide.sim.sitl.sitl_scenario`)."""),
    ("code", '''\
from jaxguide.sim.sitl import sitl_scenario

rows, sitl = [], {}
for sc in scenarios.SCENARIOS:
    params = sitl_scenario(sc, dt=DT)
    m, df = trajectory.run_single(params, make_config(DT, TF, plant="quadrotor"), warn=False)
    sitl[sc] = (df, params)
    late = df[df.t >= 50.0].eps
    rows.append(dict(scenario=sc, eps_min=m["eps_min"], eps_max=m["eps_max"], violated=m["violated"],
                     margin_min=m["margin_min"], eps_ss=m["eps_ss"],
                     late_peak_to_peak=float(late.max() - late.min())))
sitl_summary = pd.DataFrame(rows)
display(sitl_summary.round(3))
fig = Figure(figsize=(15, 4.5), layout="constrained")
axes = fig.subplots(1, 3, sharey=True)
for ax, sc in zip(axes, scenarios.SCENARIOS):
    df, p = sitl[sc]
    ax.plot(df.t, df.eps, lw=1.2, label="quadrotor, 20 Hz")
    ax.axhline(float(p.bounds.b), color="k", ls="--", lw=1, label="b")
    ax.axhline(-float(p.bounds.a), color="tab:red", ls="--", lw=1, label="−a")
    ax.set_title(f"{sc} / P-SITL-like")
    ax.set_xlabel("t (s)")
    ax.grid(alpha=0.3)
axes[0].set_ylabel("ε (m)")
axes[0].legend(fontsize=9)
fig.savefig(OUT / "sitl_errors.png", dpi=90)
fig'''),
    ("md", """\
## The steady-state claim (Section III-B) against the P-Uncertain runs

The paper bounds |ε_ss| by (|Δ| / (max(a, b)² K1 K2))^(1/3); `docs/errata.md` explains why that
derivation does not hold as written (z in m/s vs Δ/K2 dimensionless; with an exact sign the
continuous sliding mode has z → 0; a sampled one chatters).  `theory.ss_bound_corrected`
is the sweep engine's derived bound (sampled-sign chatter or boundary layer, and
min(a, b) — the side the error can sit on — instead of max(a, b))."""),
    ("code", '''\
rows = []
for sc in scenarios.SCENARIOS:
    m, df, p = run(sc, "uncertain")
    delta = float(theory.delta_bound(p))
    g, bd = p.gains, p.bounds
    rows.append(dict(scenario=sc, sup_Delta=delta, eps_ss=m["eps_ss"],
                     printed=float(theory.ss_bound_printed(delta, bd.a, bd.b, g.K1, g.K2)),
                     corrected=float(theory.ss_bound_corrected(delta, bd.a, bd.b, g.K1, g.K2,
                                                               g.phi, DT))))
pd.DataFrame(rows).round(4)'''),
    ("md", """\
Single runs say little about a bound; the Monte Carlo sweeps (`jaxguide sweep`, notebook 03)
test it over thousands of engagements and say where each version fails."""),
]

# --------------------------------------------------------------------------- 02

NB02 = [
    ("md", """\
# 02 — Gain tuning: a K1 × K2 sweep from the Python API

A grid over the range-law gains K1 (stabilizing function α) and K2 (sliding gain), each cell
with randomly dispersed initial conditions and a randomly turning target, run with
`jaxguide.api.run_study`; per-cell statistics with exact (Clopper–Pearson) intervals from
`jaxguide.analysis.cells.cell_table`; heatmaps from `jaxguide.analysis.report_plots`; then a choice of gains
from the Pareto set and a hold-out check on fresh samples."""),
    ("code", SETUP.format(name="02_gain_tuning")),
    ("code", '''\
import numpy as np
import pandas as pd
from IPython.display import display

from jaxguide import api
from jaxguide.analysis import cells as cell_stats
from jaxguide.analysis import report_plots
from jaxguide.analysis import resimulate
from jaxguide.analysis import stats

K1 = [0.002, 0.005, 0.011] if QUICK else [0.002, 0.004, 0.006, 0.008, 0.011]
K2 = [1.0, 6.0, 30.0] if QUICK else [1.0, 2.5, 6.0, 15.0, 40.0]
study = {
    "name": "nb02_gain_tuning",
    "seed": 2,
    "samples": 8 if QUICK else 120,
    "chunk": 128 if QUICK else 1024,
    "sim": {"tf": 10.0 if QUICK else 60.0, "dt": 0.01},
    "base": {"scenario": "MT", "plant": "uncertain"},
    "target": {"family": "random_accel", "body_amax": [0.0, 1.0, 1.0], "body_hold": 2.0,
               "V_T0": {"dist": "uniform", "low": 1.0, "high": 3.0}},
    "grid": {"K1": K1, "K2": K2},
    "dispersion": {
        "r0": {"dist": "uniform", "low": 10.0, "high": 24.0},
        "psi0": {"dist": "uniform", "low": -3.14159, "high": 3.14159},
        "gamma_P0": {"dist": "uniform", "low": -0.5, "high": 0.5},
        "chi_P0": {"dist": "uniform", "low": -0.5, "high": 0.5},
        "V_P0": {"dist": "uniform", "low": 6.0, "high": 10.0},
    },
}
with tqdm(desc="sweep", unit=" eng") as bar:
    def progress(p):                                  # a jaxguide.study.runner.Progress per chunk
        bar.total = p.total
        bar.set_description("sweep (compiling…)" if p.phase == "compiling" else "sweep")
        bar.update(p.done - bar.n)
    df = api.run_study(study, out=None, progress=progress)
print(len(df), "engagements;", df.status.value_counts().to_dict())'''),
    ("md", """\
One row per engagement.  `status` is `ok`, `violated` (ε left (−a, b)) or `nonfinite`; the
report counts both as failures.  Per grid cell:"""),
    ("code", '''\
axes = ["grid.K1", "grid.K2"]
# t_conv: the streamed settling time of every engagement, as the report takes it
cells = cell_stats.attach_axes(cell_stats.cell_table(df.assign(t_conv=df.t_settle)), df, axes)
cells[["cell", *axes, "n", "k", "p_hat", "ci_lo", "ci_hi", "upper", "margin_worst",
       "eps_ss_median", "eps_ss_p95", "effort_median"]].round(4)'''),
    ("md", """\
The same per-cell view as an `xarray.Dataset` (`api.grid_dataset`): the grid axes K1 and K2
are its dimensions, so a map is one call."""),
    ("code", '''\
ds = api.grid_dataset(df)
display(ds[["failure_rate", "failure_rate_ucb95", "worst_margin_min"]])
ds.failure_rate.plot(cmap="Reds", vmin=0.0)'''),
    ("md", "## Heatmaps"),
    ("code", '''\
report_plots.plot_violation_grid(cells, axes, path=OUT / "violation.png")'''),
    ("code", '''\
report_plots.plot_cell_heatmap(cells, *axes, "margin_worst", label="worst margin (m)",
                               cmap="RdYlGn", center=0.0, vmin=-5, vmax=5,
                               title="worst margin to the safe-set boundary (−∞: non-finite run)")'''),
    ("code", '''\
report_plots.plot_cell_heatmap(cells, *axes, "eps_ss_p95", label=r"95th percentile $\\epsilon_{ss}$ (m)",
                               text="{eps_ss_p95:.2g}\\nvs {ss_bound_printed_med:.2g}",
                               title="steady-state error (text: vs the printed bound)")'''),
    ("code", '''\
report_plots.plot_cell_heatmap(cells, *axes, "effort_median", label="median effort ∫J dt (m/s)",
                               cmap="magma_r", title="control effort")'''),
    ("md", """\
## Choosing gains

The report's own rule (`cell_stats.ranked_recommendation`, printed below): the Pareto set
over (violation upper bound ↓, worst margin ↑, median effort ↓, 90th-percentile convergence
time ↓, the streamed `t_settle` of every engagement), ranked; recommended are its cells with
no failure whose convergence time settles.  The cells are **chosen on the same samples that
rate them**, so their intervals are optimistic."""),
    ("code", '''\
cells["pareto"] = cell_stats.recommend(cells)
ranked, rule = cell_stats.ranked_recommendation(cells, cells.pareto.to_numpy())
display(ranked[["cell", *axes, "n", "k", "upper", "margin_worst", "effort_median",
                "t_conv_p90", "recommended"]].round(4))
print("rule:", rule)
choice = ranked.iloc[0]        # recommended first; without a recommendation the least bad
print("recommended" if choice.recommended else "no recommendation; least bad", end=": ")
print(f"K1 = {choice['grid.K1']:g}, K2 = {choice['grid.K2']:g} "
      f"({int(choice.k)}/{int(choice.n)} failures, upper bound {choice.upper:.3g})")
report_plots.plot_pareto(cells, "upper", "margin_worst", mask=cells.pareto.to_numpy(),
                         x_label="violation upper bound (95 %)", y_label="worst margin (m)")'''),
    ("md", "## Hold-out check: fresh samples (a seed hashed from the study's) for the chosen cell"),
    ("code", '''\
n_hold = 16 if QUICK else 300
hold_study = resimulate.pin_study(study, {"K1": choice["grid.K1"], "K2": choice["grid.K2"]},
                                  samples=n_hold, seed=resimulate.holdout_seed(study["seed"]))
hold = api.run_study(hold_study, out=None)
s = cell_stats.aggregate(hold)            # the report's statistics of one group of engagements
print(f"hold-out: {s['k']}/{s['n']} failures, 95 % CI [{s['ci_lo']:.3g}, {s['ci_hi']:.3g}], "
      f"one-sided upper {s['upper']:.3g}")
after = cell_stats.with_holdout(ranked, pd.DataFrame([dict(cell=choice.cell, **s)]))
print("still recommended after the hold-out" if after.recommended.iloc[0]
      else "not recommended: it failed its hold-out")
print(f"zero-failure samples needed to certify p < 1e-3 at 95 %: {stats.samples_to_certify(1e-3)}")'''),
    ("md", """\
## Certification of the tuned gains on fresh samples

**Selection effect.**  The gains above were picked as the best of the grid's cells *on the
same samples that rate them*: the smallest of many noisy failure estimates is biased low (the
winner's curse), so the chosen cell's in-sample bound is optimistic, and so is a hold-out
that was looked at before deciding.  A claim about the chosen gains needs engagements the
choice never saw.  `jaxguide.analysis.certify.run_certification` (the `jaxguide certify`
command) draws them: batch b uses a seed hashed from (seed, b), independent of the sweep's
and the hold-out's draws, and it stops as soon as an anytime-valid confidence sequence for p
lies below the target (certified) or above it (refuted).  The verdict is about the gains as
chosen, and the choice cannot bias it: it was made from other samples."""),
    ("code", '''\
import shutil

from jaxguide.analysis import certify

cert_dir = OUT / "certify"
shutil.rmtree(cert_dir, ignore_errors=True)           # a fresh certification each run
target_p = 0.05 if QUICK else 0.01
cert = certify.run_certification(
    study, cert_dir, target_p=target_p, confidence=0.95,
    max_samples=300 if QUICK else 3000, batch=100 if QUICK else 500,
    values={"K1": float(choice["grid.K1"]), "K2": float(choice["grid.K2"])})
print(f"{cert['verdict']}: {cert['k']} failures in {cert['n']} fresh engagements, "
      f"95 % confidence sequence [{cert['lower']:.3g}, {cert['upper']:.3g}] vs target {target_p:g}")
print(f"fixed-size zero-failure rule for the same claim: {cert['fixed_rule_n']} engagements")
print("certificate:", cert_dir / certify.CERTIFICATE_FILE, "and", cert_dir / certify.HTML_FILE)'''),
]

# --------------------------------------------------------------------------- 03

NB03 = [
    ("md", """\
# 03 — Safety report of a dispersion study

Dispersions around the paper's MT case (initial range and LOS angles, pursuer heading and
speed, the target's sinusoid amplitude and phases) at the paper's gains, run with the sweep
engine into a run directory; statistics of the violation probability with exact intervals;
distributions of the safety margin and the steady-state error against the predicted bounds;
the worst engagements re-run with their trajectories; and the full HTML report."""),
    ("code", SETUP.format(name="03_safety_report")),
    ("code", '''\
import shutil

import numpy as np
import pandas as pd
from IPython.display import Markdown, display

from jaxguide import api
from jaxguide.analysis import cells as cell_stats
from jaxguide.analysis import distribution_plots
from jaxguide.analysis import plots
from jaxguide.analysis import report
from jaxguide.analysis import resimulate
from jaxguide.model.metrics import failed

study = {
    "name": "nb03_mt_dispersion",
    "seed": 3,
    "samples": 48 if QUICK else 2000,
    "sampler": "lhs",
    "replicates": 4,           # 4 independent Latin hypercubes: a valid interval (below)
    "chunk": 64 if QUICK else 512,
    "sim": {"tf": 10.0 if QUICK else 100.0, "dt": 0.01},
    "base": {"scenario": "MT", "plant": "uncertain"},
    "target": {"family": "paper_mt",
               "sin_amp_scale": {"dist": "uniform", "low": 0.5, "high": 1.5},
               "sin_phase_y": {"dist": "uniform", "low": 0.0, "high": 6.283185307179586},
               "sin_phase_z": {"dist": "uniform", "low": 0.0, "high": 6.283185307179586}},
    "dispersion": {
        "r0": {"dist": "normal", "mean": 16.97, "std": 2.0, "low": 10.0, "high": 24.0},
        "theta0": {"dist": "uniform", "low": -0.5, "high": 0.5},
        "psi0": {"dist": "uniform", "low": -3.14159, "high": 3.14159},
        "gamma_P0": {"dist": "normal", "mean": 0.1745, "std": 0.2, "low": -1.0, "high": 1.0},
        "chi_P0": {"dist": "normal", "mean": 0.1745, "std": 0.3, "low": -1.5, "high": 1.5},
        "V_P0": {"dist": "uniform", "low": 6.0, "high": 10.0},
    },
}
run_dir = OUT / "run"
shutil.rmtree(run_dir, ignore_errors=True)       # a fresh run each time
df = api.run_study(study, out=run_dir)
print(len(df), "engagements ->", run_dir)'''),
    ("md", """\
## Violation probability, with the interval valid for the design

Latin-hypercube points are not independent draws, so Clopper–Pearson and the zero-failure
certification do not apply; the study draws 4 independent Latin hypercubes (`replicates`)
and the interval comes from the 4 replicate estimates (`method` says which one was used)."""),
    ("code", '''\
k, n = int(failed(df).sum()), len(df)      # failure: violated or non-finite
s = cell_stats.interval(df, design=df.attrs["design"])
n_violated, n_nonfinite = cell_stats.status_counts(df)
print(f"failures: {k}/{n} (violated {n_violated}, non-finite {n_nonfinite})")
print(f"method: {s['method']}; two-sided 95 % interval: [{s['ci_lo']:.4g}, {s['ci_hi']:.4g}]; "
      f"one-sided 95 % upper bound: {s['upper']:.4g}")
print(s["interval_note"])
print("zero-failure certification:", "valid" if s["certifiable"] else "not claimed (not i.i.d.)")'''),
    ("md", "## Distributions"),
    ("code", '''\
distribution_plots.plot_eps_ecdf(df)'''),
    ("code", '''\
distribution_plots.plot_margin_hist(df)'''),
    ("code", '''\
distribution_plots.plot_ss_scatter(df)'''),
    ("code", '''\
from jaxguide.model.metrics import ss_fractions   # the sweep's and the report's fractions

f = ss_fractions(df)
print(f"where both bounds are defined ({f['both_defined']} finite engagements): printed holds "
      f"{f['printed_holds_both']:.1%}, corrected {f['corrected_holds_both']:.1%}")
print(f"printed bound alone: holds in {f['printed_holds']:.1%} of the {f['printed_defined']} "
      "where it is defined")'''),
    ("md", """\
## The worst engagements, re-run

Smallest `margin_min` first among the finite engagements (the worst violations; non-finite
ones are numerical failures, `cell_stats.nonfinite_engagements`).  Each can be re-run exactly from the shell
with `jaxguide rerun RUN_DIR --id N --out DIR`; here the same with the Python API."""),
    ("code", '''\
worst = cell_stats.worst_engagements(df, 3)
display(worst[["id", "status", "margin_min", "eps_min", "eps_max", "r0", "V_P0", "gamma_P0",
               "chi_P0"]].round(4))
for eid in worst.id:
    print(resimulate.rerun_command(run_dir, int(eid)))'''),
    ("code", '''\
eid = int(worst.id.iloc[0])
doc = api.rerun(run_dir, eid, OUT / f"rerun_{eid}", figures=False)
print("re-run metrics vs stored:", doc["comparison"]["equal"])
traj = pd.read_parquet(OUT / f"rerun_{eid}" / "trajectory.parquet")
row = worst.iloc[0]
plots.plot_errors(traj, (row.a, row.b), title=f"id {eid}")'''),
    ("code", '''\
plots.plot_trajectory_3d(traj, title=f"id {eid}")'''),
    ("md", "## The full report (HTML with embedded figures, Markdown, JSON)"),
    ("code", '''\
summary = report.build_report(run_dir, OUT / "report", worst=3, holdout=0,
                              conv_samples=0 if QUICK else 8, progress=None)
print(summary["files"])
display(Markdown(Path(summary["files"]["md"]).read_text().split("## Grid maps")[0][:3000]))'''),
]


def build(cells) -> nbformat.NotebookNode:
    nb = new_notebook()
    nb.cells = [new_markdown_cell(src) if kind == "md" else new_code_cell(src) for kind, src in cells]
    for i, cell in enumerate(nb.cells):   # deterministic ids: regenerating changes nothing
        cell.id = f"cell-{i:02d}"
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


NOTEBOOKS = {"01_reproduce_paper.ipynb": NB01, "02_gain_tuning.ipynb": NB02,
             "03_safety_report.ipynb": NB03}


def main(out_dir: Path = HERE) -> int:
    for name, cells in NOTEBOOKS.items():
        nb = build(cells)
        nbformat.validate(nb)
        nbformat.write(nb, out_dir / name)
        print("wrote", out_dir / name)
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE))
