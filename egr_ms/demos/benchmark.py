"""The curated benchmark: skill segments with their start snapshots, sensor labels and regimes.

``load_benchmark()`` returns the segments shipped in the package (``egr_ms/benchmark/``: ``benchmark.json`` +
``snapshots.h5``), which ``python -m egr_ms.collect curate`` regenerates from evaluation demonstrations
(``demos.curate.build``). A segment is a ``BenchmarkSegment``; ``egr_ms.envs.restore(env, seg)`` puts an env into
the segment's first frame (reset with the episode's seed, then the snapshot), and ``seg.actions`` holds the
demonstration's actions from the segment start on (for Suite 1's ground-truth chunks: replaying them from the
snapshot reproduces the demo's frames). Reading a benchmark imports no simulator.

Rollouts succeed when the task's own ``segment_success(k)`` criterion holds (``info["segment"]`` passes k)
within ``budget`` control steps.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from egr_ms.demos import trajectory as tj

SCHEMA = "egr-ms-benchmark"
SCHEMA_VERSION = 2  # 2: each segment's phase
PACKAGE_DIR = Path(__file__).resolve().parent.parent / "benchmark"
CHUNK_MAX = 32  # actions kept past a segment's end: enough for the paper's action horizon


@dataclass
class BenchmarkSegment:
    """One kept segment (data only; ``actions`` and ``state`` are read from ``snapshots.h5`` on demand)."""

    id: str
    task: str
    seed: int  # the evaluation episode's seed (disjoint from the training demonstrations')
    index: int  # segment index in the task: success when info["segment"] > index
    name: str
    skill: str  # NAV or MAN
    kind: str  # NAV, MAN or touch
    instruction: str
    start: int  # frame of the snapshot in the source episode
    length: int  # the demonstration's control steps in this segment
    budget: int  # horizon budget of a rollout, control steps
    arm: str | None
    relevant_dims: list[int]
    focal_ids: list[int]
    interaction_ids: list[int]
    useful: list[str]
    useless: list[str]
    mean_evidence: dict[str, float]
    regimes: dict[str, list[str]]  # regime -> the sensors it corrupts
    phase: str | None  # MAN kind: "approach" or "in_contact" (Segment.starts_in_contact); None otherwise
    snapshots_path: str = field(default="", repr=False)

    def _group(self, f: h5py.File) -> h5py.Group:
        return f[self.id]

    @property
    def actions(self) -> np.ndarray:
        """(length + CHUNK_MAX - 1 at most, 12) demo actions from the segment's first frame on."""
        with h5py.File(self.snapshots_path, "r") as f:
            return self._group(f)["actions"][:]

    def state(self) -> dict:
        """The snapshot (nested dict of numpy arrays without a batch axis)."""
        with h5py.File(self.snapshots_path, "r") as f:
            return tj.read_tree(self._group(f)["state"])


def _read_benchmark(path: str | os.PathLike | None) -> tuple[Path, dict]:
    """(folder, checked benchmark.json content) of the benchmark at ``path`` (the package's own for None)."""
    import json

    folder = Path(path) if path is not None else PACKAGE_DIR
    folder = folder.parent if folder.suffix == ".json" else folder
    try:
        data = json.loads((folder / "benchmark.json").read_text())
    except FileNotFoundError as e:
        raise FileNotFoundError(f"no benchmark at {folder}; build one with `python -m egr_ms.collect curate`") from e
    if data.get("schema", {}).get("name") != SCHEMA or data["schema"].get("version") != SCHEMA_VERSION:
        raise ValueError(f"{folder / 'benchmark.json'} is not an egr-ms benchmark of version {SCHEMA_VERSION} "
                         f"(schema {data.get('schema')}); regenerate it with `python -m egr_ms.collect curate`")
    return folder, data


def load_benchmark(path: str | os.PathLike | None = None, kinds: tuple[str, ...] | None = None,
                   tasks: tuple[str, ...] | None = None) -> list[BenchmarkSegment]:
    """The benchmark's segments (the package's own when ``path`` is None), optionally only some kinds / tasks."""
    folder, data = _read_benchmark(path)
    if not (folder / "snapshots.h5").exists():
        raise FileNotFoundError(f"{folder / 'snapshots.h5'} is missing (benchmark.json exists)")
    segs = [BenchmarkSegment(**s, snapshots_path=str(folder / "snapshots.h5")) for s in data["segments"]]
    return [s for s in segs if (kinds is None or s.kind in kinds) and (tasks is None or s.task in tasks)]


def benchmark_seeds(path: str | os.PathLike | None = None) -> dict[str, list[int]]:
    """Per task, the seeds of the episodes the benchmark was curated from (training must not use them)."""
    return _read_benchmark(path)[1]["episode_seeds"]
