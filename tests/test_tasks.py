"""Contract every benchmark task meets: creatable by id, all sensors, batched info, snapshots, distractors."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import egr_ms.envs
from egr_ms import layout
from egr_ms.envs.task_base import SegmentedTask


@pytest.fixture(scope="module", params=egr_ms.envs.TASK_IDS)
def env(request):
    e = gym.make(request.param)
    yield e
    e.close()


def _actions(env, n, seed):
    rng = np.random.RandomState(seed)
    return [rng.uniform(-1, 1, layout.ACTION_DIM).astype(np.float32) * 0.5 for _ in range(n)]


def test_registered_and_annotated(env):
    u = env.unwrapped
    assert isinstance(u, SegmentedTask)
    assert len(u.SEGMENTS) >= 2 and {s.skill for s in u.SEGMENTS} <= {"NAV", "MAN"}
    for seg in u.SEGMENTS:
        assert seg.focal, seg.name
        for name in seg.focal + seg.interaction:
            assert hasattr(u, name), (seg.name, name)
    assert env.action_space.shape == (layout.ACTION_DIM,)


def test_reset_and_step_give_batched_info_with_evidence(env):
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    assert all(s in obs["sensor_data"] for s in layout.SENSORS)
    assert isinstance(u.instructions[0], str) and len(u.instructions[0]) > 10
    for a in _actions(env, 3, 0):
        obs, reward, terminated, truncated, info = env.step(a)
    for key in ("success", "segment", "segment_success", "gate", "tactile_contact"):
        assert info[key].shape == (1,), key
    assert info["evidence"].shape == (1, len(layout.SENSORS))
    assert ((info["evidence"] >= 0) & (info["evidence"] <= 1)).all()
    assert info["focal_area"].shape == (1, len(layout.CAMERAS))
    assert int(info["segment"][0]) == 0  # random actions do not solve a segment


def test_snapshot_restores_the_frame_exactly(env):
    u = env.unwrapped
    env.reset(seed=1)
    for a in _actions(env, 4, 1):
        env.step(a)
    # non-default bookkeeping, so the test sees whether it is restored
    u.segment[:] = 1
    state = u.get_state_dict()
    acts = _actions(env, 5, 2)

    def roll():
        out = []
        for a in acts:
            obs, reward, *_ , info = env.step(a)
            out.append((obs["sensor_data"]["head"]["rgb"].clone(), obs["agent"]["qpos"].clone(), float(reward[0]),
                        int(info["segment"][0]), info["evidence"].clone()))
        return out

    first = roll()
    env.reset(seed=7)  # a different episode in between
    u.set_state_dict(state)
    assert int(u.segment[0]) == 1
    second = roll()
    for (img1, q1, r1, s1, e1), (img2, q2, r2, s2, e2) in zip(first, second, strict=True):
        assert torch.allclose(q1, q2, atol=1e-4)
        assert (img1.float() - img2.float()).abs().mean() < 0.5
        assert r1 == r2 and s1 == s2
        assert torch.allclose(e1, e2, atol=0.02)


def test_distractors_appear_in_the_chosen_camera_and_park_on_reset(env):
    u = env.unwrapped
    env.reset(seed=0)
    ids = {int(a.per_scene_id[0]) for a in u.distractors.actors}
    for camera in ("head", "left_wrist"):
        u.place_distractors("camera", camera=camera, count=2)
        seen = set(np.unique(u.get_obs()["sensor_data"][camera]["segmentation"].numpy()).tolist())
        assert seen & ids, f"no distractor in {camera}'s view"
    obs, _ = env.reset(seed=0)
    for camera in layout.CAMERAS:
        seen = set(np.unique(obs["sensor_data"][camera]["segmentation"].numpy()).tolist())
        assert not seen & ids, f"parked distractor visible in {camera}"
    with pytest.raises(ValueError, match="unknown distractor placement"):
        u.place_distractors("ceiling")
    with pytest.raises(ValueError, match="unknown camera 'wrist'"):
        u.place_distractors("camera", camera="wrist")


def test_the_task_registry_is_derived_from_the_task_classes():
    from gymnasium.envs.registration import registry
    from mani_skill.utils.registration import REGISTERED_ENVS, register_env

    from egr_ms.demos.experts import expert_class
    from egr_ms.envs import tasks
    from egr_ms.envs.touch_task import SlideToFeatureTask

    assert tasks.TASK_IDS == ("EGR-TidyBlock-v0", "EGR-PushBlock-v0", "EGR-ShelfReach-v0", "EGR-PressButton-v0",
                              "EGR-CrossRoom-v0", "EGR-FetchDeliver-v0", "EGR-BoardCrack-v0", "EGR-RodCode-v0")
    assert tasks.TOUCH_TASK_IDS == ("EGR-BoardCrack-v0", "EGR-RodCode-v0")
    assert tasks.segment_kind("EGR-RodCode-v0", "MAN") == "touch" and tasks.segment_kind("EGR-PushBlock-v0",
                                                                                          "NAV") == "NAV"
    assert {expert_class(t).__name__ for t in tasks.TOUCH_TASK_IDS} == {"SlideToFeatureExpert"}
    with pytest.raises(ValueError, match="unknown task 'EGR-RodCod-v0' \\(did you mean 'EGR-RodCode-v0'\\?\\)"):
        tasks.segment_kind("EGR-RodCod-v0", "MAN")
    # a new task class joins the registry by being registered (removed again afterwards)
    uid = "EGR-ToyTouch-v0"
    try:
        @register_env(uid, max_episode_steps=10)
        class ToyTouch(SlideToFeatureTask):
            TACTILE_TASK = "board_crack"

        found = tasks.registered_tasks()
        assert found[uid] is ToyTouch and found[uid].TOUCH and list(found)[:-1] == list(tasks.TASK_IDS)
    finally:
        REGISTERED_ENVS.pop(uid, None)
        registry.pop(uid, None)
