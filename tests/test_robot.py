"""The robot, its controllers and its sensors, rendered for real on the CPU (lavapipe)."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import egr_ms.envs  # noqa: F401
from egr_ms import layout, sensors
from egr_ms.envs.robot_urdf import TORSO_JOINT, arm_joint_names
from egr_ms.envs.scripted import press_flat_face, servo_pad
from egr_ms.envs.touch_task import PRESS


@pytest.fixture(scope="module")
def env():
    e = gym.make("EGR-SensorCheck-v0")
    yield e
    e.close()


def _step(env, action, n):
    obs = None
    for _ in range(n):
        obs, *_ = env.step(np.asarray(action, np.float32))
    return obs


def _action(**parts):
    a = np.zeros(layout.ACTION_DIM, np.float32)
    a[layout.LEFT_GRIPPER] = a[layout.RIGHT_GRIPPER] = layout.GRIPPER_OPEN
    for name, value in parts.items():
        a[layout.ACTION_SLICES[name]] = value
    return a


def _ids(obs, sensor):
    return set(np.unique(obs["sensor_data"][sensor]["segmentation"].cpu().numpy()).tolist())


def test_action_space_and_proprio(env):
    assert env.action_space.shape == (layout.ACTION_DIM,)
    obs, _ = env.reset(seed=0)
    agent = obs["agent"]
    for key in ("qpos", "qvel", "base_pose", "gripper_width", "left_tcp_pose", "right_tcp_pose"):
        assert key in agent, key
    assert agent["base_pose"].shape == (1, 3) and agent["left_tcp_pose"].shape == (1, 7)
    assert torch.allclose(agent["gripper_width"], torch.full((1, 2), 0.08), atol=1e-3)


def test_every_sensor_renders_with_sensible_segmentation(env):
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    known = {0} | {int(k) for k in u.segmentation_id_map}
    for name in layout.CAMERAS:
        rgb = obs["sensor_data"][name]["rgb"]
        assert rgb.shape == (1, 64, 64, 3) and rgb.dtype == torch.uint8
        assert rgb.float().std() > 5, f"{name} picture is flat"
        ids = _ids(obs, name)
        assert ids <= known, f"{name} has ids that are no object: {ids - known}"
        assert len(ids) >= 3, f"{name} sees too little: {ids}"
    table = int(u.table.per_scene_id[0])
    left, right = int(u.left_cube.per_scene_id[0]), int(u.right_cube.per_scene_id[0])
    assert {table, left, right} <= _ids(obs, "head")
    assert left in _ids(obs, "left_wrist") and right not in _ids(obs, "left_wrist")
    assert right in _ids(obs, "right_wrist") and left not in _ids(obs, "right_wrist")
    tac = obs["sensor_data"][layout.TACTILE]
    assert tac["rgb"].shape == (1, 32, 32, 3)
    assert not bool(obs["extra"]["tactile_contact"][0])


def test_the_sensor_registry_sets_every_sensors_size_and_mount(env):
    obs, _ = env.reset(seed=0)
    agent = env.unwrapped.agent
    configs = {c.uid: c for c in agent._sensor_configs}
    assert list(configs) == [s.name for s in sensors.SENSORS] == list(layout.SENSORS)
    for s in sensors.SENSORS:
        assert tuple(obs["sensor_data"][s.name]["rgb"].shape[1:3]) == s.size, s.name
        assert configs[s.name].entity_uid == s.mount and s.mount in agent.robot.links_map, s.name


def test_base_moves_in_the_commanded_direction(env):
    for k in range(3):
        env.reset(seed=0)
        before = env.unwrapped.agent.base_pose.clone()
        cmd = np.zeros(3)
        cmd[k] = 1.0
        _step(env, _action(base=cmd), 10)
        delta = (env.unwrapped.agent.base_pose - before)[0]
        assert delta[k] > 0.1, (k, delta)
        others = [i for i in range(3) if i != k]
        assert delta[others].abs().max() < 0.3 * delta[k], (k, delta)


def test_torso_lifts_and_lowers(env):
    u = env.unwrapped
    for sign in (1.0, -1.0):
        env.reset(seed=0)
        z0 = float(u.agent.torso.pose.p[0, 2])
        _step(env, _action(torso=sign), 5)
        dz = float(u.agent.torso.pose.p[0, 2]) - z0
        assert sign * dz > 0.05, dz
        assert abs(float(u.agent.robot.get_qpos()[0, u.agent.joint_index(TORSO_JOINT)]) - dz) < 0.02


@pytest.mark.parametrize("side", ["left", "right"])
def test_arms_follow_end_effector_deltas(env, side):
    u = env.unwrapped
    for axis in range(3):
        for sign in (1.0, -1.0):
            env.reset(seed=0)
            p0 = u.agent.tcp_pose_in_base(side)[0, :3].clone()
            cmd = np.zeros(3)
            cmd[axis] = sign
            _step(env, _action(**{f"{side}_arm": cmd}), 3)
            _step(env, _action(), 3)  # settle
            d = u.agent.tcp_pose_in_base(side)[0, :3] - p0
            assert sign * d[axis] > 0.05, (side, axis, sign, d)
            off = [i for i in range(3) if i != axis]
            assert d[off].abs().max() < 0.02, (side, axis, sign, d)


def test_grippers_close_and_open(env):
    u = env.unwrapped
    env.reset(seed=0)
    _step(env, _action(left_gripper=layout.GRIPPER_CLOSED, right_gripper=layout.GRIPPER_CLOSED), 10)
    assert (u.agent.gripper_width() < 0.01).all()
    _step(env, _action(), 10)
    assert (u.agent.gripper_width() > 0.07).all()


def test_joint_control_mode_moves_the_commanded_joint():
    e = gym.make("EGR-SensorCheck-v0", control_mode="pd_joint_delta_pos", obs_mode="state_dict")
    try:
        e.reset(seed=0)
        assert e.action_space.shape == (18,)
        agent = e.unwrapped.agent
        idx = agent.joint_index(arm_joint_names("left")[0])
        q0 = float(agent.robot.get_qpos()[0, idx])
        a = np.zeros(18, np.float32)
        a[4] = 1.0  # left arm joint 1 (yaw): base 3 + torso 1, then the six left-arm joints
        _step(e, a, 3)
        assert float(agent.robot.get_qpos()[0, idx]) - q0 > 0.2
    finally:
        e.close()


def _changed(a: torch.Tensor, b: torch.Tensor, levels: float = 20.0) -> float:
    """Fraction of pixels whose colour differs by more than ``levels`` grey levels in some channel."""
    return float(((a - b).abs().amax(-1) > levels).float().mean())


def test_tactile_image_and_contact_respond_to_pressing(env):
    u = env.unwrapped
    rest, _ = env.reset(seed=0)
    background = rest["sensor_data"][layout.TACTILE]["rgb"][0].float()
    images = {}
    for name, probe in u.probes.items():
        env.reset(seed=0)
        p = torch.tensor(u.probe_pose(name).p, dtype=torch.float32)
        obs, _ = servo_pad(u, p + torch.tensor([0, 0, 0.03]), steps=25)
        assert not bool(obs["extra"]["tactile_contact"][0]), f"contact above the {name} probe"
        obs, _ = servo_pad(u, p - torch.tensor([0, 0, PRESS]), steps=25)
        assert bool(obs["extra"]["tactile_contact"][0]), f"no contact on the {name} probe"
        assert int(obs["extra"]["tactile_contact_id"][0]) == int(probe.per_scene_id[0])
        images[name] = obs["sensor_data"][layout.TACTILE]["rgb"][0].float()
        assert _changed(images[name], background) > 0.02, name
    names = list(images)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            assert _changed(images[a], images[b]) > 0.02, (a, b)


def test_reset_is_deterministic_given_a_seed(env):
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    assert torch.equal(a["sensor_data"]["head"]["rgb"], b["sensor_data"]["head"]["rgb"])
    assert not torch.equal(a["sensor_data"]["head"]["rgb"], c["sensor_data"]["head"]["rgb"])


def test_bad_names_give_clear_errors():
    with pytest.raises(ValueError, match="unknown control mode 'pd_ee_delta_pose'.*pd_ee_delta_pos"):
        gym.make("EGR-SensorCheck-v0", control_mode="pd_ee_delta_pose")
    with pytest.raises(ValueError, match="unknown sensor name 'hed' \\(did you mean 'head'\\?\\)"):
        gym.make("EGR-SensorCheck-v0", sensor_configs=dict(hed=dict(width=32)))
    with pytest.raises(ValueError, match="unknown field for sensor 'head' 'widht'"):
        gym.make("EGR-SensorCheck-v0", sensor_configs=dict(head=dict(widht=32)))
    with pytest.raises(ValueError, match="unknown obs mode"):
        gym.make("EGR-SensorCheck-v0", obs_mode="pointcloud")


def test_resolution_is_configurable():
    e = gym.make("EGR-SensorCheck-v0", sensor_configs=dict(head=dict(width=32, height=48), tactile=dict(width=16,
                                                                                                      height=16)))
    try:
        obs, _ = e.reset(seed=0)
        assert obs["sensor_data"]["head"]["rgb"].shape == (1, 48, 32, 3)
        assert obs["sensor_data"]["left_wrist"]["rgb"].shape == (1, 64, 64, 3)
        assert obs["sensor_data"][layout.TACTILE]["rgb"].shape == (1, 16, 16, 3)
    finally:
        e.close()


def test_tcp_pose_in_base_matches_pose_algebra(env):
    u = env.unwrapped
    env.reset(seed=0)
    _step(env, _action(base=[1.0, 0.5, 1.0]), 15)  # drive and turn so the base frame is not the world
    for side in ("left", "right"):
        ref = (u.agent.base_link.pose.inv() * u.agent.tcp[side].pose).raw_pose
        ours = u.agent.tcp_pose_in_base(side)
        assert torch.allclose(ours[:, :3], ref[:, :3], atol=1e-5)
        # q and -q are the same rotation
        assert torch.allclose(ours[:, 3:] * torch.sign(ours[:, 3:4]), ref[:, 3:] * torch.sign(ref[:, 3:4]), atol=1e-5)


CHEST_CAMERA = """
import egr_ms.sensors as S
chest = S.Sensor("chest", "camera", (48, 48), mount="torso_link", role="head", optics="head")
S.SENSORS = (*S.SENSORS[:3], chest, S.SENSORS[3])  # before anything else reads the registry
S.BY_NAME = {s.name: s for s in S.SENSORS}
import gymnasium as gym
import egr_ms.envs  # noqa: F401
from egr_ms import layout
env = gym.make("EGR-PressButton-v0", num_envs=1, obs_mode="rgb+segmentation")
obs, info = env.reset(seed=0)
assert layout.SENSORS == ("head", "left_wrist", "right_wrist", "chest", "tactile"), layout.SENSORS
assert tuple(obs["sensor_data"]["chest"]["rgb"].shape) == (1, 48, 48, 3)
assert obs["sensor_data"]["chest"]["rgb"].float().std() > 0  # it sees the room
assert tuple(info["evidence"].shape) == (1, 5)  # one evidence column per sensor, the new one included
print("ok")
"""


def test_a_camera_with_an_existing_optics_preset_is_one_registry_line():
    import subprocess
    import sys

    run = subprocess.run([sys.executable, "-c", CHEST_CAMERA], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr[-2000:]


def test_the_gel_is_a_sprung_slab_that_the_policy_does_not_read_as_a_joint(env):
    """The compliant pad: the gel slab is what PhysX touches (gripper rubber), it slides on a passive joint with the
    spring of ``robot.GEL_STIFFNESS``, and the proprioception leaves that joint out (20 actuated joints)."""
    from egr_ms.envs import robot
    from egr_ms.envs import robot_urdf as U

    agent = env.unwrapped.agent
    gel = [c.physical_material for c in agent.gel_link._objs[0].collision_shapes]
    assert len(gel) == 10 and {(m.static_friction, m.dynamic_friction) for m in gel} == {(robot.GRIPPER_FRICTION,) * 2}
    assert agent.gel_link.name == U.GEL_LINK and not agent.tactile_link._objs[0].collision_shapes
    joint = agent.robot.joints_map[U.GEL_JOINT]
    assert float(joint.stiffness[0]) == robot.GEL_STIFFNESS and float(joint.damping[0]) == robot.GEL_DAMPING
    assert joint.limits.flatten().tolist() == pytest.approx([-U.GEL_TRAVEL, 0.0])
    obs, _ = env.reset(seed=0)
    assert obs["agent"]["qpos"].shape[-1] == agent.robot.get_qpos().shape[-1] - 1 == 20


def test_the_base_deadband_is_an_env_option_that_zeroes_small_base_commands():
    """``gym.make(task, base_deadband=0.05)`` sets the base controller's deadband: a small command leaves the base
    where it is, the default env drives it; a deadband that is not a number is refused by name."""
    import gymnasium as gym

    def base_moved(**options) -> float:
        env = gym.make("EGR-PushBlock-v0", obs_mode="state_dict", **options)
        env.reset(seed=0)
        start = env.unwrapped.agent.robot.get_qpos()[0, :3].clone()
        action = torch.zeros(env.action_space.shape)
        action[..., 0] = 0.04  # normalised x command, under the deadband
        for _ in range(5):
            env.step(action)
        moved = float((env.unwrapped.agent.robot.get_qpos()[0, :3] - start).abs().max())
        env.close()
        return moved

    assert base_moved() > 1e-3
    assert base_moved(base_deadband=0.05) < 1e-4
    with pytest.raises(ValueError, match="env option base_deadband='wide' must be a float"):
        gym.make("EGR-PushBlock-v0", base_deadband="wide")


def _press(env, depths_mm):
    """(reached depth, compression, force, image indentation) per commanded depth on the flat probe (mm, N)."""
    env.reset(seed=0)
    return [(r["surface_depth_mm"], r["compression_mm"], r["force_n"], r["image_indent_mm"])
            for r in press_flat_face(env.unwrapped, depths_mm)]


def test_the_compliant_gel_pushes_back_in_proportion_to_its_press_and_shows_it(env):
    """Force grows smoothly with depth (no force-free travel, no jump) until the backing, the gel's compression is
    the depth, and the tactile image's indentation is the compression; the rigid pad it replaced has no force until
    its backing and a jump there (scripts/diagnosis/pad_press.py writes the whole curve)."""
    from egr_ms.envs import robot
    from egr_ms.envs.robot_urdf import RIGID_PAD_UID

    rows = _press(env, [0.5, 1.0, 1.5])
    forces = [f for _, _, f, _ in rows]
    assert 0 < forces[0] < forces[1] < forces[2] < robot.GEL_STIFFNESS * 0.002, forces
    ratio = [f / (c / 1000) for _, c, f, _ in rows]  # N/m: the same stiffness at every depth
    assert max(ratio) / min(ratio) < 1.1, ratio
    for reached, compression, _, image in rows:
        assert abs(compression - reached) < 0.1 and abs(image - compression) < 0.1, rows
    rigid = gym.make("EGR-SensorCheck-v0", robot_uids=RIGID_PAD_UID)
    try:
        (_, c1, f1, i1), (_, _, f3, _) = _press(rigid, [1.0, 2.5])
        assert c1 == 0 and f1 == 0 and i1 > 0.8 and f3 > 5 * forces[2], (c1, f1, i1, f3)
    finally:
        rigid.close()


def test_a_snapshot_of_another_robot_is_refused_by_name():
    from egr_ms.envs import check_state_shapes

    current = {"articulations": {"egr_bimanual": torch.zeros(1, 55)}, "actors": {"box": torch.zeros(1, 13)}}
    check_state_shapes({"articulations": {"egr_bimanual": torch.ones(1, 55)}}, current, "the snapshot")
    with pytest.raises(ValueError, match="the snapshot has /articulations/egr_bimanual of shape \\(53,\\), this "
                                         "env's is \\(55,\\).*rebuild the benchmark"):
        check_state_shapes({"articulations": {"egr_bimanual": torch.ones(1, 53)}}, current, "the snapshot")
    with pytest.raises(ValueError, match="'/actors/ball', which this env's state lacks"):
        check_state_shapes({"actors": {"ball": torch.ones(1, 13)}}, current, "the snapshot")
