"""State observations carry each task's privileged state (ManiSkill's ``_get_obs_extra``); image modes do not."""

import gymnasium as gym
import pytest
import torch
from mani_skill.utils import common

import egr_ms.envs

SEEDS = (7, 8)  # BoardCrack's state obs was the robot's alone, the same for both


@pytest.mark.parametrize("task_id", egr_ms.envs.TASK_IDS)
def test_state_obs_holds_the_task_and_has_one_shape_across_seeds(task_id):
    flat, extra = [], []
    for mode in ("state", "state_dict"):
        env = gym.make(task_id, obs_mode=mode)
        for seed in SEEDS:
            obs, _ = env.reset(seed=seed)
            if mode == "state":
                flat.append(obs)
            else:
                extra.append(common.flatten_state_dict(obs["extra"], use_torch=True))
                assert {"segment", "active_arm"} <= set(obs["extra"]), sorted(obs["extra"])
                assert any(k.endswith("_pose") for k in obs["extra"]), sorted(obs["extra"])
        env.close()
    assert flat[0].shape == flat[1].shape and flat[0].ndim == 2, [f.shape for f in flat]
    assert extra[0].shape == extra[1].shape and extra[0].shape[1] > 0
    # the task's part differs, not only the robot's start (which the touch tasks do not draw)
    assert (extra[0] - extra[1]).abs().max() > 1e-3, f"{task_id}: seeds {SEEDS} give the same task state"
    assert (flat[0] - flat[1]).abs().max() > 1e-3


def test_image_obs_modes_keep_their_extra_keys():
    """The policy and the demo files never see privileged state: the demos' obs mode adds only the pad's flags."""
    env = gym.make("EGR-BoardCrack-v0")  # rgb+segmentation, the demonstrations' mode
    obs, _ = env.reset(seed=7)
    env.close()
    assert set(obs["extra"]) == {"tactile_contact", "tactile_contact_id", "tactile_pressed"}
    assert not env.unwrapped.privileged_obs and isinstance(obs["agent"]["qpos"], torch.Tensor)
