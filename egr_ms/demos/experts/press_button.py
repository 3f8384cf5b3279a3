"""Scripted expert for EGR-PressButton-v0: drive, press the button (right: with the pad, left: fingertips), lift."""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import CLOSE_STEPS, REACHED, Expert, arm_action, drive_action, tcp_of
from egr_ms.envs.task_base import ARMS
from egr_ms.envs.tasks.press_button import BUTTON_HALF, FINGERTIP

ABOVE = 0.04  # approach height of the pressing point over the button's top
SINK = 0.006  # aim the pressing point this far into the button: the kinematic button stops it, the contact holds
LIFT = 0.09  # retreat height of the pressing point over the button's top (the release needs 5 cm)


class PressButtonExpert(Expert):
    # phases: 0 drive, 1 close the hand over the button, 2 press until it counts, 3 lift away
    def act(self) -> torch.Tensor:
        env, a = self.env, self.new_action()
        side, ph = env.active_arm, self.phase
        tcp = tcp_of(env, side)
        up = torch.tensor([0.0, 0.0, 1.0], device=env.device)
        # pressing point: the right pad's gel centre, the left fingertips (FINGERTIP below the downward TCP)
        right = (side == ARMS.index("right"))[:, None]
        point = torch.where(right, env.agent.gel_centre(), tcp - FINGERTIP * up)
        top = env.task_vars["button_xyz"] + BUTTON_HALF[2] * up
        goals = torch.stack([point, top + ABOVE * up, top - SINK * up, top + LIFT * up], 1)  # (B, 4, 3) per phase
        goal = goals[torch.arange(env.num_envs, device=env.device), ph.clamp(max=3)]
        target = tcp + goal - point  # the TCP target that puts the pressing point on the goal
        driving = ph == 0
        a[:, layout.BASE] = torch.where(driving[:, None], drive_action(env, env.nav_goal(0)), a[:, layout.BASE])
        self.set_arm(a, side, arm_action(env, side, target), layout.GRIPPER_CLOSED, mask=~driving)
        self.set_arm(a, side, torch.zeros_like(target), layout.GRIPPER_OPEN, mask=driving)

        near = torch.linalg.norm(point - goal, dim=-1) < REACHED
        self.advance((driving & self.parked(0))
                     | ((ph == 1) & near & (self.timer >= CLOSE_STEPS))
                     | ((ph == 2) & (env.segment >= 2)))
        return a
