"""Shared base of every egr-ms ManiSkill env: the robot, its sensors, tactile post-processing, checks.

Subclasses (one task per file) implement ``_load_scene``, ``_initialize_episode`` and ``evaluate`` as in
ManiSkill's own task files and call ``_build_floor`` / ``_reset_robot`` for the shared parts.

Observation additions over ManiSkill's ``rgb+segmentation`` mode:
- ``sensor_data/tactile/rgb`` is the GelSight-style image (not the pad camera's colour picture);
  ``sensor_data/tactile/segmentation`` stays the pad camera's ids (what is pressed where);
- ``extra/tactile_contact`` (B,) bool, ``extra/tactile_contact_id`` (B,) int64 (-1: none) and
  ``extra/tactile_pressed`` (B,) pressed fraction of the pad.
"""

from __future__ import annotations

import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.utils import common
from mani_skill.utils.building import actors
from mani_skill.utils.structs.types import SimConfig

from egr_ms import layout
from egr_ms.choices import choice_error
from egr_ms.env_options import ENV_OPTIONS, check_env_options
from egr_ms.envs import tactile
from egr_ms.envs.robot import CONTROL_MODES, BaseVelController, MobileBimanual
from egr_ms.envs.robot_urdf import ROBOT_UID, ROBOT_UIDS
from egr_ms.envs.tactile_pad import TactilePad

CAMERA_FIELDS = ("width", "height", "fov", "near", "far", "pose", "shader_pack")
def check_sensor_configs(sensor_configs: dict | None) -> None:
    """Reject unknown sensor names or fields in a ``sensor_configs`` override with a clear message.

    Accepts ManiSkill's two forms: global fields (``dict(width=128)``) and per-sensor dicts
    (``dict(head=dict(width=128))``).
    """
    for key, value in (sensor_configs or {}).items():
        if isinstance(value, dict):
            if key not in layout.SENSORS:
                raise choice_error("sensor name", key, layout.SENSORS)
            for field in value:
                if field not in CAMERA_FIELDS:
                    raise choice_error(f"field for sensor {key!r}", field, CAMERA_FIELDS)
        elif key not in CAMERA_FIELDS:
            raise choice_error("sensor name or field", key, (*layout.SENSORS, *CAMERA_FIELDS))


def as_batch(value, like: torch.Tensor) -> torch.Tensor:
    """``value`` (numpy or torch) as a tensor of ``like``'s shape (B, *S) on its device.

    ``value`` is either batched, (B, *S) or (B, prod(S)), or one env's, (*S) or (prod(S),), then repeated over the
    batch: our snapshots (``demos.benchmark``) pass batched tensors, ManiSkill's replay tool one frame of an HDF5
    file (numpy, no batch axis), and the task's bookkeeping is saved flat, (B, D), but kept (B,) for scalars.
    """
    value = common.to_tensor(value, like.device).reshape(-1, *like.shape[1:])
    return value.expand_as(like) if value.shape[0] == 1 else value


