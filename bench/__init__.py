"""Benchmarks (`make bench`): each module writes its table to bench/<name>.md and .json."""
