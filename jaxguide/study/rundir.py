"""The run directory: the one reader and writer of a sweep's files.

Layout::

    DIR/study.toml                    the study as run (written once, at creation)
    DIR/meta.json                     versions, device, seed, chunk, timings (rewritten atomically)
    DIR/.lock                         the process id of the run holding the directory (flock)
    DIR/chunks/chunk_000012.parquet   one file per chunk, written to a temporary name
                                      and renamed: a chunk file exists only complete
    DIR/chunks/chunk_000012.json      its record: chunk index, ids [first, last], rows, sha256
    DIR/results.parquet               all chunks in id order (no wall-clock values, so a
                                      resumed run writes the same bytes as an uninterrupted one)

:func:`open_run_dir` creates a directory or checks that a resumed one holds
the same study (fingerprint), chunk size and precision; :func:`load_run`
reads a finished one (:class:`Run`), :func:`load_results` only its table.
Errors are :class:`~jaxguide.sim.validation.InputError` naming the file.

Safety: a new directory is built under a temporary sibling name
(``.DIR.tmp-PID``, with ``study.toml`` and a ``meta.json`` of status
"created") and renamed into place in one step (:func:`create_dir`, also the map's
and the certification's), so a kill leaves either no sweep or a resumable one.
A run holds an exclusive ``flock`` on ``DIR/.lock`` (released by the kernel when
the process dies); a second run on the same directory is refused naming the
first's process id, and temporary files (``.NAME.tmp-PID`` in ``DIR`` and
``DIR/chunks``) are removed on resume only when the process named in their name
is gone.  On resume a chunk whose file does not match its record (checksum, ids)
is recomputed with a :class:`RunDirWarning` saying so.  A full disk while a file is
written removes its temporary and raises
:class:`~jaxguide.sim.errors.DiskFullError` naming the file.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import json
import os
import re
import shutil
import tomllib
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jaxguide.sim import jsonio
from jaxguide.sim.errors import DiskFullError, is_disk_full, sweep_out, writing
from jaxguide.sim.validation import InputError
from jaxguide.study.parse import load_study
from jaxguide.study.table import Plan
from jaxguide.study.toml_io import study_text

CHUNK_NAME = "chunk_{:06d}.parquet"
# what resume, rerun and report read from meta.json, with the type each must have
META_KEYS = {"fingerprint": str, "chunk": int, "n_engagements": int, "x64": bool}
_TMP_PID = re.compile(r"\.tmp-(\d+)$")


class RunDirWarning(UserWarning):
    """Something in a run directory was found damaged and is being repaired (recomputed)."""


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:      # alive, another user's
        return True
    return True


def _writer_gone(path: Path) -> bool:
    """Whether the process named in a temporary name ``*.tmp-PID`` no longer runs."""
    m = _TMP_PID.search(path.name)
    return m is None or not _pid_alive(int(m.group(1)))


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- atomic writes


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file and ``os.replace`` (never half written)."""
    tmp = _tmp_name(path)
    with writing(path, tmp):
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)


def atomic_parquet(df: pd.DataFrame, path: Path) -> None:
    """``df`` (no index) as Parquet at ``path``, atomically."""
    tmp = _tmp_name(path)
    with writing(path, tmp):
        df.to_parquet(tmp, index=False)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)


def write_json(path: Path, obj: dict) -> None:
    """``obj`` as indented strict JSON (:mod:`jaxguide.sim.jsonio`: Inf/NaN as null), atomically."""
    atomic_write_bytes(Path(path), (jsonio.dumps(obj, indent=2) + "\n").encode())


def x64_enabled() -> bool:
    """Whether JAX computes in float64 (a run directory is resumed only with the same setting)."""
    return bool(jax.config.jax_enable_x64)


# --------------------------------------------------------------------------- the directory


