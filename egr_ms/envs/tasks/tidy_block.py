"""Drive to a table, pick a block with the arm on its side, drop it into the bin beside it."""

from __future__ import annotations

import torch
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.room import STANDOFF, TABLE_HALF, TABLE_TOP
from egr_ms.envs.task_base import Segment, SegmentedTask

BLOCK_HALF = 0.025
BIN_HALF = 0.09


@register_env("EGR-TidyBlock-v0", max_episode_steps=400)
class TidyBlockEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives across the room to a table, picks a coloured block lying in front of one of its arms
    and drops it into the bin further along the table on the same side. The other wrist camera sees only
    the table top.

    **Randomizations:**
    - table centre x in [1.0, 1.8] m, y in [-1.0, 1.0] m, yaw in [-0.3, 0.3] rad
    - robot start x in [-1.6, -0.6] m, y in [-1.0, 1.0] m, yaw in [-0.6, 0.6] rad
    - side (left / right arm) uniform; block offset +-3 cm along both table axes, yaw in [-0.4, 0.4] rad;
      bin offset +-2 cm; block colour from the training palette

    **Success Conditions:**
    - drive_to_table: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the table
    - pick: the active arm grasps the block and it is 4 cm above the table
    - place: the block rests inside the bin and neither gripper holds it
    """
    EXPERT = "egr_ms.demos.experts.tidy_block:TidyBlockExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_table", "NAV", focal=("table",), budget=160),
        Segment("pick", "MAN", focal=("block",), arm="episode", budget=100),
        Segment("place", "MAN", focal=("block",), interaction=("bin",), arm="episode", budget=100,
                starts_in_contact=True),
    )
    INSTRUCTION = "put the {color} block in the bin with the {arm} hand"
    COLOR_SLOTS = {"color": "color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        self.table = room.build_table(self.scene, "table", TABLE_HALF, TABLE_TOP, patterned=not self.plain_tables)
        self.bin = room.build_bin(self.scene, "bin", BIN_HALF)
        self.block = room.build_block(self.scene, "block", BLOCK_HALF, room.TRAIN_PALETTE["red"])

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            t_xy, t_yaw = self._place_on_floor("table", env_idx, (1.0, 1.8), (-1.0, 1.0), (-0.3, 0.3))
            side, sign = self._draw_side(env_idx)  # sign: +1 for the left arm (at +y)
            front = -TABLE_HALF[0]
            block_local = torch.stack([front + 0.17 + self._rand(env_idx, -0.03, 0.03),
                                       sign * 0.23 + self._rand(env_idx, -0.03, 0.03)], -1)
            bin_local = torch.stack([front + 0.17 + self._rand(env_idx, -0.02, 0.02),
                                     sign * 0.23 + sign * 0.22 + self._rand(env_idx, -0.02, 0.02)], -1)
            block_xy = room.local_to_world(t_xy, t_yaw, block_local)
            bin_xy = room.local_to_world(t_xy, t_yaw, bin_local)
            room.place(self.block, torch.cat([block_xy, torch.full((b, 1), TABLE_TOP + BLOCK_HALF)], -1),
                       t_yaw + self._rand(env_idx, -0.4, 0.4))
            room.place(self.bin, torch.cat([bin_xy, torch.full((b, 1), TABLE_TOP)], -1), t_yaw)
            self.set_var("nav_goal", room.work_place(t_xy, t_yaw, front - STANDOFF), env_idx)
            self.set_var("bin_xy", bin_xy, env_idx)
            start = self._rand_pose(env_idx, (-1.6, -0.6), (-1.0, 1.0), (-0.6, 0.6))
            self._reset_robot(env_idx, start)
            self.draw_colors(env_idx, "color", ("block",))
            self._begin_episode(env_idx, arm=side)

    def segment_success(self, k: int) -> torch.Tensor:
        z = self.block.pose.p[:, 2]
        if k == 0:
            return self.base_near(self.nav_goal(0))
        if k == 1:
            return self.grasped_by_active_arm(self.block) & (z > TABLE_TOP + BLOCK_HALF + 0.04)
        in_bin = torch.linalg.norm(self.block.pose.p[:, :2] - self.task_vars["bin_xy"], dim=-1) < BIN_HALF - 0.02
        return in_bin & (z < TABLE_TOP + 0.08) & ~self.held_by_any_arm(self.block)

    def _task_metrics(self) -> dict:
        return dict(block_grasped=self.grasped_by_active_arm(self.block),
                    tcp_to_block=torch.linalg.norm(self.active_tcp() - self.block.pose.p, dim=-1))

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of table / block / bin, work place
        if self.privileged_obs:
            obs.update(tcp_to_block=self.tcp_to(self.block), block_to_bin=self.bin.pose.p - self.block.pose.p)
        return obs
