"""Benchmarks (`agile bench ...`, `make bench-*`): measured, not asserted in tests."""
