"""Drive to a table and slide a block across it onto a coloured target square with one hand."""

from __future__ import annotations

import torch
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.room import STANDOFF, TABLE_HALF, TABLE_TOP
from egr_ms.envs.task_base import Segment, SegmentedTask

BLOCK_HALF = 0.03
TARGET_HALF = 0.06


@register_env("EGR-PushBlock-v0", max_episode_steps=300)
class PushBlockEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives to a table, then pushes a block lying in front of one of its arms away from itself
    until it sits on a coloured target square drawn on the table top (a slide, not a grasp).

    **Randomizations:**
    - table centre x in [1.0, 1.8] m, y in [-1.0, 1.0] m, yaw in [-0.3, 0.3] rad
    - robot start x in [-1.6, -0.6] m, y in [-1.0, 1.0] m, yaw in [-0.6, 0.6] rad
    - side (left / right arm) uniform; block 18 cm from the table edge +-2 cm, lateral +-2 cm; target
      10-13 cm beyond the block (the arms reach about 0.64 m ahead of the base at table height); block
      and target colours: two different training palette colours

    **Success Conditions:**
    - drive_to_table: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the table
    - push: the block's centre lies within 4 cm of the target's centre and the block is on the table top
    """
    EXPERT = "egr_ms.demos.experts.push_block:PushBlockExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_table", "NAV", focal=("table",), budget=160),
        Segment("push", "MAN", focal=("block",), interaction=("target",), arm="episode", budget=120),
    )
    INSTRUCTION = "push the {color} block onto the {target} square with the {arm} hand"
    COLOR_SLOTS = {"color": "color", "target": "target_color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        self.table = room.build_table(self.scene, "table", TABLE_HALF, TABLE_TOP, patterned=not self.plain_tables)
        # a flat square of tape: seen by the cameras, no collision
        self.target = room.build_compound(self.scene, "target", [([TARGET_HALF, TARGET_HALF, 0.001], [0, 0, 0.001])],
                                          room.TRAIN_PALETTE["green"], collision=False)
        self.block = room.build_block(self.scene, "block", BLOCK_HALF, room.TRAIN_PALETTE["red"])

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            t_xy, t_yaw = self._place_on_floor("table", env_idx, (1.0, 1.8), (-1.0, 1.0), (-0.3, 0.3))
            side, sign = self._draw_side(env_idx)  # sign: +1 for the left arm (at +y)
            front = -TABLE_HALF[0]
            bx = front + 0.18 + self._rand(env_idx, -0.02, 0.02)
            by = sign * 0.23 + self._rand(env_idx, -0.02, 0.02)
            block_xy = room.local_to_world(t_xy, t_yaw, torch.stack([bx, by], -1))
            target_xy = room.local_to_world(t_xy, t_yaw, torch.stack([bx + self._rand(env_idx, 0.10, 0.13), by], -1))
            room.place(self.block, torch.cat([block_xy, torch.full((b, 1), TABLE_TOP + BLOCK_HALF)], -1), t_yaw)
            room.place(self.target, torch.cat([target_xy, torch.full((b, 1), TABLE_TOP)], -1), t_yaw)
            self.set_var("nav_goal", room.work_place(t_xy, t_yaw, front - STANDOFF), env_idx)
            self.set_var("target_xy", target_xy, env_idx)
            start = self._rand_pose(env_idx, (-1.6, -0.6), (-1.0, 1.0), (-0.6, 0.6))
            self._reset_robot(env_idx, start)
            color = self.draw_colors(env_idx, "color", ("block",))
            self.draw_colors(env_idx, "target_color", ("target",), avoid=color)
            self._begin_episode(env_idx, arm=side)

    def _block_to_target(self) -> torch.Tensor:
        return torch.linalg.norm(self.block.pose.p[:, :2] - self.task_vars["target_xy"], dim=-1)

    def segment_success(self, k: int) -> torch.Tensor:
        if k == 0:
            return self.base_near(self.nav_goal(0))
        on_table = (self.block.pose.p[:, 2] - (TABLE_TOP + BLOCK_HALF)).abs() < 0.01
        return (self._block_to_target() < 0.04) & on_table

    def _task_metrics(self) -> dict:
        return dict(block_to_target=self._block_to_target())

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of table / block / target, work place
        if self.privileged_obs:
            obs.update(tcp_to_block=self.tcp_to(self.block), block_to_target=self.target.pose.p - self.block.pose.p)
        return obs
