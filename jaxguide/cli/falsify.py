"""``jaxguide falsify``: worst-case target maneuver search (jaxguide.analysis.worst_case).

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
(jaxguide.analysis.tuning.tune_gains): Adam ascent of the batch soft-min of the
soft margin over log-gains (``--tune-names``, default K1,K2), minus a penalty on
mean effort above ``--effort-budget``; the batch is the zero maneuver plus
``--tune-batch`` − 1 random bang-bang target profiles.  Writes ``tuning.csv``
(one row per step: gains, soft margin, effort, objective, exact margin_min).
"""

from __future__ import annotations

import argparse
import json

from jaxguide.cli import args as checks
from jaxguide.model import names


def register(sub) -> None:
    p = sub.add_parser("falsify", help="worst-case target maneuver search (gradient vs gradient-free)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("study", nargs="?", help="study TOML (its base engagement); else --scenario")
    p.add_argument("--scenario", default="MT", metavar=checks.choices(names.SCENARIOS),
                   help="paper scenario of the base engagement (without STUDY)")
    p.add_argument("--plant", default="kinematic", metavar=checks.choices(names.PLANT_CHOICES),
                   help="plant of the base engagement (without STUDY)")
    p.add_argument("--amax", default="1,3,3", help="target body-frame acceleration bounds r,gamma,chi, m/s^2")
    p.add_argument("--K2", type=float, default=None, help="override the sliding gain K2, m/s^2 (default: the scenario's)")
    p.add_argument("--b", type=float, default=None, help="override the outer bound b, m (default: the scenario's)")
    p.add_argument("--phi", type=float, default=0.0,
                   help="boundary-layer width of sat(z/phi), m/s; 0 = exact sign")
    p.add_argument("--points", type=int, default=10, help="control points K per channel of the maneuver profile")
    p.add_argument("--tf", type=float, default=30.0, help="simulated time, s")
    p.add_argument("--dt", type=float, default=0.01, help="integration step, s")
    p.add_argument("--starts", type=int, default=16,
                   help="parallel starts of the gradient search")
    p.add_argument("--iters", type=int, default=30,
                   help="optimizer iterations per start")
    p.add_argument("--lr", type=float, default=0.3,
                   help="Adam step of the search (on the unit profile)")
    p.add_argument("--temperature", type=float, default=0.05, help="soft-min temperature, m")
    p.add_argument("--grad-cost", default="3",
                   help="simulations one gradient evaluation counts as, or 'measured'")
    p.add_argument("--seed", type=int, default=0, help="seed of the starts and the samples")
    p.add_argument("--init", default="vertices", choices=("uniform", "vertices"),
                   help="gradient starts: uniform in the box or random bang-bang vertices")
    p.add_argument("--is", dest="is_n", type=int, default=0,
                   help="also estimate P(violation) by IS and plain MC with this many samples each "
                        "(0 = no)")
    p.add_argument("--rerun", default=None, help="a saved worst_*.npz: re-simulate it into --out")
    p.add_argument("--tune-gains", action="store_true",
                   help="tune the gains by gradient ascent of the soft margin (writes tuning.csv)")
    p.add_argument("--tune-steps", type=int, default=20, help="Adam steps of the gain tuning")
    p.add_argument("--tune-lr", type=float, default=0.05, help="Adam step on the log-gains")
    p.add_argument("--tune-names", default="K1,K2",
                   help=f"comma-separated gains to tune, a subset of {','.join(names.TUNE_NAMES)}")
    p.add_argument("--tune-batch", type=int, default=4,
                   help="engagements in the worst-case batch (zero maneuver + random bang-bang)")
    p.add_argument("--effort-budget", type=float, default=None,
                   help="mean effort above which a penalty applies (default: none)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    p.set_defaults(func=run)


def _check_values(args) -> tuple:
    """The numeric flags and files, each refused with its allowed range before the library
    (and JAX) is imported; returns the --amax bounds."""
    checks.check_out("--out", args.out)
    if args.rerun:
        checks.check_file("--rerun", args.rerun)
    if args.study:
        checks.check_study("STUDY", args.study)
    for flag in ("points", "starts", "iters"):
        checks.check_int(f"--{flag}", getattr(args, flag), 1)
    checks.check_int("--is", args.is_n, 0)
    checks.check_seed("--seed", args.seed)
    checks.check_dt_tf(args.dt, args.tf)
    checks.check_phi(args.phi)
    for flag, value in (("--K2", args.K2), ("--b", args.b)):
        if value is not None:
            checks.check_number(flag, value, 0.0)
    checks.check_number("--lr", args.lr, 0.0)
    checks.check_number("--temperature", args.temperature, 0.0, unit="m")
    if args.grad_cost != "measured":
        try:
            cost = float(args.grad_cost)
        except ValueError:
            raise checks.input_error(f"--grad-cost: {args.grad_cost!r}; allowed: a number > 0 "
                                     "or 'measured'") from None
        checks.check_number("--grad-cost", cost, 0.0)
    checks.check_int("--tune-steps", args.tune_steps, 0)
    checks.check_int("--tune-batch", args.tune_batch, 1)
    checks.check_number("--tune-lr", args.tune_lr, 0.0)
    if args.effort_budget is not None:
        checks.check_number("--effort-budget", args.effort_budget, 0.0)
    return checks.check_vec3("--amax", args.amax)


def _check_names(args) -> tuple:
    """The name flags, checked against the library's lists of names (JAX-free) before the
    library is imported; returns the gains to tune."""
    if not args.study:
        args.scenario = checks.check_choice("--scenario", args.scenario, names.SCENARIOS)
        args.plant = checks.check_choice("--plant", args.plant, names.PLANT_CHOICES)
    if not args.tune_gains:
        return ()
    return checks.check_names("--tune-names", args.tune_names, names.TUNE_NAMES)


def run(args) -> int:
    amax = _check_values(args)
    tune = () if args.rerun else _check_names(args)   # --rerun: the saved engagement decides
    from jaxguide.analysis import falsify_run, rerun  # lazy: keeps --help fast (imports JAX)
    from jaxguide.sim import validation  # lazy: keeps --help fast

    if args.rerun:
        params, config, _ = rerun.load_engagement(args.rerun)
        validation.validate(params, config, warn=False)
        m = rerun.rerun_saved(args.rerun, args.out)
        print(json.dumps({k: m[k] for k in ("margin_min", "violated", "t_violation", "nonfinite")}))
        return 0
    params, config = falsify_run.base_engagement(args.study, args.scenario, args.plant, amax,
                                                 args.points, args.tf, args.dt, args.phi,
                                                 args.K2, args.b)
    validation.validate(params, config, warn=False)   # the engagement as a whole, before compute
    if args.tune_gains:
        hist, gains, path = falsify_run.run_tuning(
            params, config, args.out, steps=args.tune_steps, lr=args.tune_lr, names=tune,
            batch=args.tune_batch, effort_budget=args.effort_budget,
            temperature=args.temperature, seed=args.seed)
        first, last = hist.iloc[0], hist.iloc[-1]
        print(f"tune-gains: {', '.join(f'{k} {first[k]:.4g} -> {v:.4g}' for k, v in gains.items())}; "
              f"soft margin {first['soft_margin']:.4g} -> {last['soft_margin']:.4g} m, effort "
              f"{first['effort']:.4g} -> {last['effort']:.4g}, margin_min {first['margin_min']:.4g} -> "
              f"{last['margin_min']:.4g} m; {path}")
        return 0
    label = dict(init=args.init, scenario=args.study or args.scenario, plant=args.plant,
                 amax=args.amax, points=args.points, tf=args.tf, dt=args.dt)
    lines = falsify_run.run_search(params, config, args.out, label, args.starts, args.iters,
                                   args.lr, args.temperature, args.grad_cost, args.seed,
                                   init=args.init, is_n=args.is_n)
    print("\n".join(lines))
    return 0
