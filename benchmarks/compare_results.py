"""Compare two sweeps' results.parquet bit for bit (a refactor must not change a number).

    python -m benchmarks.compare_results RUN_DIR_A RUN_DIR_B
    python -m benchmarks.compare_results --rev 6e127ec studies/autopilot_lag.toml

The second form runs the study twice, once with the package as it was at git
revision REV (checked out into a temporary worktree) and once with the
working tree, then compares.  Exit status 0 when every column is bitwise
equal (NaN equal to NaN), 1 otherwise, with the differing columns listed.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd


def differing_columns(a: pd.DataFrame, b: pd.DataFrame) -> list[str]:
    """Columns whose values differ in any bit (NaN == NaN); a column in only one of the two is
    listed as ``+name`` (only in B: added) or ``-name`` (only in A), the shared ones compared."""
    if len(a) != len(b):
        return ["<row count>"]
    out = [f"-{c}" for c in a.columns if c not in b] + [f"+{c}" for c in b.columns if c not in a]
    for c in (c for c in a.columns if c in b):
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if x.dtype.kind == "f":
            same = np.array_equal(x.view(np.uint8), y.view(np.uint8)) if x.dtype == y.dtype else False
        else:
            same = bool((pd.Series(x) == pd.Series(y)).all()) and x.dtype == y.dtype
        if not same:
            out.append(c)
    return out


def _sweep(study: str, out: Path, tree: Path) -> Path:
    """Run ``jaxguide sweep`` with the package found in ``tree``."""
    code = ("import sys; from jaxguide.cli import main; "
            f"sys.exit(main(['sweep', {study!r}, '--out', {str(out)!r}]))")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=tree,
                   env=dict(os.environ, PYTHONPATH=str(tree)), stdout=subprocess.DEVNULL)
    return out / "results.parquet"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", help="run directory A, or with --rev the study file")
    ap.add_argument("b", nargs="?", help="run directory B")
    ap.add_argument("--rev", help="git revision to compare the working tree against")
    args = ap.parse_args(argv)
    if args.rev:
        repo = Path(__file__).resolve().parents[1]
        study = str(Path(args.a).resolve())
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            subprocess.run(["git", "-C", str(repo), "worktree", "add", "--detach", str(tmp / "old"),
                            args.rev], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                pa = _sweep(study, tmp / "a", tmp / "old")
                pb = _sweep(study, tmp / "b", repo)
                return _report(pd.read_parquet(pa), pd.read_parquet(pb), f"{args.rev} vs working tree")
            finally:
                subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tmp / "old")],
                               check=False)
    pa, pb = Path(args.a) / "results.parquet", Path(args.b) / "results.parquet"
    return _report(pd.read_parquet(pa), pd.read_parquet(pb), f"{args.a} vs {args.b}")


def _report(a: pd.DataFrame, b: pd.DataFrame, label: str) -> int:
    bad = differing_columns(a, b)
    if bad:
        print(f"{label}: {len(bad)} of {a.shape[1]} columns differ: {', '.join(bad)}")
        return 1
    print(f"{label}: bitwise identical ({a.shape[0]} engagements x {a.shape[1]} columns)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
