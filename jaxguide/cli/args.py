"""Command-line options and checks of their values, shared by the commands.

Each check raises the library's InputError with one line naming the flag and
what is allowed; jaxguide.cli.main prints it and exits with status 2.  This
module imports only jaxguide.sim.errors and jaxguide.model.names (standard
library only, no JAX), so building the parser and refusing a bad value or name
both stay fast: every command checks its values and names here before it
imports the library.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path

from jaxguide.model import names
from jaxguide.sim import errors


def input_error(message: str) -> Exception:
    """The library's InputError with message, to raise."""
    return errors.InputError(message)


def out_of_range(flag: str, value, allowed: str) -> Exception:
    """The InputError "FLAG: VALUE is out of range; allowed: ALLOWED", to raise."""
    return input_error(f"{flag}: {value} is out of range; allowed: {allowed}")


def check_min(flag: str, value: int, minimum: int = 1) -> int:
    """An integer flag at least minimum."""
    if value < minimum:
        raise out_of_range(flag, value, f">= {minimum}")
    return int(value)


def _finite(flag: str, v: float, allowed: str) -> None:
    if not math.isfinite(v):
        raise input_error(f"{flag}: {v!r} is not a finite number; allowed: {allowed}")


def check_dt_tf(dt: float, tf: float) -> int:
    """--dt > 0 and --tf >= dt, both finite, at most MAX_STEPS steps; returns the steps."""
    _finite("--dt", dt, "dt > 0 s")
    if dt <= 0:
        raise out_of_range("--dt", f"{dt:g}", "dt > 0 s")
    _finite("--tf", tf, "tf > 0 s")
    if tf <= 0:
        raise out_of_range("--tf", f"{tf:g}", "tf > 0 s")
    return errors.n_steps(tf, dt, "--tf", "--dt")


def check_number(flag: str, value: float, lo: float, hi: float = math.inf,
                 lo_open: bool = True, unit: str = "") -> float:
    """A finite float flag in (lo, hi] (lo_open) or [lo, hi]."""
    allowed = f"{'>' if lo_open else '>='} {lo:g}" + (f" and <= {hi:g}" if hi < math.inf else "")
    allowed += f" {unit}" if unit else ""
    _finite(flag, value, allowed)
    if value < lo or (lo_open and value == lo) or value > hi:
        raise out_of_range(flag, f"{value:g}", allowed)
    return float(value)


def check_int(flag: str, value: int, lo: int = 0, hi: int | None = None) -> int:
    """An integer flag in [lo, hi] (hi None: no upper limit)."""
    if value < lo or (hi is not None and value > hi):
        raise out_of_range(flag, value, f">= {lo}" if hi is None
                           else f"{lo} <= {flag.lstrip('-')} <= {hi}")
    return int(value)


SEED_LIMIT = 2**31 - 1   # the study files' seed range, [0, 2**31)


def check_seed(flag: str, value: int) -> int:
    """A seed in [0, 2**31)."""
    return check_int(flag, value, 0, SEED_LIMIT)


def check_devices(flag: str, value: int | None) -> int | None:
    """A device count between 1 and the number of CPU cores (one host device per core)."""
    if value is None:
        return None
    return check_int(flag, value, 1, os.cpu_count() or 1)


#: files that make a directory a run directory of jaxguide (a sweep's, a map's, a sensitivity
#: run's meta.json; a certification's certify.json): no other output goes inside one
RUN_DIR_MARKERS = ("meta.json", "certify.json")
_WRITABLE = "a new or existing writable directory"


def _is_run_dir(d: Path) -> bool:
    return any((d / name).is_file() for name in RUN_DIR_MARKERS)


def _broken_link(flag: str, p: Path) -> None:
    if p.is_symlink() and not p.exists():
        raise input_error(f"{flag}: {str(p)!r} is a dangling symbolic link or a symlink loop; "
                          f"allowed: {_WRITABLE}")


def _check_not_inside_run(flag: str, p: Path, reads: Path | None) -> None:
    """Refuse ``p`` inside a run directory (below one holding :data:`RUN_DIR_MARKERS`): it would
    write into that run's files.  ``reads``: the run directory the command reads, whose direct
    new subdirectory (a report's default ``RUN_DIR/report``) is allowed."""
    real = Path(os.path.realpath(p))
    if reads is not None and real == Path(os.path.realpath(reads)):
        raise input_error(f"{flag}: {str(p)!r} is the run directory this command reads; "
                          "allowed: a directory outside it (or a new RUN_DIR/NAME)")
    for up in real.parents:
        if not _is_run_dir(up):
            continue
        own = (reads is not None and up == Path(os.path.realpath(reads)) and real.parent == up
               and real.name not in ("chunks", "batches"))
        if not own:
            raise input_error(f"{flag}: {str(p)!r} is inside the run directory {str(up)!r}; "
                              "allowed: a directory outside any run directory")
        return


