"""jaxguide sensitivity: which dispersed input drives failures, margin, steady state, effort.

sensitivity STUDY.toml --out DIR [--method sobol|morris] [--samples N] [--grid-inputs]
            [--bootstrap B] [--confidence C] [--chunk N] [--resume] [--devices N]
            [--scheduler tcp://HOST:PORT]
    Turn the study into its sensitivity study (a Saltelli design of N base
    samples, N (D + 2) engagements per grid cell, or N Morris trajectories,
    N (D + 1); D = the number of dispersions, plus the grid axes as uniform
    inputs with --grid-inputs), run it through the sweep engine into DIR (a
    run directory like any other: resumable, Dask-able, rerun by id) and write
    DIR/indices.csv (output, input, S1, S1_conf, ST, ST_conf, or mu_star,
    sigma, ...) and a bar chart per output, DIR/indices_OUTPUT.png.
"""

from __future__ import annotations

import sys

from jaxguide.cli import args as checks
from jaxguide.cli.progress import SweepBar, configure_devices
from jaxguide.sim.errors import MAX_ENGAGEMENTS


def _index_text(r, key: str) -> str:
    """``r0 ST 0.93 ± 0.20``: an index with its bootstrap half-width (where computed)."""
    conf = r.get(f"{key}_conf")
    half = f" ± {conf:.2f}" if conf is not None and conf == conf else ""
    return f"{r['input']} {key} {r[key]:.3f}{half}"


def _print_top(table, confidence: float) -> None:
    """The largest index of each output (what drives it), each with its confidence half-width
    (a total index above 1 is sampling error, which the half-width shows)."""
    key = "ST" if "ST" in table else "mu_star"
    print(f"largest {key} per output (± the {confidence:g} bootstrap half-width):")
    for out, sub in table.groupby("output", sort=False):
        sub = sub.dropna(subset=[key])
        if not len(sub):
            print(f"{out:12s} undefined: {table.loc[table['output'] == out, 'note'].iloc[0]}")
            continue
        top = sub.sort_values(key, ascending=False).head(3)
        print(f"{out:12s} " + ", ".join(_index_text(r, key) for _, r in top.iterrows()))


def cmd_sensitivity(args) -> int:
    if args.samples is not None:
        checks.check_min("--samples", args.samples, 2)
    checks.check_int("--bootstrap", args.bootstrap, 0, MAX_ENGAGEMENTS)
    checks.check_probability("--confidence", args.confidence)
    checks.check_chunk_options(args)
    checks.check_study("STUDY", args.study)
    checks.check_run_out("--out", args.out)
    configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.analysis import sensitivity  # lazy: keeps --help fast (imports JAX)

    table = sensitivity.run_sensitivity(
        args.study, args.out, method=args.method, samples=args.samples,
        grid_inputs=args.grid_inputs, n_boot=args.bootstrap, confidence=args.confidence,
        chunk=args.chunk, resume=args.resume, progress=SweepBar(), devices=args.devices,
        scheduler=args.scheduler)
    print(f"sensitivity: {args.method}, {table['input'].nunique()} inputs", file=sys.stderr)
    from jaxguide.study.runner import format_summary  # the sweep's closing lines

    print(format_summary(table.attrs["summary"]))
    _print_top(table, args.confidence)
    print(f"indices:            {args.out}/{sensitivity.INDICES_FILE}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("sensitivity", help="Sobol / Morris sensitivity of a study's outputs",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("study", help="study TOML file (see studies/)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--method", choices=("sobol", "morris"), default="sobol",
                   help="sobol: S1/ST by Saltelli sampling (default); morris: mu*, sigma screening")
    p.add_argument("--samples", type=int, default=None,
                   help="base samples N (sobol) or trajectories (morris); default: the study's")
    p.add_argument("--grid-inputs", action="store_true",
                   help="treat the grid axes as inputs (uniform over each axis's range)")
    p.add_argument("--bootstrap", type=int, default=500,
                   help="bootstrap replicates of the confidence half-widths (default 500)")
    p.add_argument("--confidence", type=float, default=0.95,
                   help="level of the bootstrap half-widths (default 0.95)")
    checks.add_chunk_options(p, "the study's chunk, else 256")
    p.set_defaults(func=cmd_sensitivity)
