"""``jaxguide falsify``: worst-case target maneuver search (:mod:`jaxguide.analysis.falsify`).

    jaxguide falsify --scenario MT --plant kinematic --amax 1,3,3 --out runs/falsify
    jaxguide falsify STUDY.toml --out DIR          # the study's base engagement
    jaxguide falsify --rerun DIR/worst_gradient.npz --out DIR/rerun

Writes into ``--out``: ``comparison.md`` / ``comparison.csv`` (gradient vs
CEM vs random bang-bang vs plain Monte Carlo at equal simulation budgets),
``worst.csv`` (best profile per method: exact margin, unit profile),
``worst_<method>.npz`` (rerunnable engagement: every param leaf + config),
``history.csv`` (best margin so far per iteration) and ``worst/`` (the
overall worst case re-simulated: trajectory.parquet, metrics.json, PNGs).
With ``--is N``: ``rare_event.csv`` (importance sampling around the worst
profile vs plain MC, N samples each).

    jaxguide falsify --tune-gains --scenario MT --tf 10 --tune-steps 20 --out DIR

``--tune-gains``: gradient-guided gain tuning instead of the search
(:func:`jaxguide.analysis.falsify.tune_gains`): Adam ascent of the batch soft-min of the
soft margin over log-gains (``--tune-names``, default K1,K2), minus a penalty on
mean effort above ``--effort-budget``; the batch is the zero maneuver plus
``--tune-batch`` − 1 random bang-bang target profiles.  Writes ``tuning.csv``
(one row per step: gains, soft margin, effort, objective, exact margin_min).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from jaxguide.sim.validation import InputError


def _vec(s: str):
    parts = [float(x) for x in s.split(",")]
    if len(parts) == 1:
        parts = parts * 3
    if len(parts) != 3 or not all(math.isfinite(x) and x >= 0 for x in parts):
        raise InputError(f"--amax: {s!r}; allowed: one or three comma-separated numbers >= 0")
    return tuple(parts)


def register(sub) -> None:
    p = sub.add_parser("falsify", help="worst-case target maneuver search (gradient vs gradient-free)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", nargs="?", help="study TOML (its base engagement); else --scenario")
    p.add_argument("--scenario", default="MT")
    p.add_argument("--plant", default="kinematic")
    p.add_argument("--amax", default="1,3,3", help="target body-frame bounds (r,gamma,chi) m/s^2")
    p.add_argument("--K2", type=float, default=None, help="override the sliding gain K2")
    p.add_argument("--b", type=float, default=None, help="override the outer bound b")
    p.add_argument("--phi", type=float, default=0.0)
    p.add_argument("--points", type=int, default=10, help="control points K per channel")
    p.add_argument("--tf", type=float, default=30.0)
    p.add_argument("--dt", type=float, default=0.01)
    p.add_argument("--starts", type=int, default=16)
    p.add_argument("--iters", type=int, default=30)
    p.add_argument("--lr", type=float, default=0.3)
    p.add_argument("--temperature", type=float, default=0.05, help="soft-min temperature, m")
    p.add_argument("--grad-cost", default="3",
                   help="simulations one gradient evaluation counts as, or 'measured'")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init", default="vertices", choices=("uniform", "vertices"),
                   help="gradient starts: uniform in the box or random bang-bang vertices")
    p.add_argument("--is", dest="is_n", type=int, default=0,
                   help="also estimate P(violation) by IS and plain MC with this many samples each")
    p.add_argument("--rerun", default=None, help="a saved worst_*.npz: re-simulate it into --out")
    p.add_argument("--tune-gains", action="store_true",
                   help="tune the gains by gradient ascent of the soft margin (writes tuning.csv)")
    p.add_argument("--tune-steps", type=int, default=20)
    p.add_argument("--tune-lr", type=float, default=0.05, help="Adam step on the log-gains")
    p.add_argument("--tune-names", default="K1,K2", help="comma-separated gains to tune")
    p.add_argument("--tune-batch", type=int, default=4,
                   help="engagements in the worst-case batch (zero maneuver + random bang-bang)")
    p.add_argument("--effort-budget", type=float, default=None,
                   help="mean effort above which a penalty applies (default: none)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=run)


def _base(args):
    from jaxguide.analysis import falsify, rerun
    from jaxguide.study import studies
    amax = _vec(args.amax)
    if args.study:
        st = studies.load_study(args.study, samples=1)
        plan = studies.expand(st, warn=False)
        base = studies.row_params(plan.table.iloc[:1])
        params, config = falsify.setup(base, amax, args.points, args.tf, args.dt,
                                       plan.config.law, plan.config.integrator)
    else:
        params, config = falsify.scenario_setup(args.scenario, args.plant, amax, args.points,
                                                args.tf, args.dt, args.phi)
    import dataclasses
    if args.K2 is not None:
        params = params.replace(gains=dataclasses.replace(params.gains, K2=params.gains.K2 * 0 + args.K2))
    if args.b is not None:
        params = params.replace(bounds=dataclasses.replace(params.bounds, b=params.bounds.b * 0 + args.b))
    return params, config


def run(args) -> int:
    import numpy as np
    import pandas as pd

    from jaxguide.analysis import falsify, rerun

    from jaxguide.model import theory

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.rerun:
        m = rerun.rerun_saved(args.rerun, out)
        print(json.dumps({k: m[k] for k in ("margin_min", "violated", "t_violation", "nonfinite")}))
        return 0
    if args.points < 1 or args.starts < 1 or args.iters < 1:
        raise InputError("--points, --starts, --iters: allowed: >= 1")
    params, config = _base(args)
    if args.tune_gains:
        return _tune(args, params, config, out)
    ratio = falsify.grad_cost_ratio(params, config, args.starts, args.temperature)
    gc = ratio if args.grad_cost == "measured" else float(args.grad_cost)
    table, res = falsify.compare(params, config, args.starts, args.iters, args.lr,
                                 args.temperature, gc, args.seed, init=args.init)
    table["grad_cost_used"] = gc
    table["grad_cost_measured"] = round(ratio, 2)
    table.to_csv(out / "comparison.csv", index=False)
    setting = dict(init=args.init, scenario=args.scenario if not args.study else args.study, plant=args.plant,
                   amax=args.amax, K2=float(params.gains.K2), b=float(params.bounds.b),
                   phi=float(params.gains.phi), points=args.points, tf=args.tf, dt=args.dt,
                   k2_condition_met_printed=bool(theory.k2_condition_met(params)))
    lines = ["# Worst-case maneuver search", "",
             "Setting: " + ", ".join(f"{k}={v}" for k, v in setting.items()), "",
             f"One gradient evaluation counted as {gc:.2f} simulations "
             f"(measured wall ratio grad/forward: {ratio:.2f}).", "",
             table.to_markdown(index=False) if _has_tabulate() else table.to_string(index=False)]
    hist_rows, worst_rows = [], []
    for r in res:
        for i, h in enumerate(r.history):
            hist_rows.append(dict(method=r.method, step=i, best_margin_min=h))
        worst_rows.append(dict(method=r.method, margin_min=r.best_margin,
                               unit_profile=json.dumps(np.asarray(r.best_unit).round(4).tolist())))
        rerun.save_engagement(out / f"worst_{r.method}.npz",
                                falsify.with_profile(params, np.asarray(r.best_unit)), config,
                                dict(method=r.method, margin_min=r.best_margin, **setting))
    pd.DataFrame(hist_rows).to_csv(out / "history.csv", index=False)
    pd.DataFrame(worst_rows).to_csv(out / "worst.csv", index=False)
    best = min(res, key=lambda r: r.best_margin)
    m = rerun.rerun_saved(out / f"worst_{best.method}.npz", out / "worst")
    lines += ["", f"Overall worst: {best.method}, margin_min = {best.best_margin:.4g} m "
              f"(re-simulated: {m['margin_min']:.4g} m, violated={m['violated']}, "
              f"nonfinite={m['nonfinite']}); files in worst/."]
    if args.is_n:
        rows = [falsify.importance_sampling(params, config, best.best_unit, args.is_n, seed=args.seed),
                falsify.plain_mc_probability(params, config, args.is_n, seed=args.seed + 1)]
        pd.DataFrame(rows).to_csv(out / "rare_event.csv", index=False)
        lines += ["", "## P(margin_min <= 0)", "", pd.DataFrame(rows).to_string(index=False)]
    (out / "comparison.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def _tune(args, params, config, out) -> int:
    import numpy as np

    from jaxguide.analysis import falsify, rerun

    if args.tune_steps < 0 or args.tune_batch < 1:
        raise InputError("--tune-steps: allowed: >= 0; --tune-batch: allowed: >= 1")
    names = tuple(n.strip() for n in args.tune_names.split(",") if n.strip())
    bad = [n for n in names if n not in falsify.TUNE_NAMES]
    if bad or not names:
        raise InputError(f"--tune-names: {args.tune_names!r}; allowed: a comma-separated subset "
                         f"of {','.join(falsify.TUNE_NAMES)}")
    if args.effort_budget is not None and not args.effort_budget > 0:
        raise InputError(f"--effort-budget: {args.effort_budget:g}; allowed: > 0")
    rng = np.random.default_rng(args.seed)
    units = np.concatenate([np.zeros((1, args.points, 3)),
                            rng.choice([-1.0, 1.0], (args.tune_batch - 1, args.points, 3))])
    hist, gains = falsify.tune_gains(params, config, steps=args.tune_steps, lr=args.tune_lr,
                                     effort_budget=args.effort_budget, names=names, units=units,
                                     temperature=args.temperature)
    hist.to_csv(out / "tuning.csv", index=False)
    first, last = hist.iloc[0], hist.iloc[-1]
    print(f"tune-gains: {', '.join(f'{k} {first[k]:.4g} -> {v:.4g}' for k, v in gains.items())}; "
          f"soft margin {first['soft_margin']:.4g} -> {last['soft_margin']:.4g} m, effort "
          f"{first['effort']:.4g} -> {last['effort']:.4g}, margin_min {first['margin_min']:.4g} -> "
          f"{last['margin_min']:.4g} m; {out / 'tuning.csv'}")
    return 0


def _has_tabulate() -> bool:
    try:
        import tabulate  # noqa: F401
        return True
    except ImportError:
        return False
