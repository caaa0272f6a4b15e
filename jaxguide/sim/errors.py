"""The library's input errors and the pure-Python checks that raise them, free of JAX.

:class:`InputError` (a ``ValueError``) carries one line naming the field and its
allowed range; the CLI prints it and exits with status 2.  This module imports
only the standard library, so the command line can check its argument values
(and the study file's syntax) and report an error before JAX is imported:
an argument error costs milliseconds, not seconds.
:mod:`jaxguide.sim.validation` re-exports everything here.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import tomllib
from pathlib import Path


class InputError(ValueError):
    """Invalid user input; the message names the field and the allowed range."""


class GuaranteeWarning(UserWarning):
    """An input outside the paper's sufficient conditions (the run still proceeds)."""


# Time steps of one engagement: 1e5 s at dt = 0.01 s.  A limit checked before any
# float -> int conversion, so tf = 1e308 or dt = 1e-300 is refused, not overflowed.
MAX_STEPS = 10_000_000


def n_steps(tf: float, dt: float, tf_name: str = "tf", dt_name: str = "dt") -> int:
    """round(tf / dt), the number of steps, checked: finite, >= 1 and <= MAX_STEPS.

    dt and tf must each be a finite number > 0; the ratio is checked as a float
    before it becomes an int, so no value overflows.
    """
    for name, v in ((dt_name, dt), (tf_name, tf)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise InputError(f"{name}: {v!r} is out of range; allowed: a finite number > 0 s")
    ratio = float(tf) / float(dt)     # inf, not an exception, on overflow
    if not math.isfinite(ratio) or ratio > MAX_STEPS + 0.5:
        raise InputError(f"{tf_name}: {tf:g} s / {dt_name} = {dt:g} s is more than {MAX_STEPS} "
                         f"steps; allowed: 1 <= {tf_name} / {dt_name} <= {MAX_STEPS}")
    if round(ratio) < 1:
        raise InputError(f"{tf_name}: {tf:g} s is shorter than one step of {dt_name} = {dt:g} s; "
                         f"allowed: {tf_name} >= {dt_name}")
    return int(round(ratio))


def guidance_period_steps(guidance_dt: float | None, dt: float) -> int:
    """Zero-order-hold guidance period in steps; ``guidance_dt`` must be a multiple of dt."""
    if guidance_dt is None or guidance_dt == 0:
        return 1
    if not (math.isfinite(guidance_dt) and guidance_dt > 0):
        raise InputError(f"guidance_dt: {guidance_dt!r} is out of range; allowed: > 0 s")
    n = guidance_dt / dt
    if not n <= MAX_STEPS:      # also inf: round() would overflow
        raise InputError(f"guidance_dt: {guidance_dt:g} s is more than {MAX_STEPS} steps of "
                         f"dt = {dt:g} s; allowed: k * dt, k = 1 ... {MAX_STEPS}")
    if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
        raise InputError(f"guidance_dt: {guidance_dt:g} s is not a positive multiple of "
                         f"dt = {dt:g} s; allowed: k * dt, k = 1, 2, ...")
    return int(round(n))


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def check_memory(field: str, n_bytes: float, what: str, allowed: str) -> None:
    """Refuse, before allocating, a size whose estimate exceeds the available memory."""
    avail = available_memory()
    if avail is not None and n_bytes > avail:
        raise InputError(f"{field}: {what} needs about {n_bytes / 2**30:.3g} GiB, more than the "
                         f"{avail / 2**30:.3g} GiB of memory available; allowed: {allowed}")


# Most engagements one command holds in memory at once, and what one takes while it is held:
# its table row (0.8 KB, 101 columns of studies/default.toml) and its results row (0.9 KB,
# 124 columns) held about three times (chunk frame, merge, summary): 3.5 KB, rounded up.
# Every size a command computes (a study, a map round, a batch, a chunk, a hold-out, a
# bootstrap) is checked against these before anything is allocated (check_engagements).
MAX_ENGAGEMENTS = 50_000_000
BYTES_PER_ENGAGEMENT = 4096


def check_engagements(field: str, n: int, what: str, hint: str = "") -> int:
    """Refuse ``n`` engagements (``what``, e.g. "a batch of 500") above MAX_ENGAGEMENTS or
    the available memory (:data:`BYTES_PER_ENGAGEMENT` each); ``hint`` ends the allowed part."""
    if n > MAX_ENGAGEMENTS:
        raise InputError(f"{field}: {what} = {n} engagements is too many; allowed: "
                         f"<= {MAX_ENGAGEMENTS} engagements{hint}")
    check_memory(field, n * BYTES_PER_ENGAGEMENT, f"{what} = {n} engagements",
                 f"a size that fits in memory (about {BYTES_PER_ENGAGEMENT // 1024} KiB per "
                 f"engagement){hint}")
    return int(n)


class DiskFullError(Exception):
    """The disk (or quota) filled while writing ``filename``; the CLI prints one line."""

    def __init__(self, filename):
        super().__init__(f"no space left on device writing {filename}; free space and re-run "
                         "with --resume")
        self.filename = str(filename)


#: errno values of a full disk or an exhausted quota
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` is an OSError of a full disk (pyarrow's carry the errno only in text)."""
    return isinstance(exc, OSError) and (exc.errno in DISK_FULL_ERRNOS
                                         or "No space left on device" in str(exc))


@contextlib.contextmanager
def writing(path, tmp: Path):
    """Around the writing of the temporary file ``tmp`` that becomes ``path``: it is removed if
    the writing fails (a kill -9's leftover: resume removes it), and a full disk becomes
    :class:`DiskFullError` naming ``path``."""
    try:
        yield
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if is_disk_full(exc):
            raise DiskFullError(path) from None
        raise


def read_toml(path: Path) -> tuple[dict, str]:
    """A study file's parsed TOML and its text; InputError if unreadable, not UTF-8 or not TOML."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise InputError(f"study: cannot read {str(path)!r}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"study: {path.name} is not UTF-8 text (byte {exc.start}); "
                         "allowed: a UTF-8 TOML file") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"study: {path.name} is not valid TOML: {exc}") from None


def sweep_out(path, resume: bool, again: str = "") -> bool:
    """Whether ``path`` (a sweep's ``--out``) holds a sweep to resume: True with ``resume`` and a
    ``meta.json``; False for a new or empty directory.  Refuses (:class:`InputError`) a
    directory holding a sweep without ``resume`` (``again``: the commands to use instead,
    appended to the message) and a non-empty directory that is not a sweep's.  Standard
    library only: the CLI refuses before JAX is imported."""
    p = Path(path)
    if (p / "meta.json").exists():
        if not resume:
            raise InputError(f"--out: {str(p)!r} already holds a sweep; pass --resume to "
                             f"continue it{again}, or choose another directory")
        return True
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise InputError(f"--out: {str(p)!r} exists and is not a sweep directory (no meta.json); "
                         "choose a new or empty directory")
    return False
