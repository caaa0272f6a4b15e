"""Sweeps on a Dask distributed cluster (``jaxguide sweep --scheduler``): a 2-process
LocalCluster on loopback gives the local run's files bit for bit, and resumes."""

from __future__ import annotations

import json
import logging
import warnings

import pandas as pd
import pytest

distributed = pytest.importorskip("distributed")

from jaxguide import cli
from jaxguide.study import dask_runner as dask_sweep
from jaxguide.study import rundir, runner, toml_io  # noqa: E402

from test_sweep import STUDY, make_plan  # noqa: E402

CHUNK = 4   # 15 engagements: chunks of 4, 4, 4, 3


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None,
                                  silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("local") / "run"
    df = runner.run_plan(make_plan(), out=d, chunk=CHUNK)
    return d, df


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_bytes()
            for p in [d / "results.parquet", *sorted((d / "chunks").iterdir())]}


def test_cluster_sweep_equals_local_run_bitwise(cluster, local_run, tmp_path):
    ref_dir, ref = local_run
    f = tmp_path / "s.toml"
    f.write_text(toml_io.dumps_toml(STUDY))
    out = tmp_path / "dask"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cli.main(["sweep", str(f), "--out", str(out), "--chunk", str(CHUNK),
                         "--scheduler", cluster.scheduler_address]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert df.equals(pd.read_parquet(ref_dir / "results.parquet")) and df.equals(ref)
    assert _files(out) == _files(ref_dir)                 # every chunk and the merge, same bytes
    meta = json.loads((out / "meta.json").read_text())
    ex = meta["invocations"][-1]["executor"]
    assert meta["status"] == "complete" and ex["kind"] == "dask" and ex["tasks"] == 4
    assert {w["pid"] for w in ex["workers"]} and all(
        "--xla_cpu_max_isa" in w["xla_flags"] for w in ex["workers"]
        if "--xla_cpu_max_isa" in meta["xla_flags"])

    # resume: drop two chunks and the merge; only those two are computed, same bytes again
    for j in (1, 3):
        (out / "chunks" / rundir.CHUNK_NAME.format(j)).unlink()
    (out / "results.parquet").unlink()
    client = distributed.Client(cluster)
    try:
        again = runner.run_plan(make_plan(), out=out, resume=True, scheduler=client)
    finally:
        client.close()
    assert again.attrs["run"]["chunks_computed"] == 2 and again.equals(ref)
    assert _files(out) == _files(ref_dir)
    # a complete run resumes without contacting any scheduler
    done = runner.run_plan(make_plan(), out=out, resume=True, scheduler="tcp://127.0.0.1:9")
    assert done.attrs["run"]["chunks_computed"] == 0 and done.equals(ref)


def test_worker_refuses_other_isa():
    plan = make_plan()
    st = plan.study
    with pytest.raises(RuntimeError, match="xla_cpu_max_isa"):
        dask_sweep.compute_chunk(st.raw, st.fingerprint(), CHUNK, 0, False, "NOT_AN_ISA")
    with pytest.raises(RuntimeError, match="fingerprint"):
        dask_sweep.compute_chunk(st.raw, "0" * 16, CHUNK, 0, False, dask_sweep._isa_flag())
