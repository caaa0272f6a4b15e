"""The run-directory guarantees of sweep for map, certify and sensitivity (issue 29,
deliverable 4): a directory appears in one rename, a second writer is refused naming the
first's process id, resume removes the stale temporaries and recomputes a truncated output,
and a full disk is one line, after which --resume recovers.

The commands run in-process (jaxguide.cli.main) on one tiny study; each command's finished
directory is made once and copied."""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import subprocess
import sys
import time
import warnings
from contextlib import redirect_stderr
from pathlib import Path

import pandas as pd
import pytest

from jaxguide import cli
from jaxguide.analysis import safemap_run
from jaxguide.study import toml_io
from jaxguide.study.rundir import RunDir

STUDY = {"seed": 4, "samples": 2, "sim": {"tf": 0.05, "dt": 0.01},
         "base": {"scenario": "MT", "plant": "kinematic"},
         "grid": {"K1": [0.002, 0.011], "K2": [10.0, 20.0]},
         "dispersion": {"r0": {"dist": "uniform", "low": 16.0, "high": 18.0}}}


def _argv(cmd: str, study: Path, out: Path) -> list[str]:
    return {"map": ["map", str(study), "--axes", "K1,K2", "--target-p", "0.5", "--coarse", "2",
                    "--depth", "0", "--per-look", "2", "--looks", "1"],
            "certify": ["certify", str(study), "--cell", "0", "--target-p", "0.5", "--batch", "4",
                        "--max-samples", "4"],
            "sensitivity": ["sensitivity", str(study), "--samples", "2", "--bootstrap", "4"],
            "sweep": ["sweep", str(study), "--quiet"]}[cmd] + ["--out", str(out)]


#: what a resumed command rewrites byte for byte (certificate.json holds its creation time)
OUTPUTS = {"map": ["results.parquet", "cells.parquet"], "certify": [],
           "sensitivity": ["indices.csv", "results.parquet"], "sweep": ["results.parquet"]}
COMMANDS = list(OUTPUTS)


def _main(argv) -> tuple[int, str]:
    """cli.main's status and its stderr lines that are errors."""
    buf = io.StringIO()
    with warnings.catch_warnings(), redirect_stderr(buf):
        warnings.simplefilter("ignore")
        rc = cli.main(argv)
    return rc, "\n".join(line for line in buf.getvalue().splitlines() if "error" in line)


