"""Bad input on every command: exit 2, one line on stderr naming the flag or key, no
traceback, nothing on disk changed and nothing compiled (issue 11, deliverable 5; issue 29
for map, certify, sensitivity and the files of their directories).

The commands run in-process (jaxguide.cli.main) against one small tree: a valid
study, a finished 4-engagement sweep and damaged copies of it, a finished map,
certification and sensitivity run and damaged copies of their files, a file where a
directory is expected, a symlink loop and a dangling symlink, a study that is not UTF-8,
a file that is not an .npz.  Every case hashes the whole tree before and after.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import jax
import pytest

from jaxguide import cli
from jaxguide.study import toml_io

STUDY = {"seed": 3, "samples": 2, "sim": {"tf": 0.05, "dt": 0.01},
         "base": {"scenario": "MT", "plant": "kinematic"}, "grid": {"K2": [10.0, 20.0]}}


def _study(**changes) -> dict:
    raw = json.loads(json.dumps(STUDY))
    for key, value in changes.items():
        section, _, name = key.rpartition(".")
        (raw.setdefault(section, {}) if section else raw)[name] = value
    return raw


# name -> study dict written to NAME.toml in the tree
STUDIES = {
    "tf_huge": _study(**{"sim.tf": 1e308}),
    "dt_tiny": _study(**{"sim.dt": 1e-300}),
    "gdt_huge": _study(**{"base.guidance_dt": 1e308}),
    "linspace_huge": _study(grid={"K2": {"linspace": [1.0, 60.0, 1_000_000_000]}}),
    "samples_huge": _study(samples=25_000_000),
    "key_case": _study(grid={"k1": [0.01, 0.02]}),
    "seed_neg": _study(seed=-1),
    "sampler_bad": _study(sampler="halton"),
    "integrator_bad": _study(**{"sim.integrator": "rk45"}),
    "tf_nan": _study(**{"sim.tf": float("nan")}),
}


# two grid axes and a dispersion: a study that map, certify and sensitivity all take
MAP_STUDY = {"seed": 3, "samples": 2, "sim": {"tf": 0.05, "dt": 0.01},
             "base": {"scenario": "MT", "plant": "kinematic"},
             "grid": {"K1": [0.002, 0.011], "K2": [10.0, 20.0]},
             "dispersion": {"r0": {"dist": "uniform", "low": 16.0, "high": 18.0}}}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _analysis_runs(base: Path) -> None:
    """A finished map, certification and sensitivity run in the tree, and damaged copies."""
    study = str(base / "map_study.toml")
    for argv in (["map", study, "--axes", "K1,K2", "--target-p", "0.5", "--coarse", "2",
                  "--depth", "0", "--per-look", "2", "--looks", "1", "--out", str(base / "map")],
                 ["certify", study, "--cell", "0", "--target-p", "0.5", "--batch", "4",
                  "--max-samples", "4", "--out", str(base / "cert")],
                 ["sensitivity", study, "--samples", "2", "--bootstrap", "4",
                  "--out", str(base / "sens")]):
        assert cli.main(argv) == 0
    for name in ("bad_mapjson", "bad_cells", "keyless_map"):
        shutil.copytree(base / "map", base / name)
    _truncate(base / "bad_mapjson" / "map.json")
    _truncate(base / "bad_cells" / "cells.parquet")
    info = json.loads((base / "map" / "map.json").read_text())
    del info["verdicts"]
    (base / "keyless_map" / "map.json").write_text(json.dumps(info))
    for name in ("bad_indices", "garbage_indices", "empty_indices", "columnless_indices"):
        shutil.copytree(base / "sens", base / name)
    _truncate(base / "bad_indices" / "indices.csv")
    (base / "garbage_indices" / "indices.csv").write_bytes(b'a,"b\n\x00\xff,,"\n1,2,3,4\n')
    (base / "empty_indices" / "indices.csv").write_bytes(b"")
    (base / "columnless_indices" / "indices.csv").write_text("x,y\n1,2\n")
    shutil.copytree(base / "cert", base / "bad_cert")
    (base / "bad_cert" / "certify.json").write_text("{not json")
    # the files every run directory holds, damaged in the new commands' directories
    for run, name in (("map", "meta.json"), ("map", "results.parquet"), ("map", "study.toml"),
                      ("sens", "meta.json"), ("sens", "results.parquet"), ("sens", "study.toml")):
        copy = base / f"{run}_bad_{name.split('.')[0]}"
        shutil.copytree(base / run, copy)
        if name == "study.toml":      # half a study may still parse: no TOML at all
            (copy / name).write_text("[grid\n")
        else:
            _truncate(copy / name)


@pytest.fixture(scope="module")
def tree(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("bad")
    (base / "study.toml").write_text(toml_io.dumps_toml(STUDY))
    for name, raw in STUDIES.items():
        (base / f"{name}.toml").write_text(toml_io.dumps_toml(raw))
    (base / "latin1.toml").write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    (base / "map_study.toml").write_text(toml_io.dumps_toml(MAP_STUDY))
    (base / "file.txt").write_text("a file, not a directory\n")
    os.symlink("loop", base / "loop")
    os.symlink(base / "nowhere", base / "dangling")
    (base / "garbage.npz").write_bytes(b"not an npz")
    run = base / "run"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(["sweep", str(base / "study.toml"), "--out", str(run), "--chunk", "2"]) == 0
    for name in ("bad_json", "bad_list", "bad_key", "bad_results", "bad_chunk", "swapped"):
        shutil.copytree(run, base / name)
    (base / "bad_json" / "meta.json").write_text("{not json")
    (base / "bad_list" / "meta.json").write_text("[1, 2]")
    meta = json.loads((run / "meta.json").read_text())
    del meta["chunk"]
    (base / "bad_key" / "meta.json").write_text(json.dumps(meta))
    res = (run / "results.parquet").read_bytes()
    (base / "bad_results" / "results.parquet").write_bytes(res[: len(res) // 2])
    shutil.copy(run / "chunks" / "chunk_000000.parquet", base / "swapped" / "results.parquet")
    chunks = base / "bad_chunk" / "chunks"
    shutil.copy(chunks / "chunk_000000.parquet", chunks / "chunk_000001.parquet")
    (base / "bad_chunk" / "results.parquet").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _analysis_runs(base)
    return base


def _hash_tree(base: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(base.rglob("*")):
        h.update(str(p.relative_to(base)).encode())
        if p.is_file():
            h.update(p.read_bytes())
    return h.hexdigest()


# (argv, with {T} standing for the tree's directory; text the one line must hold)
CASES = [
    # simulate
    (["simulate", "--scenario", "MT", "--tf", "1e308", "--out", "{T}/o"], "--tf"),
    (["simulate", "--scenario", "MT", "--dt", "1e-300", "--out", "{T}/o"], "--tf"),
    (["simulate", "--scenario", "MT", "--guidance-dt", "1e308", "--out", "{T}/o"], "--guidance-dt"),
    (["simulate", "--scenario", "MT", "--tf", "1", "--out", "{T}/file.txt"], "--out"),
    (["simulate", "--scenario", "MT", "--tf", "1", "--out", "{T}/file.txt/sub"], "--out"),
    (["simulate", "--scenario", "XX", "--out", "{T}/o"], "--scenario"),
    (["simulate", "--scenario", "MT", "--amax", "nan", "--out", "{T}/o"], "--amax"),
    # reproduce
    (["reproduce", "--tf", "1e308", "--out", "{T}/o"], "--tf"),
    (["reproduce", "--dt", "nan", "--out", "{T}/o"], "--dt"),
    (["reproduce", "--tf", "1", "--out", "{T}/file.txt"], "--out"),
    # sweep: flags
    (["sweep", "{T}/missing.toml", "--out", "{T}/o"], "STUDY"),
    (["sweep", "{T}/study.toml", "--out", "{T}/o", "--devices", "99"], "--devices"),
    (["sweep", "{T}/study.toml", "--out", "{T}/o", "--samples", "0"], "--samples"),
    (["sweep", "{T}/study.toml", "--out", "{T}/o", "--chunk", "0"], "--chunk"),
    (["sweep", "{T}/study.toml", "--out", "{T}/file.txt"], "--out"),
    (["sweep", "{T}/study.toml", "--out", "{T}/run"], "--resume"),
    (["sweep", "{T}/study.toml", "--out", "{T}/bad_json", "--resume"], "meta.json"),
    (["sweep", "{T}/study.toml", "--out", "{T}/bad_list", "--resume"], "meta.json"),
    (["sweep", "{T}/study.toml", "--out", "{T}/bad_key", "--resume"], "'chunk'"),
    # sweep: study-file keys
    (["sweep", "{T}/tf_huge.toml", "--out", "{T}/o"], "sim.tf"),
    (["sweep", "{T}/dt_tiny.toml", "--out", "{T}/o"], "sim.tf"),
    (["sweep", "{T}/gdt_huge.toml", "--out", "{T}/o"], "base.guidance_dt"),
    (["sweep", "{T}/linspace_huge.toml", "--out", "{T}/o"], "grid.K2.linspace"),
    (["sweep", "{T}/samples_huge.toml", "--out", "{T}/o"], "GiB"),
    (["sweep", "{T}/study.toml", "--out", "{T}/o", "--samples", "25000000"], "GiB"),
    (["sweep", "{T}/key_case.toml", "--out", "{T}/o"], "did you mean 'K1'?"),
    (["sweep", "{T}/seed_neg.toml", "--out", "{T}/o"], "seed"),
    (["sweep", "{T}/sampler_bad.toml", "--out", "{T}/o"], "sampler"),
    (["sweep", "{T}/integrator_bad.toml", "--out", "{T}/o"], "sim.integrator"),
    (["sweep", "{T}/tf_nan.toml", "--out", "{T}/o"], "sim.tf"),
    (["sweep", "{T}/latin1.toml", "--out", "{T}/o"], "UTF-8"),
    # rerun
    (["rerun", "{T}/run", "--id", "-1", "--out", "{T}/o"], "--id"),
    (["rerun", "{T}/run", "--id", "999", "--out", "{T}/o"], "--id"),
    (["rerun", "{T}/run", "--id", "0", "--out", "{T}/file.txt"], "--out"),
    (["rerun", "{T}/missing", "--id", "0", "--out", "{T}/o"], "RUN_DIR"),
    (["rerun", "{T}/bad_json", "--id", "0", "--out", "{T}/o"], "meta.json"),
    (["rerun", "{T}/bad_list", "--id", "0", "--out", "{T}/o"], "meta.json"),
    (["rerun", "{T}/bad_key", "--id", "0", "--out", "{T}/o"], "'chunk'"),
    (["rerun", "{T}/bad_results", "--id", "0", "--out", "{T}/o"], "results.parquet"),
    (["rerun", "{T}/bad_chunk", "--id", "3", "--out", "{T}/o"], "chunk 1"),
    # report
    (["report", "{T}/run", "--holdout-seed", "-1", "--out", "{T}/o"], "--holdout-seed"),
    (["report", "{T}/run", "--holdout-cells", "-5", "--out", "{T}/o"], "--holdout-cells"),
    (["report", "{T}/run", "--confidence", "1.5", "--out", "{T}/o"], "--confidence"),
    (["report", "{T}/run", "--out", "{T}/file.txt"], "--out"),
    (["report", "{T}/bad_results", "--out", "{T}/o"], "results.parquet"),
    (["report", "{T}/bad_list", "--out", "{T}/o"], "meta.json"),
    (["report", "{T}/swapped", "--out", "{T}/o"], "does not match the checksum"),
    (["rerun", "{T}/swapped", "--id", "0", "--out", "{T}/o"], "does not match the checksum"),
    (["report", "{T}/missing", "--out", "{T}/o"], "RUN_DIR"),
    # bench
    (["bench", "--batch", "100000000"], "GiB"),
    (["bench", "--tf", "1e308"], "--tf"),
    (["bench", "--dt", "0"], "--dt"),
    (["bench", "--devices", "99"], "--devices"),
    # falsify
    (["falsify", "--scenario", "XX", "--out", "{T}/o"], "--scenario"),
    (["falsify", "--plant", "foo", "--out", "{T}/o"], "--plant"),
    (["falsify", "--dt", "0", "--out", "{T}/o"], "--dt"),
    (["falsify", "--dt", "nan", "--out", "{T}/o"], "--dt"),
    (["falsify", "--amax", "abc", "--out", "{T}/o"], "--amax"),
    (["falsify", "--grad-cost", "abc", "--out", "{T}/o"], "--grad-cost"),
    (["falsify", "--rerun", "{T}/missing.npz", "--out", "{T}/o"], "--rerun"),
    (["falsify", "--rerun", "{T}/garbage.npz", "--out", "{T}/o"], "--rerun"),
    (["falsify", "--seed", "-1", "--out", "{T}/o"], "--seed"),
    (["falsify", "--K2", "-5", "--out", "{T}/o"], "--K2"),
    (["falsify", "--temperature", "0", "--out", "{T}/o"], "--temperature"),
    (["falsify", "--lr", "nan", "--out", "{T}/o"], "--lr"),
    (["falsify", "--tf", "1e308", "--out", "{T}/o"], "--tf"),
    (["falsify", "--out", "{T}/file.txt"], "--out"),
    (["falsify", "{T}/tf_huge.toml", "--out", "{T}/o"], "sim.tf"),
    (["falsify", "--tune-gains", "--tune-lr", "-1", "--out", "{T}/o"], "--tune-lr"),
]


_MAP = ["map", "{T}/map_study.toml", "--axes", "K1,K2", "--target-p", "0.1"]
_CERT = ["certify", "{T}/map_study.toml", "--target-p", "0.1"]
_SENS = ["sensitivity", "{T}/map_study.toml"]

CASES += [
    # map: sizes (each from the memory estimate, before JAX)
    ([*_MAP, "--coarse", "100000", "--out", "{T}/o"], "--coarse"),
    ([*_MAP, "--coarse", "2000", "--per-look", "16", "--out", "{T}/o"], "--coarse"),
    ([*_MAP, "--per-look", "1000000000", "--out", "{T}/o"], "--per-look"),
    ([*_MAP, "--looks", str(10**19), "--out", "{T}/o"], "--looks"),
    ([*_MAP, "--looks", "1000", "--confidence", "0.99999999999999", "--out", "{T}/o"], "--looks"),
    ([*_MAP, "--chunk", "100000000", "--out", "{T}/o"], "--chunk"),
    ([*_MAP, "--depth", "8", "--out", "{T}/o"], "--budget"),
    ([*_MAP, "--depth", "9", "--out", "{T}/o"], "--depth"),
    ([*_MAP, "--budget", "0", "--out", "{T}/o"], "--budget"),
    ([*_MAP, "--budget", "1", "--out", "{T}/o"], "--budget"),
    ([*_MAP, "--chunk", "0", "--out", "{T}/o"], "--chunk"),
    ([*_MAP, "--devices", "99", "--out", "{T}/o"], "--devices"),
    # map: other options and keys
    ([*_MAP, "--scheduler", "not a url", "--out", "{T}/o"], "--scheduler"),
    ([*_MAP, "--scheduler", "tcp://host:99999", "--out", "{T}/o"], "--scheduler"),
    (["map", "{T}/map_study.toml", "--axes", "K1,K2", "--target-p", "1e-320", "--out", "{T}/o"],
     "--target-p"),
    (["map", "{T}/map_study.toml", "--axes", "K1,K2", "--target-p", "nan", "--out", "{T}/o"],
     "--target-p"),
    ([*_MAP, "--confidence", "1", "--out", "{T}/o"], "--confidence"),
    (["map", "{T}/map_study.toml", "--axes", "K1", "--target-p", "0.1", "--out", "{T}/o"],
     "--axes"),
    (["map", "{T}/map_study.toml", "--axes", "K1,K3", "--target-p", "0.1", "--out", "{T}/o"],
     "--axes"),
    (["map", "{T}/study.toml", "--axes", "K1,K2", "--target-p", "0.1", "--out", "{T}/o"], "--axes"),
    ([*_MAP, "--compare", "{T}/missing", "--out", "{T}/o"], "--compare"),
    ([*_MAP, "--compare", "{T}/run", "--out", "{T}/o"], "holds no map"),
    ([*_MAP, "--compare", "{T}/map", "--out", "{T}/o"], "not a --dense run"),
    ([*_MAP, "--compare", "{T}/bad_mapjson", "--out", "{T}/o"], "map.json"),
    ([*_MAP, "--compare", "{T}/bad_cells", "--out", "{T}/o"], "cells.parquet"),
    (["map", "{T}/tf_huge.toml", "--axes", "K1,K2", "--target-p", "0.1", "--out", "{T}/o"],
     "sim.tf"),
    (["map", "{T}/latin1.toml", "--axes", "K1,K2", "--target-p", "0.1", "--out", "{T}/o"], "UTF-8"),
    # map: --out
    ([*_MAP, "--out", "{T}/loop"], "symlink loop"),
    ([*_MAP, "--out", "{T}/dangling"], "dangling"),
    ([*_MAP, "--out", "{T}/loop/sub"], "--out"),
    ([*_MAP, "--out", "{T}/map/chunks/new"], "inside the run directory"),
    ([*_MAP, "--out", "{T}/run/new"], "inside the run directory"),
    ([*_MAP, "--out", "{T}/file.txt"], "--out"),
    ([*_MAP, "--out", ""], "empty"),
    ([*_MAP, "--coarse", "2", "--depth", "0", "--per-look", "2", "--looks", "1",
      "--out", "{T}/map"], "--resume"),
    ([*_MAP, "--out", "{T}/map", "--resume"], "different study or map settings"),
    ([*_MAP, "--out", "{T}/run", "--resume"], "different study or map settings"),
    ([*_MAP, "--out", "{T}/sens"], "--resume"),
    # certify
    ([*_CERT, "--set", "K1=0.002,K1=0.011,K2=40", "--out", "{T}/o"], "given twice"),
    ([*_CERT, "--set", "K1=nan,K2=40", "--out", "{T}/o"], "--set"),
    ([*_CERT, "--set", "K1", "--out", "{T}/o"], "--set"),
    ([*_CERT, "--set", "K2=40", "--out", "{T}/o"], "grid axis K1"),
    ([*_CERT, "--cell", "0", "--set", "K1=0.002,K2=40", "--out", "{T}/o"], "--cell / --set"),
    ([*_CERT, "--out", "{T}/o"], "--cell / --set"),
    ([*_CERT, "--cell", "99", "--out", "{T}/o"], "--cell"),
    ([*_CERT, "--cell", "-1", "--out", "{T}/o"], "--cell"),
    (["certify", "{T}/map_study.toml", "--cell", "0", "--target-p", "1e-320", "--out", "{T}/o"],
     "--target-p"),
    ([*_CERT, "--cell", "0", "--confidence", "1", "--out", "{T}/o"], "--confidence"),
    ([*_CERT, "--cell", "0", "--batch", "1000000000", "--out", "{T}/o"], "--batch"),
    ([*_CERT, "--cell", "0", "--batch", "0", "--out", "{T}/o"], "--batch"),
    ([*_CERT, "--cell", "0", "--max-samples", str(10**12), "--out", "{T}/o"], "--max-samples"),
    ([*_CERT, "--cell", "0", "--seed", "-1", "--out", "{T}/o"], "--seed"),
    ([*_CERT, "--cell", "0", "--chunk", "0", "--out", "{T}/o"], "--chunk"),
    ([*_CERT, "--cell", "0", "--out", "{T}/cert/batches"], "inside the run directory"),
    ([*_CERT, "--cell", "0", "--out", "{T}/cert/batches/batch_0000/new"],
     "inside the run directory"),
    ([*_CERT, "--cell", "0", "--out", "{T}/loop"], "symlink loop"),
    ([*_CERT, "--cell", "0", "--out", "{T}/dangling"], "dangling"),
    ([*_CERT, "--cell", "0", "--out", "{T}/cert"], "--resume"),
    (["certify", "{T}/map_study.toml", "--cell", "0", "--target-p", "0.5", "--batch", "5",
      "--out", "{T}/cert", "--resume"], "batch differ"),
    ([*_CERT, "--cell", "0", "--out", "{T}/bad_cert", "--resume"], "certify.json"),
    (["certify", "{T}/tf_huge.toml", "--cell", "0", "--target-p", "0.1", "--out", "{T}/o"],
     "sim.tf"),
    # sensitivity
    ([*_SENS, "--bootstrap", "1000000000", "--out", "{T}/o"], "--bootstrap"),
    ([*_SENS, "--bootstrap", "-1", "--out", "{T}/o"], "--bootstrap"),
    ([*_SENS, "--samples", "1", "--out", "{T}/o"], "--samples"),
    ([*_SENS, "--samples", "100000000", "--out", "{T}/o"], "--samples"),
    ([*_SENS, "--confidence", "0", "--out", "{T}/o"], "--confidence"),
    ([*_SENS, "--scheduler", "not a url", "--out", "{T}/o"], "--scheduler"),
    ([*_SENS, "--chunk", "0", "--out", "{T}/o"], "--chunk"),
    ([*_SENS, "--out", "{T}/sens"], "--resume"),
    ([*_SENS, "--out", "{T}/sens/chunks/x"], "inside the run directory"),
    ([*_SENS, "--out", "{T}/loop"], "symlink loop"),
    (["sensitivity", "{T}/study.toml", "--out", "{T}/o"], "dispersion"),
    # sweep: the cases the issue adds
    (["sweep", "{T}/study.toml", "--out", "{T}/o", "--scheduler", "not a url"], "--scheduler"),
    (["sweep", "{T}/study.toml", "--out", "{T}/loop"], "symlink loop"),
    (["sweep", "{T}/study.toml", "--out", "{T}/dangling"], "dangling"),
    (["sweep", "{T}/study.toml", "--out", "{T}/map/chunks/new"], "inside the run directory"),
    (["sweep", "{T}/study.toml", "--out", ""], "empty"),
    # report of the new commands' directories, and of their damaged files
    (["report", "{T}/map", "--target-p", "1e-320", "--out", "{T}/o"], "--target-p"),
    (["report", "{T}/cert", "--out", "{T}/o"], "results.parquet"),
    (["report", "{T}/map", "--holdout", str(10**12), "--out", "{T}/o"], "--holdout"),
    (["report", "{T}/map", "--worst", str(10**12), "--out", "{T}/o"], "--worst"),
    (["report", "{T}/map", "--conv-samples", str(10**12), "--out", "{T}/o"], "--conv-samples"),
    (["report", "{T}/map", "--out", ""], "empty"),
    (["report", "{T}/map", "--out", "{T}/map"], "reads"),
    (["report", "{T}/map", "--out", "{T}/map/chunks"], "inside the run directory"),
    (["report", "{T}/map", "--out", "{T}/sens/report"], "inside the run directory"),
    (["report", "{T}/map", "--out", "{T}/loop"], "symlink loop"),
    (["report", "{T}/bad_mapjson", "--out", "{T}/o"], "map.json"),
    (["report", "{T}/keyless_map", "--out", "{T}/o"], "map.json"),
    (["report", "{T}/bad_cells", "--out", "{T}/o"], "cells.parquet"),
    (["report", "{T}/bad_indices", "--out", "{T}/o"], "indices.csv"),
    (["report", "{T}/garbage_indices", "--out", "{T}/o"], "indices.csv"),
    (["report", "{T}/empty_indices", "--out", "{T}/o"], "indices.csv"),
    (["report", "{T}/columnless_indices", "--out", "{T}/o"], "indices.csv"),
    (["rerun", "{T}/map", "--id", "0", "--out", "{T}/map/chunks"], "inside the run directory"),
    (["report", "{T}/map_bad_meta", "--out", "{T}/o"], "meta.json"),
    (["report", "{T}/map_bad_results", "--out", "{T}/o"], "results.parquet"),
    (["report", "{T}/map_bad_study", "--out", "{T}/o"], "study.toml"),
    (["report", "{T}/sens_bad_meta", "--out", "{T}/o"], "meta.json"),
    (["report", "{T}/sens_bad_results", "--out", "{T}/o"], "results.parquet"),
    (["report", "{T}/sens_bad_study", "--out", "{T}/o"], "study.toml"),
    (["rerun", "{T}/map_bad_results", "--id", "0", "--out", "{T}/o"], "results.parquet"),
    ([*_MAP, "--out", "{T}/map_bad_meta", "--resume"], "meta.json"),
    ([*_SENS, "--out", "{T}/sens_bad_meta", "--resume"], "meta.json"),
    ([*_SENS, "--out", "{T}/sens_bad_study", "--resume"], "study"),
]


def test_the_table_is_large_and_covers_every_command():
    assert len(CASES) >= 140
    assert {a[0] for a, _ in CASES} == {"simulate", "reproduce", "sweep", "rerun", "report",
                                        "bench", "falsify", "map", "certify", "sensitivity"}


def test_every_file_the_new_readers_take_has_a_damaged_case(tree):
    damaged = {"bad_mapjson": "map/map.json", "bad_cells": "map/cells.parquet",
               "bad_indices": "sens/indices.csv", "bad_cert": "cert/certify.json",
               **{f"{run}_bad_{name.split('.')[0]}": f"{run}/{name}" for run in ("map", "sens")
                  for name in ("meta.json", "results.parquet", "study.toml")}}
    for copy, original in damaged.items():
        inside = Path(original).relative_to(Path(original).parts[0])
        assert (tree / copy / inside).read_bytes() != (tree / original).read_bytes()
        assert any(f"{{T}}/{copy}" in a for argv, _ in CASES for a in argv)


@pytest.fixture(scope="module")
def compiles():
    """Counts XLA backend compilations (none may happen for a rejected input)."""
    events = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda name, *_a, **_k: events.append(name) if "backend_compile" in name else None)
    return events


@pytest.mark.parametrize("argv,needle", CASES, ids=[" ".join(a[:4]) for a, _ in CASES])
def test_bad_input(argv, needle, tree, compiles, capsys):
    argv = [a.replace("{T}", str(tree)) for a in argv]
    before = _hash_tree(tree)
    capsys.readouterr()
    n_compiles = len(compiles)
    rc = cli.main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert rc == 2, err
    assert len(lines) == 1, err
    assert lines[0].startswith("jaxguide: error: ") and needle in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
    assert _hash_tree(tree) == before, "a rejected command changed the files on disk"
    assert len(compiles) == n_compiles, "a rejected command compiled something"


def test_memory_message_gives_the_estimate(tree, capsys):
    assert cli.main(["bench", "--batch", "100000000"]) == 2
    err = capsys.readouterr().err
    assert "needs about 191 GiB" in err and "available" in err


def test_key_hint_is_case_insensitive():
    from jaxguide.study.parse import _hint

    assert _hint("k1", ["K1", "K2", "w1", "w2"]) == "; did you mean 'K1'?"
    assert _hint("v_d", ["V_d", "r_d"]) == "; did you mean 'V_d'?"
    assert _hint("zzz", ["K1"]) == ""


def test_console_script_bad_input_subprocess(tree):
    """The installed entry point: the same one line and exit 2, no traceback."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    for argv in (["falsify", "--K2", "-5", "--out", str(tree / "o")],
                 ["sweep", str(tree / "latin1.toml"), "--out", str(tree / "o")]):
        proc = subprocess.run([sys.executable, "-m", "jaxguide.cli", *argv], capture_output=True,
                              text=True, env=env, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert not (tree / "o").exists()
