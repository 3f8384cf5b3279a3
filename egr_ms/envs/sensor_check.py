"""A fixed scene for checking the robot and its sensors (contact sheet, tests, benchmark).

Not a benchmark task (those come one per file in ``egr_ms.envs``): it has no success criterion.
"""

from __future__ import annotations

import numpy as np
import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs import Pose

from egr_ms.envs.base_env import BimanualEnv


@register_env("EGR-SensorCheck-v0", max_episode_steps=200)
class SensorCheckEnv(BimanualEnv):
    """
    **Task Description:**
    The robot stands before a table with a red cube in front of the left gripper, a blue cube in front of the
    right gripper, and three fixed touch probes to the right: a flat plate, a horizontal edge (a box turned
    45 degrees about x), and a plate with a 3 mm bump.

    **Randomizations:**
    - the cubes' xy positions are jittered by up to +-2 cm per episode (seeded); the probes are fixed

    **Success Conditions:**
    - none (a sensor check scene); ``evaluate`` reports the cubes' heights for the controller tests
    """

    TABLE_TOP = 0.55
    TABLE_X = 0.75
    CUBE_HALF = 0.025
    # probe tops sit 4.5 cm below the pad at rest, so a straight press reaches them
    PROBE_Y = (-0.05, -0.23, -0.41)
    PROBE_X = 0.52
    PROBE_TOP = 0.60

    def _load_scene(self, options: dict):
        self._build_floor()
        self.table = actors.build_box(self.scene, [0.35, 0.8, self.TABLE_TOP / 2], (0.6, 0.45, 0.3, 1), "table",
                                      body_type="static",
                                      initial_pose=sapien.Pose([self.TABLE_X + 0.1, 0, self.TABLE_TOP / 2]))
        self.left_cube = actors.build_cube(self.scene, self.CUBE_HALF, (0.85, 0.1, 0.1, 1), "left_cube",
                                           initial_pose=sapien.Pose([0.6, 0.23, 1]))
        self.right_cube = actors.build_cube(self.scene, self.CUBE_HALF, (0.1, 0.2, 0.85, 1), "right_cube",
                                            initial_pose=sapien.Pose([0.6, -0.23, 1]))
        self.probes = {name: self._build_probe(name) for name in ("flat", "edge", "bump")}

    def _build_probe(self, name: str):
        """A static probe whose top is at ``PROBE_TOP``, standing on the table."""
        grey = sapien.render.RenderMaterial(base_color=(0.7, 0.7, 0.7, 1))
        half_h = (self.PROBE_TOP - self.TABLE_TOP) / 2
        builder = self.scene.create_actor_builder()
        parts = []
        if name == "edge":
            # a square bar along y turned 45 degrees about y: its ridge is the top
            s = 0.015
            q = [np.cos(np.pi / 8), 0, np.sin(np.pi / 8), 0]
            parts.append(("box", [s, 0.03, s], sapien.Pose([0, 0, -s * np.sqrt(2)], q)))
            parts.append(("box", [0.03, 0.03, half_h - s], sapien.Pose([0, 0, -half_h - s])))
        else:
            bump = 0.003 if name == "bump" else 0.0
            parts.append(("box", [0.03, 0.03, half_h - bump / 2], sapien.Pose([0, 0, -half_h - bump / 2])))
            if bump:
                parts.append(("sphere", [bump], sapien.Pose([0, 0, -bump])))
        for kind, size, pose in parts:
            if kind == "box":
                builder.add_box_collision(pose, half_size=size)
                builder.add_box_visual(pose, half_size=size, material=grey)
            else:
                builder.add_sphere_collision(pose, radius=size[0])
                builder.add_sphere_visual(pose, radius=size[0], material=grey)
        builder.initial_pose = self.probe_pose(name)
        return builder.build_static(f"{name}_probe")

    def probe_pose(self, name: str) -> sapien.Pose:
        """Where probe ``name`` sits (its top at ``PROBE_TOP``); tests move the robot over it."""
        y = dict(zip(("flat", "edge", "bump"), self.PROBE_Y, strict=True))[name]
        return sapien.Pose([self.PROBE_X, y, self.PROBE_TOP])

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            self._reset_robot(env_idx)
            for cube, y in ((self.left_cube, 0.23), (self.right_cube, -0.23)):
                xy = torch.tensor([0.62, y]) + (torch.rand(b, 2) * 2 - 1) * 0.02
                p = torch.cat([xy, torch.full((b, 1), self.TABLE_TOP + self.CUBE_HALF)], -1)
                cube.set_pose(Pose.create_from_pq(p, torch.tensor([1.0, 0, 0, 0]).expand(b, 4)))

    def evaluate(self):
        return dict(left_cube_z=self.left_cube.pose.p[:, 2], right_cube_z=self.right_cube.pose.p[:, 2])

    def _get_obs_extra(self, info: dict):
        return dict()