@pytest.fixture(scope="module")
def ref(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("cmds")
    (base / "study.toml").write_text(toml_io.dumps_toml(STUDY))
    for cmd in COMMANDS:
        rc, err = _main(_argv(cmd, base / "study.toml", base / cmd))
        assert rc == 0, err
    return base


def _copy(ref: Path, cmd: str, tmp_path: Path) -> Path:
    out = tmp_path / cmd
    shutil.copytree(ref / cmd, out)
    return out


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _same_outputs(cmd: str, a: Path, b: Path) -> None:
    for name in OUTPUTS[cmd]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    if cmd == "certify":
        ca, cb = (json.loads((d / "certificate.json").read_text()) for d in (a, b))
        keys = ("verdict", "n", "k")
        assert {k: ca[k] for k in keys} == {k: cb[k] for k in keys}


@pytest.mark.parametrize("cmd", COMMANDS)
def test_a_directory_in_use_is_refused_naming_its_process(ref, tmp_path, cmd):
    out = _copy(ref, cmd, tmp_path)
    rd = RunDir(out)
    rd.lock()
    try:
        rc, err = _main(_argv(cmd, ref / "study.toml", out) + ["--resume"])
    finally:
        rd.unlock()
    assert rc == 2 and f"in use by another run (process {os.getpid()})" in err, err
    assert _main(_argv(cmd, ref / "study.toml", out) + ["--resume"])[0] == 0


@pytest.mark.parametrize("cmd", COMMANDS)
def test_resume_removes_stale_temporaries_and_recomputes_truncated_outputs(ref, tmp_path, cmd):
    out = _copy(ref, cmd, tmp_path)
    dead = _dead_pid()
    stale = [out / f".results.parquet.tmp-{dead}", out / f".meta.json.tmp-{dead}"]
    if cmd == "certify":
        stale += [out / f".certificate.json.tmp-{dead}",
                  out / "batches" / "batch_0000" / f".results.parquet.tmp-{dead}",
                  out / "batches" / "batch_0000" / "chunks" / f".chunk_000000.parquet.tmp-{dead}"]
        (out / "batches" / f".batch_0001.tmp-{dead}").mkdir()
        stale.append(out / "batches" / f".batch_0001.tmp-{dead}")
    else:
        stale.append(out / "chunks" / f".chunk_000000.parquet.tmp-{dead}")
    for p in stale:
        if not p.exists():
            p.write_bytes(b"half")
    writer = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    live = out / f".results.parquet.tmp-{writer.pid}"     # a live writer's: kept
    live.write_bytes(b"busy")
    try:
        _resume_truncated(ref, cmd, out)
    finally:
        writer.kill()
        writer.wait()
    assert [p for p in stale if p.exists()] == [] and live.exists()
    _same_outputs(cmd, out, ref / cmd)


def _resume_truncated(ref: Path, cmd: str, out: Path) -> None:
    """Truncate the command's outputs in ``out`` and resume it."""
    for name in OUTPUTS[cmd] + (["certificate.json"] if cmd == "certify" else []):
        data = (out / name).read_bytes()
        (out / name).write_bytes(data[: len(data) // 2])
    rc, err = _main(_argv(cmd, ref / "study.toml", out) + ["--resume"])
    assert rc == 0, err


def test_sensitivity_indices_left_empty_by_a_kill_are_rewritten(ref, tmp_path):
    out = _copy(ref, "sensitivity", tmp_path)
    (out / "indices.csv").write_bytes(b"")
    rc, err = _main(["report", str(out), "--out", str(tmp_path / "r")])
    assert rc == 2 and "indices.csv" in err and "--resume" in err and not (tmp_path / "r").exists()
    assert _main(_argv("sensitivity", ref / "study.toml", out) + ["--resume"])[0] == 0
    _same_outputs("sensitivity", out, ref / "sensitivity")


@pytest.mark.parametrize("cmd", ["map", "certify"])
def test_a_kill_during_creation_leaves_no_directory(ref, tmp_path, monkeypatch, cmd):
    """A kill after the first file of a new directory: no directory (its temporary sibling
    only); the next run removes the dead creator's temporary and runs."""
    from jaxguide.analysis import certify
    from jaxguide.study import rundir

    out = tmp_path / cmd
    real = rundir.atomic_write_bytes

    def killed(path, data):
        real(path, data)
        raise KeyboardInterrupt      # the kill, right after the first file

    monkeypatch.setattr(rundir, "atomic_write_bytes", killed)
    monkeypatch.setattr(safemap_run, "atomic_write_bytes", killed)
    monkeypatch.setattr(certify, "write_json", lambda p, obj: killed(p, json.dumps(obj).encode()))
    with pytest.raises(KeyboardInterrupt):
        _main(_argv(cmd, ref / "study.toml", out))
    monkeypatch.undo()
    assert not out.exists()
    (leftover,) = tmp_path.glob(f".{cmd}.tmp-*")
    leftover.rename(tmp_path / f".{cmd}.tmp-{_dead_pid()}")      # as if its writer had died
    assert _main(_argv(cmd, ref / "study.toml", out))[0] == 0
    assert not list(tmp_path.glob(f".{cmd}.tmp-*"))
    _same_outputs(cmd, out, ref / cmd)


@pytest.mark.parametrize("cmd", ["map", "sweep"])
def test_a_full_disk_is_one_line_and_resume_recovers(ref, tmp_path, monkeypatch, cmd):
    out = tmp_path / cmd
    real = pd.DataFrame.to_parquet

    def full(self, path, *a, **k):
        if "results.parquet" in str(path):
            Path(path).write_bytes(b"PAR1 half")       # what the disk took before it filled
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, path, *a, **k)

    monkeypatch.setattr(pd.DataFrame, "to_parquet", full)
    rc, err = _main(_argv(cmd, ref / "study.toml", out))
    monkeypatch.undo()
    assert rc == 1 and err == (f"jaxguide: error: no space left on device writing "
                               f"{out / 'results.parquet'}; free space and re-run with --resume")
    assert not list(out.glob(".*.tmp-*")) and not (out / "results.parquet").exists()
    assert _main(_argv(cmd, ref / "study.toml", out) + ["--resume"])[0] == 0
    _same_outputs(cmd, out, ref / cmd)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory")
@pytest.mark.parametrize("cmd", ["sensitivity", "sweep", "map"])
def test_an_empty_out_under_a_read_only_parent_is_refused(ref, tmp_path, cmd):
    parent = tmp_path / "ro"
    (parent / "out").mkdir(parents=True)
    parent.chmod(0o555)
    try:
        rc, err = _main(_argv(cmd, ref / "study.toml", parent / "out"))
    finally:
        parent.chmod(0o755)
    assert rc == 2 and "--out" in err and "not writable" in err, err
    assert list((parent / "out").iterdir()) == []


def test_the_parent_of_a_new_run_directory_must_be_writable(tmp_path, monkeypatch):
    """The rule itself, also where the tests run as root (who may write anywhere): a run
    directory is renamed into place, so its parent must be writable; a report's is not."""
    from jaxguide.cli import args
    from jaxguide.sim.errors import InputError

    (tmp_path / "ro" / "out").mkdir(parents=True)
    real = os.access
    monkeypatch.setattr(args.os, "access", lambda p, mode: real(p, mode) and
                        str(p) != str(tmp_path / "ro"))
    with pytest.raises(InputError, match=r"--out: .*/ro' is not writable .* temporary name"):
        args.check_run_out("--out", tmp_path / "ro" / "out")
    assert args.check_out("--out", tmp_path / "ro" / "out") == tmp_path / "ro" / "out"
    (tmp_path / "ro" / "out" / "meta.json").write_text("{}")      # a run to resume: no rename
    assert args.check_run_out("--out", tmp_path / "ro" / "out") == tmp_path / "ro" / "out"


def test_a_figure_is_written_whole_or_not_at_all(tmp_path, monkeypatch):
    """save_figure (every command's figures: map.png, indices_*.png, the report's) goes
    through a temporary name; a full disk leaves neither it nor a half figure."""
    from matplotlib.figure import Figure

    from jaxguide.analysis.plots import save_figure
    from jaxguide.sim.errors import DiskFullError

    fig = Figure()
    fig.add_subplot().plot([0, 1])
    assert save_figure(fig, tmp_path / "a.svg") == tmp_path / "a.svg"
    assert (tmp_path / "a.svg").read_bytes().lstrip().startswith(b"<?xml")

    def full(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG half")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Figure, "savefig", full)
    with pytest.raises(DiskFullError, match=r"no space left on device writing .*b\.png; free"):
        save_figure(fig, tmp_path / "b.png")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.svg"]


@pytest.mark.slow
def test_a_map_and_its_resume_started_while_it_runs(ref, tmp_path):
    """The issue's race: a map, and a --resume of it started while it runs (two processes).
    The second is refused naming the first, which runs to the end."""
    out = tmp_path / "map"
    argv = _argv("map", ref / "study.toml", out)
    first = subprocess.Popen([sys.executable, "-m", "jaxguide.cli", *argv], text=True,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             env={**os.environ, "JAX_PLATFORMS": "cpu"})
    try:
        lock = out / ".lock"
        for _ in range(600):          # until it holds its directory
            if lock.exists() and lock.read_text().strip() == str(first.pid):
                break
            if first.poll() is not None:
                pytest.fail(f"the first map ended before the second started: {first.stderr.read()}")
            time.sleep(0.05)
        rc, err = _main(argv + ["--resume"])
        assert rc == 2 and f"in use by another run (process {first.pid})" in err, err
    finally:
        _, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    _same_outputs("map", out, ref / "map")
