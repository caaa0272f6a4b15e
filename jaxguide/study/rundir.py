"""The run directory: the one reader and writer of a sweep's files.

Layout::

    DIR/study.toml                    the study as run (written once, at creation)
    DIR/meta.json                     versions, device, seed, chunk, timings (rewritten atomically)
    DIR/chunks/chunk_000012.parquet   one file per chunk, written to a temporary name
                                      and renamed: a chunk file exists only complete
    DIR/results.parquet               all chunks in id order (no wall-clock values, so a
                                      resumed run writes the same bytes as an uninterrupted one)

:func:`open_run_dir` creates a directory or checks that a resumed one holds
the same study (fingerprint), chunk size and precision; :func:`load_run`
reads a finished one (:class:`Run`), :func:`load_results` only its table.
Errors are :class:`~jaxguide.sim.validation.InputError` naming the file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from pathlib import Path

import jax
import pandas as pd
import pyarrow.parquet as pq

from jaxguide.sim import jsonio
from jaxguide.sim.validation import InputError
from jaxguide.study.parse import load_study
from jaxguide.study.table import Plan
from jaxguide.study.toml_io import study_text

CHUNK_NAME = "chunk_{:06d}.parquet"


# --------------------------------------------------------------------------- atomic writes


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``path`` through a temporary file and ``os.replace`` (never half written)."""
    tmp = _tmp_name(path)
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def atomic_parquet(df: pd.DataFrame, path: Path) -> None:
    """``df`` (no index) as Parquet at ``path``, atomically."""
    tmp = _tmp_name(path)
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
        """``meta.json`` as a dict (``what`` prefixes the error message)."""
        try:
            return json.loads(self.meta.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{what}: cannot read {self.meta}: {exc}") from None

    def read_study(self, what: str = "RUN_DIR") -> dict:
        """``study.toml`` as parsed TOML (not checked; :func:`load_study` checks it)."""
        try:
            with open(self.study, "rb") as fh:
                return tomllib.load(fh)
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise InputError(f"{what}: cannot read {self.study}: {exc}") from None

    def read_results(self, what: str = "RUN_DIR") -> pd.DataFrame:
        if not self.results.is_file():
            raise InputError(f"{what}: {str(self.path)!r} has no results.parquet "
                             "(run or resume the sweep)")
        try:
            return pd.read_parquet(self.results)
        except (OSError, ValueError) as exc:
            raise InputError(f"{what}: cannot read {self.results}: {exc}") from None

    def chunk_complete(self, j: int, expected_rows: int) -> bool:
        """Whether chunk ``j``'s file exists, is readable and holds ``expected_rows`` rows."""
        path = self.chunk(j)
        if not path.exists():
            return False
        try:
            return pq.read_metadata(path).num_rows == expected_rows
        except Exception:      # any unreadable file is recomputed
            return False

    def remove_temporaries(self) -> None:
        """Delete the temporary files an interrupted writer left in ``chunks/``."""
        for stale in self.chunks.glob(".*.tmp-*"):
            stale.unlink(missing_ok=True)

    def write_chunk(self, j: int, df: pd.DataFrame) -> None:
        atomic_parquet(df, self.chunk(j))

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


def open_run_dir(rd: RunDir, plan: Plan, chunk: int | None, resume: bool) -> tuple[int, dict]:
    """Create the run directory (writing ``study.toml``) or check the one to resume.

    Returns:
        ``(chunk size, stored meta)``: the interrupted run's chunk size and meta
        when resuming, else the requested (or the study's) chunk size and ``{}``.
    """
    if rd.meta.exists():
        if not resume:
            raise InputError(f"--out: {str(rd.path)!r} already holds a sweep; pass --resume to "
                             "continue it, or choose another directory")
        meta = rd.read_meta()
        _check_resumable(rd, plan, chunk, meta)
        return int(meta["chunk"]), meta
    if rd.path.exists() and any(rd.path.iterdir()):
        raise InputError(f"--out: {str(rd.path)!r} exists and is not a sweep directory "
                         "(no meta.json); choose a new or empty directory")
    rd.chunks.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(rd.study, study_text(plan.study).encode())
    return min(int(chunk or plan.study.chunk), len(plan.table)), {}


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
    axes = meta.get("grid_columns")
    if axes is None:      # not written by this sweep: the grid.* columns, in table order
        axes = [c for c in df.columns if c.startswith("grid.")]
    missing = [c for c in axes if c not in df.columns]
    if missing:
        raise InputError(f"RUN_DIR: {rd.meta} names grid columns {missing} that "
                         f"{rd.results} does not have")
    return Run(rd.path, study, meta, df, list(axes))