class RunDir:
    """Paths of a sweep's run directory, and its readers and writers."""

    def __init__(self, path):
        self.path = Path(path)
        self.chunks = self.path / "chunks"
        self.meta = self.path / "meta.json"
        self.study = self.path / "study.toml"
        self.results = self.path / "results.parquet"

    def chunk(self, j: int) -> Path:
        return self.chunks / CHUNK_NAME.format(j)

    def read_meta(self, what: str = "--out") -> dict:
        """``meta.json`` as a dict holding :data:`META_KEYS` (``what`` prefixes the error)."""
        redo = f"remove {str(self.path)!r} and run the command again"
        try:
            meta = json.loads(self.meta.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{what}: cannot read {self.meta}: {exc}; {redo}") from None
        if not isinstance(meta, dict):
            raise InputError(f"{what}: {self.meta} is damaged: a JSON {type(meta).__name__}, "
                             f"not an object; {redo}")
        for key, typ in META_KEYS.items():
            v = meta.get(key)
            ok = isinstance(v, typ) and (typ is bool or not isinstance(v, bool))
            if not ok or (typ is int and v < 1):
                raise InputError(f"{what}: {self.meta} is damaged: "
                                 + (f"no key {key!r}" if key not in meta else
                                    f"{key} = {v!r} is not a {typ.__name__}"
                                    + (" >= 1" if typ is int else "")) + f"; {redo}")
        return meta

    def read_study(self, what: str = "RUN_DIR") -> dict:
        """``study.toml`` as parsed TOML (not checked; :func:`load_study` checks it)."""
        try:
            with open(self.study, "rb") as fh:
                return tomllib.load(fh)
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise InputError(f"{what}: cannot read {self.study}: {exc}") from None

    def read_results(self, what: str = "RUN_DIR") -> pd.DataFrame:
        if not self.results.is_file():
            raise InputError(f"{what}: {str(self.path)!r} has no results.parquet "
                             "(run or resume the sweep)")
        try:
            return pd.read_parquet(self.results)
        except (OSError, ValueError, pa.ArrowException) as exc:
            raise InputError(f"{what}: cannot read {self.results} (damaged?): {exc}; re-run the "
                             "command with --resume to rebuild it") from None

    def check_results(self, meta: dict, what: str = "RUN_DIR") -> None:
        """``results.parquet`` matches the checksum the finished sweep wrote into meta.json."""
        sha = meta.get("results_sha256")
        if sha is not None and sha != file_sha256(self.results):
            raise InputError(f"{what}: {self.results} is damaged: it does not match the checksum "
                             f"in {self.meta} (resume the sweep to rebuild it)")

    def record(self, j: int) -> Path:
        """The record of chunk ``j`` (its ids and checksum), beside the chunk file."""
        return self.chunks / (CHUNK_NAME.format(j).rsplit(".", 1)[0] + ".json")

    def chunk_problem(self, j: int, lo: int, hi: int) -> str | None:
        """What is wrong with chunk ``j``'s file (ids ``lo … hi−1``), None if it is sound.

        A missing file is "missing".  A file with a record must match its
        checksum and ids; one without (a kill between the two renames) must
        hold exactly ids lo … hi−1, and then gets its record.
        """
        path = self.chunk(j)
        if not path.exists():
            return "missing"
        try:
            rec = json.loads(self.record(j).read_text()) if self.record(j).exists() else None
        except (OSError, ValueError):
            rec = {}
        if rec is not None:
            if not isinstance(rec, dict) or rec.get("sha256") != file_sha256(path):
                return f"{path.name} does not match the checksum in {self.record(j).name}"
            if (rec.get("first_id"), rec.get("last_id"), rec.get("rows")) != (lo, hi - 1, hi - lo):
                return (f"{path.name} holds ids {rec.get('first_id')}..{rec.get('last_id')}, "
                        f"not {lo}..{hi - 1}")
            return None
        try:
            ids = pq.read_table(path, columns=["id"])["id"].to_numpy()
        except (OSError, ValueError, KeyError, pa.ArrowException):
            return f"{path.name} is unreadable"
        if not np.array_equal(ids, np.arange(lo, hi)):
            return f"{path.name} does not hold ids {lo}..{hi - 1}"
        self._write_record(j, ids)
        return None

    def _write_record(self, j: int, ids) -> None:
        ids = np.asarray(ids)
        write_json(self.record(j), {"chunk": j, "first_id": int(ids[0]), "last_id": int(ids[-1]),
                                    "rows": len(ids), "sha256": file_sha256(self.chunk(j))})

    def remove_temporaries(self) -> None:
        """Delete the temporary files (and directories) in the directory and in ``chunks/``
        whose writer process is gone: a killed write's, or a full disk's."""
        remove_stale(self.path)
        remove_stale(self.chunks)

    def write_chunk(self, j: int, df: pd.DataFrame) -> None:
        """The chunk file, then its record (a kill between them: the ids are checked)."""
        atomic_parquet(df, self.chunk(j))
        self._write_record(j, df["id"].to_numpy())

    def lock(self, what: str = "--out") -> None:
        """Hold the directory for this process (exclusive flock on ``.lock``), or refuse."""
        fd = os.open(self.path / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(f"{what}: {str(self.path)!r} is in use by another run (process "
                             f"{holder}); wait for it to end or choose another directory") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock_fd = fd

    def unlock(self) -> None:
        fd = getattr(self, "_lock_fd", None)
        if fd is not None:
            os.close(fd)       # releases the flock; the file stays (unlinking it would race)
            self._lock_fd = None

    def read_chunks(self, n_chunks: int) -> pd.DataFrame:
        """Chunks ``0 … n_chunks−1`` merged in order."""
        return pd.concat([pd.read_parquet(self.chunk(j)) for j in range(n_chunks)],
                         ignore_index=True)

    def write_results(self, df: pd.DataFrame) -> None:
        atomic_parquet(df, self.results)

    def write_meta(self, meta: dict) -> None:
        write_json(self.meta, meta)


# --------------------------------------------------------------------------- create or resume


def _study_diff(a: dict, b: dict) -> str:
    keys = [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return ", ".join(keys) or "?"


def _check_resumable(rd: RunDir, plan: Plan, chunk: int | None, meta: dict) -> None:
    """A resumed directory must hold the same study, chunk size and precision."""
    st = plan.study
    try:
        stored = load_study(rd.study)
    except InputError as exc:
        raise InputError(f"--resume: the stored study {rd.study} is unreadable: {exc}") from None
    if stored.fingerprint() != st.fingerprint() or meta.get("fingerprint") != st.fingerprint():
        raise InputError(
            f"--resume: the study differs from the one in {str(rd.path)!r} "
            f"(fingerprint {st.fingerprint()} vs {meta.get('fingerprint')}; differing: "
            f"{_study_diff(st.canonical(), stored.canonical())}); use a new --out directory")
    if chunk is not None and min(int(chunk), len(plan.table)) != int(meta["chunk"]):
        raise InputError(f"--chunk: {chunk} differs from the interrupted run's chunk size "
                         f"{meta['chunk']}; resume with --chunk {meta['chunk']} (or omit it)")
    if bool(meta.get("x64")) != x64_enabled():
        raise InputError(f"--x64: the run in {str(rd.path)!r} used x64 = {meta.get('x64')}; "
                         "resume with the same precision")


def check_run_dir(rd: RunDir, plan: Plan, chunk: int | None, resume: bool) -> dict | None:
    """Every check of :func:`open_run_dir`, with nothing written.

    Returns:
        the stored meta when resuming a sweep, else None (a new directory).
    """
    if sweep_out(rd.path, resume):
        meta = rd.read_meta()
        _check_resumable(rd, plan, chunk, meta)
        return meta
    return None


def open_run_dir(rd: RunDir, plan: Plan, chunk: int | None, resume: bool) -> tuple[int, dict]:
    """Create the run directory (:func:`_create`) or check the one to resume.

    Returns:
        ``(chunk size, stored meta)``: the interrupted run's chunk size and meta
        when resuming, else the requested (or the study's) chunk size and ``{}``.

    The directory is locked (:meth:`RunDir.lock`) on return; the caller unlocks it.
    """
    if check_run_dir(rd, plan, chunk, resume) is not None:    # before the lock file is made
        rd.lock()
        try:     # again under the lock: the run that held it may have changed meta.json
            meta = rd.read_meta()
            _check_resumable(rd, plan, chunk, meta)
        except InputError:
            rd.unlock()
            raise
        return int(meta["chunk"]), meta
    size = min(int(chunk or plan.study.chunk), len(plan.table))
    _create(rd, plan, size)
    rd.lock()
    return size, {}


def remove_stale(folder: Path) -> None:
    """Delete the temporaries ``.NAME.tmp-PID`` in ``folder`` whose writer process is gone."""
    for stale in Path(folder).glob(".*.tmp-*"):
        if _writer_gone(stale):
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)


def create_dir(path: Path, fill) -> None:
    """Create directory ``path`` in one step: ``fill(tmp)`` writes its first files into a
    temporary sibling ``.NAME.tmp-PID``, which is then renamed into place (replacing an empty
    directory).  A kill leaves no ``path`` (the next creation removes the dead one's
    temporary); a full disk leaves nothing."""
    path = Path(path)
    parent = path.absolute().parent
    parent.mkdir(parents=True, exist_ok=True)
    for stale in parent.glob(f".{path.name}.tmp-*"):     # a killed creation's leftovers
        if _writer_gone(stale):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = parent / f".{path.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        fill(tmp)
    except (OSError, DiskFullError) as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if is_disk_full(exc):
            raise DiskFullError(exc.filename or tmp) from None
        raise
    try:
        os.rename(tmp, path)       # replaces an empty directory in one step
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(f"--out: {str(path)!r} was filled by another process while this "
                         "run was being created; choose another directory") from None


def _create(rd: RunDir, plan: Plan, chunk: int) -> None:
    """The sweep's directory: ``chunks/``, ``study.toml`` and a ``meta.json`` "created"."""
    def fill(tmp: Path) -> None:
        (tmp / "chunks").mkdir()
        atomic_write_bytes(tmp / "study.toml", study_text(plan.study).encode())
        write_json(tmp / "meta.json", {"status": "created", "fingerprint": plan.study.fingerprint(),
                                       "chunk": int(chunk), "n_engagements": len(plan.table),
                                       "x64": x64_enabled()})

    create_dir(rd.path, fill)


# --------------------------------------------------------------------------- reading a finished run


def load_results(run_dir) -> pd.DataFrame:
    """``results.parquet`` of a run directory (with ``attrs['grid_columns']``)."""
    df = RunDir(run_dir).read_results()
    df.attrs["grid_columns"] = [c for c in df.columns if c.startswith("grid.")]
    return df


@dataclasses.dataclass
class Run:
    """A finished run directory, loaded.

    Attributes:
        dir: the directory.
        study: ``study.toml`` as parsed TOML (the raw dict, not checked).
        meta: ``meta.json``.
        df: ``results.parquet``.
        axes: the grid columns (``grid.K2`` ...) in the study's axis order, as the
            sweep recorded them (``meta["grid_columns"]``).
    """

    dir: Path
    study: dict
    meta: dict
    df: pd.DataFrame
    axes: list[str]

    @property
    def name(self) -> str:
        return str(self.study.get("name") or self.meta.get("study") or self.dir.name)


def load_run(run_dir) -> Run:
    """Read ``study.toml``, ``meta.json`` and ``results.parquet`` of a run directory."""
    rd = RunDir(run_dir)
    if not rd.path.is_dir():
        raise InputError(f"RUN_DIR: {str(rd.path)!r} is not a directory; allowed: a directory "
                         "written by 'jaxguide sweep'")
    df = rd.read_results()
    meta = rd.read_meta("RUN_DIR")
    study = rd.read_study()
    rd.check_results(meta)
    if "id" not in df.columns or not np.array_equal(df["id"].to_numpy(),
                                                    np.arange(meta["n_engagements"])):
        raise InputError(f"RUN_DIR: {rd.results} is damaged: its ids are not 0 .. "
                         f"{meta['n_engagements'] - 1} as {rd.meta} says")
    axes = meta.get("grid_columns")
    if axes is None:      # not written by this sweep: the grid.* columns, in table order
        axes = [c for c in df.columns if c.startswith("grid.")]
    missing = [c for c in axes if c not in df.columns]
    if missing:
        raise InputError(f"RUN_DIR: {rd.meta} names grid columns {missing} that "
                         f"{rd.results} does not have")
    return Run(rd.path, study, meta, df, list(axes))
