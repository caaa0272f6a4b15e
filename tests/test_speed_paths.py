"""Speed paths (issue 12): native ISA with bitwise reproducibility, the CLI's persistent
compilation cache, sharding over more host devices than cores, the GPU script's CPU dry run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np

from jaxguide.model import scenarios
from jaxguide.model.params import SimConfig, TargetSpec
from jaxguide.sim import simulate as integrate

ROOT = Path(__file__).resolve().parent.parent


def _run(code: str, env=None, timeout=300, args=()):
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_import_changes_no_process_wide_setting():
    """Importing jaxguide (and its API) leaves the environment and JAX's config alone."""
    out = _run(r"""
import json, os
env0 = dict(os.environ)
import jax
cfg0 = {k: str(v) for k, v in jax.config.values.items()}
import jaxguide, jaxguide.api, jaxguide.study.chunks, jaxguide.sim.workload
cfg1 = {k: str(v) for k, v in jax.config.values.items()}
print(json.dumps(dict(env=dict(os.environ) == env0,
                      cfg=[k for k in cfg0 if cfg0[k] != cfg1.get(k)])))
""", env={k: v for k, v in os.environ.items() if k != "XLA_FLAGS"})
    res = json.loads(out.splitlines()[-1])
    assert res == {"env": True, "cfg": []}


def _engagements(n=3):
    base = scenarios.paper_scenario("CVT", "uncertain")
    ps = [base.replace(target=TargetSpec.make(V_T0=1.0 + 0.5 * i, body_amax=(0.5, 1.0, 1.5),
                                              body_hold=0.25)) for i in range(n)]
    return jax.tree_util.tree_map(lambda *x: np.stack(x), *ps)


def test_single_engagement_is_row_of_the_batch_bitwise():
    """simulate_jit (rerun, simulate) runs the batched program: a sweep row's bits, with or
    without a recorded trajectory, at the native ISA (exact sign: chattering, ill-conditioned)."""
    params = _engagements()
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    cfg = SimConfig.from_duration(1.0, 0.01, random_inputs=True)
    mb, _ = integrate.simulate_batch(keys, params, cfg)       # 3 rows (a remainder of 16 lanes)
    for stride in (None, 1):
        c = SimConfig.from_duration(1.0, 0.01, save_stride=stride, random_inputs=True)
        for i in range(3):
            one = jax.tree_util.tree_map(lambda x: x[i], params)
            m, _ = integrate.simulate_jit(keys[i], one, c)
            for k, v in m.items():
                assert np.array_equal(np.asarray(v), np.asarray(mb[k])[i], equal_nan=True), (stride, i, k)


def test_lanes_multiple():
    L = integrate.LANES
    assert [integrate.lanes_multiple(n) for n in (1, L, L + 1)] == [L, L, 2 * L]
    assert integrate.lanes_multiple(7, 2) == 2 * L and integrate.lanes_multiple(1000, 2) == 1024


_FOUR_DEVICES = r"""
import sys, warnings
warnings.simplefilter("ignore")
import jax
from jaxguide import api
assert jax.local_device_count() == 4, jax.devices()
study, out = sys.argv[1:3]
four = api.run_study(study, out=out + "/d4", chunk=5)          # 5 rows -> 4 x 16
one = api.run_study(study, out=out + "/d1", chunk=3, devices=1)
assert four.attrs["run"]["n_devices"] == 4 and one.attrs["run"]["n_devices"] == 1
assert four.equals(one)
print("OK")
"""

SMALL = """
seed = 3
samples = 3
[sim]
tf = 0.5
dt = 0.01
[base]
scenario = "MT"
plant = "uncertain"
[target]
family = "random_accel"
body_amax = [0.0, 1.0, 1.0]
body_hold = 0.2
[grid]
K2 = [2.0, 30.0]
"""


def test_four_host_devices_on_two_cores_bitwise(tmp_path):
    """More host devices than cores: the chunk split over 4 devices gives the 1-device bits."""
    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    assert "OK" in _run(_FOUR_DEVICES, env=env, args=(f, tmp_path))
    assert (tmp_path / "d4/results.parquet").read_bytes() == (tmp_path / "d1/results.parquet").read_bytes()


def test_cli_compile_cache_written_and_opt_out(tmp_path, monkeypatch):
    """The CLI (not the library) fills the cache directory; JAXGUIDE_COMPILE_CACHE=0 turns it off."""
    from jaxguide import cli

    f = tmp_path / "s.toml"
    f.write_text(SMALL)
    code = "import sys; from jaxguide import cli; sys.exit(cli.main(sys.argv[1:]))"
    env = dict(os.environ, JAXGUIDE_COMPILE_CACHE=str(tmp_path / "cache"), PYTHONWARNINGS="ignore")
    _run(code, env=env, args=("sweep", f, "--out", tmp_path / "a"))
    assert any((tmp_path / "cache").iterdir())
    for off in ("0", "off"):                                 # off, not a directory named "0"
        monkeypatch.setenv("JAXGUIDE_COMPILE_CACHE", off)
        assert cli.compile_cache_dir() is None
    monkeypatch.setenv("JAXGUIDE_COMPILE_CACHE", "off")
    assert cli.compile_cache_dir() is None
    monkeypatch.delenv("JAXGUIDE_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cli.compile_cache_dir() == str(tmp_path / "xdg" / "jaxguide" / "jax")


def test_cli_cache_setting_is_not_taken_for_the_users_own(tmp_path):
    """Before JAX is imported the CLI sets the cache through JAX_COMPILATION_CACHE_DIR; a second
    command in the same process must still see it as the CLI's, not as the user's own (which
    would turn the cache off)."""
    code = ("import os, sys; from jaxguide import cli; "
            "os.environ.pop('JAX_COMPILATION_CACHE_DIR', None); "
            f"os.environ['JAXGUIDE_COMPILE_CACHE'] = {str(tmp_path)!r}; "
            "cli._enable_compile_cache(); "
            "print('jax' in sys.modules, os.environ['JAX_COMPILATION_CACHE_DIR'], cli.compile_cache_dir()); "
            "os.environ['JAX_COMPILATION_CACHE_DIR'] = '/elsewhere'; print(cli.compile_cache_dir())")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.split() == ["False", str(tmp_path), str(tmp_path), "None"], r.stdout + r.stderr


def test_gpu_script_cpu_dry_run(tmp_path):
    """benchmarks/gpu.sh at tiny sizes on the CPU (no install, no GPU): the table is written."""
    env = dict(os.environ, JAXGUIDE_GPU_DRY_RUN="1", PYTHON=sys.executable,
               JAXGUIDE_BENCH_OUT=str(tmp_path), JAXGUIDE_COMPILE_CACHE=str(tmp_path / "cache"))
    r = subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu.sh")], env=env, cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:])
    md = (tmp_path / "throughput_gpu.md").read_text()
    assert "jaxguide" in md and (tmp_path / "throughput_gpu.csv").stat().st_size > 0
