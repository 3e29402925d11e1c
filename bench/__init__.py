"""Benchmark scripts for the maskgrasp service; `python -m bench.load --help` for the load generator."""
