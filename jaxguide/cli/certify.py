"""jaxguide certify: sign a gain set off, drawing engagements until the evidence decides.

certify STUDY.toml (--cell N | --set K1=V,K2=V) --target-p P --confidence C --out DIR
        [--max-samples M] [--batch B] [--seed S] [--resume] [--chunk N] [--devices N]
    Draw i.i.d. engagements of one gain set (a grid cell of the study, or the
    values given) in batches of B through the sweep engine and stop as soon as
    an anytime-valid confidence sequence for the failure probability p lies
    below P (certified) or above it (refuted); inconclusive after M.  Writes
    DIR/certificate.json (verdict, n, k, p_hat, lower, upper, method,
    target_p, confidence, study fingerprint, code revision) and
    DIR/certificate.html; each batch is a run directory DIR/batches/batch_NNNN
    and --resume continues an interrupted certification.
"""

from __future__ import annotations

import math
import sys

from jaxguide.analysis import sizes
from jaxguide.cli import args as checks
from jaxguide.cli.progress import configure_devices
from jaxguide.sim.errors import check_engagements


def parse_set(text: str) -> dict[str, float]:
    """``K1=0.002,K2=40`` -> ``{"K1": 0.002, "K2": 40.0}``."""
    out = {}
    for item in text.split(","):
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            number = float(value)
            if not math.isfinite(number):
                raise ValueError
        except ValueError:
            raise checks.input_error(f"--set: {item!r} is not NAME=NUMBER; allowed: a "
                                     "comma-separated list of finite numbers like "
                                     "K1=0.002,K2=40") from None
        if name.strip() in out:
            raise checks.input_error(f"--set: {name.strip()} is given twice; allowed: each name "
                                     "once")
        out[name.strip()] = number
    return out


def _progress(state, b) -> None:
    print(f"certify: batch {b}: {state['k']} failures in {state['n']} engagements "
          f"({state['verdict']})", file=sys.stderr)


def cmd_certify(args) -> int:
    if (args.cell is None) == (args.set is None):
        raise checks.input_error("--cell / --set: give exactly one of them")
    values = parse_set(args.set) if args.set is not None else None
    if args.cell is not None:
        checks.check_int("--cell", args.cell, 0)
    sizes.check_target_p("--target-p", args.target_p)
    checks.check_probability("--confidence", args.confidence)
    checks.check_min("--max-samples", args.max_samples)
    check_engagements("--max-samples", args.max_samples, "the budget")
    checks.check_min("--batch", args.batch)
    check_engagements("--batch", args.batch, "a batch")
    if args.seed is not None:
        checks.check_seed("--seed", args.seed)
    checks.check_chunk_options(args)
    checks.check_study("STUDY", args.study)
    checks.check_run_out("--out", args.out)
    configure_devices(args.devices)   # before the library starts JAX's backend
    from jaxguide.analysis import certify  # lazy: keeps --help fast (imports JAX)

    cert = certify.run_certification(
        args.study, args.out, args.target_p, args.confidence, args.max_samples, cell=args.cell,
        values=values, batch=args.batch, seed=args.seed, resume=args.resume, progress=_progress,
        chunk=args.chunk, devices=args.devices, requirement=args.requirement)
    print(f"verdict:            {cert['verdict']} (target p < {cert['target_p']:g} at "
          f"{cert['confidence']:g}; requirement {cert['requirement']})")
    print(f"evidence:           {cert['k']} failures in {cert['n']} engagements, "
          f"{100 * cert['confidence']:g} % confidence sequence [{cert['lower']:.3g}, {cert['upper']:.3g}]")
    print(f"fixed-size rule:    {cert['fixed_rule_n']} engagements with no failure")
    print(f"certificate:        {args.out}/{certify.CERTIFICATE_FILE}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("certify", help="sequential certification of one gain set",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("study", help="study TOML file (see studies/)")
    p.add_argument("--cell", type=int, default=None, help="the study's grid cell to certify")
    p.add_argument("--set", default=None, metavar="K1=V,K2=V",
                   help="the gain set to certify (every grid axis, and any fixed parameter)")
    p.add_argument("--requirement", default=None, metavar="NAME",
                   help="the study's [[requirement]] whose failures are counted "
                        "(default: barrier, the failure verdict)")
    p.add_argument("--target-p", type=float, required=True, help="failure probability to certify below")
    p.add_argument("--confidence", type=float, default=0.95, help="confidence level (default 0.95)")
    p.add_argument("--max-samples", type=int, default=20000,
                   help="budget of engagements (default 20000)")
    p.add_argument("--batch", type=int, default=500, help="engagements per batch (default 500)")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the batches (default: the study's; batches are always fresh draws)")
    p.add_argument("--out", required=True, help="certification directory")
    checks.add_chunk_options(p, "the study's chunk, else 256", scheduler=False)
    p.set_defaults(func=cmd_certify)
