"""Coverage of each interval method by simulation (the figures of the verdicts issue).

    python -m benchmarks.interval_coverage

Runs the coverage experiment of tests/test_intervals.py (n = 200, d = 3, R = 10 replicates,
1000 repetitions) for every design and prints two-sided / one-sided coverage of p.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import test_intervals as ti  # noqa: E402

for kind, R, name in (("random", 1, "corner"), ("lhs", ti.R, "corner"), ("sobol", ti.R, "corner"),
                      ("lhs", ti.R, "axis")):
    for p in (0.05, 0.3):
        two, one, width, methods = ti._coverage(kind, R, name, p)
        print(f"{kind:6s} R={R:2d} {name:6s} p={p}: two-sided {two:.3f} one-sided {one:.3f} "
              f"width {width:.4f} methods {sorted(methods)}")
