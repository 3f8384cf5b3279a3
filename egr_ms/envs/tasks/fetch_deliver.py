"""Fetch a cup from a counter on one side of the room and put it on a tray on a table on the other side."""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.room import STANDOFF, TABLE_HALF, TABLE_TOP
from egr_ms.envs.task_base import Segment, SegmentedTask

COUNTER_HALF = (0.30, 0.60)
CUP_HALF = (0.025, 0.025, 0.045)  # a box 'cup', 5 cm wide so the open gripper (8 cm) closes on it
TRAY_HALF = 0.10
TRAY_RIM = 0.02
ARM_Y = 0.23  # lateral offset of each arm's rest TCP from the base centre
COUNTER_COLOR = (0.45, 0.48, 0.55, 1.0)  # grey-blue, unlike the wooden table


@register_env("EGR-FetchDeliver-v0", max_episode_steps=500)
class FetchDeliverEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives to a counter on the far (+x) side of the room, picks the coloured cup standing in front
    of one of its arms, carries it across the room to a table on the other (-x) side and puts it on the tray
    in front of the same arm. While it drives, the wrist cameras see the floor (and, carrying, the cup).

    **Randomizations:**
    - counter centre x in [1.8, 2.2] m, y in [-1.0, 1.0] m, yaw in [-0.3, 0.3] rad (its front faces -x)
    - table centre x in [-2.2, -1.8] m, y in [-1.0, 1.0] m, yaw pi + [-0.3, 0.3] rad (its front faces +x)
    - robot start x in [-0.7, -0.2] m, y in [-0.8, 0.8] m, yaw in [-0.5, 0.5] rad
    - side (left / right arm) uniform; cup offset +-3 cm along both counter axes, yaw in [-0.4, 0.4] rad;
      tray offset +-2 cm; cup and tray colours: two different ones of the training palette

    **Success Conditions:**
    - drive_to_counter: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the counter
    - pick: the active arm grasps the cup and it is 4 cm above the counter
    - carry_to_table: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the table, cup
      still grasped
    - place: the cup stands on the tray and neither gripper holds it
    """
    EXPERT = "egr_ms.demos.experts.fetch_deliver:FetchDeliverExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_counter", "NAV", focal=("counter",), budget=100),
        Segment("pick", "MAN", focal=("cup",), arm="episode", budget=80),
        Segment("carry_to_table", "NAV", focal=("table",), budget=200),
        Segment("place", "MAN", focal=("cup",), interaction=("tray",), arm="episode", budget=80,
                starts_in_contact=True),
    )
    INSTRUCTION = "bring the {color} cup from the counter to the {tray} tray on the table with the {arm} hand"
    COLOR_SLOTS = {"color": "cup_color", "tray": "tray_color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        hx, hy = COUNTER_HALF
        self.counter = room.build_compound(self.scene, "counter", [([hx, hy, TABLE_TOP / 2], [0, 0, TABLE_TOP / 2])],
                                           COUNTER_COLOR)
        self.table = room.build_table(self.scene, "table", TABLE_HALF, TABLE_TOP, patterned=not self.plain_tables)
        self.tray = room.build_bin(self.scene, "tray", TRAY_HALF, TRAY_RIM)
        self.cup = actors.build_box(self.scene, list(CUP_HALF), room.TRAIN_PALETTE["red"], "cup",
                                    initial_pose=sapien.Pose([0, 0, -4]))

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            c_xy, c_yaw = self._place_on_floor("counter", env_idx, (1.8, 2.2), (-1.0, 1.0), (-0.3, 0.3))
            # the table faces the counter across the room
            t_xy, t_yaw = self._place_on_floor("table", env_idx, (-2.2, -1.8), (-1.0, 1.0),
                                               (torch.pi - 0.3, torch.pi + 0.3))
            side, sign = self._draw_side(env_idx)  # +y for the left arm
            front = -COUNTER_HALF[0]
            cup_local = torch.stack([front + 0.17 + self._rand(env_idx, -0.03, 0.03),
                                     sign * ARM_Y + self._rand(env_idx, -0.03, 0.03)], -1)
            tray_local = torch.stack([-TABLE_HALF[0] + 0.17 + self._rand(env_idx, -0.02, 0.02),
                                      sign * ARM_Y + self._rand(env_idx, -0.02, 0.02)], -1)
            cup_xy = room.local_to_world(c_xy, c_yaw, cup_local)
            tray_xy = room.local_to_world(t_xy, t_yaw, tray_local)
            room.place(self.cup, torch.cat([cup_xy, torch.full((b, 1), TABLE_TOP + CUP_HALF[2])], -1),
                       c_yaw + self._rand(env_idx, -0.4, 0.4))
            room.place(self.tray, torch.cat([tray_xy, torch.full((b, 1), TABLE_TOP)], -1), t_yaw)
            self.set_var("nav_goal_0", room.work_place(c_xy, c_yaw, front - STANDOFF), env_idx)
            self.set_var("nav_goal_1", room.work_place(t_xy, t_yaw, front - STANDOFF), env_idx)
            self.set_var("tray_xy", tray_xy, env_idx)
            start = self._rand_pose(env_idx, (-0.7, -0.2), (-0.8, 0.8), (-0.5, 0.5))
            self._reset_robot(env_idx, start)
            cup_c = self.draw_colors(env_idx, "cup_color", ("cup",))
            self.draw_colors(env_idx, "tray_color", ("tray",), avoid=cup_c)
            self._begin_episode(env_idx, arm=side)

    def segment_success(self, k: int) -> torch.Tensor:
        z = self.cup.pose.p[:, 2]
        if k == 0:
            return self.base_near(self.nav_goal(0))
        if k == 1:
            return self.grasped_by_active_arm(self.cup) & (z > TABLE_TOP + CUP_HALF[2] + 0.04)
        if k == 2:
            return self.base_near(self.nav_goal(2)) & self.grasped_by_active_arm(self.cup)
        on_tray = torch.linalg.norm(self.cup.pose.p[:, :2] - self.task_vars["tray_xy"], dim=-1) < TRAY_HALF - 0.03
        return on_tray & (z < TABLE_TOP + CUP_HALF[2] + 0.04) & ~self.held_by_any_arm(self.cup)

    def _task_metrics(self) -> dict:
        return dict(cup_grasped=self.grasped_by_active_arm(self.cup),
                    tcp_to_cup=torch.linalg.norm(self.active_tcp() - self.cup.pose.p, dim=-1),
                    cup_to_tray=torch.linalg.norm(self.cup.pose.p[:, :2] - self.task_vars["tray_xy"], dim=-1),
                    base_to_goal=self.base_to_work_place())

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of counter / cup / table / tray, both work places
        if self.privileged_obs:
            obs.update(tcp_to_cup=self.tcp_to(self.cup), cup_to_tray=self.tray.pose.p - self.cup.pose.p)
        return obs
