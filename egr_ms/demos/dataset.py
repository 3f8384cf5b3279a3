"""PyTorch ``Dataset`` over collected demonstrations: one training sample per control step.

A sample at frame t of an episode (LeRobot's conventions for chunks):

- ``images``: ``{sensor: uint8 (H, W, 3)}`` for the sensors asked for (never segmentation: it only makes evidence);
- ``state`` (S,) float32: ``state_vector`` of the proprio at t;
- ``actions`` (horizon, 12): the chunk t .. t+horizon-1; past the episode's end it repeats the last action and
  ``action_mask`` (horizon,) is False there (the loss ignores those steps);
- ``evidence`` (M,) and ``gate`` (): E_t and G_t of the frame; ``pad_on_task`` (): the pad touches a task object of
  the frame's segment (EGR's contact gate ablation); ``skill``: 0 NAV, 1 MAN (``SKILL_INDEX``);
- ``segment`` (index in the task), ``instruction``, ``task``, ``seed``, ``frame``.

The small per-frame arrays (actions, proprio, evidence, segment index) are read once when the dataset is built.
Images are read per sample from their per-frame (gzip'd) HDF5 chunks, so the dataset holds no pictures in memory;
with ``cache_images`` every episode's frames are instead decoded once, when the dataset is built, into uint8
arrays served from memory (the same bytes: training decodes each frame once, not once per draw; forked DataLoader
workers share the arrays copy-on-write). HDF5 files are opened lazily in each process (DataLoader workers each get
their own handles).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from egr_ms import layout
from egr_ms.choices import choice_error
from egr_ms.demos import trajectory as tj
from egr_ms.env_options import recorded_env_options

SKILL_INDEX = {"NAV": 0, "MAN": 1}
STATE_DIM = 33


def state_vector(agent: dict) -> torch.Tensor:
    """(..., 33) proprio state from ``obs["agent"]`` (numpy or torch, batched or not).

    Joint positions without the base's virtual x / y / yaw joints (17), gripper widths (2) and both tool-centre
    poses in the base frame (14). The base's world pose is left out on purpose: it is odometry a real robot does
    not have, and it would let a policy find work places without looking. The base velocity is left out too: under
    velocity control it is the previous base command, and a policy given it copies it (the copycat shortcut of
    behaviour cloning, Wen et al. 2020). Measured on the quick vanilla policy that had it: swapping the velocity
    between NAV frames made the predicted base command follow the swapped-in velocity (MSE 0.011 to it, 0.269 to
    the label); on a segment's first frame, where the velocity is 0, the policy was worse than a constant, and in
    closed loop it drove straight on at its first command, past every work place (0/28 NAV trials).
    """
    g = {k: torch.as_tensor(np.asarray(v) if not torch.is_tensor(v) else v, dtype=torch.float32)
         for k, v in agent.items() if not isinstance(v, dict)}
    out = torch.cat([g["qpos"][..., 3:], g["gripper_width"], g["left_tcp_pose"], g["right_tcp_pose"]], -1)
    assert out.shape[-1] == STATE_DIM, f"state has {out.shape[-1]} dims, expected {STATE_DIM}: agent obs changed?"
    return out


@dataclass
class Episode:
    """Index entry of one episode: where it is and its small per-frame arrays."""

    task: str
    seed: int
    h5_path: Path
    instruction: str
    language: tuple[str, ...]  # instructions with every word the task's can hold (older demos: none)
    segments: list[dict]
    actions: np.ndarray  # (T, 12)
    state: np.ndarray  # (T+1, S)
    evidence: np.ndarray  # (T+1, M)
    gate: np.ndarray  # (T+1,)
    segment: np.ndarray  # (T+1,)
    pad_on_task: np.ndarray  # (T+1,) bool: the pad touches a task object of its segment (trajectory.pad_on_task)
    env_options: dict = field(default_factory=dict)  # the env options it was recorded with (egr_ms.env_options)

    @property
    def steps(self) -> int:
        return len(self.actions)


@dataclass
class EpisodeActions:
    """An episode's action labels and segment list only (no images, no proprio): what Suite 1's constant baseline
    reads (``eval.baselines``)."""

    task: str
    seed: int
    actions: np.ndarray  # (T, 12)
    segments: list[dict]


def find_episodes(root: str | os.PathLike, tasks: Sequence[str] | None = None,
                  seeds: range | set[int] | None = None) -> list[tuple[str, int, Path]]:
    """(task, seed, json path) of every finished episode under ``root``, filtered by task and seed.

    Task ids are checked against the task folders ``root`` holds (no simulator needed to know them)."""
    root = Path(root)
    if not root.is_dir():
        raise tj.TrajectoryError(f"no demonstration folder {root}; collect one with `python -m egr_ms.collect`")
    task_dirs = sorted(p for p in root.iterdir() if p.is_dir())
    held = [p.name for p in task_dirs]
    asked = f"for tasks {list(tasks) if tasks else 'all'}{'' if seeds is None else f' and seeds {seeds}'}"
    for t in tasks or []:
        if t not in held:
            why = choice_error("task", t, held) if held else f"it holds no task folders ({t} asked for)"
            raise tj.TrajectoryError(f"no episodes under {root} {asked}: {why}")
    out = []
    for task_dir in task_dirs:
        if tasks is not None and task_dir.name not in tasks:
            continue
        out += [(task_dir.name, s, tj.episode_paths(task_dir, s)[1]) for s in tj.list_episodes(task_dir)
                if seeds is None or s in seeds]
    if not out:
        raise tj.TrajectoryError(f"no episodes under {root} {asked}")
    return out


def read_episode_meta(task: str, seed: int, json_path: Path) -> dict:
    """The episode's entry of its checked JSON (``trajectory.read_meta``), which must be an episode of ``task``."""
    return _checked_meta(task, json_path)["episodes"][0]


