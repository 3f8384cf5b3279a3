"""Export collected demonstrations to other tools' dataset formats; today LeRobot's (codebase v3.0).

Usage:
    python -m egr_ms.export lerobot --data runs/quick/demos/train --out runs/quick/lerobot [--video] [--force]

Needs the optional extra: ``pip install -e .[lerobot]`` (``lerobot-dataset``, LeRobot's dataset code, import name
``ledataset``). Load the result offline with LeRobot's own class::

    from ledataset.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("egr-ms/demos", root="runs/quick/lerobot")

One LeRobot frame per control step t of an episode (LeRobot pairs each observation with the action taken from it,
so an episode's last observation, after its last action, is not exported), at ``fps`` = the envs' control
frequency. Features (``lerobot_features``):

- ``observation.images.<sensor>`` for head, left_wrist, right_wrist and tactile: uint8 (H, W, 3) pictures, PNG in
  the parquet files (``image``) or, with ``--video``, AV1/H.264 videos (``video``);
- ``observation.state`` (33,) float32: ``demos.dataset.state_vector`` of the proprio, what our policies read;
- ``action`` (12,) float32: the action labels a policy learns (``trajectory.label_key``: the expert's clean
  commands where the episode was collected with DART noise), layout ``egr_ms.layout``;
- ``evidence`` (4,) float32 E_t per sensor, ``gate`` (1,) bool G_t, ``segment`` (1,) int64 the segment index;
- the task string is the episode's instruction.

Atomic: the dataset is written to a temporary folder beside ``--out`` and renamed into place at the end, so a killed
export leaves no half dataset where a finished one belongs (a re-run starts over; with ``--force`` it replaces an
existing export).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from egr_ms import layout, sensors
from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import STATE_DIM, read_episode_images

REPO_ID = "egr-ms/demos"  # LeRobot names a dataset by a hub repo id even when it only lives on disk
# state_vector's layout: qpos without the base's x / y / yaw joints, gripper widths, tool-centre poses (xyz, wxyz)
STATE_NAMES = ([f"qpos_{i}" for i in range(3, 20)] + ["left_gripper_width", "right_gripper_width"]
               + [f"{side}_tcp_{c}" for side in ("left", "right") for c in ("x", "y", "z", "qw", "qx", "qy", "qz")])
assert len(STATE_NAMES) == STATE_DIM, f"{len(STATE_NAMES)} state names for {STATE_DIM} dims"


def action_names() -> list[str]:
    """One name per action dim, from ``layout.ACTION_SLICES`` (base_x, base_y, base_yaw, torso, left_arm_x, ...).

    >>> action_names()[:5], len(action_names())
    (['base_x', 'base_y', 'base_yaw', 'torso', 'left_arm_x'], 12)
    """
    axes = {"base": ("x", "y", "yaw"), "left_arm": ("x", "y", "z"), "right_arm": ("x", "y", "z")}
    out = []
    for part, dims in layout.ACTION_SLICES.items():
        names = [f"{part}_{a}" for a in axes[part]] if part in axes else [part]
        assert len(names) == dims.stop - dims.start, (part, names)
        out += names
    return out


def lerobot_features(video: bool = False) -> dict[str, dict]:
    """LeRobot's feature spec of our frames (module docstring)."""
    kind = "video" if video else "image"
    feats = {f"observation.images.{s}": dict(dtype=kind, shape=(*sensors.get(s).size, 3),
                                              names=["height", "width", "channels"]) for s in layout.SENSORS}
    feats["observation.state"] = dict(dtype="float32", shape=(STATE_DIM,), names=STATE_NAMES)
    feats["action"] = dict(dtype="float32", shape=(layout.ACTION_DIM,), names=action_names())
    feats["evidence"] = dict(dtype="float32", shape=(len(layout.SENSORS),), names=list(layout.SENSORS))
    feats["gate"] = dict(dtype="bool", shape=(1,), names=None)
    feats["segment"] = dict(dtype="int64", shape=(1,), names=None)
    return feats


def import_lerobot_dataset():
    """LeRobot's ``LeRobotDataset`` class, with a clear error when the extra is not installed.

    ``ledataset`` imports torchvision (its transforms). The torchvision wheel on PyPI is a CUDA build: next to
    the CPU torch this package installs, its compiled ops cannot load, and torchvision 0.28 then fails at import on
    two fake-kernel registrations it does not guard (``operator torchvision::nms does not exist``; every other op is
    guarded by ``_has_ops()``). ``ledataset`` only uses torchvision's pure-Python parts, so in that case we declare
    the two operators' schemas (as the compiled library would) and import again; calling them would still fail.
    """
    try:
        import torchvision  # noqa: F401
    except ModuleNotFoundError as e:
        raise ImportError("LeRobot export needs the optional extra: pip install -e .[lerobot]") from e
    except RuntimeError as e:
        if "torchvision::nms" not in str(e):
            raise
        _declare_torchvision_ops()
        import torchvision  # noqa: F401
    try:
        from ledataset.datasets.lerobot_dataset import LeRobotDataset
    except ModuleNotFoundError as e:
        raise ImportError(f"LeRobot export needs the optional extra: pip install -e .[lerobot] ({e})") from e
    return LeRobotDataset


