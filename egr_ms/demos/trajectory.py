"""The demonstration file format: ManiSkill's trajectory layout, one episode per file pair, plus EGR's annotations.

A collection folder holds one sub-folder per task; each kept episode is a pair ``traj_<seed>.h5`` +
``traj_<seed>.json`` readable by ManiSkill's own tools (``mani_skill.trajectory.replay_trajectory`` treats it
as a trajectory file with one episode, ``episode_id`` = the seed). One episode per file is what makes collection
crash-safe: each pair is written to temporaries and renamed into place (the ``.json`` last), so a finished episode
is exactly a pair whose ``.json`` exists, and a killed run leaves nothing half-written. Schema version
``SCHEMA_VERSION``; every field is below.

HDF5 group ``traj_<seed>`` (T = control steps, frames 0..T are the observations before each action and after
the last one):

- ``obs/agent/*`` (T+1, ...) proprio, ``obs/extra/*`` (T+1,) tactile contact flags,
  ``obs/sensor_data/<sensor>/{rgb,segmentation}`` (T+1, H, W, C): images, gzip, one chunk per frame;
- ``actions`` (T, 12), ``rewards``, ``success``, ``terminated``, ``truncated`` (T,) as ManiSkill writes them;
  with action noise (DART) also ``expert_actions`` (T, 12), the expert's clean command at each frame (``label_key``);
- ``env_states/...`` (T+1, ...): the full snapshot of every frame (actors, articulations, controller targets and
  the task's bookkeeping under ``task/``), restorable with ``env.set_state_dict``;
- EGR extension, per frame (T+1, ...): ``evidence`` (M = 4, over ``layout.SENSORS``), ``gate``, ``focal_area``
  and ``inter_area`` (3 cameras, raw pixel fractions), ``contact`` (tactile contact with anything), ``segment``
  (index of the segment the frame belongs to; ``len(segments)`` after the last one is done).

The ``.json`` (ManiSkill's ``env_info`` + ``episodes`` list) adds ``egr_schema`` and, per episode,
``instruction`` and ``segments``: name, skill, start and end frame (the segment's actions are start..end-1 and
frame ``end`` is where it is done), focal / interaction segmentation ids, active arm, relevant action dims,
tactile regime and horizon budget.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterator
from pathlib import Path

import h5py
import numpy as np

SCHEMA = "egr-ms-trajectory"
SCHEMA_VERSION = 1
IMAGE_KEYS = ("rgb", "segmentation")  # obs/sensor_data fields kept (camera parameters are not)


def label_key(group: h5py.Group) -> str:
    """The actions a policy learns from an episode's group: ``expert_actions``, the expert's clean commands, where
    the episode was collected with action noise (DART, ``demos.collect``: ``actions`` then holds the perturbed,
    executed ones, which ManiSkill's replay needs), else ``actions``."""
    return "expert_actions" if "expert_actions" in group else "actions"


class TrajectoryError(ValueError):
    """A trajectory file is missing, corrupt, foreign (not written by egr-ms) or from another schema version."""


def episode_paths(task_dir: str | os.PathLike, seed: int) -> tuple[Path, Path]:
    """The (``.h5``, ``.json``) pair of one episode."""
    stem = Path(task_dir) / f"traj_{seed}"
    return stem.with_suffix(".h5"), stem.with_suffix(".json")


def write_tree(group: h5py.Group, tree: dict) -> None:
    """Write a nested dict of arrays; image arrays (4-d) get gzip with one chunk per frame (random access)."""
    for key, value in tree.items():
        if isinstance(value, dict):
            write_tree(group.create_group(key), value)
            continue
        value = np.asarray(value)
        if value.dtype == np.bool_:
            group.create_dataset(key, data=value)
        elif value.ndim == 4:
            group.create_dataset(key, data=value, chunks=(1, *value.shape[1:]), compression="gzip",
                                 compression_opts=4)
        else:
            group.create_dataset(key, data=value)


def read_tree(group: h5py.Group, index=()) -> dict:
    """Read a nested group back as a dict of numpy arrays, each indexed by ``index`` (default: all of it)."""
    return {k: read_tree(v, index) if isinstance(v, h5py.Group) else v[index] for k, v in group.items()}


def write_episode(task_dir: str | os.PathLike, seed: int, arrays: dict, meta: dict, env_info: dict) -> Path:
    """Write one episode atomically: ``arrays`` is the ``traj_<seed>`` group's content (nested dict of arrays),
    ``meta`` its entry in the JSON's ``episodes`` list, ``env_info`` ManiSkill's env_info. Returns the ``.json``."""
    from egr_ms.fileio import atomic_path, write_json

    h5_path, json_path = episode_paths(task_dir, seed)
    with atomic_path(h5_path) as tmp:
        with h5py.File(tmp, "w") as f:
            write_tree(f.create_group(f"traj_{seed}"), arrays)
    episode = dict(episode_id=seed, episode_seed=seed, reset_kwargs=dict(seed=seed), **meta)
    return write_json(json_path, dict(egr_schema=dict(name=SCHEMA, version=SCHEMA_VERSION), env_info=env_info,
                                      episodes=[episode]))


def read_meta(json_path: str | os.PathLike) -> dict:
    """The episode JSON, checked: a clear ``TrajectoryError`` when it is missing, corrupt, foreign or another
    version, or when its ``.h5`` is missing."""
    json_path = Path(json_path)
    try:
        meta = json.loads(json_path.read_text())
    except FileNotFoundError as e:
        raise TrajectoryError(f"missing trajectory metadata {json_path}") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise TrajectoryError(f"corrupt trajectory metadata {json_path} ({e}); delete it to re-collect") from e
    schema = meta.get("egr_schema") if isinstance(meta, dict) else None
    if not isinstance(schema, dict) or schema.get("name") != SCHEMA:
        raise TrajectoryError(f"{json_path} is not an egr-ms trajectory (no egr_schema {SCHEMA!r}); it may come from "
                              "ManiSkill's RecordEpisode, which lacks the evidence and segment annotations")
    if schema.get("version") != SCHEMA_VERSION:
        raise TrajectoryError(f"{json_path} has schema version {schema.get('version')}, this egr-ms reads version "
                              f"{SCHEMA_VERSION}; re-collect it with `python -m egr_ms.collect`")
    if len(meta.get("episodes", [])) != 1:
        raise TrajectoryError(f"{json_path}: expected exactly one episode, found {len(meta.get('episodes', []))}")
    if not json_path.with_suffix(".h5").exists():
        raise TrajectoryError(f"{json_path.with_suffix('.h5')} is missing (its metadata {json_path.name} exists)")
    return meta


def pad_on_task(contact_id: np.ndarray, segment: dict) -> np.ndarray:
    """(T,) bool: the pad's contact (``obs/extra/tactile_contact_id``, -1 for none) is one of ``segment``'s task
    objects, its focal or interaction actors (curation's touch filter T1, and EGR's contact gate ablation)."""
    return np.isin(contact_id, list(segment["focal_ids"]) + list(segment["interaction_ids"]))


def open_h5(h5_path: str | os.PathLike, seed: int) -> h5py.Group:
    """Open an episode's ``traj_<seed>`` group read-only, with a clear error for a corrupt or foreign file."""
    try:
        f = h5py.File(h5_path, "r")
    except OSError as e:
        raise TrajectoryError(f"corrupt or unreadable HDF5 file {h5_path} ({e}); delete it and its .json to "
                              "re-collect") from e
    if f"traj_{seed}" not in f:
        f.close()
        raise TrajectoryError(f"{h5_path} has no group traj_{seed} (found {list(f.keys())[:5]})")
    return f[f"traj_{seed}"]


class _NamedGroup:
    """An episode group whose missing members raise a ``TrajectoryError`` naming the file and the member (h5py's
    own KeyError names neither); everything else is the h5py group's."""

    def __init__(self, group: h5py.Group, path: str | os.PathLike):
        self._group, self._path = group, path

    def __getitem__(self, key: str):
        try:
            return self._group[key]
        except KeyError as e:
            raise TrajectoryError(f"{self._path} lacks {self._group.name}/{key} (schema {SCHEMA_VERSION}); "
                                  "re-collect it with this version") from e

    def __contains__(self, key: str) -> bool:
        return key in self._group

    def __getattr__(self, name: str):
        return getattr(self._group, name)


@contextlib.contextmanager
def reading(h5_path: str | os.PathLike, seed: int) -> Iterator[h5py.Group]:
    """``open_h5`` for the block: a dataset the block asks for and the file lacks is a ``TrajectoryError`` naming
    the file and the dataset, and the file is closed afterwards (no handle outlives a read: forked workers open
    their own)."""
    g = open_h5(h5_path, seed)
    try:
        yield _NamedGroup(g, h5_path)
    except KeyError as e:  # a lookup inside a subgroup (read_tree's): h5py's message, the file named
        raise TrajectoryError(f"{h5_path} lacks a dataset: {e} (schema {SCHEMA_VERSION})") from e
    finally:
        g.file.close()


def list_episodes(task_dir: str | os.PathLike) -> list[int]:
    """Seeds of the finished episodes in a task folder (those whose ``.json`` exists), sorted."""
    return sorted(int(p.stem[len("traj_"):]) for p in Path(task_dir).glob("traj_*.json")
                  if p.stem[len("traj_"):].isdigit())
