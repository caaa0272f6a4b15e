"""``jaxguide bench`` measures the sweep's path: tiles of ``--chunk`` engagements,
each one call of the sweep's compiled chunk (jaxguide.study.chunks.ChunkRunner)."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from jaxguide import cli
from jaxguide.sim import workload
from jaxguide.study.chunks import ChunkRunner


class _Recorder:
    """A ChunkRunner stand-in that records the tiles it is given (no compilation)."""

    devices = (SimpleNamespace(platform="cpu", device_kind="cpu"),) * 2

    def __init__(self):
        self.real = None
        self.calls = []

    def padded_size(self, chunk):
        return -(-chunk // 32) * 32

    def __call__(self, ids, params):
        self.calls.append(np.asarray(ids))
        n = len(ids)
        assert np.asarray(params.bounds.r_d).shape == (n,)
        return {"eps_max": np.asarray(ids, dtype=np.float32)}


def test_tiles_cover_the_batch_as_a_sweep_pads_its_chunks():
    rec = _Recorder()
    res = workload.measure(rec, batch=70, chunk=30, n_steps=5, repeats=1)
    tiles = rec.calls[-3:]                         # the last timed run: 3 tiles of 32 rows
    assert [len(t) for t in tiles] == [32, 32, 32]
    assert np.array_equal(np.concatenate([t[:30] for t in tiles])[:70], np.arange(70))
    assert list(tiles[-1][10:]) == [69] * 22       # the last row repeated, as padded_indices pads
    assert res["n_tiles"] == 3 and res["chunk"] == 30 and res["chunk_padded"] == 32
    assert res["eps_max_mean"] == np.arange(70).mean()   # padding rows dropped


def test_bench_result_independent_of_tile_size():
    """The sweep's chunk program, bitwise independent of the tile size (16 vs 48 rows)."""
    runner = ChunkRunner(workload.workload_config(3), seed=0, devices=1)
    a = workload.measure(runner, batch=48, chunk=16, n_steps=3, repeats=1)
    b = workload.measure(runner, batch=48, chunk=48, n_steps=3, repeats=1)
    assert a["n_tiles"] == 3 and b["n_tiles"] == 1
    assert a["eps_max_mean"] == b["eps_max_mean"] and a["finite"]


def test_bench_cli_chunk_flag(capsys):
    assert cli.main(["bench", "--chunk", "0"]) == 2
    assert "--chunk" in capsys.readouterr().err
    assert cli.main(["bench", "--batch", "40", "--chunk", "16", "--tf", "0.03", "--repeats", "1",
                     "--devices", "1", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert res["path"] == "tiles" and res["chunk"] == 16 and res["n_tiles"] == 3


def test_interleaved_table_ratios_per_repetition():
    """benchmarks/interleaved.py: each repetition's ratio is to that repetition's reference."""
    import sys
    from pathlib import Path
    from types import SimpleNamespace as NS

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks import interleaved

    variants = interleaved.SETS["tile"]
    ref, other = list(variants)[:2]
    rows = [dict(variant=ref, rep=0, engagement_steps_per_s=2e6, compile_s=1.0, load_avg=1.0),
            dict(variant=other, rep=0, engagement_steps_per_s=3e6, compile_s=1.0, load_avg=1.0),
            dict(variant=ref, rep=1, engagement_steps_per_s=1e6, compile_s=1.0, load_avg=5.0),
            dict(variant=other, rep=1, engagement_steps_per_s=2e6, compile_s=1.0, load_avg=5.0)]
    lines = interleaved.table("tile", {ref: variants[ref], other: variants[other]}, rows,
                              NS(batch=10, tf=1.0, x64=False, reps=2))
    assert any(f"| {other} | 1.75 |" in ln for ln in lines)     # median of 1.5 and 2.0
    assert "--chunk" in " ".join(variants[other]["args"])