def _checked_meta(task: str, json_path: Path) -> dict:
    meta = tj.read_meta(json_path)
    if meta["env_info"]["env_id"] != task:
        raise tj.TrajectoryError(f"{json_path} is an episode of {meta['env_info']['env_id']}, found under {task}/")
    return meta


def load_episode(task: str, seed: int, json_path: Path) -> Episode:
    """Read an episode's metadata and small per-frame arrays (not its images)."""
    meta = _checked_meta(task, json_path)
    ep, options = meta["episodes"][0], recorded_env_options(meta)
    with tj.reading(json_path.with_suffix(".h5"), seed) as g:
        agent = tj.read_tree(g["obs/agent"])
        segment, contact_id = g["segment"][:], g["obs/extra/tactile_contact_id"][:]
        on_task = np.zeros(len(segment), dtype=bool)
        for k, s in enumerate(ep["segments"]):
            frames = segment == k
            on_task[frames] = tj.pad_on_task(contact_id[frames], s)
        return Episode(task=task, seed=seed, h5_path=json_path.with_suffix(".h5"), instruction=ep["instruction"],
                       language=tuple(ep.get("language", ())), segments=ep["segments"],
                       actions=g[tj.label_key(g)][:], state=state_vector(agent).numpy(), evidence=g["evidence"][:],
                       gate=g["gate"][:], segment=segment, pad_on_task=on_task, env_options=options)


def load_actions(task: str, seed: int, json_path: Path) -> EpisodeActions:
    """Read an episode's action labels (``trajectory.label_key``) and segments only: fast, no images or proprio."""
    ep = read_episode_meta(task, seed, json_path)
    with tj.reading(json_path.with_suffix(".h5"), seed) as g:
        return EpisodeActions(task, seed, g[tj.label_key(g)][:], ep["segments"])


def read_episode_images(ep: Episode, sensors: Sequence[str] = layout.SENSORS) -> dict[str, np.ndarray]:
    """{sensor: uint8 (T, H, W, 3)} the frames of ``ep`` that have an action, decoded from its HDF5."""
    with tj.reading(ep.h5_path, ep.seed) as g:
        return {s: g[f"obs/sensor_data/{s}/rgb"][: ep.steps] for s in sensors}


