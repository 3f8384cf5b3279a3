"""Demonstrations: scripted experts, collection into HDF5, the training loader, and the curated benchmark.

``load_benchmark()`` returns the benchmark's segments (the one shipped in ``egr_ms/benchmark/`` by default);
``egr_ms.envs.restore(env, segment)`` puts an env into a segment's first frame. The reading side (``trajectory``,
``dataset``, ``benchmark``) imports no simulator; collection, curation and the experts do.
"""

from egr_ms.demos.benchmark import BenchmarkSegment, load_benchmark

__all__ = ["BenchmarkSegment", "load_benchmark"]
