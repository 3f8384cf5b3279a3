"""Scripted expert for EGR-CrossRoom-v0: drive to the doorway, through it to the cabinet, push the drawer in."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import Expert, arm_action, drive_action, tcp_of
from egr_ms.envs.tasks.cross_room import DRAWER_HALF, PUSH

PUSH_DEPTH = PUSH + 0.03  # m the TCP aims past the drawer's start front: the segment's 3 cm plus slack


class CrossRoomExpert(Expert):
    # phases: 0 drive to doorway, 1 drive to cabinet, 2 push the drawer (gripper closed)
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        start = env.task_vars["drawer_start"]  # (B, 3) drawer x, y, yaw (= the cabinet's yaw) at the start
        inward = torch.stack([torch.cos(start[:, 2]), torch.sin(start[:, 2])], -1)  # the cabinet's +x
        tcp = tcp_of(env, side)
        front = start[:, :2] + (PUSH_DEPTH - DRAWER_HALF[0]) * inward
        target = torch.cat([front, tcp[:, 2:]], -1)  # straight in at the hand's height
        goal = torch.where((ph == 0)[:, None], env.nav_goal(0), env.nav_goal(1))
        driving = ph <= 1
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, goal), a[:, layout.BASE])
        self.set_arm(a, side, arm_action(env, side, target), layout.GRIPPER_CLOSED, mask=~driving)
        self.advance(((ph == 0) & self.parked(0)) | ((ph == 1) & self.parked(1)))
        return a
