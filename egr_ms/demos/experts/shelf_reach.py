"""Scripted expert for EGR-ShelfReach-v0: drive, enter the cell from the front, grasp the can, pull it out."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import REACHED, Expert, arm_action, drive_action, tcp_of

FRONT = 0.10  # pre-grasp: TCP this far in front of the can's centre, open fingers clear of the can
PAST = 0.015  # grasp with the TCP this far past the can's centre, so the can sits on the fingers (task comment)
PULL_BACK = 0.12  # pull the TCP this far back toward the robot (the task needs the can 8 cm out)
TORSO_STEPS = 5  # steps of full torso-down command (-0.1 m): the shoulder nearer the can's height reaches deep cans
CLOSE_STEPS = 10


class ShelfReachExpert(Expert):
    # phases: 0 drive, 1 in front of the can, 2 in to the can, 3 close, 4 pull back
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        can = env.task_vars["can_start"]
        yaw = env.agent.base_pose[:, 2]
        fwd = torch.stack([torch.cos(yaw), torch.sin(yaw), torch.zeros_like(yaw)], -1)  # horizontal approach axis
        grasp = can + PAST * fwd
        targets = torch.stack([tcp_of(env, side), can - FRONT * fwd, grasp, grasp, grasp - PULL_BACK * fwd], 1)
        target = targets[torch.arange(env.num_envs, device=env.device), ph.clamp(max=4)]
        closed = ph >= 3
        grip = torch.where(closed, torch.tensor(layout.GRIPPER_CLOSED), torch.tensor(layout.GRIPPER_OPEN))
        driving = ph == 0
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, env.nav_goal(0)), a[:, layout.BASE])
        a[:, layout.TORSO] = torch.where((ph == 1) & (self.timer < TORSO_STEPS), -1.0, 0.0)
        self.set_arm(a, side, arm_action(env, side, target), grip, mask=~driving)
        self.set_arm(a, side, torch.zeros_like(target), layout.GRIPPER_OPEN, mask=driving)

        near = torch.linalg.norm(tcp_of(env, side) - target, dim=-1) < REACHED
        self.advance((driving & self.parked(0))
                     | ((ph == 1) & near & (self.timer >= TORSO_STEPS))
                     | ((ph == 2) & near)
                     | ((ph == 3) & (self.timer >= CLOSE_STEPS)))
        return a
