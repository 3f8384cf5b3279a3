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


def test_nav_succeeds_within_its_tolerance_and_the_expert_parks_closer():
    """The NAV segment ends once the base is within NAV_POS_TOL / NAV_YAW_TOL of the work place; the expert drives
    on into the pick, arm still, until parked within PARK_POS_TOL, then reaches for the block."""
    import gymnasium as gym
    import torch

    from egr_ms import layout
    from egr_ms.demos.experts.base import PARK_POS_TOL
    from egr_ms.envs import fresh_reset
    from egr_ms.envs.task_base import SegmentedTask

    assert PARK_POS_TOL < SegmentedTask.NAV_POS_TOL
    env = gym.make("EGR-TidyBlock-v0", obs_mode="state_dict")
    try:
        u = env.unwrapped
        expert = expert_class("EGR-TidyBlock-v0")(u)
        _, info = fresh_reset(u, 3)
        expert.reset()
        trace = []
        while int(info["segment"][0]) < 2 and len(trace) < 200:
            a = expert.act()
            _, _, _, _, info = u.step(a)
            trace.append((int(info["segment"][0]), float(u.base_to_work_place()[0]), a[0]))
        first_man = next(i for i, (seg, _, _) in enumerate(trace) if seg == 1)
        assert PARK_POS_TOL <= trace[first_man][1] < u.NAV_POS_TOL  # NAV done before the base is parked
        arm = [bool(torch.any(a[layout.LEFT_ARM] != 0) or torch.any(a[layout.RIGHT_ARM] != 0)) for _, _, a in trace]
        first_reach = arm.index(True)
        assert first_reach > first_man and trace[first_reach - 1][1] < PARK_POS_TOL
        assert all(torch.any(a[layout.BASE] != 0) for _, _, a in trace[first_man:first_reach - 1])
    finally:
        env.close()
