"""Throughput benchmarks of jaxguide against peer implementations (not installed; run from the repo root)."""
