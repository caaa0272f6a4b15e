"""The ``jaxguide`` command: a thin dispatcher over the library.

Each sub-command lives in its own module exposing register(subparsers), which
adds a parser whose func(args) -> int checks the arguments (jaxguide.cli.args),
calls the library and prints.  The command modules import the library only
inside those functions, so building the parser (jaxguide --help, argparse
errors) does not import JAX; each command checks its values (jaxguide.cli.args)
before it imports the library, so a bad value does not import JAX either.
Invalid input (InputError, JAX-free in jaxguide.sim.errors, or an argparse
error: Parser) prints one line and exits with 2; a full disk (DiskFullError) one
line naming the file being written, exit status 1.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import warnings

from jaxguide import __version__
from jaxguide.sim.errors import DiskFullError, GuaranteeWarning, InputError, is_disk_full

COMMAND_MODULES = ("jaxguide.cli.simulate", "jaxguide.cli.reproduce", "jaxguide.cli.sweep",
                   "jaxguide.cli.rerun", "jaxguide.cli.report", "jaxguide.cli.bench",
                   "jaxguide.cli.falsify", "jaxguide.cli.sensitivity", "jaxguide.cli.certify",
                   "jaxguide.cli.map")


#: Environment variables this process's commands set (name -> value), so a later command in
#: the same process does not take them for the user's own.
_SET_HERE: dict[str, str] = {}


def _jax_option(name: str, value) -> None:
    """Set a JAX option for this command without importing JAX: if JAX is not imported yet
    (the command checks its arguments first, so a bad value never imports it), as the
    environment variable JAX reads when it is imported; else through jax.config."""
    if "jax" not in sys.modules:
        _SET_HERE[name.upper()] = os.environ[name.upper()] = "1" if value is True else str(value)
        return
    import jax  # lazy: already imported (an in-process second command), costs nothing

    jax.config.update(name, value)


def _enable_x64_early(argv) -> None:
    # jax_enable_x64 must be set before any array is created.
    if "--x64" in argv:
        _jax_option("jax_enable_x64", True)


#: JAX programs compiling faster than this are not worth a cache file (s).
CACHE_MIN_COMPILE_S = 0.2


def compile_cache_dir() -> str | None:
    """The directory of JAX's persistent compilation cache for this command (None: off).

    ``JAXGUIDE_COMPILE_CACHE``: unset = ``$XDG_CACHE_HOME/jaxguide/jax`` (default
    ``~/.cache/jaxguide/jax``); ``0``/``off`` = no cache; anything else = that directory.
    A ``JAX_COMPILATION_CACHE_DIR`` of the user's own wins (JAX reads it itself).
    """
    v = os.environ.get("JAXGUIDE_COMPILE_CACHE", "").strip()
    users = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if v.lower() in ("0", "off", "no", "false") or (
            users and users != _SET_HERE.get("JAX_COMPILATION_CACHE_DIR")):
        return None
    if v:
        return v
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "jaxguide", "jax")


def _enable_compile_cache() -> None:
    # Set by the command, never at library import (a library must not change global
    # config): a second sweep / resume / rerun / report of the same shape loads its
    # compiled programs from disk instead of compiling them again (README, "Throughput").
    path = compile_cache_dir()
    if path is None:
        return
    _jax_option("jax_compilation_cache_dir", path)
    _jax_option("jax_persistent_cache_min_compile_time_secs", CACHE_MIN_COMPILE_S)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions as written (plain text: reST ``literals`` lose their backticks) and
    every option's default appended to its help unless the help already states it."""

    def _format_text(self, text):
        return super()._format_text(text.replace("``", ""))

    def _get_help_string(self, action):
        text = (action.help or "").replace("``", "")
        if "default" in text.lower() or action.default is argparse.SUPPRESS:
            return text
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
            return f"{text} (default: {'on' if action.default else 'off'})"
        if action.option_strings and action.default is None and not action.required:
            return f"{text} (default: none)"
        if action.option_strings and not action.required:
            return f"{text} (default: %(default)s)"
        return text


# argparse's messages: "argument FLAG: invalid choice: VALUE (choose from 'a', 'b')" and
# "argument FLAG: WHAT".
_INVALID_CHOICE = re.compile(r"argument (?P<flag>[^:]+): invalid choice: (?P<value>.*) "
                             r"\(choose from (?P<allowed>.*)\)")
_ARGUMENT = re.compile(r"\bargument (?P<flag>[^:]+): ")


class Parser(argparse.ArgumentParser):
    """argparse's own errors (an unknown choice, a missing or ill-typed option) in the
    library's form: one line, "jaxguide: error: FLAG: ...; allowed: ...", exit status 2."""

    def error(self, message):
        m = _INVALID_CHOICE.fullmatch(message)
        if m:
            allowed = m["allowed"].replace("'", "")
            message = f"{m['flag']}: unknown {m['value']}; allowed: {allowed}"
        else:
            message = _ARGUMENT.sub(r"\g<flag>: ", message) + f" (see '{self.prog} --help')"
        self.exit(2, f"jaxguide: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="jaxguide", formatter_class=HelpFormatter,
        description="Monte Carlo robustness analysis of the 3D flexible target-enclosing\n"
                    "guidance law (barrier-Lyapunov safety): simulate, sweep, report.",
        epilog="Run 'jaxguide COMMAND --help' for a command's options.  Invalid input: one\n"
               "line on stderr naming the field and its allowed range, exit status 2.")
    parser.add_argument("--version", action="version", version=f"jaxguide {__version__}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    for p in sub.choices.values():
        p.formatter_class = HelpFormatter
    return parser


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)     # --help and argument errors exit here, before JAX
    _enable_x64_early(argv)
    _enable_compile_cache()
    warnings.simplefilter("always", GuaranteeWarning)
    warnings.formatwarning = lambda msg, cat, *a, **k: f"jaxguide: warning: {msg}\n"
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        msg = " ".join(str(exc).splitlines())   # one line, whatever a library message held
        print(f"jaxguide: error: {msg}", file=sys.stderr)
        return 2
    except DiskFullError as exc:       # raised by the run directory's writers, naming the file
        print(f"jaxguide: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:              # any other writer's full disk: its file if it says
        if not is_disk_full(exc):
            raise
        print(f"jaxguide: error: {DiskFullError(exc.filename or 'the output')}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
