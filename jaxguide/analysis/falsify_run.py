"""The falsification experiments of jaxguide falsify, from a base engagement to files.

base_engagement builds the engagement searched over: a study's base
engagement or a paper scenario, with a target maneuver of points control
points per channel bounded by amax, and optional K2 and b overrides.

run_search compares the worst-case searches (gradient, CEM, random bang-bang,
plain Monte Carlo) at equal simulation budgets and writes into its output
directory: comparison.md and comparison.csv, worst.csv (best profile per
method), worst_<method>.npz (rerunnable engagements), history.csv (best
margin so far per iteration), worst/ (the overall worst case re-simulated,
jaxguide.analysis.rerun.rerun_saved) and, with is_n > 0, rare_event.csv
(importance sampling around the worst profile against plain Monte Carlo).

run_tuning tunes gains by gradient ascent of the batch soft-min margin
(jaxguide.analysis.tuning.tune_gains) and writes tuning.csv.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd

from jaxguide.analysis import rerun
from jaxguide.analysis import worst_case
from jaxguide.analysis.rare_events import importance_sampling, plain_mc_probability
from jaxguide.analysis.tuning import tune_gains
from jaxguide.model import theory
from jaxguide.model.params import EngagementParams, SimConfig
from jaxguide.study.parse import load_study
from jaxguide.study.table import expand, row_params


def base_engagement(study, scenario: str, plant: str, amax, points: int, tf: float, dt: float,
                    phi: float = 0.0, K2: float | None = None, b: float | None = None):
    """(params, config) of the engagement to falsify.

    Args:
        study: a study file (its base engagement, law and integrator), or None
            for the paper scenario on plant with boundary layer phi.
        amax: the target's body-frame bounds (r, gamma, chi), m/s^2.
        points: control points of the target profile per channel.
        K2, b: overrides of the sliding gain and of the outer bound.
    """
    if study:
        st = load_study(study, samples=1)
        plan = expand(st, warn=False)
        base = row_params(plan.table.iloc[:1])
        params, config = worst_case.setup(base, amax, points, tf, dt, plan.config.law,
                                          plan.config.integrator)
    else:
        params, config = worst_case.scenario_setup(scenario, plant, amax, points, tf, dt, phi)
    if K2 is not None:
        params = params.replace(gains=dataclasses.replace(params.gains, K2=params.gains.K2 * 0 + K2))
    if b is not None:
        params = params.replace(bounds=dataclasses.replace(params.bounds, b=params.bounds.b * 0 + b))
    return params, config


def _table_text(table: pd.DataFrame) -> str:
    """Markdown when the optional tabulate package is installed, else plain text."""
    if importlib.util.find_spec("tabulate") is not None:
        return table.to_markdown(index=False)
    return table.to_string(index=False)


def _write_searches(out: Path, res, params: EngagementParams, config: SimConfig, setting: dict):
    """history.csv, worst.csv and one worst_<method>.npz per search result."""
    hist_rows, worst_rows = [], []
    for r in res:
        for i, h in enumerate(r.history):
            hist_rows.append(dict(method=r.method, step=i, best_margin_min=h))
        worst_rows.append(dict(method=r.method, margin_min=r.best_margin,
                               unit_profile=json.dumps(np.asarray(r.best_unit).round(4).tolist())))
        rerun.save_engagement(out / f"worst_{r.method}.npz",
                              worst_case.with_profile(params, np.asarray(r.best_unit)), config,
                              dict(method=r.method, margin_min=r.best_margin, **setting))
    pd.DataFrame(hist_rows).to_csv(out / "history.csv", index=False)
    pd.DataFrame(worst_rows).to_csv(out / "worst.csv", index=False)


def run_search(params: EngagementParams, config: SimConfig, out, label: dict, starts: int,
               iters: int, lr: float, temperature: float, grad_cost="3", seed: int = 0,
               init: str = "vertices", is_n: int = 0) -> list[str]:
    """Compare the worst-case searches on one engagement and write the files into out.

    Args:
        label: the setting as given (init, scenario or study, plant, amax as
            typed, points, tf, dt), recorded with the engagement's K2, b, phi.
        grad_cost: simulations one gradient evaluation counts as, or
            "measured" for the measured wall-time ratio.
        is_n: samples of the importance-sampling and plain Monte Carlo
            estimates of P(margin_min <= 0); 0 leaves them out.

    Returns:
        the lines of comparison.md.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ratio = worst_case.grad_cost_ratio(params, config, starts, temperature)
    gc = ratio if grad_cost == "measured" else float(grad_cost)
    table, res = worst_case.compare(params, config, starts, iters, lr, temperature, gc, seed,
                                    init=init)
    table["grad_cost_used"] = gc
    table["grad_cost_measured"] = round(ratio, 2)
    table.to_csv(out / "comparison.csv", index=False)
    setting = dict(init=label["init"], scenario=label["scenario"], plant=label["plant"],
                   amax=label["amax"], K2=float(params.gains.K2), b=float(params.bounds.b),
                   phi=float(params.gains.phi), points=label["points"], tf=label["tf"],
                   dt=label["dt"], k2_condition_met_printed=bool(theory.k2_condition_met(params)))
    lines = ["# Worst-case maneuver search", "",
             "Setting: " + ", ".join(f"{k}={v}" for k, v in setting.items()), "",
             f"One gradient evaluation counted as {gc:.2f} simulations "
             f"(measured wall ratio grad/forward: {ratio:.2f}).", "",
             _table_text(table)]
    _write_searches(out, res, params, config, setting)
    best = min(res, key=lambda r: r.best_margin)
    m = rerun.rerun_saved(out / f"worst_{best.method}.npz", out / "worst")
    lines += ["", f"Overall worst: {best.method}, margin_min = {best.best_margin:.4g} m "
              f"(re-simulated: {m['margin_min']:.4g} m, violated={m['violated']}, "
              f"nonfinite={m['nonfinite']}); files in worst/."]
    if is_n:
        rows = [importance_sampling(params, config, best.best_unit, is_n, seed=seed),
                plain_mc_probability(params, config, is_n, seed=seed + 1)]
        pd.DataFrame(rows).to_csv(out / "rare_event.csv", index=False)
        lines += ["", "## P(margin_min <= 0)", "", pd.DataFrame(rows).to_string(index=False)]
    (out / "comparison.md").write_text("\n".join(lines) + "\n")
    return lines


def run_tuning(params: EngagementParams, config: SimConfig, out, steps: int, lr: float,
               names: tuple, batch: int, effort_budget: float | None, temperature: float,
               seed: int = 0) -> tuple[pd.DataFrame, dict, Path]:
    """Tune the gains names on a batch of target profiles and write tuning.csv into out.

    The batch is the zero maneuver plus batch - 1 random bang-bang profiles
    (numpy generator seeded with seed).

    Returns:
        (history, final gains, path of tuning.csv).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = int(config.target_profile_points)
    rng = np.random.default_rng(seed)
    units = np.concatenate([np.zeros((1, points, 3)),
                            rng.choice([-1.0, 1.0], (batch - 1, points, 3))])
    hist, gains = tune_gains(params, config, steps=steps, lr=lr, effort_budget=effort_budget,
                             names=names, units=units, temperature=temperature)
    hist.to_csv(out / "tuning.csv", index=False)
    return hist, gains, out / "tuning.csv"
