"""Test harness shared by the tests and the benchmarks: real processes on loopback (``procs``), the
arm-stream recorder (``e2e_helpers``), the fake planner, bad-request generators (``fuzzlib``) and
randomized safety-invariant cases (``invariant_cases``). Not part of the product; it imports the
product, never ``tests``, so that ``bench`` needs nothing from ``tests``."""
