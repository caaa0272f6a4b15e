"""Command-line options and checks of their values, shared by the commands.

Each check raises the library's InputError with one line naming the flag and
what is allowed; jaxguide.cli.main prints it and exits with status 2.  This
module imports nothing of the library at import time (the error class is
imported when an error is raised), so building the parser stays fast.
"""

from __future__ import annotations

import argparse
import math


def input_error(message: str) -> Exception:
    """The library's InputError with message, to raise."""
    from jaxguide.sim.validation import InputError  # lazy: keeps --help fast (imports JAX)

    return InputError(message)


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


def check_dt_tf(dt: float, tf: float) -> None:
    """--dt > 0 and --tf >= dt, both finite."""
    _finite("--dt", dt, "dt > 0 s")
    if dt <= 0:
        raise out_of_range("--dt", f"{dt:g}", "dt > 0 s")
    _finite("--tf", tf, "tf > 0 s")
    if tf <= 0:
        raise out_of_range("--tf", f"{tf:g}", "tf > 0 s")
    if round(tf / dt) < 1:
        raise input_error(f"--tf: {tf:g} s is shorter than one step of dt = {dt:g} s; "
                          "allowed: tf >= dt")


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
    from jaxguide.sim import validation  # lazy: keeps --help fast (imports JAX)

    try:
        return validation.guidance_period_steps(guidance_dt, dt)
    except validation.InputError as exc:
        msg = str(exc)
        msg = msg.split(": ", 1)[1] if msg.startswith("guidance_dt: ") else msg
        raise input_error(f"--guidance-dt: {msg}") from None


def check_vec3(flag: str, s: str) -> tuple[float, float, float]:
    """One or three comma-separated numbers >= 0 (one is repeated three times)."""
    parts = [float(x) for x in s.split(",")]
    if len(parts) == 1:
        parts = parts * 3
    if len(parts) != 3 or not all(math.isfinite(x) and x >= 0 for x in parts):
        raise input_error(f"{flag}: {s!r}; allowed: one or three comma-separated numbers >= 0")
    return tuple(parts)


def check_names(flag: str, s: str, allowed) -> tuple[str, ...]:
    """A non-empty comma-separated subset of allowed."""
    names = tuple(n.strip() for n in s.split(",") if n.strip())
    if not names or any(n not in allowed for n in names):
        raise input_error(f"{flag}: {s!r}; allowed: a comma-separated subset of {','.join(allowed)}")
    return names


# ---------------------------------------------------------------- shared options

def add_run_options(p: argparse.ArgumentParser) -> None:
    """--dt, --tf, --integrator, --x64, --out of simulate and reproduce."""
    p.add_argument("--dt", type=float, default=0.01, help="integration step, s (default 0.01)")
    p.add_argument("--tf", type=float, default=None, help="simulated time, s (default 100)")
    p.add_argument("--integrator", default="rk4", metavar="{rk4,euler}",
                   help="fixed-step integrator (default rk4)")
    p.add_argument("--x64", action="store_true", help="double precision (jax_enable_x64)")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")


def paper_tf(tf: float | None) -> float:
    """--tf, the paper's 100 s when omitted (the parser's default is None: no JAX at --help)."""
    from jaxguide.model.scenarios import PAPER_TF  # lazy: keeps --help fast (imports JAX)

    return PAPER_TF if tf is None else tf
