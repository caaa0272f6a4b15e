"""The safe-region map and the sensitivity study on a Dask cluster (``--scheduler``): the
2-process LocalCluster of ``tests/test_dask.py`` gives the local files bit for bit, resumes
after a kill, compiles once per worker for all levels; the workers rebuild a map round's
rows from its recipe and refuse a table that differs from the client's."""

from __future__ import annotations

import dataclasses
import json
import warnings

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from jaxguide.analysis import safemap_run as smr  # noqa: E402
from jaxguide.cli import main  # noqa: E402

from test_dask import cluster  # noqa: E402,F401  (the module's LocalCluster fixture)
from test_map import TINY, tiny  # noqa: E402,F401  (the local tiny map, chunk 16)

MAP_ARGS = ["--axes", "K1,K2", "--target-p", "0.2", "--coarse", "2", "--depth", "1",
            "--per-look", "8", "--looks", "2", "--chunk", "16", "--devices", "1"]


def _files(d):
    """The bytes of the results, the cells and every chunk file of a map directory."""
    return {p.relative_to(d).as_posix(): p.read_bytes()
            for p in [d / "results.parquet", d / "cells.parquet",
                      *sorted((d / "chunks").glob("chunk_*.parquet"))]}


def test_map_on_dask_equals_local_bitwise_and_resumes(cluster, tiny, tmp_path):  # noqa: F811
    base, study, spec, info = tiny
    assert info["rounds"] > 2        # more rounds than workers: a compile per round would show
    f = tmp_path / "tiny.toml"
    f.write_text(TINY)
    out = tmp_path / "dask"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["map", str(f), *MAP_ARGS, "--out", str(out),
                     "--scheduler", cluster.scheduler_address]) == 0
    assert _files(out) == _files(base / "map")          # cells, results, chunks: same bytes
    doc = json.loads((out / "map.json").read_text())
    ex = doc["executor"]
    n_chunks = len(_files(out)) - 2
    assert ex["kind"] == "dask" and ex["tasks"] == n_chunks
    assert 1 <= doc["compiles"] == ex["compiles"] <= len(ex["workers"]) <= 2   # once per worker
    assert json.loads((out / "meta.json").read_text())["executor"]["kind"] == "dask"

    # a killed cluster map: the last chunks and the outputs gone; the resume computes only those
    chunk_files = sorted((out / "chunks").glob("chunk_*.parquet"))
    for p in chunk_files[-3:] + [out / "results.parquet", out / "cells.parquet", out / "map.json"]:
        p.unlink()
    client = distributed.Client(cluster)
    try:
        again = smr.run_map(study, spec, out, chunk=16, resume=True, scheduler=client)
    finally:
        client.close()
    assert 0 < again["computed"] < again["engagements"] and again["executor"]["tasks"] == 3
    assert again["compiles"] == 0                       # the workers compiled it already
    assert _files(out) == _files(base / "map")
    # a complete map resumes without contacting any scheduler
    done = smr.run_map(study, spec, out, chunk=16, resume=True, scheduler="tcp://127.0.0.1:9")
    assert done["computed"] == 0 and _files(out) == _files(base / "map")


def test_round_recipe_rebuilds_the_clients_table(tiny):  # noqa: F811
    base, study, spec, info = tiny
    rows = smr._Rows(study, spec)
    blocks = ((0, 1, 0, 0), (1, 3, 2, 1))
    table = rows.round_table(blocks, 40)
    recipe = smr.RoundRows(study.raw, study.fingerprint(), json.dumps(spec.canonical()),
                           True, blocks, 40, smr.table_digest(table))
    plan = recipe.plan()
    pd.testing.assert_frame_equal(plan.table, table)
    assert plan.config == study.config(True)
    light = dataclasses.replace(recipe, raw={})         # a worker's cache key: not the raw dict
    assert light == recipe and hash(light) == hash(recipe)
    other = smr.RoundRows(study.raw, study.fingerprint(), json.dumps(spec.canonical()), True,
                          blocks, 41, smr.table_digest(table))
    with pytest.raises(RuntimeError, match="differs from the client's"):
        other.plan()                                    # ids from 41: not the client's table


def test_sensitivity_on_dask_equals_local(cluster, tmp_path):  # noqa: F811
    """``jaxguide sensitivity --scheduler``: the sweep's Dask path as it is (the study of the
    tiny map, so the program the workers compiled above serves: 80 engagements)."""
    study = tmp_path / "tiny.toml"
    study.write_text(TINY)
    args = ["sensitivity", str(study), "--samples", "2", "--bootstrap", "20", "--chunk", "16"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main([*args, "--out", str(tmp_path / "local"), "--devices", "1"]) == 0
        assert main([*args, "--out", str(tmp_path / "dask"),
                     "--scheduler", cluster.scheduler_address]) == 0
    for name in ("results.parquet", "indices.csv"):
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "local" / name).read_bytes()
    meta = json.loads((tmp_path / "dask" / "meta.json").read_text())
    assert meta["invocations"][-1]["executor"]["kind"] == "dask"
