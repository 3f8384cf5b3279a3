"""The mobile bimanual robot as a registered ManiSkill agent, with its cameras and tactile pad.

Control modes (action layout in ``egr_ms.layout``):
- ``pd_ee_delta_pos`` (default, 12 dims): base velocity (x, y, yaw; base frame), torso lift delta, left arm EE
  delta position (torso frame), left gripper, right arm EE delta position, right gripper.
- ``pd_joint_delta_pos`` (18 dims): the same with the two arms as 6 joint-position deltas each.

Sensors: ``head`` (torso, forward and down), ``left_wrist`` and ``right_wrist`` (on the hands, looking along
the approach axis past the fingertips), all RGB + segmentation at 64x64 by default, and ``tactile``: a depth
camera inside the right gripper's fingertip pad (32x32) whose picture ``egr_ms.envs.tactile`` turns into a
GelSight-style image. Their names, sizes and mounts come from ``egr_ms.sensors``; ``CAMERA_OPTICS`` holds the
optics presets.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.controllers import (
    PDBaseVelControllerConfig,
    PDEEPosControllerConfig,
    PDJointPosControllerConfig,
    PDJointPosMimicControllerConfig,
)
from mani_skill.agents.controllers.pd_base_vel import PDBaseVelController
from mani_skill.agents.controllers.pd_ee_pose import PDEEPosController
from mani_skill.agents.registration import register_agent
from mani_skill.sensors.camera import CameraConfig

from egr_ms import sensors
from egr_ms.envs import robot_urdf as U
from egr_ms.envs import room

CONTROL_MODES = ("pd_ee_delta_pos", "pd_joint_delta_pos")

# Rest pose: grippers open, pointing down in front of the shoulders at about table height.
REST_ARM = {"yaw": 0.0, "shoulder": -0.2, "elbow": 1.2, "forearm_roll": 0.0, "wrist_pitch": 0.57, "wrist_roll": 0.0}

# Per-step limits of the normalised actions (control at 20 Hz).
BASE_VEL = (0.6, 0.6, 1.2)  # m/s, m/s, rad/s
GRIPPER_FRICTION = 2.0  # fingers and tactile pad: rubber-like, so thin objects do not slip out of a grasp
# The compliant gel (robot_urdf._tactile_pad): a passive spring-damper on the slab's slide along the pad normal. The
# stiffness sets the force a press of a given depth makes; the damping, a little over critical for the slab's mass
# (2 sqrt(k m) = 3.5 N s/m), keeps the slab from ringing at the 100 Hz physics. Chosen from the press curve and the
# slide's robustness to a press bias (results/touch_pad/README.md).
GEL_STIFFNESS = 300.0  # N/m (0.3 N per mm of press)
GEL_DAMPING = 5.0  # N s/m
TORSO_STEP = 0.02  # m per control step
EE_STEP = 0.03  # m per control step
JOINT_STEP = 0.1  # rad per control step

TACTILE_NEAR = 0.002  # clips the pad's back face; anything nearer than this is inside the housing
TACTILE_FAR = U.PAD_DEPTH + 0.001  # just past the gel surface: farther geometry is not seen
# Field of view so the pad's sides stay out of view: half-width at the gel surface is 95% of the pad's.
TACTILE_FOV = 2 * float(np.arctan(0.95 * U.PAD_HALF / U.PAD_DEPTH))


class EEPosController(PDEEPosController):
    """ManiSkill's EE delta-position controller, with the EE pose in the root frame computed once per action.

    ManiSkill's ``set_action`` reads ``ee_pose_at_base`` twice (previous pose and IK seed); on the CPU each read
    is ~0.5 ms of small-tensor pose algebra. Behaviour is unchanged.
    """

    _pose_cache = None

    @property
    def ee_pose_at_base(self):
        if self._pose_cache is not None:
            return self._pose_cache
        return super().ee_pose_at_base

    def set_action(self, action):
        self._pose_cache = super().ee_pose_at_base
        try:
            super().set_action(action)
        finally:
            self._pose_cache = None


class EEPosControllerConfig(PDEEPosControllerConfig):
    controller_cls = EEPosController


def deadband(action: torch.Tensor, threshold: float) -> torch.Tensor:
    """(B, 3) normalised base commands with every row whose components are all under ``threshold`` set to 0.

    >>> deadband(torch.tensor([[0.01, -0.04, 0.02], [0.01, 0.25, 0.0]]), 0.05).tolist()
    [[0.0, 0.0, 0.0], [0.009999999776482582, 0.25, 0.0]]
    """
    if threshold <= 0:
        return action
    return torch.where(action.abs().amax(-1, keepdim=True) < threshold, torch.zeros_like(action), action)


class BaseVelController(PDBaseVelController):
    """ManiSkill's base velocity controller with an optional deadband on the normalised command (the env's
    ``base_deadband``, which sets ``deadband`` after building the agent)."""

    deadband: float = 0.0

    def set_action(self, action):
        super().set_action(deadband(torch.as_tensor(action), self.deadband))


class BaseVelControllerConfig(PDBaseVelControllerConfig):
    controller_cls = BaseVelController


def _camera_quat(pitch: float) -> list[float]:
    """wxyz quaternion of a rotation about y by ``pitch`` (a SAPIEN camera looks along +x)."""
    return [float(np.cos(pitch / 2)), 0.0, float(np.sin(pitch / 2)), 0.0]


HEAD_FOV = 1.0  # rad (57 deg): wide enough for the room ahead, narrow enough that objects on a table cover
# pixels at 64x64 (the head must be "useful" in manipulation, appendix B Filter 2)
WRIST_QUAT = _camera_quat(0.3)  # along the approach axis, tilted back toward the base: the view covers the
# gripper's work space, not the room ahead (driving up to furniture, the wrists see it only on arrival)
_WRIST_OPTICS = dict(pose=sapien.Pose([U.WRIST + U.HAND + 0.001, 0, 0.035], WRIST_QUAT), fov=1.2, near=0.01, far=5)
# Optics presets (egr_ms.sensors: a sensor's ``optics``, by default its role): the camera's pose on its mount link,
# field of view and clipping planes
CAMERA_OPTICS: dict[str, dict] = {
    "head": dict(pose=sapien.Pose(), fov=HEAD_FOV, near=0.05, far=12),
    "wrist": _WRIST_OPTICS,
    "tactile": dict(pose=sapien.Pose(), fov=TACTILE_FOV, near=TACTILE_NEAR, far=TACTILE_FAR, shader_pack="default"),
}
_missing = [s.name for s in sensors.SENSORS if s.optics_preset not in CAMERA_OPTICS]
if _missing:
    raise ValueError(f"sensors {_missing} of egr_ms.sensors name optics presets envs.robot.CAMERA_OPTICS lacks")


@register_agent()
class MobileBimanual(BaseAgent):
    uid = U.ROBOT_UID
    fix_root_link = True  # the base moves through the virtual x / y / yaw joints
    # Self-collision between the two arms is not modelled: the scripted experts keep the arms apart, and
    # PhysX contact pairs inside a 40-link articulation cost step time on the CPU.
    disable_self_collisions = True
    urdf_config = dict(
        _materials=dict(gripper=dict(static_friction=GRIPPER_FRICTION, dynamic_friction=GRIPPER_FRICTION,
                                     restitution=0.0)),
        link={
            f"{s}_finger{k}": dict(material="gripper", patch_radius=0.05, min_patch_radius=0.05)
            for s in U.SIDES for k in (1, 2)
        } | {U.GEL_LINK: dict(material="gripper", patch_radius=0.05, min_patch_radius=0.05)},
    )
    compliant_pad = True

    def __init__(self, *args, **kwargs):
        paths = U.write_urdfs(compliant_pad=self.compliant_pad)
        self.urdf_path = str(paths["robot"])
        self._ik_urdfs = {"left": str(paths["left"]), "right": str(paths["right"])}
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------------ sensors
    @property
    def _sensor_configs(self):
        # name, size and mount from the sensor registry; the optics from its CAMERA_OPTICS preset
        return [CameraConfig(s.name, width=s.size[1], height=s.size[0], entity_uid=s.mount,
                             **CAMERA_OPTICS[s.optics_preset]) for s in sensors.SENSORS]

    # ------------------------------------------------------------------ controllers
    @property
    def _controller_configs(self):
        base = BaseVelControllerConfig(U.BASE_JOINTS, lower=[-v for v in BASE_VEL], upper=list(BASE_VEL),
                                         damping=1000, force_limit=2000)
        torso = PDJointPosControllerConfig([U.TORSO_JOINT], -TORSO_STEP, TORSO_STEP, stiffness=1e5,
                                           damping=3e3, force_limit=1e5, use_delta=True, use_target=True)

        def ee(side):
            return EEPosControllerConfig(U.arm_joint_names(side), -EE_STEP, EE_STEP, stiffness=1e4,
                                           damping=2e2, force_limit=500, ee_link=U.tcp_link(side),
                                           urdf_path=self._ik_urdfs[side], root_link_name=U.TORSO_LINK)

        def joints(side):
            return PDJointPosControllerConfig(U.arm_joint_names(side), -JOINT_STEP, JOINT_STEP,
                                              stiffness=1e4, damping=2e2, force_limit=500, use_delta=True)

        def gripper(side):
            j1, j2 = U.finger_joint_names(side)
            # lower bound below the joint limit: keeps squeezing force on thin objects (as ManiSkill's Panda)
            return PDJointPosMimicControllerConfig([j1, j2], lower=-0.01, upper=U.FINGER_RANGE[1],
                                                   stiffness=1e3, damping=1e2, force_limit=100,
                                                   mimic={j2: {"joint": j1}})

        # dict order is the action layout of egr_ms.layout
        return {
            "pd_ee_delta_pos": dict(base=base, torso=torso, left_arm=ee("left"), left_gripper=gripper("left"),
                                    right_arm=ee("right"), right_gripper=gripper("right")),
            "pd_joint_delta_pos": dict(base=base, torso=torso, left_arm=joints("left"),
                                       left_gripper=gripper("left"), right_arm=joints("right"),
                                       right_gripper=gripper("right")),
        }

    def _after_init(self):
        self.tcp = {s: self.robot.links_map[U.tcp_link(s)] for s in U.SIDES}
        self.torso = self.robot.links_map[U.TORSO_LINK]
        self.base_link = self.robot.links_map["base_link"]
        self.tactile_link = self.robot.links_map[U.TACTILE_LINK]  # the pad camera's mount
        # what PhysX touches of the pad: the sprung gel slab, or the rigid pad's own box
        self.gel_link = self.robot.links_map[U.GEL_LINK if self.compliant_pad else U.TACTILE_LINK]
        if self.compliant_pad:
            gel = self.robot.joints_map[U.GEL_JOINT]
            gel.set_drive_properties(stiffness=GEL_STIFFNESS, damping=GEL_DAMPING)
            if not self.scene.gpu_sim_enabled:  # on physx_cuda the buffers come later; PhysX's default target is 0
                gel.set_drive_target(torch.zeros(1, device=self.device))  # the slab out, at the gel surface
        self.fingers = {s: [self.robot.links_map[f"{s}_finger{k}"] for k in (1, 2)] for s in U.SIDES}
        names = [j.name for j in self.robot.active_joints]
        self._qidx = {n: i for i, n in enumerate(names)}
        # the actuated joints: the proprioception a policy sees leaves the passive gel slide out (the gel's
        # compression is what the tactile image shows, not a joint reading)
        self._actuated = [i for i, n in enumerate(names) if n != U.GEL_JOINT]

    # ------------------------------------------------------------------ state
    def joint_index(self, name: str) -> int:
        return self._qidx[name]

    def rest_qpos(self, base_xy_yaw: torch.Tensor | None = None, torso: float = 0.0,
                  arm_pose: dict[str, float] | None = None) -> torch.Tensor:
        """(B, n_joints) rest configuration; ``base_xy_yaw`` is (B, 3); ``arm_pose`` (joint suffix -> angle,
        default ``REST_ARM``) sets both arms."""
        arm_pose = REST_ARM if arm_pose is None else arm_pose
        b = self.scene.num_envs if base_xy_yaw is None else len(base_xy_yaw)
        q = torch.zeros(b, len(self._qidx), device=self.device)
        if base_xy_yaw is not None:
            for k, name in enumerate(U.BASE_JOINTS):
                q[:, self._qidx[name]] = base_xy_yaw[:, k]
        q[:, self._qidx[U.TORSO_JOINT]] = torso
        for side in U.SIDES:
            for name, value in arm_pose.items():
                q[:, self._qidx[f"{side}_{name}_joint"]] = value
            for joint in U.finger_joint_names(side):
                q[:, self._qidx[joint]] = U.FINGER_RANGE[1]
        return q

    def set_base_pose(self, base_xy_yaw: torch.Tensor) -> None:
        """Teleport the base to (B, 3) x, y, yaw, keeping every other joint where it is."""
        q = self.robot.get_qpos().clone()
        for k, name in enumerate(U.BASE_JOINTS):
            q[:, self._qidx[name]] = base_xy_yaw[:, k]
        self.robot.set_qpos(q)

    @property
    def base_pose(self) -> torch.Tensor:
        """(B, 3) base x, y, yaw in the world frame."""
        q = self.robot.get_qpos()
        return q[:, [self._qidx[n] for n in U.BASE_JOINTS]]

    def gripper_width(self) -> torch.Tensor:
        """(B, 2) opening of the left and right grippers (distance between the fingers' centre lines)."""
        q = self.robot.get_qpos()
        return torch.stack([q[:, [self._qidx[j] for j in U.finger_joint_names(s)]].sum(-1) for s in U.SIDES], -1)

    def to_base_frame(self, d: torch.Tensor) -> torch.Tensor:
        """(B, 3) world vectors (displacements) in the base frame, the frame of the base velocity command and,
        up to the torso's offset, of the arms' EE deltas: the world turned by the base yaw about z."""
        yaw = self.base_pose[:, 2]
        c, s = torch.cos(yaw), torch.sin(yaw)
        return torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)

    def tcp_pose_in_base(self, side: str) -> torch.Tensor:
        """(B, 7) tool-centre pose (xyz, wxyz) in the base frame.

        The base frame is the world frame turned by the base yaw about z and shifted by the base x, y (the
        base joints are x, y, yaw); written out here because generic pose algebra costs ~1 ms per step.
        """
        base = self.base_pose
        world = self.tcp[side].pose.raw_pose
        offset = torch.cat([base[:, :2], torch.zeros_like(base[:, :1])], -1)
        p = self.to_base_frame(world[:, :3] - offset)
        yaw = base[:, 2]
        # q_base^-1 * q with q_base = (cos(yaw/2), 0, 0, sin(yaw/2))
        hc, hs = torch.cos(yaw / 2), torch.sin(yaw / 2)
        w, qx, qy, qz = world[:, 3:].unbind(-1)
        q = torch.stack([hc * w + hs * qz, hc * qx + hs * qy, hc * qy - hs * qx, hc * qz - hs * w], -1)
        return torch.cat([p, q], -1)

    def gel_centre(self) -> torch.Tensor:
        """(B, 3) world position of the centre of the tactile pad's undeformed gel surface."""
        pose = self.tactile_link.pose
        return pose.p + U.PAD_DEPTH * room.quat_x_axis(pose.q)

    def gel_compression(self) -> torch.Tensor:
        """(B,) how far the gel surface is pushed in (m): the sprung slab's travel; 0 on the rigid pad."""
        if not self.compliant_pad:
            return torch.zeros(self.scene.num_envs, device=self.device)
        return -self.robot.get_qpos()[:, self._qidx[U.GEL_JOINT]]

    def pad_force(self) -> torch.Tensor:
        """(B,) magnitude of the net contact force on the pad (N): what PhysX touches of it, ``gel_link``."""
        return torch.linalg.norm(self.gel_link.get_net_contact_forces(), dim=-1)

    def get_proprioception(self):
        obs = super().get_proprioception()
        obs["qpos"], obs["qvel"] = obs["qpos"][:, self._actuated], obs["qvel"][:, self._actuated]
        obs["base_pose"] = self.base_pose
        obs["gripper_width"] = self.gripper_width()
        for side in U.SIDES:
            obs[f"{side}_tcp_pose"] = self.tcp_pose_in_base(side)
        return obs

    def is_touching(self, side: str, actor, min_force: float = 1e-3) -> torch.Tensor:
        """(B,) bool: a finger (or, on the right, the tactile pad) of ``side`` touches ``actor``."""
        links = self.fingers[side] + ([self.gel_link] if side == "right" else [])
        return torch.stack([self._force(link, actor) for link in links], 0).amax(0) > min_force

    def _force(self, link, actor) -> torch.Tensor:
        return torch.linalg.norm(self.scene.get_pairwise_contact_forces(link, actor), dim=-1)

    def is_grasping(self, side: str, actor, min_force: float = 0.5) -> torch.Tensor:
        """(B,) bool: both jaws of ``side`` press on ``actor`` (ManiSkill's Panda test, without the angle).
        On the right, the tactile pad at finger1's tip counts as part of that jaw."""
        f1, f2 = (self._force(f, actor) for f in self.fingers[side])
        if side == "right":
            f1 = torch.maximum(f1, self._force(self.gel_link, actor))
        return (f1 >= min_force) & (f2 >= min_force)

    def is_static(self, threshold: float = 0.2) -> torch.Tensor:
        qvel = self.robot.get_qvel()
        return torch.max(torch.abs(qvel), 1)[0] <= threshold


@register_agent()
class MobileBimanualRigidPad(MobileBimanual):
    """The robot with the rigid tactile pad it had before the compliant gel: a control for the pad's physics
    (``scripts/diagnosis/touch_bias.py``), not a benchmark robot."""

    uid = U.RIGID_PAD_UID
    compliant_pad = False
    urdf_config = dict(
        _materials=MobileBimanual.urdf_config["_materials"],
        link={k: v for k, v in MobileBimanual.urdf_config["link"].items() if k != U.GEL_LINK}
        | {U.TACTILE_LINK: dict(material="gripper", patch_radius=0.05, min_patch_radius=0.05)},
    )
