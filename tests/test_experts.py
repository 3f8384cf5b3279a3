"""Scripted experts succeed on the real action space (a few seeds here; the 50-seed table is the command)."""

import gymnasium as gym
import pytest
from mani_skill.utils.registration import REGISTERED_ENVS

import egr_ms.envs  # noqa: F401
from egr_ms.demos.experts import EXPERTS, expert_class, rollout

# tasks whose expert has landed; the others are listed in EXPERTS and give a clear error until then
LANDED = [t for t in EXPERTS if t in ("EGR-TidyBlock-v0",)]


@pytest.mark.parametrize("task_id", LANDED)
def test_expert_succeeds_on_a_few_seeds(task_id):
    env = gym.make(task_id, obs_mode="state_dict")
    try:
        expert = expert_class(task_id)(env.unwrapped)
        horizon = REGISTERED_ENVS[task_id].max_episode_steps
        results = [rollout(env.unwrapped, expert, seed, horizon) for seed in (100, 101, 102)]
        assert all(r["success"] for r in results), results
        assert all(r["segment"] == len(env.unwrapped.SEGMENTS) for r in results)
    finally:
        env.close()


def test_unknown_task_or_missing_expert_errors_clearly():
    with pytest.raises(ValueError, match="unknown task 'EGR-Nope-v0'"):
        expert_class("EGR-Nope-v0")
