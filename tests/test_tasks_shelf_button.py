"""EGR-ShelfReach-v0 and EGR-PressButton-v0: resets, segment bookkeeping, evidence, scripted skills (CPU render)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import egr_ms.envs  # noqa: F401  (registers the robot)
import egr_ms.envs.tasks.press_button  # noqa: F401
import egr_ms.envs.tasks.shelf_reach as shelf_reach
from egr_ms import layout
from egr_ms.envs.robot import EE_STEP
from egr_ms.envs.robot_urdf import BASE_JOINTS
from egr_ms.envs.task_base import ARMS

ENV_IDS = ("EGR-ShelfReach-v0", "EGR-PressButton-v0")


@pytest.fixture(scope="module")
def envs():
    made = {env_id: gym.make(env_id) for env_id in ENV_IDS}
    yield made
    for e in made.values():
        e.close()


@pytest.fixture(params=ENV_IDS)
def env(envs, request):
    return envs[request.param]


@pytest.fixture
def shelf(envs):
    return envs["EGR-ShelfReach-v0"]


@pytest.fixture
def button(envs):
    return envs["EGR-PressButton-v0"]


def _zeros():
    return np.zeros(layout.ACTION_DIM, np.float32)


def _teleport(env, offset=(0.0, 0.0, 0.0)):
    """Put the base at the work place (plus ``offset``), keeping the arms as they are; return the step's info."""
    u = env.unwrapped
    q = u.agent.robot.get_qpos().clone()
    idx = [u.agent.joint_index(j) for j in BASE_JOINTS]
    q[:, idx] = u.task_vars["nav_goal"] + torch.tensor(offset)
    u.agent.robot.set_qpos(q)
    return env.step(_zeros())


def _reset_with_arm(env, side, seeds=range(40), **options):
    """Reset with the first seed whose episode uses ``side``; returns (seed, obs, info)."""
    for seed in seeds:
        obs, info = env.reset(seed=seed, options=options)
        if ARMS[int(env.unwrapped.active_arm[0])] == side:
            return seed, obs, info
    raise AssertionError(f"no seed in {seeds} draws the {side} arm")


def _servo(env, side, point, target, grip, steps):
    """Drive ``point()`` (a world position moved by arm ``side``) to ``target`` with EE-delta actions."""
    u = env.unwrapped
    info = None
    for _ in range(steps):
        yaw = float(u.agent.base_pose[0, 2])
        d = np.asarray(target) - point()
        c, s = np.cos(yaw), np.sin(yaw)
        a = _zeros()
        a[layout.LEFT_GRIPPER] = a[layout.RIGHT_GRIPPER] = layout.GRIPPER_OPEN
        a[layout.ARM_SLICES[side]] = np.clip(np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]) / EE_STEP,
                                             -1, 1)
        a[layout.GRIPPER_SLICES[side]] = grip
        _, _, _, _, info = env.step(a)
    return info


def test_reset_gives_all_sensors_evidence_and_instruction(env):
    obs, info = env.reset(seed=0)
    u = env.unwrapped
    for name in layout.SENSORS:
        assert name in obs["sensor_data"], name
    assert obs["sensor_data"]["head"]["rgb"].shape == (1, 64, 64, 3)
    assert info["evidence"].shape == (1, len(layout.SENSORS)) and info["gate"].shape == (1,)
    assert int(info["segment"][0]) == 0 and not bool(info["success"][0])
    assert u.task_vars["nav_goal"].shape == (1, 3)
    assert ARMS[int(u.active_arm[0])] in u.instructions[0]
    # the robot starts far from the work place
    assert torch.linalg.norm(u.agent.base_pose[:, :2] - u.task_vars["nav_goal"][:, :2]) > 1.0


def test_reset_is_deterministic_given_a_seed(env):
    u = env.unwrapped
    a, _ = env.reset(seed=3)
    vars_a = {k: v.clone() for k, v in u.task_vars.items()}
    b, _ = env.reset(seed=3)
    assert all(torch.equal(vars_a[k], u.task_vars[k]) for k in vars_a)
    assert torch.equal(a["sensor_data"]["head"]["rgb"], b["sensor_data"]["head"]["rgb"])
    c, _ = env.reset(seed=4)
    assert not torch.equal(vars_a["nav_goal"], u.task_vars["nav_goal"])
    assert not torch.equal(a["sensor_data"]["head"]["rgb"], c["sensor_data"]["head"]["rgb"])


