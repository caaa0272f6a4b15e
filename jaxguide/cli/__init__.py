"""The ``jaxguide`` command: a thin dispatcher over the library.

Each sub-command lives in its own module exposing register(subparsers), which
adds a parser whose func(args) -> int checks the arguments (jaxguide.cli.args),
calls the library and prints.  The command modules import the library only
inside those functions, so building the parser (jaxguide --help, argparse
errors) does not import JAX.  Invalid input (jaxguide.sim.validation.InputError)
prints one line and exits with 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

COMMAND_MODULES = ("jaxguide.cli.simulate", "jaxguide.cli.reproduce", "jaxguide.cli.sweep",
                   "jaxguide.cli.rerun", "jaxguide.cli.report", "jaxguide.cli.bench",
                   "jaxguide.cli.falsify")


def _enable_x64_early(argv) -> None:
    # jax_enable_x64 must be set before any array is created.
    if "--x64" in argv:
        import jax  # lazy: only for --x64, so --help does not import JAX

        jax.config.update("jax_enable_x64", True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxguide", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _enable_x64_early(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    from jaxguide.sim.validation import GuaranteeWarning, InputError  # lazy: keeps --help fast

    warnings.simplefilter("always", GuaranteeWarning)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"jaxguide: warning: {msg}\n"
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"jaxguide: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
