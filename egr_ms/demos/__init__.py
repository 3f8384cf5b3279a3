"""Demonstrations: scripted experts, collection into HDF5, the training loader, and the curated benchmark.

``load_benchmark()`` returns the benchmark's segments (the one shipped in ``egr_ms/benchmark/`` by default);
``restore(env, segment)`` puts an env into a segment's first frame.
"""

from egr_ms.demos.benchmark import BenchmarkSegment, load_benchmark, restore

__all__ = ["BenchmarkSegment", "load_benchmark", "restore"]
