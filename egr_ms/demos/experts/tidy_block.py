"""Scripted expert for EGR-TidyBlock-v0: drive, pick the block with the active arm, drop it into the bin."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import CLOSE_STEPS, REACHED, RELEASE_STEPS, Expert, arm_action, drive_action, tcp_of
from egr_ms.envs.tasks.tidy_block import TABLE_TOP

ABOVE = 0.08  # approach height over the block (m)
LIFT = 0.12  # carry height of the tool centre over the table


class TidyBlockExpert(Expert):
    # phases: 0 drive, 1 over block, 2 down, 3 close, 4 lift, 5 over bin, 6 open, 7 retreat
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        block = env.block.pose.p
        bin_xyz = torch.cat([env.task_vars["bin_xy"], torch.full_like(block[:, :1], TABLE_TOP + LIFT)], -1)
        up = torch.tensor([0.0, 0.0, 1.0], device=env.device)
        targets = torch.stack([tcp_of(env, side), block + ABOVE * up, block, block, block + 0.0 * up,
                               bin_xyz, bin_xyz, bin_xyz + 0.05 * up], 1)  # (B, 8, 3) per phase
        target = targets[torch.arange(env.num_envs, device=env.device), ph.clamp(max=7)]
        lift = torch.cat([block[:, :2], torch.full_like(block[:, :1], TABLE_TOP + LIFT)], -1)
        target = torch.where((ph == 4)[:, None], lift, target)
        closed = (ph >= 3) & (ph <= 5)
        grip = torch.where(closed, torch.tensor(layout.GRIPPER_CLOSED), torch.tensor(layout.GRIPPER_OPEN))
        driving = ph == 0
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, env.nav_goal(0)), a[:, layout.BASE])
        self.set_arm(a, side, arm_action(env, side, target), grip, mask=~driving)
        self.set_arm(a, side, torch.zeros_like(target), layout.GRIPPER_OPEN, mask=driving)

        near = torch.linalg.norm(tcp_of(env, side) - target, dim=-1) < REACHED
        self.advance((driving & self.parked(0))
                     | (((ph == 1) | (ph == 2) | (ph == 4) | (ph == 5)) & near)
                     | ((ph == 3) & (self.timer >= CLOSE_STEPS))
                     | ((ph == 6) & (self.timer >= RELEASE_STEPS)))
        return a
