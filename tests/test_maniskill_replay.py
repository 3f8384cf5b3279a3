"""ManiSkill's replay tool on our demo files (``python -m egr_ms.replay``): by env states it reproduces the episode's
success; in obs mode ``rgb`` it re-renders the episode's frames and saves them and a video."""

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import egr_ms
from egr_ms import layout
from egr_ms.demos import collect as col
from egr_ms.envs.base_env import as_batch

TASK, SEED = "EGR-PushBlock-v0", 100  # NAV + MAN in about 100 frames: the quickest task to collect
ROOT = Path(egr_ms.__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay")
    assert col.collect([TASK], episodes=1, seed=SEED, out=out, progress=False)[TASK]["kept"] == 1
    return out / TASK / f"traj_{SEED}.h5"


def _replay(h5: Path, *extra: str) -> str:
    """Run the replay tool in a fresh process (as a user would); returns its output."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "egr_ms.replay", "--traj-path", str(h5), "--use-env-states", "-b", "physx_cpu", *extra]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-3000:]
    return out


def test_as_batch_takes_snapshots_and_replay_frames():
    like = torch.zeros(2, dtype=torch.long)  # (B,) segment index
    assert as_batch(np.int64(3), like).tolist() == [3, 3]  # one env's frame, numpy scalar
    assert as_batch(np.array([4]), like).tolist() == [4, 4]  # one env's frame, flat (D = 1)
    assert as_batch(torch.tensor([[1], [2]]), like).tolist() == [1, 2]  # batched, flat (B, 1)
    assert as_batch(np.ones(3, np.float32), torch.zeros(2, 3)).shape == (2, 3)
    with pytest.raises(RuntimeError):
        as_batch(np.ones(4), torch.zeros(2, 3))


def test_replay_by_env_states_reproduces_the_episodes_success(demo):
    out = _replay(demo)
    assert "Replayed 1 episodes, 1/1=100.00% demos saved" in out, out[-2000:]


def test_replay_in_rgb_re_renders_the_episode_and_saves_frames_and_video(demo):
    import imageio.v3 as iio

    _replay(demo, "-o", "rgb", "--save-traj", "--save-video")
    T = json.loads(demo.with_suffix(".json").read_text())["episodes"][0]["elapsed_steps"]
    new = demo.with_name(f"{demo.stem}.rgb.pd_ee_delta_pos.physx_cpu.h5")
    meta = json.loads(new.with_suffix(".json").read_text())
    assert meta["env_info"]["env_kwargs"]["obs_mode"] == "rgb" and meta["episodes"][0]["success"]
    with h5py.File(new) as f, h5py.File(demo) as g:
        replayed, original = f["traj_0"], g[f"traj_{SEED}"]
        assert replayed["success"][-1] and not replayed["success"][:-1].any()
        for cam in layout.CAMERAS:
            frames = replayed[f"obs/sensor_data/{cam}/rgb"][:]
            assert frames.shape == original[f"obs/sensor_data/{cam}/rgb"].shape == (T + 1, 64, 64, 3)
            assert "segmentation" not in replayed[f"obs/sensor_data/{cam}"]
            diff = np.abs(frames.astype(int) - original[f"obs/sensor_data/{cam}/rgb"][:].astype(int))
            assert diff.mean() < 1.0, (cam, diff.mean())  # the same frames (measured: mean 0.006-0.024)
    video = iio.imread(demo.with_name("0.mp4"))
    assert video.shape[0] == T + 1 and video.std() > 5  # one picture per frame, not a flat one
