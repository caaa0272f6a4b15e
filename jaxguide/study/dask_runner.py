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

Other row tables (the safe-region map's rounds, whose rows the study file does not
describe): a task carries a *rows recipe* instead of the study, any frozen (hashable)
object with ``plan() -> Plan`` that the worker calls to rebuild the rows itself
(:class:`StudyRows` is a sweep's; ``jaxguide.analysis.safemap_run.RoundRows`` a map
round's).  A worker keeps the plans of its last few recipes.

``distributed`` is an optional dependency (``jaxguide[dask]``): it is imported
only inside the functions that talk to the cluster.
"""

from __future__ import annotations

import collections
import dataclasses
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
from jaxguide.study.spec import Study
from jaxguide.study.table import Plan, expand

_PLANS: collections.OrderedDict = collections.OrderedDict()   # rows recipe -> Plan
_KEEP_PLANS = 8
_LOCK = threading.Lock()


def _isa_flag(flags: str | None = None) -> str | None:
    """The ``--xla_cpu_max_isa`` value in XLA_FLAGS (None if absent)."""
    m = re.search(r"--xla_cpu_max_isa=(\S+)", os.environ.get("XLA_FLAGS", "") if flags is None
                  else flags)
    return m.group(1) if m else None


def worker_study(raw: dict, fingerprint: str) -> Study:
    """The client's study rebuilt on a worker from its TOML dict (fingerprint checked)."""
    with warnings.catch_warnings():   # the client has shown them
        warnings.simplefilter("ignore")
        st = load_study(raw)
    if st.fingerprint() != fingerprint:
        raise RuntimeError(f"jaxguide worker: the study rebuilt on {platform.node()} has "
                           f"fingerprint {st.fingerprint()}, the client's {fingerprint} "
                           "(different jaxguide versions?)")
    return st


@dataclasses.dataclass(frozen=True)
class StudyRows:
    """A sweep's rows recipe: the study's own engagement table (:func:`expand`)."""

    raw: dict = dataclasses.field(compare=False, repr=False)
    fingerprint: str = ""

    def plan(self) -> Plan:
        st = worker_study(self.raw, self.fingerprint)
        return expand(st, validate=False, warn=False)   # validated by the client


def _worker_plan(rows) -> Plan:
    """The plan of a rows recipe, rebuilt once per worker (the last few kept)."""
    with _LOCK:
        plan = _PLANS.pop(rows, None)
        if plan is None:
            plan = rows.plan()
        _PLANS[rows] = plan
        while len(_PLANS) > _KEEP_PLANS:
            _PLANS.popitem(last=False)
        return plan


def compute_chunk(raw: dict, fingerprint: str, chunk: int, j: int, x64: bool, isa: str | None):
    """Task: chunk ``j`` (``chunk`` rows) of the study; returns ``(j, DataFrame, worker info)``."""
    return compute_rows_chunk(StudyRows(raw, fingerprint), chunk, j, x64, isa)


def compute_rows_chunk(rows, chunk: int, j: int, x64: bool, isa: str | None):
    """Task: chunk ``j`` of the plan the recipe ``rows`` rebuilds (:class:`StudyRows`, ...)."""
    if _isa_flag() != isa:
        raise RuntimeError(
            f"jaxguide worker on {platform.node()}: XLA_FLAGS has --xla_cpu_max_isa={_isa_flag()}, "
            f"the client {isa}: results would not be bitwise reproducible.  Start the workers "
            "with the same XLA_FLAGS as the client.")
    with jax.enable_x64(bool(x64)):
        plan = _worker_plan(rows)
        runner = chunks.ChunkRunner(plan.config, plan.study.seed)
        df = chunks.compute_chunk(plan, runner, int(chunk), int(j))
    try:
        from distributed import get_worker   # optional dependency (jaxguide[dask])

        addr = get_worker().address
    except (ImportError, ValueError):   # no distributed, or run outside a worker (tests)
        addr = None
    info = {"worker": addr, "host": platform.node(), "pid": os.getpid(),
            "n_devices": runner.n_devices, "platform": runner.devices[0].platform,
            "compiles": runner.compiles,
            "xla_flags": os.environ.get("XLA_FLAGS", "")}
    return int(j), df, info


def _distributed():
    try:
        import distributed   # optional dependency (jaxguide[dask])
    except ImportError:
        raise InputError("--scheduler: needs the 'distributed' package "
                         "(pip install 'jaxguide[dask]')") from None
    return distributed


def connect(scheduler):
    """``(client, own)``: ``scheduler`` itself if it is a ``distributed.Client`` (own False),
    else a new client of that address (own True: the caller closes it)."""
    distributed = _distributed()
    if isinstance(scheduler, distributed.Client):
        return scheduler, False
    try:
        return distributed.Client(str(scheduler), timeout="30s"), True
    except (OSError, TimeoutError) as exc:
        raise InputError(f"--scheduler: cannot connect to {scheduler!r}: {exc}") from None


class DaskChunks:
    """Iterate ``(j, chunk DataFrame)`` over chunks ``todo`` computed on a Dask cluster,
    in completion order.  ``scheduler``: an address or a ``distributed.Client``; ``rows``:
    the recipe the workers rebuild ``plan`` from (default: :class:`StudyRows` of its study)."""

    def __init__(self, scheduler, plan, chunk: int, todo, rows=None):
        _distributed()
        self.plan, self.chunk, self.todo = plan, int(chunk), list(todo)
        st = plan.study
        self.rows = rows if rows is not None else StudyRows(st.raw, st.fingerprint())
        self.workers: dict = {}
        self.compiles = 0      # on the workers, summed over the tasks
        self.client, self._own, self.address = None, False, str(scheduler)
        if not self.todo:     # nothing to compute (a finished run resumed): no connection
            return
        self.client, self._own = connect(scheduler)
        self.address = self.client.scheduler.address

    def __iter__(self):
        if self.client is None:
            return
        from distributed import as_completed   # optional dependency (jaxguide[dask])

        st = self.plan.study
        x64, isa = bool(jax.config.jax_enable_x64), _isa_flag()
        tag = uuid.uuid4().hex[:12]
        futures = [self.client.submit(compute_rows_chunk, self.rows, self.chunk, j, x64, isa,
                                      pure=False,
                                      key=f"jaxguide-{st.fingerprint()}-c{self.chunk}-{j}-{tag}")
                   for j in self.todo]
        try:
            for fut in as_completed(futures):
                j, df, info = fut.result()
                fut.release()
                self.workers.setdefault(info["worker"] or info["host"], info)
                self.compiles += int(info["compiles"])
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
                "compiles": self.compiles,
                "workers": sorted(self.workers.values(), key=lambda w: str(w["worker"]))}