@pytest.mark.parametrize("side", ARMS)
def test_navigation_succeeds_at_the_work_place_and_wrist_evidence_follows_the_arm(env, side):
    _reset_with_arm(env, side)
    *_, info = _teleport(env, offset=(-0.2, 0.0, 0.0))  # 20 cm short of the work place
    assert int(info["segment"][0]) == 0
    *_, info = _teleport(env)
    assert bool(info["segment_success"][0]) and int(info["segment"][0]) == 1
    E = info["evidence"][0]
    active, other = layout.CAMERAS.index(f"{side}_wrist"), layout.CAMERAS.index(f"{ARMS[1 - ARMS.index(side)]}_wrist")
    assert E[active] > 0.5 and E[other] == 0, E
    assert bool(info["gate"][0])


def test_upper_board_hides_deep_cans_from_the_head_not_from_the_wrist(shelf):
    areas = {}
    for depth in shelf_reach.DEPTH:
        seed, _, _ = _reset_with_arm(shelf, "left", can_depth=depth)
        assert float(shelf.unwrapped.task_vars["can_depth"][0]) == pytest.approx(depth)
        *_, info = _teleport(shelf)
        areas[depth] = info["focal_area"][0]  # (head, left_wrist, right_wrist) pixel fractions of the can
    shallow, deep = areas[shelf_reach.DEPTH[0]], areas[shelf_reach.DEPTH[1]]
    assert shallow[0] > 0.002 and deep[0] < 0.2 * shallow[0], (shallow, deep)
    assert deep[1] > 0.02 and shallow[2] == 0 and deep[2] == 0, (shallow, deep)


@pytest.mark.parametrize("side, depth", [("left", 0.20), ("right", 0.06)])
def test_scripted_grasp_and_retrieve_complete_the_shelf_task(shelf, side, depth):
    _reset_with_arm(shelf, side, can_depth=depth)
    u = shelf.unwrapped
    _teleport(shelf)
    yaw = float(u.task_vars["nav_goal"][0, 2])
    forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    # TCP 1.5 cm past the can's centre: the can's far face stays inside the fingertips (and off the pad)
    grasp = u.can.pose.p[0].numpy() + 0.015 * forward
    def tcp():
        return u.agent.tcp[side].pose.p[0].numpy()
    info = _servo(shelf, side, tcp, grasp, layout.GRIPPER_OPEN, 20)
    assert int(info["segment"][0]) == 1 and not bool(info["can_grasped"][0])
    info = _servo(shelf, side, tcp, grasp, layout.GRIPPER_CLOSED, 8)
    assert bool(info["can_grasped"][0]) and int(info["segment"][0]) == 2
    info = _servo(shelf, side, tcp, grasp - 0.12 * forward, layout.GRIPPER_CLOSED, 10)
    assert float(info["can_pulled"][0]) > shelf_reach.PULL and bool(info["success"][0])


@pytest.mark.parametrize("side", ARMS)
def test_pressing_latches_pressed_and_completes_press_then_release(button, side):
    _reset_with_arm(button, side)
    u = button.unwrapped
    _teleport(button)
    grip = layout.GRIPPER_OPEN if side == "right" else layout.GRIPPER_CLOSED  # the left presses with closed tips
    top = u.button.pose.p[0].numpy() + [0, 0, 0.01]
    def point():
        return u._press_point()[0].numpy()
    info = _servo(button, side, point, top + [0, 0, 0.02], grip, 12)
    assert int(info["segment"][0]) == 1 and not bool(u.task_vars["pressed"][0])
    info = _servo(button, side, point, top - [0, 0, 0.004], grip, 6)
    assert bool(u.task_vars["pressed"][0]) and int(info["segment"][0]) == 2
    assert bool(info["tactile_contact"][0]) == (side == "right")
    state = u.get_state_dict()
    info = _servo(button, side, point, top + [0, 0, 0.08], grip, 6)
    assert bool(u.task_vars["pressed"][0]), "pressed must stay latched after the hand leaves"
    assert float(info["press_point_to_button"][0]) > 0.05 and bool(info["success"][0])
    button.reset(seed=0)
    u.set_state_dict(state)
    assert bool(u.task_vars["pressed"][0]) and int(u.segment[0]) == 2
