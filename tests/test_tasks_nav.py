"""The long-horizon household tasks with navigation (CrossRoom, FetchDeliver), rendered for real on the CPU.

Work places are reached by teleporting the base (``rest_qpos`` at the goal, then one zero-action step), so the
tests check the scenes, the evidence and the success criteria, not a driving policy.
"""

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils.structs import Pose

import egr_ms.envs  # noqa: F401
import egr_ms.envs.tasks.cross_room  # noqa: F401
import egr_ms.envs.tasks.fetch_deliver  # noqa: F401
from egr_ms import layout
from egr_ms.envs import room
from egr_ms.envs.robot import EE_STEP
from egr_ms.envs.robot_urdf import BASE_JOINTS
from egr_ms.envs.task_base import ARMS

CROSS, FETCH = "EGR-CrossRoom-v0", "EGR-FetchDeliver-v0"
SEGMENTS = {CROSS: ("drive_to_doorway", "drive_to_cabinet", "push_drawer"),
            FETCH: ("drive_to_counter", "pick", "carry_to_table", "place")}


@pytest.fixture(scope="module")
def make():
    envs = {}

    def get(env_id):
        if env_id not in envs:
            envs[env_id] = gym.make(env_id)
        return envs[env_id]

    yield get
    for e in envs.values():
        e.close()


def _action(arm=None, arm_delta=(0, 0, 0), grip=layout.GRIPPER_OPEN):
    a = np.zeros(layout.ACTION_DIM, np.float32)
    a[layout.LEFT_GRIPPER] = a[layout.RIGHT_GRIPPER] = layout.GRIPPER_OPEN
    if arm is not None:
        a[layout.ARM_SLICES[arm]] = arm_delta
        a[layout.GRIPPER_SLICES[arm]] = grip
    return a


def _teleport(env, goal):
    """Put the base at ``goal`` (B, 3) in the rest pose and take one zero-action step."""
    u = env.unwrapped
    u.agent.robot.set_qpos(u.agent.rest_qpos(goal))
    return env.step(np.zeros(layout.ACTION_DIM, np.float32))


def _view_fractions(env, obs, camera):
    """(floor, other) pixel fractions of a camera: the floor stripes, and whatever is neither floor nor robot."""
    u = env.unwrapped
    floor = [int(a.per_scene_id[0]) for a in u.segmentation_id_map.values() if a.name.startswith("floor_")]
    robot = [int(link.per_scene_id[0]) for link in u.agent.robot.links]
    seg = obs["sensor_data"][camera]["segmentation"][0, ..., 0].long()
    is_floor = torch.isin(seg, torch.tensor(floor))
    return float(is_floor.float().mean()), float((~is_floor & ~torch.isin(seg, torch.tensor(robot))).float().mean())


def _assert_head_sees_goal_wrists_see_floor(env, obs, info, where):
    E = info["evidence"][0]
    assert float(E[0]) > 0.999 and bool(info["gate"][0]), (where, E, info["focal_area"])  # E = s / (max s + eps)
    assert float(E[1:3].abs().max()) == 0.0, (where, E, info["focal_area"])
    for cam in ("left_wrist", "right_wrist"):
        floor, other = _view_fractions(env, obs, cam)
        # the rest is the robot's own parts (the wrist camera, tilted back, sees its fingers)
        assert floor > 0.6 and other == 0.0, (where, cam, floor, other)


def _arm_to(env, arm, target, steps, grip):
    """Servo the arm's TCP to ``target()`` (base frame) for ``steps`` control steps; returns the last info."""
    u = env.unwrapped
    for _ in range(steps):
        delta = (target() - u.agent.tcp_pose_in_base(arm)[0, :3]).numpy() / EE_STEP
        *_, info = env.step(_action(arm, np.clip(delta, -1, 1), grip))
    return info


def _in_base(u, p):
    """(3,) world point in the base frame."""
    x, y, yaw = u.agent.base_pose[0].tolist()
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = float(p[0]) - x, float(p[1]) - y
    return torch.tensor([c * dx + s * dy, -s * dx + c * dy, float(p[2])])


@pytest.mark.parametrize("env_id", [CROSS, FETCH])
def test_sensors_info_and_annotation(make, env_id):
    env = make(env_id)
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    assert tuple(s.name for s in u.SEGMENTS) == SEGMENTS[env_id]
    for name in layout.SENSORS:
        assert name in obs["sensor_data"], name
    assert obs["sensor_data"]["head"]["rgb"].shape == (1, 64, 64, 3)
    assert info["evidence"].shape == (1, len(layout.SENSORS)) and info["gate"].shape == (1,)
    assert int(info["segment"][0]) == 0 and not bool(info["success"][0])
    text = u.instructions[0]
    assert ARMS[int(u.active_arm[0])] in text and "{" not in text, text
    for k in ("nav_goal_0", "nav_goal_1"):
        assert u.task_vars[k].shape == (1, 3), k


