"""Analysis: statistics, per-cell aggregation, plots, worst-case search, rerun, the safety report."""
