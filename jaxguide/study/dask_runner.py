"""A sweep's chunks on a Dask distributed cluster (``jaxguide sweep --scheduler tcp://HOST:PORT``).

The client (:func:`jaxguide.study.runner.run_plan` with ``scheduler=``) opens the
run directory, finds the missing chunks exactly as a local run does and
submits one task per missing chunk.  A task gets the study (its parsed TOML
dict, a few kB) and the chunk index, rebuilds the engagement table on the
worker (:func:`jaxguide.study.table.expand` is a function of the study only; the
worker checks the study fingerprint), runs the chunk with the worker's own devices
(:mod:`jaxguide.study.chunks`, the local runner's chunk code) and
returns the chunk's result table.  The client writes each returned chunk
atomically to ``DIR/chunks/`` as it arrives (any order), then merges
``results.parquet`` as in a local run; so ``--resume`` after an interrupted
cluster run (or a local one) computes only the missing chunks, and the files
are the same whichever way the chunks were computed (tested bit for bit,
``tests/test_dask.py``).  The workers need no shared filesystem.

Reproducibility on the workers: every chunk runs the one-device program on
LANES-padded slices (:mod:`jaxguide.study.chunks`), at the native ISA; importing
``jaxguide`` sets nothing.  Each task checks
that the worker's ``--xla_cpu_max_isa`` (none by default) is the client's (and fails with a
message otherwise) and runs with the client's x64 setting.  A CPU worker uses its local JAX devices
(one by default), so run one single-threaded worker process per core:
``dask worker tcp://HOST:8786 --nworkers auto --nthreads 1 --preload jaxguide``.

``distributed`` is an optional dependency (``jaxguide[dask]``): it is imported
only inside the functions that talk to the cluster.
"""

from __future__ import annotations

import os
import platform
import re
import threading
import uuid
import warnings

import jax

from jaxguide.sim.validation import InputError
from jaxguide.study import chunks
from jaxguide.study.parse import load_study
from jaxguide.study.table import expand

_PLANS: dict = {}
_LOCK = threading.Lock()


def _isa_flag(flags: str | None = None) -> str | None:
    """The ``--xla_cpu_max_isa`` value in XLA_FLAGS (None if absent)."""
    m = re.search(r"--xla_cpu_max_isa=(\S+)", os.environ.get("XLA_FLAGS", "") if flags is None
                  else flags)
    return m.group(1) if m else None


def _worker_plan(raw: dict, fingerprint: str):
    with _LOCK:
        plan = _PLANS.get(fingerprint)
        if plan is None:
            with warnings.catch_warnings():   # the client has shown them
                warnings.simplefilter("ignore")
                st = load_study(raw)
            if st.fingerprint() != fingerprint:
                raise RuntimeError(f"jaxguide worker: the study rebuilt on {platform.node()} has "
                                   f"fingerprint {st.fingerprint()}, the client's {fingerprint} "
                                   "(different jaxguide versions?)")
            plan = expand(st, validate=False, warn=False)   # validated by the client
            _PLANS[fingerprint] = plan
        return plan


def compute_chunk(raw: dict, fingerprint: str, chunk: int, j: int, x64: bool, isa: str | None):
    """Task: chunk ``j`` (``chunk`` rows) of the study; returns ``(j, DataFrame, worker info)``."""
    if _isa_flag() != isa:
        raise RuntimeError(
            f"jaxguide worker on {platform.node()}: XLA_FLAGS has --xla_cpu_max_isa={_isa_flag()}, "
            f"the client {isa}: results would not be bitwise reproducible.  Start the workers "
            "with the same XLA_FLAGS as the client.")
    with jax.enable_x64(bool(x64)):
        plan = _worker_plan(raw, fingerprint)
        runner = chunks.ChunkRunner(plan.config, plan.study.seed)
        df = chunks.compute_chunk(plan, runner, int(chunk), int(j))
    try:
        from distributed import get_worker   # optional dependency (jaxguide[dask])

        addr = get_worker().address
    except Exception:   # run outside a worker (tests, debugging)
        addr = None
    info = {"worker": addr, "host": platform.node(), "pid": os.getpid(),
            "n_devices": runner.n_devices, "platform": runner.devices[0].platform,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}
    return int(j), df, info


class DaskChunks:
    """Iterate ``(j, chunk DataFrame)`` over chunks ``todo`` computed on a Dask cluster,
    in completion order.  ``scheduler``: an address or a ``distributed.Client``."""

    def __init__(self, scheduler, plan, chunk: int, todo):
        try:
            import distributed   # optional dependency (jaxguide[dask])
        except ImportError:
            raise InputError("--scheduler: needs the 'distributed' package "
                             "(pip install 'jaxguide[dask]')") from None
        self.plan, self.chunk, self.todo = plan, int(chunk), list(todo)
        self.workers: dict = {}
        self.client, self._own, self.address = None, False, str(scheduler)
        if not self.todo:     # nothing to compute (a finished run resumed): no connection
            return
        if isinstance(scheduler, distributed.Client):
            self.client, self._own = scheduler, False
        else:
            try:
                self.client = distributed.Client(str(scheduler), timeout="30s")
            except (OSError, TimeoutError) as exc:
                raise InputError(f"--scheduler: cannot connect to {scheduler!r}: {exc}") from None
            self._own = True
        self.address = self.client.scheduler.address

    def __iter__(self):
        if self.client is None:
            return
        from distributed import as_completed   # optional dependency (jaxguide[dask])

        st = self.plan.study
        args = (st.raw, st.fingerprint(), self.chunk)
        x64, isa = bool(jax.config.jax_enable_x64), _isa_flag()
        tag = uuid.uuid4().hex[:12]
        futures = [self.client.submit(compute_chunk, *args, j, x64, isa, pure=False,
                                      key=f"jaxguide-{st.fingerprint()}-c{self.chunk}-{j}-{tag}")
                   for j in self.todo]
        try:
            for fut in as_completed(futures):
                j, df, info = fut.result()
                fut.release()
                self.workers.setdefault(info["worker"] or info["host"], info)
                yield j, df
        finally:
            for fut in futures:
                if not fut.done():
                    fut.cancel()
            if self._own:
                self.client.close()

    def description(self) -> dict:
        """For meta.json: the scheduler and the workers that computed chunks."""
        return {"kind": "dask", "scheduler": self.address, "tasks": len(self.todo),
                "workers": sorted(self.workers.values(), key=lambda w: str(w["worker"]))}
