"""Fixtures for tests and benchmarks (not used by the stages): scenes with known answers."""