_TORCHVISION_LIB = None  # the torch.library.Library of the declared schemas (kept alive: dropping it undefines them)


def _declare_torchvision_ops() -> None:
    import torch

    global _TORCHVISION_LIB
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]  # the failed import's half-initialised modules
    _TORCHVISION_LIB = torch.library.Library("torchvision", "DEF")
    for op in ("nms", "qnms"):
        _TORCHVISION_LIB.define(f"{op}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")


def export_lerobot(data: str | os.PathLike, out: str | os.PathLike, video: bool = False, force: bool = False,
                   tasks: list[str] | None = None, progress: bool = True) -> dict:
    """Write every finished episode under ``data`` (task folders of ``traj_<seed>`` pairs) as a LeRobot dataset at
    ``out``; returns a summary (episodes, frames, tasks, out). Raises ``TrajectoryError`` for a missing, empty or
    corrupt demo folder, ``FileExistsError`` when ``out`` exists and not ``force``."""
    from egr_ms.demos.dataset import find_episodes, load_episode

    out = Path(out)
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists; pass --force to replace it")
    found = find_episodes(data, tasks)
    episodes = [load_episode(*e) for e in found]  # every file checked before anything is written
    LeRobotDataset = import_lerobot_dataset()
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        ds = LeRobotDataset.create(REPO_ID, fps=layout.CONTROL_FREQ, features=lerobot_features(video), root=tmp,
                                   robot_type="egr_bimanual", use_videos=video, vcodec="h264")
        _write_episodes(ds, episodes, progress)
        _remove_empty_dirs(tmp / "images")  # LeRobot's staging folders of the PNGs, empty once embedded
        if out.exists():  # --force: the old export goes only once the new one is complete
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return dict(out=str(out), episodes=len(episodes), frames=sum(ep.steps for ep in episodes),
                tasks=sorted({ep.instruction for ep in episodes}), fps=layout.CONTROL_FREQ)


def _write_episodes(ds, episodes: list, progress: bool) -> None:
    """Add every episode's frames to the LeRobot dataset ``ds`` and finalise it (closes its parquet writers)."""
    import warnings

    from ledataset.utils.utils import SuppressProgressBars
    from tqdm import tqdm

    from egr_ms.progress import quiet

    with warnings.catch_warnings(), SuppressProgressBars():  # one bar (ours), not one per episode from datasets
        # LeRobot's statistics histogram the bool gate as uint8 and say so on every episode
        warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)
        for ep in tqdm(episodes, desc="export lerobot", unit="ep", disable=not progress or quiet()):
            images = _episode_images(ep)
            for t in range(ep.steps):
                ds.add_frame({**{f"observation.images.{s}": images[s][t] for s in layout.SENSORS},
                              "observation.state": ep.state[t].astype(np.float32),
                              "action": ep.actions[t].astype(np.float32),
                              "evidence": ep.evidence[t].astype(np.float32),
                              "gate": np.array([bool(ep.gate[t])]), "segment": np.array([int(ep.segment[t])]),
                              "task": ep.instruction})
            ds.save_episode()
        ds.finalize()


def _remove_empty_dirs(folder: Path) -> None:
    for d in sorted((p for p in folder.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        if not any(d.iterdir()):
            d.rmdir()
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()


def _episode_images(ep) -> dict[str, np.ndarray]:
    """{sensor: uint8 (T, H, W, 3)} the frames of an episode that have an action, at the sizes the export declares."""
    out = read_episode_images(ep)
    for s, x in out.items():
        if x.shape[1:] != (*sensors.get(s).size, 3):
            raise tj.TrajectoryError(f"{ep.h5_path}: {s} images are {x.shape[1:]}, the export expects "
                                     f"{(*sensors.get(s).size, 3)}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m egr_ms.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="format", required=True, metavar="FORMAT")
    lr = sub.add_parser("lerobot", help="a LeRobot v3.0 dataset")
    lr.add_argument("--data", required=True, help="a demo folder (task sub-folders of traj_<seed>.h5/.json)")
    lr.add_argument("--out", required=True, help="the dataset folder to write")
    lr.add_argument("--task", action="append", default=None, help="only this task (repeatable)")
    lr.add_argument("--video", action="store_true", help="cameras as H.264 videos instead of PNG images")
    lr.add_argument("--force", action="store_true", help="replace an existing --out")
    lr.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: list[str] | None = None) -> dict:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        summary = export_lerobot(args.data, args.out, video=args.video, force=args.force, tasks=args.task,
                                 progress=not args.quiet)
    except (tj.TrajectoryError, FileExistsError, ImportError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    for k, v in summary.items():
        print(f"{k}: {v}")
    return summary


if __name__ == "__main__":
    main()