def check_out(flag: str, path, renamed: bool = False, reads=None) -> Path:
    """An output directory that can be created or written, checked before any computation.

    Nothing is created here: an existing path must be a writable directory; a
    new one needs its nearest existing parent to be a writable directory.  Refused too: an
    empty name, a dangling symlink or symlink loop on the way, a path inside a run directory
    (:func:`_check_not_inside_run`).  ``renamed``: the command creates the directory under a
    temporary sibling name and renames it into place (a run directory), so unless it exists
    and is not empty its parent must be writable.
    """
    if not str(path).strip():
        raise input_error(f"{flag}: an empty name; allowed: {_WRITABLE}")
    p = Path(path)
    _broken_link(flag, p)
    if p.exists() and not p.is_dir():
        raise input_error(f"{flag}: {str(p)!r} exists and is not a directory; allowed: {_WRITABLE}")
    probe = p
    while not probe.exists():
        _broken_link(flag, probe)
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise input_error(f"{flag}: {str(probe)!r} is not a directory, so {str(p)!r} cannot be "
                          f"created; allowed: {_WRITABLE}")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise input_error(f"{flag}: {str(probe)!r} is not writable; allowed: {_WRITABLE}")
    if renamed and probe == p and not any(p.iterdir()):
        parent = Path(os.path.realpath(p)).parent
        if not os.access(parent, os.W_OK | os.X_OK):
            raise input_error(f"{flag}: {str(parent)!r} is not writable and the run directory is "
                              f"created beside {str(p)!r} under a temporary name; allowed: "
                              "a directory whose parent is writable")
    _check_not_inside_run(flag, p, reads)
    return p


def check_run_out(flag: str, path, reads=None) -> Path:
    """:func:`check_out` of a command that writes a run directory (sweep, map, certify,
    sensitivity): created under a temporary name and renamed into place."""
    return check_out(flag, path, renamed=True, reads=reads)


def check_file(flag: str, path) -> Path:
    """An existing, readable file."""
    p = Path(path)
    if not p.is_file() or not os.access(p, os.R_OK):
        raise input_error(f"{flag}: {str(p)!r} is not a readable file; allowed: an existing file")
    return p


def check_run_dir(flag: str, path) -> Path:
    """An existing directory (a run directory written by 'jaxguide sweep')."""
    p = Path(path)
    if not p.is_dir():
        raise input_error(f"{flag}: {str(p)!r} is not a directory; allowed: a directory "
                          "written by 'jaxguide sweep'")
    return p


def check_study(flag: str, path) -> Path:
    """A readable study file in valid TOML (its content is checked by the library)."""
    p = check_file(flag, path)
    errors.read_toml(p)
    return p


def check_probability(flag: str, value: float) -> float:
    """A probability or confidence level strictly between 0 and 1 (NaN refused)."""
    if not 0.0 < value < 1.0:
        raise out_of_range(flag, f"{value:g}", f"0 < {flag.lstrip('-')} < 1")
    return float(value)


def choices(allowed) -> str:
    """``{a,b,c}``: argparse's spelling of a list of names, as an option's metavar."""
    return "{" + ",".join(allowed) + "}"


def check_choice(flag: str, value: str, allowed, fold=str.lower) -> str:
    """value matched case-insensitively against allowed; returns the canonical name."""
    for name in allowed:
        if fold(value) == fold(name):
            return name
    raise input_error(f"{flag}: unknown {value!r}; allowed: {', '.join(allowed)}")


def check_phi(phi: float) -> float:
    """--phi, the boundary-layer width: finite and >= 0 (0 = exact sign)."""
    _finite("--phi", phi, ">= 0 m/s (0 = exact sign)")
    if phi < 0:
        raise out_of_range("--phi", f"{phi:g}", ">= 0 m/s (0 = exact sign)")
    return float(phi)


def check_amax(amax: float | None) -> float:
    """--amax, the lateral limit, as a float (inf = none)."""
    if amax is None:
        return math.inf
    if math.isnan(amax) or amax <= 0:
        raise out_of_range("--amax", f"{amax:g}", "> 0 m/s^2 (omit, or inf, for no limit)")
    return float(amax)


