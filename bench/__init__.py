"""Benchmarks (``make bench``): results go to BENCHMARKS.md and bench/results/*.json."""
