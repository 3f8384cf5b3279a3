"""Scripted expert for EGR-FetchDeliver-v0: drive to the counter, pick the cup, carry it to the tray, place it."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import CLOSE_STEPS, REACHED, RELEASE_STEPS, Expert, arm_action, drive_action, tcp_of
from egr_ms.envs.room import TABLE_TOP
from egr_ms.envs.tasks.fetch_deliver import CUP_HALF

ABOVE = 0.08  # approach height of the tool centre over the cup (and of the cup over its place on the tray)
LIFT = 0.08  # m the cup is lifted over the counter: the pick segment needs 4 cm
PLACE_Z = TABLE_TOP + 0.012 + CUP_HALF[2] + 0.008  # cup centre just above the tray floor (6 mm plate) at release


class FetchDeliverExpert(Expert):
    # phases: 0 drive to counter, 1 over cup, 2 down, 3 close, 4 lift, 5 carry (drive, arm still),
    # 6 cup over tray, 7 down, 8 open, 9 retreat
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        cup, tcp = env.cup.pose.p, tcp_of(env, side)
        up = torch.tensor([0.0, 0.0, 1.0], device=env.device)
        lift = torch.cat([cup[:, :2], torch.full_like(cup[:, :1], TABLE_TOP + CUP_HALF[2] + LIFT)], -1)
        place = torch.cat([env.task_vars["tray_xy"], torch.full_like(cup[:, :1], PLACE_Z)], -1)
        held = tcp + place - cup  # the tool centre that puts the held cup at ``place``
        targets = torch.stack([tcp, cup + ABOVE * up, cup, cup, lift, tcp, held + ABOVE * up, held, tcp,
                               tcp + 0.05 * up], 1)  # (B, 10, 3) per phase
        target = targets[torch.arange(env.num_envs, device=env.device), ph.clamp(max=9)]
        closed = (ph >= 3) & (ph <= 7)
        grip = torch.where(closed, torch.tensor(layout.GRIPPER_CLOSED), torch.tensor(layout.GRIPPER_OPEN))
        driving = (ph == 0) | (ph == 5)
        goal = torch.where((ph == 0)[:, None], env.nav_goal(0), env.nav_goal(2))
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, goal), a[:, layout.BASE])
        still = driving | (ph == 8)
        self.set_arm(a, side, arm_action(env, side, target), grip, mask=~still)
        self.set_arm(a, side, torch.zeros_like(target), grip, mask=still)

        near = torch.linalg.norm(tcp - target, dim=-1) < REACHED
        self.advance(((ph == 0) & self.parked(0))
                     | (((ph == 1) | (ph == 2) | (ph == 6) | (ph == 7)) & near)
                     | ((ph == 3) & (self.timer >= CLOSE_STEPS))
                     | ((ph == 4) & near & (env.segment >= 2))
                     | ((ph == 5) & self.parked(2))
                     | ((ph == 8) & (self.timer >= RELEASE_STEPS)))
        return a
