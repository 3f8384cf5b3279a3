"""Scripted expert for EGR-PushBlock-v0: drive, put the closed hand behind the block, slide it onto the target."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import CLOSE_STEPS, REACHED, Expert, arm_action, drive_action, tcp_of
from egr_ms.envs.tasks.push_block import BLOCK_HALF

ABOVE = 0.08  # approach height over the push start, so the hand comes down behind the block, not onto it
BEHIND = BLOCK_HALF + 0.025  # TCP this far behind the block's centre: the fingers clear the block going down
CONTACT = BLOCK_HALF + 0.012  # TCP behind the block's centre while pushing (the closed fingers' half thickness)
PUSH_Z = 0.0  # TCP height over the block's centre while pushing: the fingertips stay 1 cm over the table
TORSO_DOWN = -1.0  # torso lift command while manipulating: a lower shoulder reaches farther at table height
TORSO_EXTRA = 6  # extra steps over the push start, so the torso is down (-0.25 m, its limit) before the push


class PushBlockExpert(Expert):
    # phases: 0 drive, 1 close the hand over the push start, 2 down behind the block, 3 push onto the target
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        block = env.block.pose.p
        goal = env.task_vars["target_xy"]
        d = goal - block[:, :2]
        along = d / torch.linalg.norm(d, dim=-1, keepdim=True).clamp(min=1e-6)  # push direction (B, 2)
        z = block[:, 2:] + PUSH_Z
        start = torch.cat([block[:, :2] - BEHIND * along, z], -1)
        # push end: the hand stops where the block's centre sits on the target's (re-aimed each step along the line)
        push = torch.cat([goal - CONTACT * along, z], -1)
        up = torch.tensor([0.0, 0.0, 1.0], device=env.device)
        targets = torch.stack([tcp_of(env, side), start + ABOVE * up, start, push], 1)  # (B, 4, 3) per phase
        target = targets[torch.arange(env.num_envs, device=env.device), ph.clamp(max=3)]
        driving = ph == 0
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, env.nav_goal(0)), a[:, layout.BASE])
        self.set_arm(a, side, arm_action(env, side, target), layout.GRIPPER_CLOSED, mask=~driving)
        self.set_arm(a, side, torch.zeros_like(target), layout.GRIPPER_OPEN, mask=driving)
        a[:, layout.TORSO] = torch.where(driving, 0.0, TORSO_DOWN)

        near = torch.linalg.norm(tcp_of(env, side) - target, dim=-1) < REACHED
        self.advance((driving & self.parked(0))
                     | ((ph == 1) & near & (self.timer >= CLOSE_STEPS + TORSO_EXTRA))
                     | ((ph == 2) & near))
        return a
