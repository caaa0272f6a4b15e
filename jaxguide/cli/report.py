"""jaxguide report RUN_DIR: statistical safety report of a sweep run
(:func:`jaxguide.analysis.report.build_report`)."""

from __future__ import annotations

import json

from jaxguide.analysis import sizes
from jaxguide.cli import args as checks
from jaxguide.model import names
from jaxguide.sim.errors import check_engagements


def _run_cells(run_dir) -> int:
    """The run's grid cells (meta.json, read without JAX; 1 if it cannot be read: the report's
    own reader then names the damaged file)."""
    try:
        return max(1, int(json.loads((run_dir / "meta.json").read_text())["n_cells"]))
    except (OSError, ValueError, KeyError, TypeError):
        return 1


def cmd_report(args) -> int:
    run_dir = checks.check_run_dir("RUN_DIR", args.run_dir)
    for flag, value, lowest in (("--worst", args.worst, 0), ("--holdout", args.holdout, 0),
                                ("--conv-samples", args.conv_samples, 0),
                                ("--holdout-cells", args.holdout_cells, 1)):
        if value is not None:
            checks.check_int(flag, value, lowest)
    checks.check_probability("--confidence", args.confidence)
    sizes.check_target_p("--target-p", args.target_p)
    cells = args.holdout_cells if args.holdout_cells is not None else _run_cells(run_dir)
    check_engagements("--holdout", args.holdout * cells,
                      f"{args.holdout} samples x {cells} cells" + (
                          " (--holdout-cells)" if args.holdout_cells is not None else
                          " (at most every cell is recommended; --holdout-cells limits it)"))
    for flag, value in (("--worst", args.worst), ("--conv-samples", args.conv_samples)):
        check_engagements(flag, value, "re-simulated engagements")
    if args.conv_tol is not None:
        checks.check_number("--conv-tol", args.conv_tol, 0)
    if args.holdout_seed is not None:
        checks.check_seed("--holdout-seed", args.holdout_seed)
    checks.check_out("--out", args.out if args.out is not None else run_dir / "report",
                     reads=run_dir)
    from jaxguide.analysis import report, report_plots  # lazy: keeps --help and argument errors fast

    summary = report.build_report(
        run_dir, args.out, worst=args.worst, holdout=args.holdout, confidence=args.confidence,
        target_p=args.target_p, conv_samples=args.conv_samples, holdout_cells=args.holdout_cells,
        holdout_seed=args.holdout_seed, rerun=not args.no_rerun,
        sensitivities=not args.no_sensitivities, fig_format=args.format, figure_helpers=None,
        progress=None if args.quiet else report.PhaseBars(),
        **({} if args.conv_tol is None else {"conv_tol": args.conv_tol}))
    print(closing_lines(summary, report_plots.fmt_level(args.confidence)))
    return 0


def closing_lines(summary: dict, level: str) -> str:
    """The report's last lines: the failure count and interval, the recommended gains (not cell
    numbers), the next command when the bound misses the target, and last the path of
    ``report.html`` alone."""
    o, rec = summary["overall"], summary["recommendation"]
    gains = "; ".join(", ".join(f"{k} = {v:g}" for k, v in g.items() if k != "cell")
                      + f" (cell {g['cell']})" for g in rec["recommended_gains"])
    lines = [f"report: {summary['study']}: {o['k']}/{o['n']} failures, rate {o['p_hat']:.4g}, "
             f"{level} CI [{o['ci_lo']:.3g}, {o['ci_hi']:.3g}], one-sided upper {o['upper']:.3g}",
             f"recommended gains: {gains or 'none (' + rec['rule'] + ')'}"]
    if rec.get("next_command"):
        lines.append(f"next: {rec['next_command']}")
    lines.append(summary["files"]["html"])      # the last line: the page's path (README)
    return "\n".join(lines)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report", help="statistical safety report (HTML, Markdown, JSON) of a sweep run",
        description="Read RUN_DIR (study.toml, meta.json, results.parquet written by "
                    "'jaxguide sweep') and write report.html (self-contained), report.md with "
                    "figures/ and summary.json.")
    p.add_argument("run_dir", metavar="RUN_DIR", help="directory written by 'jaxguide sweep'")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default RUN_DIR/report)")
    p.add_argument("--worst", type=int, default=5, metavar="N",
                   help="tabulate and re-simulate the N engagements with the smallest margin")
    p.add_argument("--holdout", type=int, default=0, metavar="N",
                   help="run N fresh samples (new seed) for the recommended cells and report "
                        "their intervals separately (default 0: none)")
    p.add_argument("--holdout-cells", type=int, default=None, metavar="M",
                   help="how many of the ranked recommended cells the hold-out re-runs "
                        "(default: every recommended cell)")
    p.add_argument("--holdout-seed", type=int, default=None, metavar="S",
                   help="seed of the hold-out samples (default: a hash of the run's seed, "
                        "never a seed a sweep would use)")
    p.add_argument("--confidence", type=float, default=0.95, metavar="C",
                   help="confidence level of all intervals")
    p.add_argument("--target-p", type=float, default=1e-3, metavar="P",
                   help="violation probability to certify with zero failures")
    p.add_argument("--conv-samples", type=int, default=8, metavar="M",
                   help="engagements per cell re-simulated for the convergence time when "
                        "--conv-tol is given and is not t_settle's band (else every "
                        "engagement's t_settle is used); 0 = leave it out")
    p.add_argument("--conv-tol", type=float, default=None, metavar="F",
                   help="settling band of the convergence time, fraction of min(a, b) "
                        "(default: the band of the streamed metric t_settle, 0.1)")
    p.add_argument("--no-rerun", action="store_true",
                   help="no re-simulation (no trajectories, no convergence time)")
    p.add_argument("--no-sensitivities", action="store_true",
                   help="leave out the gain sensitivities (forward-mode derivatives of "
                        "margin_min and eps_ss of one engagement of the recommended cell)")
    p.add_argument("--format", choices=names.FIGURE_FORMATS, default="png",
                   help="format of the figures in figures/ (png at 150 dpi, svg or pdf; "
                        "report.html embeds png or svg)")
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    p.set_defaults(func=cmd_report)
