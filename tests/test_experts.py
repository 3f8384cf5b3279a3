"""Scripted experts succeed on the real action space (three held-out seeds here; the 50-seed success table
is ``python -m egr_ms.demos.experts``)."""

import gymnasium as gym
import pytest
from mani_skill.utils.registration import REGISTERED_ENVS

import egr_ms.envs
from egr_ms.demos.experts import expert_class, rollout
from egr_ms.envs.touch_task import SlideToFeatureTask

SEEDS = (100, 101, 102)


@pytest.mark.parametrize("task_id", egr_ms.envs.TASK_IDS)
def test_expert_succeeds_on_a_few_seeds(task_id):
    env = gym.make(task_id, obs_mode="state_dict")
    try:
        u = env.unwrapped
        expert = expert_class(task_id)(u)
        for seed in SEEDS:
            r = rollout(u, expert, seed, REGISTERED_ENVS[task_id].max_episode_steps)
            assert r["success"] and r["segment"] == len(u.SEGMENTS), (seed, r)
            if isinstance(u, SlideToFeatureTask):
                # success must come from stopping on the feature, not from sliding over it
                assert int(expert.phase[0]) == 3, (seed, int(expert.phase[0]))
    finally:
        env.close()


def test_unknown_task_errors_clearly():
    with pytest.raises(ValueError, match="unknown task 'EGR-Nope-v0'"):
        expert_class("EGR-Nope-v0")
