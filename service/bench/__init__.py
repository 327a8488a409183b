"""Benchmarks: commands that print tables (median, p95, p99) and JSON. Tests never time things."""
