"""jaxguide map: an adaptive safe-region map of two gain axes.

map STUDY.toml --axes K1,K2 --target-p P --out DIR [--budget N] [--confidence C]
    [--coarse N] [--depth N] [--per-look N] [--looks N] [--chunk N] [--resume] [--dense]
    [--compare DENSE_DIR] [--family-wise] [--devices N] [--scheduler tcp://HOST:PORT]
    Starting from a coarse grid over the two axes (log or linear as the study's axes),
    give every cell i.i.d. engagements in looks and a verdict against P (safe: p < P,
    unsafe: p >= P, undecided; Clopper-Pearson, Bonferroni over a cell's looks, so each
    cell's verdict is wrong with probability at most 1 - C); split undecided cells and
    cells whose neighbours disagree, until the final depth or the budget.  Writes a normal
    run directory (results.parquet etc., resumable) with cells.parquet, map.json and
    map.png.  --dense runs the baseline: every cell of the final resolution with looks x
    per-look engagements; --compare DENSE_DIR prints how many cells' verdicts differ.
    --scheduler computes each round's chunks on a Dask distributed cluster (the same
    files as a local map).
"""

from __future__ import annotations

import sys

from jaxguide.analysis import sizes
from jaxguide.cli import args as checks
from jaxguide.cli.progress import configure_devices


def _check(args) -> tuple[str, str]:
    if not 0.5 < args.confidence < 1.0:
        raise checks.out_of_range("--confidence", f"{args.confidence:g}", "0.5 < C < 1")
    sizes.check_target_p("--target-p", args.target_p)
    for flag in ("coarse", "per_look", "looks"):
        checks.check_min(f"--{flag.replace('_', '-')}", getattr(args, flag))
    checks.check_int("--depth", args.depth, 0, 8)
    if args.budget is not None:
        checks.check_min("--budget", args.budget)
    checks.check_chunk_options(args)
    sizes.check_map_sizes(args.coarse, args.depth, args.per_look, args.looks, args.dense,
                          args.confidence, args.budget, args.chunk)
    names = tuple(s.strip() for s in args.axes.split(","))
    if len(names) != 2 or not all(names):
        raise checks.input_error(f"--axes: expected two grid axes like K1,K2, got {args.axes!r}")
    if args.compare is not None:
        checks.check_run_dir("--compare", args.compare)
    checks.check_study("STUDY", args.study)
    checks.check_run_out("--out", args.out)
    return names


def cmd_map(args) -> int:
    names = _check(args)
    configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.analysis import safemap_run  # lazy: keeps --help fast (imports JAX)
    from jaxguide.study.parse import load_study  # lazy: keeps --help fast

    study = load_study(args.study)
    spec = safemap_run.map_spec(study, names, args.target_p, confidence=args.confidence,
                                coarse=args.coarse, depth=args.depth, per_look=args.per_look,
                                looks=args.looks, budget=args.budget, dense=args.dense,
                                requirement=args.requirement)
    if args.compare:
        safemap_run.dense_baseline(spec, args.compare)   # before the map runs, not after
    say = lambda r, n: print(f"map: round {r}, {n} engagements", file=sys.stderr)  # noqa: E731
    info = safemap_run.run_map(study, spec, args.out, chunk=args.chunk, resume=args.resume,
                               devices=args.devices, progress=say, scheduler=args.scheduler)
    v = info["verdicts"]
    print(f"map: {info['cells']} cells (safe {v['safe']}, unsafe {v['unsafe']}, undecided "
          f"{v['undecided']}), {info['engagements']} engagements in {info['rounds']} rounds, "
          f"stopped at the {info['stop']}, {info['compiles']} compile(s)")
    e = info["map_error"]
    print(f"map error:          each cell's verdict wrong with probability <= {e['alpha']:g}; "
          f"expected wrongly decided cells <= {e['expected_wrong_max']:.3g} of {e['decided']} "
          "decided (per cell, not a region claim)")
    if args.family_wise:
        print(f"safe region:        {e['holm_safe']} cell(s) safe family-wise (Holm over the "
              f"{e['holm_hypotheses']} possible cells: P(any of them has p >= "
              f"{spec.target_p:g}) <= {e['alpha']:g}); column safe_family_wise")
    if args.compare:
        c = safemap_run.compare_dirs(args.out, args.compare)
        print(f"compare: {c['differ']} of {c['cells']} final cells differ from the dense grid "
              f"({c['contradictions']} safe vs unsafe); engagements {c['map_engagements']} vs "
              f"{c['dense_engagements']} ({100 * c['engagements_fraction']:.1f} %)")
    print(f"cells:              {args.out}/cells.parquet")
    print(f"figure:             {args.out}/map.png")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("map", help="adaptive safe-region map of two gain axes",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("study", help="study TOML file whose [grid] holds the two axes")
    p.add_argument("--axes", required=True, help="the two grid axes, e.g. K1,K2")
    p.add_argument("--target-p", type=float, required=True,
                   help="failure probability a safe cell must stay below (0 < P < 1)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--budget", type=int, default=None,
                   help="most engagements in all (default: none, stop at the final depth)")
    p.add_argument("--requirement", default=None, metavar="NAME",
                   help="map the failures of the study's [[requirement]] NAME "
                        "(default: barrier, the failure verdict)")
    p.add_argument("--confidence", type=float, default=0.95,
                   help="each cell's verdict is right with at least this probability "
                        "(default 0.95)")
    p.add_argument("--coarse", type=int, default=4, help="coarse cells per axis (default 4)")
    p.add_argument("--depth", type=int, default=2,
                   help="refinement levels: final resolution coarse x 2^depth (default 2)")
    p.add_argument("--per-look", type=int, default=100,
                   help="engagements a cell gets per look (default 100: enough for a cell "
                        "without failure to be safe at P = 0.05 after one look)")
    p.add_argument("--looks", type=int, default=4, help="most looks per cell (default 4)")
    p.add_argument("--family-wise", action="store_true",
                   help="also state the safe region family-wise: the cells safe by Holm's "
                        "step-down over every possible cell (a claim about the whole region)")
    p.add_argument("--dense", action="store_true",
                   help="the dense baseline: every final cell with looks x per-look engagements")
    p.add_argument("--compare", default=None, metavar="DENSE_DIR",
                   help="after the map, compare its verdicts with a --dense run's")
    checks.add_chunk_options(p, "4 x per-look")
    p.set_defaults(func=cmd_map)
