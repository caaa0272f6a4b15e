"""The example notebooks: stripped in git, in sync with their generator, and runnable.

Each notebook is executed top to bottom with nbclient in a real IPython kernel at the
reduced sizes of ``JAXGUIDE_NB_QUICK=1``; any cell error fails the test.  The kernel is
this interpreter: a kernelspec pointing at ``sys.executable`` is written to a temporary
Jupyter data directory (put first on ``JUPYTER_PATH``), so the test needs nothing but
``pip install -e .[test]`` (ipykernel) — no ``ipykernel install``, no user-level state.
The full-size runs are marked ``slow``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = Path(__file__).resolve().parents[1]
NB_DIR = ROOT / "notebooks"
NOTEBOOKS = ("01_reproduce_paper.ipynb", "02_gain_tuning.ipynb", "03_safety_report.ipynb")
KERNEL = "jaxguide-test-python"


def _generator():
    spec = importlib.util.spec_from_file_location("make_notebooks", NB_DIR / "make_notebooks.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """A kernelspec for this interpreter on JUPYTER_PATH (restored afterwards)."""
    data = tmp_path_factory.mktemp("jupyter_data")
    kdir = data / "kernels" / KERNEL
    kdir.mkdir(parents=True)
    (kdir / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "jaxguide test (this interpreter)", "language": "python",
    }))
    old = {k: os.environ.get(k) for k in ("JUPYTER_PATH", "JAXGUIDE_NB_QUICK", "JAXGUIDE_NB_OUT")}
    os.environ["JUPYTER_PATH"] = os.pathsep.join(filter(None, [str(data), old["JUPYTER_PATH"]]))
    yield data
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def _execute(name: str, workdir: Path, quick: bool):
    os.environ["JAXGUIDE_NB_QUICK"] = "1" if quick else "0"
    os.environ["JAXGUIDE_NB_OUT"] = str(workdir / "out")
    nb = nbformat.read(NB_DIR / name, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name=KERNEL, allow_errors=False,
                                     resources={"metadata": {"path": str(workdir)}})
    client.execute()
    return nb


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebooks_have_no_outputs(name):
    nb = nbformat.read(NB_DIR / name, as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, name
    assert "widgets" not in nb.metadata


def test_notebooks_match_their_generator(tmp_path):
    gen = _generator()
    assert gen.main(tmp_path) == 0
    for name in NOTEBOOKS:
        want = nbformat.read(tmp_path / name, as_version=4)
        have = nbformat.read(NB_DIR / name, as_version=4)
        assert [c.source for c in have.cells] == [c.source for c in want.cells], (
            f"{name} differs from notebooks/make_notebooks.py; re-run the generator")


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebooks_cite_only_what_is_in_the_repository(name):
    """Every repository path a notebook names exists; no absolute path outside it."""
    text = "\n".join(c.source for c in nbformat.read(NB_DIR / name, as_version=4).cells)
    cited = set(re.findall(r"(?<![\w/])((?:docs|studies|notebooks|benchmarks|jaxguide|tests)"
                           r"/[\w./-]*\w)", text))
    for path in cited:
        assert (ROOT / path).exists(), f"{name} cites {path}, which is not in the repository"
    assert not re.search(r"(?<![\w.])/(?:work|tmp|home|root|Users)/", text), name


def test_grid_dataset_has_the_grid_axes_as_dimensions():
    """api.grid_dataset (notebook 02's ds.failure_rate.plot()) is grid_view, labelled."""
    from jaxguide import api

    rng = np.random.default_rng(0)
    K1, K2 = np.meshgrid([0.002, 0.011], [1.0, 6.0, 30.0], indexing="ij")
    n = 5
    df = pd.DataFrame({"id": np.arange(6 * n), "cell": np.repeat(np.arange(6), n),
                       "grid.K1": np.repeat(K1.ravel(), n), "grid.K2": np.repeat(K2.ravel(), n),
                       "violated": rng.random(6 * n) < 0.3, "nonfinite": False,
                       "margin_min": rng.normal(1, 1, 6 * n), "eps_ss": 0.1, "effort": 1.0,
                       "a": 5.0, "b": 15.0, "ss_bound_holds": True,
                       "ss_bound_corrected_holds": True})
    df["status"] = np.where(df.violated, "violated", "ok")
    view, ds = api.grid_view(df), api.grid_dataset(df)
    assert ds.failure_rate.dims == ("K1", "K2") and ds.sizes == {"K1": 2, "K2": 3}
    for _, row in view.iterrows():
        cell = ds.sel(K1=row.K1, K2=row.K2)
        assert float(cell.failure_rate) == row.failure_rate and int(cell.n) == row.n


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_quick(name, kernel_env, tmp_path):
    nb = _execute(name, tmp_path, quick=True)
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors
    # no raw warning (a source path and the warning class) in any output
    streams = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.outputs if o.output_type == "stream")
    assert not re.search(r"\.py:\d+: \w*Warning", streams), streams[:500]
    # no tqdm widget warning (IProgress without ipywidgets): the notebooks use a text bar
    assert "IProgress" not in streams and "TqdmWarning" not in streams, streams[:500]
    assert any(o.output_type in ("display_data", "execute_result") and "image/png" in o.get("data", {})
               for c in nb.cells if c.cell_type == "code" for o in c.outputs), "no figure shown"
    out = tmp_path / "out"
    if name.startswith("01"):
        assert (out / "01_reproduce_paper" / "errata_barrier.png").is_file()
    if name.startswith("03"):
        assert (out / "03_safety_report" / "report" / "report.html").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_full_size(name, kernel_env, tmp_path):
    _execute(name, tmp_path, quick=False)
