"""The curated benchmark: skill segments with their start snapshots, sensor labels and regimes.

``load_benchmark()`` returns the segments shipped in the package (``egr_ms/benchmark/``: ``benchmark.json`` +
``snapshots.h5``), which ``python -m egr_ms.collect curate`` regenerates from evaluation demonstrations. A segment
is a ``BenchmarkSegment``; ``restore(env, seg)`` puts an env into the segment's first frame (reset with the
episode's seed, then the snapshot), and ``seg.actions`` holds the demonstration's actions from the segment start
on (for Suite 1's ground-truth chunks: replaying them from the snapshot reproduces the demo's frames).

Rollouts succeed when the task's own ``segment_success(k)`` criterion holds (``info["segment"]`` passes k)
within ``budget`` control steps.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np

from egr_ms import layout

SCHEMA = "egr-ms-benchmark"
SCHEMA_VERSION = 2  # 2: each segment's phase
PACKAGE_DIR = Path(__file__).resolve().parent.parent / "benchmark"
CHUNK_MAX = 32  # actions kept past a segment's end: enough for the paper's action horizon
TOUCH_TASKS = ("EGR-BoardCrack-v0", "EGR-RodCode-v0")  # the vision-tactile platform's counterparts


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
        from egr_ms.demos.trajectory import read_tree

        with h5py.File(self.snapshots_path, "r") as f:
            return read_tree(self._group(f)["state"])


def state_tensors(state: dict, batch: int = 1) -> dict:
    """A snapshot as the batched torch tensors ``set_state_dict`` takes (repeated ``batch`` times)."""
    import torch

    return {k: state_tensors(v, batch) if isinstance(v, dict) else
            torch.as_tensor(np.asarray(v))[None].repeat(batch, *([1] * np.ndim(v))) for k, v in state.items()}


def restore(env, seg: BenchmarkSegment) -> dict:
    """Reset ``env`` (unwrapped, one scene) with the episode's seed and restore the segment's first frame;
    returns its observation. The reset rebuilds the scene (``egr_ms.envs.fresh_reset``)."""
    from egr_ms.envs import fresh_reset

    fresh_reset(env, seg.seed)
    env.set_state_dict(state_tensors(seg.state(), env.num_envs))
    return env.get_obs()


def _segment_kind(task: str, skill: str) -> str:
    return "touch" if task in TOUCH_TASKS else skill


def build(data: Path, out: Path) -> dict:
    """Curate every segment of every episode under ``data``; write ``out/benchmark.json`` + ``snapshots.h5``."""
    from tqdm import tqdm

    from egr_ms.demos import curate
    from egr_ms.demos import trajectory as tj
    from egr_ms.demos.dataset import find_episodes
    from egr_ms.fileio import atomic_path, write_json

    episodes = find_episodes(data)
    segments, passed_rows, states = [], [], {}
    for task, seed, json_path in tqdm(episodes, desc="curate", unit="ep"):
        meta = tj.read_meta(json_path)["episodes"][0]
        g = tj.open_h5(json_path.with_suffix(".h5"), seed)
        try:
            E, G, actions = g["evidence"][:], g["gate"][:], g["actions"][:]
            contact_id = g["obs/extra/tactile_contact_id"][:]
            for s in meta["segments"]:
                kind = _segment_kind(task, s["skill"])
                frames = slice(s["start"], s["end"])
                on_task = np.isin(contact_id[frames], s["focal_ids"] + s["interaction_ids"])
                passed, useless = curate.classify(kind, E[frames], G[frames], on_task)
                passed_rows.append((kind, passed))
                if not curate.is_kept(kind, passed):
                    continue
                mean_e = E[frames].mean(0)
                seg = BenchmarkSegment(
                    id=f"{task}_s{seed}_k{s['index']}", task=task, seed=seed, index=s["index"], name=s["name"],
                    skill=s["skill"], kind=kind, instruction=meta["instruction"], start=s["start"],
                    length=s["end"] - s["start"], budget=max(s["budget"], int(np.ceil(1.5 * (s["end"] - s["start"])))),
                    arm=s["arm"], relevant_dims=s["relevant_dims"], focal_ids=s["focal_ids"],
                    interaction_ids=s["interaction_ids"],
                    useful=[m for m, u in zip(layout.SENSORS, useless, strict=True) if not u],
                    useless=[m for m, u in zip(layout.SENSORS, useless, strict=True) if u],
                    mean_evidence={m: round(float(e), 4) for m, e in zip(layout.SENSORS, mean_e, strict=True)},
                    regimes=curate.regime_sensors(kind, useless, mean_e), phase=segment_phase(kind, s))
                segments.append(seg)
                states[seg.id] = (tj.read_tree(g["env_states"], s["start"]),
                                  actions[s["start"]: min(len(actions), s["end"] + CHUNK_MAX - 1)])
        finally:
            g.file.close()
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "snapshots.h5") as tmp:
        with h5py.File(tmp, "w") as f:
            for sid, (state, acts) in states.items():
                grp = f.create_group(sid)
                tj.write_tree(grp.create_group("state"), state)
                grp.create_dataset("actions", data=acts)
    counts = curate.funnel(passed_rows)
    vision_tasks = sorted({t for t, _, _ in episodes if t not in TOUCH_TASKS})
    seeds = {t: sorted({s for tt, s, _ in episodes if tt == t}) for t in sorted({t for t, _, _ in episodes})}
    write_json(out / "benchmark.json", dict(
        schema=dict(name=SCHEMA, version=SCHEMA_VERSION), curation=asdict(curate.DEFAULT), source=str(data),
        episode_seeds=seeds, funnel=counts,
        segments=[{k: v for k, v in asdict(s).items() if k != "snapshots_path"} for s in segments]))
    for s in segments:
        s.snapshots_path = str(out / "snapshots.h5")
    return dict(segments=segments, funnel=counts, vision_tasks=len(vision_tasks), episodes=len(episodes))


def segment_phase(kind: str, segment: dict) -> str | None:
    """A MAN-kind segment's phase from its annotation: "in_contact" when it starts holding or pressing its object,
    "approach" otherwise; None for the other kinds."""
    from egr_ms.demos.trajectory import TrajectoryError

    if kind != "MAN":
        return None
    if "starts_in_contact" not in segment:
        raise TrajectoryError(f"segment {segment['name']!r} has no starts_in_contact annotation: the episode was "
                              "collected before it existed; recollect the evaluation episodes")
    return "in_contact" if segment["starts_in_contact"] else "approach"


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