class DemoDataset(torch.utils.data.Dataset):
    """Training samples from the episodes under ``root`` (optionally only some tasks / seeds).

    cache_images: decode every frame of the asked-for sensors into memory now (``cache_bytes`` of uint8; or later
    with ``cache_images()``).
    """

    def __init__(self, root: str | os.PathLike, horizon: int = 16, tasks: Sequence[str] | None = None,
                 seeds: range | set[int] | None = None, sensors: tuple[str, ...] = layout.SENSORS,
                 cache_images: bool = False):
        unknown = [s for s in sensors if s not in layout.SENSORS]
        if unknown:
            raise ValueError(f"unknown sensors {unknown}; choose from {', '.join(layout.SENSORS)}")
        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}")
        self.root, self.horizon, self.sensors = Path(root), horizon, tuple(sensors)
        self.episodes = [load_episode(*e) for e in find_episodes(root, tasks, seeds)]
        self.index = np.array([(i, t) for i, ep in enumerate(self.episodes) for t in range(ep.steps)], dtype=np.int64)
        self._files: dict[int, object] = {}  # episode index -> open h5 group (per process)
        # episode index -> {sensor: uint8 (steps, H, W, 3)}, the frames that have an action (the samples' frames)
        self._images: list[dict[str, np.ndarray]] | None = None
        if cache_images:
            self.cache_images()

    def cache_images(self) -> None:
        """Decode every episode's frames into memory now; later samples are served from there."""
        if self._images is None:
            self._images = [read_episode_images(ep, self.sensors) for ep in self.episodes]

    @property
    def cache_bytes(self) -> int:
        """Bytes of decoded frames held in memory (0 without ``cache_images``)."""
        return sum(a.nbytes for ep in self._images or [] for a in ep.values())

    def __len__(self) -> int:
        return len(self.index)

    def _group(self, i: int):
        if i not in self._files:
            ep = self.episodes[i]
            self._files[i] = tj.open_h5(ep.h5_path, ep.seed)
        return self._files[i]

    def __getitem__(self, k: int) -> dict:
        i, t = (int(x) for x in self.index[k])
        ep = self.episodes[i]
        idx = np.minimum(np.arange(t, t + self.horizon), ep.steps - 1)
        seg = int(ep.segment[t])
        if self._images is not None:  # a copy: a caller writing into its sample must not change the cache
            images = {s: torch.from_numpy(self._images[i][s][t].copy()) for s in self.sensors}
        else:
            g = self._group(i)
            images = {s: torch.from_numpy(g[f"obs/sensor_data/{s}/rgb"][t]) for s in self.sensors}
        return dict(images=images,
                    state=torch.from_numpy(ep.state[t]), actions=torch.from_numpy(ep.actions[idx]),
                    action_mask=torch.from_numpy(np.arange(t, t + self.horizon) < ep.steps),
                    evidence=torch.from_numpy(ep.evidence[t, [layout.SENSORS.index(s) for s in self.sensors]]),
                    gate=torch.tensor(bool(ep.gate[t])), pad_on_task=torch.tensor(bool(ep.pad_on_task[t])),
                    skill=SKILL_INDEX[ep.segments[seg]["skill"]],
                    segment=seg, instruction=ep.instruction, task=ep.task, seed=ep.seed, frame=t)

    def segment_types(self) -> np.ndarray:
        """(N,) an id of each sample's segment type, (task, segment name): the groups of balanced sampling."""
        names = [[f"{ep.task}/{s['name']}" for s in ep.segments] for ep in self.episodes]
        kinds = {k: j for j, k in enumerate(sorted({k for row in names for k in row}))}
        return np.array([kinds[names[i][int(self.episodes[i].segment[t])]] for i, t in self.index], dtype=np.int64)

    def all_actions(self) -> np.ndarray:
        """(N, 12) every action of the dataset (for fitting normalisation)."""
        return np.concatenate([ep.actions for ep in self.episodes])

    def all_states(self) -> np.ndarray:
        """(N, S) the state at every frame that has an action."""
        return np.concatenate([ep.state[:-1] for ep in self.episodes])

    def env_options(self) -> dict:
        """The env options every episode was recorded with; data that mixes several is refused."""
        seen = {json.dumps(ep.env_options, sort_keys=True) for ep in self.episodes}
        if len(seen) > 1:
            raise tj.TrajectoryError(f"the episodes under {self.root} were recorded with different env options "
                                     f"({', '.join(sorted(seen))}): train on one kind at a time")
        return json.loads(seen.pop())

    def instructions(self) -> list[str]:
        return sorted({ep.instruction for ep in self.episodes})

    def language(self) -> list[str]:
        """Instructions holding every word the data's tasks can give, beyond those its episodes drew."""
        return sorted({t for ep in self.episodes for t in ep.language})

    def __getstate__(self):  # h5py handles do not pickle: workers reopen their own
        return {**self.__dict__, "_files": {}}