def guidance_steps(guidance_dt: float | None, dt: float) -> int:
    """--guidance-dt in steps of dt (omitted or 0: every step)."""
    try:
        return errors.guidance_period_steps(guidance_dt, dt)
    except errors.InputError as exc:
        msg = str(exc)
        msg = msg.split(": ", 1)[1] if msg.startswith("guidance_dt: ") else msg
        raise input_error(f"--guidance-dt: {msg}") from None


def check_vec3(flag: str, s: str) -> tuple[float, float, float]:
    """One or three comma-separated numbers >= 0 (one is repeated three times)."""
    try:
        parts = [float(x) for x in s.split(",")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        parts = parts * 3
    if len(parts) != 3 or not all(math.isfinite(x) and x >= 0 for x in parts):
        raise input_error(f"{flag}: {s!r}; allowed: one or three comma-separated numbers >= 0")
    return tuple(parts)


def check_names(flag: str, s: str, allowed) -> tuple[str, ...]:
    """A non-empty comma-separated subset of allowed."""
    picked = tuple(n.strip() for n in s.split(",") if n.strip())
    if not picked or any(n not in allowed for n in picked):
        raise input_error(f"{flag}: {s!r}; allowed: a comma-separated subset of {','.join(allowed)}")
    return picked


# ---------------------------------------------------------------- shared options

def check_run_values(args) -> None:
    """simulate's and reproduce's --dt, --tf, --out and --integrator, before the library (and
    JAX) is imported; --tf omitted (the paper's 100 s) is checked against --dt once the
    library is in.  --integrator becomes its canonical name."""
    check_number("--dt", args.dt, 0.0, unit="s")
    if args.tf is not None:
        check_dt_tf(args.dt, args.tf)
    check_out("--out", args.out)
    args.integrator = check_choice("--integrator", args.integrator, names.INTEGRATORS)


def add_run_options(p: argparse.ArgumentParser) -> None:
    """--dt, --tf, --integrator, --x64, --out of simulate and reproduce."""
    p.add_argument("--dt", type=float, default=0.01, help="integration step, s (default 0.01)")
    p.add_argument("--tf", type=float, default=None, help="simulated time, s (default 100)")
    p.add_argument("--integrator", default="rk4", metavar=choices(names.INTEGRATORS),
                   help="fixed-step integrator (default rk4)")
    p.add_argument("--x64", action="store_true", help="double precision (jax_enable_x64)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")


def add_chunk_options(p: argparse.ArgumentParser, chunk_default: str, scheduler: bool = True) -> None:
    """--chunk, --resume, --devices (and --scheduler) of the commands that compute chunks into a
    run directory (sweep, sensitivity, map, certify): one wording everywhere."""
    p.add_argument("--chunk", type=int, default=None,
                   help=f"engagements per compiled chunk (default: {chunk_default})")
    p.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    p.add_argument("--devices", type=int, default=None,
                   help="devices to split chunks over (default: all local devices; on a CPU "
                        "one host device per core)")
    if scheduler:
        p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="run the chunks on this Dask distributed scheduler's workers "
                            "(pip install 'jaxguide[dask]')")


# tcp://HOST:PORT (the scheme optional, as Dask allows; an IPv6 host in brackets)
_ADDRESS = re.compile(r"(?:(?:tcp|tls|ucx|ws|wss)://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+)"
                      r":(?P<port>\d{1,5})")


def check_scheduler(flag: str, address: str | None) -> str | None:
    """A Dask scheduler address ``tcp://HOST:PORT`` (port 1 ... 65535), not connected to here."""
    m = _ADDRESS.fullmatch(address.strip()) if address is not None else None
    if address is not None and (m is None or not 1 <= int(m["port"]) <= 65535):
        raise input_error(f"{flag}: {address!r} is not a scheduler address; allowed: "
                          "tcp://HOST:PORT (tls://, ucx://, ws:// also), port 1 ... 65535")
    return address


def check_chunk_options(args) -> None:
    """The values of :func:`add_chunk_options`' options."""
    if args.chunk is not None:
        check_min("--chunk", args.chunk)
    check_devices("--devices", args.devices)
    check_scheduler("--scheduler", getattr(args, "scheduler", None))


def paper_tf(tf: float | None) -> float:
    """--tf, the paper's 100 s when omitted (the parser's default is None: no JAX at --help)."""
    from jaxguide.model.scenarios import PAPER_TF  # lazy: keeps --help fast (imports JAX)

    return PAPER_TF if tf is None else tf