class BimanualEnv(BaseEnv):
    """Base env: the mobile bimanual robot on a floor; tasks add their scene on top."""

    SUPPORTED_ROBOTS = list(ROBOT_UIDS)
    SUPPORTED_REWARD_MODES = ("sparse", "none")
    SUPPORTED_OBS_MODES = ("state", "state_dict", "rgb+segmentation", "rgb", "none", "sensor_data")
    agent: MobileBimanual
    tactile_config = tactile.DEFAULT
    floor_color = (0.55, 0.50, 0.45, 1.0)

    def __init__(self, *args, robot_uids=ROBOT_UID, control_mode: str | None = None,
                 sensor_configs: dict | None = None, base_deadband: float = ENV_OPTIONS["base_deadband"],
                 plain_tables: bool = ENV_OPTIONS["plain_tables"], **kwargs):
        if control_mode is not None and control_mode not in CONTROL_MODES:
            raise choice_error("control mode", control_mode, CONTROL_MODES)
        # set before ManiSkill's __init__, which loads the agent and the scene
        self.env_options = check_env_options(dict(base_deadband=base_deadband, plain_tables=plain_tables))
        self.plain_tables = self.env_options["plain_tables"]
        check_sensor_configs(sensor_configs)
        kwargs.setdefault("obs_mode", "rgb+segmentation")
        kwargs.setdefault("reward_mode", "sparse")  # imitation only: the reward is task success
        if kwargs["obs_mode"] not in self.SUPPORTED_OBS_MODES:
            raise choice_error("obs mode", kwargs["obs_mode"], self.SUPPORTED_OBS_MODES)
        super().__init__(*args, robot_uids=robot_uids, control_mode=control_mode,
                         sensor_configs=sensor_configs or {}, **kwargs)

    @property
    def _default_sim_config(self):
        return SimConfig(sim_freq=100, control_freq=layout.CONTROL_FREQ)

    @property
    def _default_human_render_camera_configs(self):
        from mani_skill.sensors.camera import CameraConfig
        from mani_skill.utils import sapien_utils

        pose = sapien_utils.look_at([-1.2, -1.6, 2.0], [0.6, 0.0, 0.6])
        return CameraConfig("render_camera", pose, 256, 256, 1.0, 0.01, 20)

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())
        for ctrl in self.agent.controller.controllers.values():
            if isinstance(ctrl, BaseVelController):
                ctrl.deadband = self.env_options["base_deadband"]

    def _build_floor(self, size: float = 20.0):
        """A flat box floor: two triangles' worth of rendering, unlike ManiSkill's textured ground."""
        self.floor = actors.build_box(self.scene, [size / 2, size / 2, 0.01], self.floor_color, "floor",
                                      body_type="static", initial_pose=sapien.Pose([0, 0, -0.01]))
        return self.floor

    def _reset_robot(self, env_idx: torch.Tensor, base_xy_yaw: torch.Tensor | None = None, torso: float = 0.0,
                     arm_pose: dict[str, float] | None = None):
        """Put the robot of ``env_idx`` at rest at base pose (b, 3), torso lift and arm pose (default rest)."""
        b = len(env_idx)
        if base_xy_yaw is None:
            base_xy_yaw = torch.zeros(b, 3, device=self.device)
        qpos = self.agent.rest_qpos(base_xy_yaw, torso, arm_pose)
        self.agent.reset(qpos)
        self.agent.robot.set_pose(sapien.Pose())

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None):
        """ManiSkill's ``set_state_dict``, plus the controller state its ``get_state_dict`` saves (ManiSkill
        3.0.1 saves e.g. the torso's accumulated target but does not restore it). Values may be batched tensors
        or one env's numpy arrays (``as_batch``)."""
        super().set_state_dict(state, env_idx)
        saved = state.get("controller")
        if not saved:
            return
        for uid, ctrl_state in saved.items():
            ctrl = self.agent.controller.controllers[uid]
            merged = ctrl.get_state()
            for key, value in ctrl_state.items():
                value = as_batch(value, merged[key])
                if env_idx is None:
                    merged[key] = value.clone()
                else:
                    merged[key][env_idx] = value[env_idx]
            ctrl.set_state(merged)

    # ------------------------------------------------------------------ tactile
    def _setup_sensors(self, options: dict):
        super()._setup_sensors(options)
        # scene.sensors is this same dict, so the pad replaces its camera for capture and observation
        self._sensors[layout.TACTILE] = TactilePad(self._sensors[layout.TACTILE], self.tactile_config)

    def _get_obs_with_sensor_data(self, info: dict, apply_texture_transforms: bool = True) -> dict:
        obs = super()._get_obs_with_sensor_data(info, apply_texture_transforms)
        pad = self.scene.sensors[layout.TACTILE].get_obs()
        obs["sensor_data"][layout.TACTILE] = {"rgb": pad["rgb"], "segmentation": pad["segmentation"]}
        obs["extra"]["tactile_contact"] = pad["contact"]
        obs["extra"]["tactile_contact_id"] = pad["contact_id"]
        obs["extra"]["tactile_pressed"] = pad["pressed"]
        return obs
