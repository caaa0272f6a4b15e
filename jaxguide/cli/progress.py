"""What every long-running command shares: host devices per core, and the sweep's progress bar.

Used by sweep, sensitivity, certify and map.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import time

from jaxguide.cli import args as checks


def configure_devices(n: int | None) -> None:
    """One host device per core (XLA's CPU client runs a fused loop on one thread).

    Must run before JAX starts its backend; silently a no-op afterwards.
    """
    import jax  # lazy: keeps --help fast

    n = checks.check_min("--devices", int(n or os.cpu_count() or 1))
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:    # the backend is already up (e.g. an in-process second command)
        pass


class SweepBar:
    """The sweep's progress on stderr (tqdm): a bar in place on a terminal, else a plain line
    at the start, every ``every_s`` seconds and at the end; "compiling…" until the first
    chunk is back (it compiles the program)."""

    LINE = "{desc}: {n_fmt}/{total_fmt} engagements ({percentage:.1f}%), {rate_noinv_fmt}, ETA {remaining}"
    BAR = "{desc}: {n_fmt}/{total_fmt} engagements ({percentage:.1f}%) |{bar:20}| {rate_noinv_fmt}, ETA {remaining}"

    def __init__(self, stream=None, every_s: float = 10.0):
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", None) and self.stream.isatty())
        self.every_s, self.last, self.bar = every_s, -math.inf, None

    def __call__(self, p) -> None:
        from tqdm import tqdm  # lazy: keeps --help fast

        desc = "sweep (compiling…)" if p.phase == "compiling" else "sweep"
        final = p.done >= p.total
        if self.tty:
            if self.bar is None:
                self.bar = tqdm(total=p.total, initial=p.done, desc=desc, unit=" eng",
                                file=self.stream, bar_format=self.BAR,
                                ncols=min(shutil.get_terminal_size().columns, 120))
            self.bar.set_description_str(desc, refresh=False)
            self.bar.update(p.done - self.bar.n)
            if final:
                self.bar.close()
            return
        now = time.monotonic()
        if final or p.phase == "compiling" or now - self.last >= self.every_s:
            self.last = now
            rate = p.rate if 0 < p.rate < math.inf else None
            self.stream.write(tqdm.format_meter(p.done, p.total, p.elapsed_s, prefix=desc,
                                                unit=" eng", rate=rate, bar_format=self.LINE)
                              + "\n")
            self.stream.flush()