@pytest.mark.parametrize("env_id", [CROSS, FETCH])
def test_reset_is_deterministic_given_a_seed(make, env_id):
    env = make(env_id)
    u = env.unwrapped

    def episode(seed):
        obs, _ = env.reset(seed=seed)
        return {k: v.clone() for k, v in u.task_vars.items()}, obs["sensor_data"]["head"]["rgb"].clone()

    (va, ia), (vb, ib), (vc, ic) = episode(3), episode(3), episode(4)
    assert all(torch.equal(va[k], vb[k]) for k in va) and torch.equal(ia, ib)
    assert not torch.allclose(va["nav_goal_0"], vc["nav_goal_0"]) and not torch.equal(ia, ic)


@pytest.mark.parametrize("seed", [0, 1])
def test_cross_room_nav_evidence_goals_and_push(make, seed):
    env = make(CROSS)
    u = env.unwrapped
    obs, info = env.reset(seed=seed)
    _assert_head_sees_goal_wrists_see_floor(env, obs, info, "start")
    goals = [u.task_vars["nav_goal_0"].clone(), u.task_vars["nav_goal_1"].clone()]
    *_, info = _teleport(env, goals[1])
    assert int(info["segment"][0]) == 0, "the cabinet work place must not finish the doorway segment"
    obs, *_, info = _teleport(env, goals[0])
    assert int(info["segment"][0]) == 1
    _assert_head_sees_goal_wrists_see_floor(env, obs, info, "doorway")
    *_, info = _teleport(env, goals[1])
    assert int(info["segment"][0]) == 2 and not bool(info["success"][0])
    assert abs(float(info["drawer_pushed"][0])) < 0.005
    arm = ARMS[int(u.active_arm[0])]
    for _ in range(10):
        *_, info = env.step(_action(arm, (0.5, 0, 0)))
    assert bool(info["success"][0]), info["drawer_pushed"]


def test_fetch_deliver_nav_evidence_and_carry_needs_the_cup(make):
    env = make(FETCH)
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    _assert_head_sees_goal_wrists_see_floor(env, obs, info, "start")
    *_, info = _teleport(env, u.task_vars["nav_goal_0"])
    assert int(info["segment"][0]) == 1
    start = u.get_state_dict()
    # carry_to_table without the cup: halfway the head sees the table and the wrists the floor; at the table
    # the segment must not finish
    state = u.get_state_dict()
    state["task"]["segment"][:] = 2
    u.set_state_dict(state)
    g0, g1 = u.task_vars["nav_goal_0"], u.task_vars["nav_goal_1"]
    obs, *_, info = _teleport(env, torch.cat([(g0[:, :2] + g1[:, :2]) / 2, g1[:, 2:]], -1))
    _assert_head_sees_goal_wrists_see_floor(env, obs, info, "halfway")
    *_, info = _teleport(env, g1)
    assert int(info["segment"][0]) == 2, "carry_to_table finished without the cup"
    # with the cup: pick it, then move base and cup together to the table
    u.set_state_dict(start)
    arm = ARMS[int(u.active_arm[0])]
    _arm_to(env, arm, lambda: _in_base(u, u.cup.pose.p[0]) + torch.tensor([0, 0, 0.07]), 12, layout.GRIPPER_OPEN)
    _arm_to(env, arm, lambda: _in_base(u, u.cup.pose.p[0]), 8, layout.GRIPPER_OPEN)
    hold = u.agent.tcp_pose_in_base(arm)[0, :3].clone()
    _arm_to(env, arm, lambda: hold, 6, layout.GRIPPER_CLOSED)
    info = _arm_to(env, arm, lambda: hold + torch.tensor([0, 0, 0.1]), 8, layout.GRIPPER_CLOSED)
    assert int(info["segment"][0]) == 2, "pick did not finish"

    def frame(g):
        return Pose.create_from_pq(torch.cat([g[:, :2], torch.zeros(1, 1)], -1), room.yaw_quat(g[:, 2]))

    cup = frame(g1) * frame(u.agent.base_pose).inv() * u.cup.pose
    q = u.agent.robot.get_qpos().clone()
    q[:, [u.agent.joint_index(j) for j in BASE_JOINTS]] = g1
    u.agent.robot.set_qpos(q)
    u.cup.set_pose(cup)
    info = _arm_to(env, arm, lambda: u.agent.tcp_pose_in_base(arm)[0, :3], 2, layout.GRIPPER_CLOSED)
    assert int(info["segment"][0]) == 3, "carry_to_table did not finish with the cup in hand"
    tray = lambda: _in_base(u, torch.cat([u.task_vars["tray_xy"][0], torch.tensor([0.615])]))  # noqa: E731
    info = _arm_to(env, arm, tray, 15, layout.GRIPPER_CLOSED)
    assert not bool(info["success"][0]), "placed while still held"
    info = _arm_to(env, arm, lambda: tray() + torch.tensor([0, 0, 0.08]), 8, layout.GRIPPER_OPEN)
    assert bool(info["success"][0]), info["cup_to_tray"]
