"""Run-directory safety (issue 11, deliverables 6 and 7): a new directory appears in one
rename, two runs cannot share one directory, a live writer's temporary files are kept,
and a chunk whose file does not match its record is recomputed with a warning."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import subprocess
import sys
import warnings

import pandas as pd
import pytest

from jaxguide.sim.validation import InputError
from jaxguide.study import parse, rundir, runner, table
from jaxguide.study.rundir import RunDir, RunDirWarning

STUDY = {"seed": 5, "samples": 2, "sim": {"tf": 0.05, "dt": 0.01},
         "base": {"scenario": "MT", "plant": "kinematic"}, "grid": {"K2": [10.0, 20.0]}}


def _plan():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return table.expand(parse.load_study(dict(STUDY)))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """A finished run (2 chunks of 2) and its results."""
    out = tmp_path_factory.mktemp("safety") / "ref"
    return out, runner.run_plan(_plan(), out=out, chunk=2)


def _same(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True),
                                  check_exact=True)


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_kill_during_creation_leaves_no_sweep(tmp_path, monkeypatch, reference):
    """A kill after study.toml and before meta.json: DIR does not exist; a fresh run
    succeeds and removes the dead creator's temporary directory."""
    out = tmp_path / "run"
    real = rundir.write_json

    def killed(path, obj):
        if path.name == "meta.json":
            raise KeyboardInterrupt      # the kill, between the two files
        real(path, obj)

    monkeypatch.setattr(rundir, "write_json", killed)
    with pytest.raises(KeyboardInterrupt):
        runner.run_plan(_plan(), out=out, chunk=2)
    monkeypatch.setattr(rundir, "write_json", real)
    assert not out.exists()
    (leftover,) = tmp_path.glob(".run.tmp-*")
    assert (leftover / "study.toml").exists() and not (leftover / "meta.json").exists()
    stale = tmp_path / f".run.tmp-{_dead_pid()}"
    leftover.rename(stale)                 # as if its writer had been killed
    _same(runner.run_plan(_plan(), out=out, chunk=2), reference[1])
    assert not list(tmp_path.glob(".run.tmp-*"))


def test_created_but_not_started_is_resumable(tmp_path, monkeypatch, reference):
    """A kill right after the rename (meta.json "created", no chunk): --resume finishes it."""
    out = tmp_path / "run"
    monkeypatch.setattr(runner, "_run_locked", lambda *a, **k: (_ for _ in ()).throw(
        KeyboardInterrupt()))
    with pytest.raises(KeyboardInterrupt):
        runner.run_plan(_plan(), out=out, chunk=2)
    monkeypatch.undo()
    assert json.loads((out / "meta.json").read_text())["status"] == "created"
    with pytest.raises(InputError, match="already holds a sweep"):
        runner.run_plan(_plan(), out=out, chunk=2)
    _same(runner.run_plan(_plan(), out=out, resume=True), reference[1])


def test_new_run_into_an_empty_existing_directory(tmp_path, reference):
    out = tmp_path / "empty"
    out.mkdir()
    _same(runner.run_plan(_plan(), out=out, chunk=2), reference[1])


def test_second_run_is_refused_naming_the_first_process(tmp_path, reference):
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    holder = subprocess.Popen(
        [sys.executable, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR);"
         " fcntl.flock(fd, fcntl.LOCK_EX); os.ftruncate(fd, 0); os.write(fd, b'%d' % os.getpid());"
         " print('locked', flush=True); time.sleep(60)", str(out / ".lock")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(InputError, match=rf"in use by another run \(process {holder.pid}\)"):
            runner.run_plan(_plan(), out=out, resume=True)
    finally:
        holder.kill()
        holder.wait()
    _same(runner.run_plan(_plan(), out=out, resume=True), reference[1])   # released by its death


def test_lock_is_held_during_the_run_and_released_after(tmp_path, reference):
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    rd = RunDir(out)
    rd.lock()
    try:
        with pytest.raises(InputError, match=f"process {os.getpid()}"):
            runner.run_plan(_plan(), out=out, resume=True)
    finally:
        rd.unlock()
    runner.run_plan(_plan(), out=out, resume=True)
    fd = os.open(out / ".lock", os.O_RDWR)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)   # free again once the run returned
    finally:
        os.close(fd)


def test_temporaries_removed_only_when_their_writer_is_gone(tmp_path):
    rd = RunDir(tmp_path)
    rd.chunks.mkdir()
    live = rd.chunks / f".chunk_000000.parquet.tmp-{os.getpid()}"
    dead = rd.chunks / f".chunk_000001.parquet.tmp-{_dead_pid()}"
    live.write_bytes(b"x")
    dead.write_bytes(b"x")
    rd.remove_temporaries()
    assert live.exists() and not dead.exists()


def test_chunk_records_hold_ids_and_checksum(reference):
    out, df = reference
    for j, (lo, hi) in enumerate([(0, 2), (2, 4)]):
        rec = json.loads((out / "chunks" / f"chunk_{j:06d}.json").read_text())
        assert rec == {"chunk": j, "first_id": lo, "last_id": hi - 1, "rows": hi - lo,
                       "sha256": rundir.file_sha256(out / "chunks" / f"chunk_{j:06d}.parquet")}
        assert RunDir(out).chunk_problem(j, lo, hi) is None


@pytest.mark.parametrize("damage", ["other_chunk", "garbage", "other_chunk_and_record"])
def test_resume_recomputes_a_chunk_that_does_not_match(tmp_path, reference, damage):
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    c = out / "chunks"
    if damage == "garbage":
        (c / "chunk_000001.parquet").write_bytes(b"not parquet")
    else:
        shutil.copy(c / "chunk_000000.parquet", c / "chunk_000001.parquet")
        if damage == "other_chunk_and_record":
            shutil.copy(c / "chunk_000000.json", c / "chunk_000001.json")
    (out / "results.parquet").unlink()
    with pytest.warns(RunDirWarning, match="chunk 1: chunk_000001.parquet .*recomputing it"):
        df = runner.run_plan(_plan(), out=out, resume=True)
    assert df.attrs["run"]["chunks_computed"] == 1
    _same(df, reference[1])


def test_chunk_without_record_is_checked_by_its_ids(tmp_path, reference):
    """A kill between the chunk's rename and its record's: kept if its ids are right."""
    out = tmp_path / "run"
    shutil.copytree(reference[0], out)
    c = out / "chunks"
    (c / "chunk_000000.json").unlink()
    (c / "chunk_000001.json").unlink()
    shutil.copy(c / "chunk_000000.parquet", c / "chunk_000001.parquet")
    (out / "results.parquet").unlink()
    with pytest.warns(RunDirWarning, match="chunk 1: chunk_000001.parquet does not hold ids 2..3"):
        df = runner.run_plan(_plan(), out=out, resume=True)
    assert df.attrs["run"]["chunks_computed"] == 1
    assert (c / "chunk_000000.json").exists()       # its record written on the way
    _same(df, reference[1])
