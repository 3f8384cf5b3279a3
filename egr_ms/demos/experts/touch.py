"""Scripted expert for the touch tasks (EGR-BoardCrack-v0, EGR-RodCode-v0): a tactile search along +y.

The right pad is lowered onto the surface's centre line (touch_down), slid along +y at a steady slow speed and
stopped over the feature, then held still until the task succeeds. The stop is decided from privileged state
(where the feature is); a policy has to learn it from the tactile evidence phi, so the slide is what a real
search looks like: the same slow speed everywhere, no jump to the feature.
"""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.demos.experts.base import Expert, arm_action, tcp_of
from egr_ms.envs.touch_task import PRESS, SlideToFeatureTask

HOVER = 0.01  # m: the pad first goes this far over the surface, then straight down (no sideways contact)
# m/s along +y: slow enough to feel the feature (1 mm per 20 Hz control step, tracked closely by the pad);
# the farthest feature (12 cm) then takes 6 s, inside the slide segment's budget of 160 steps (8 s)
SLIDE_SPEED = 0.02
REACHED = 0.002  # m: the hover point counts as reached
PRESSED = 0.0003  # m: |gel z - press z| within which the press is set and the slide may start


class SlideToFeatureExpert(Expert):
    # phases: 0 hover over the start, 1 touch_down (press to PRESS), 2 slide along +y, 3 hold on the feature
    def __init__(self, env: SlideToFeatureTask):
        super().__init__(env)
        self.goal_y = torch.zeros(env.num_envs, device=env.device)  # the slide's moving goal for the gel centre

    def act(self) -> torch.Tensor:
        env, a, ph = self.env, self.new_action(), self.phase
        side = torch.ones_like(ph)  # the right arm (ARMS index 1) carries the pad
        gel, feature = env.agent.gel_centre(), env.feature_xyz()
        # the goal advances at SLIDE_SPEED and stops on the feature's y: a steady speed, then a stop
        sliding = ph == 2
        ahead = torch.minimum(self.goal_y + SLIDE_SPEED * env.control_timestep, feature[:, 1])
        self.goal_y = torch.where(sliding, ahead, self.goal_y)
        y = torch.where(ph >= 2, self.goal_y, gel[:, 1])  # no motion along y before the slide
        z = feature[:, 2] + torch.where(ph == 0, HOVER, -PRESS)  # PRESS: the gel, never its rigid backing
        target = torch.stack([feature[:, 0], y, z], -1)  # on the surface's centre line
        # the servo moves the TCP; shift the target by the TCP-to-gel offset to place the gel centre there
        self.set_arm(a, side, arm_action(env, side, target + tcp_of(env, side) - gel), layout.GRIPPER_OPEN)

        err = torch.linalg.norm(gel - target, dim=-1)
        pressed = (ph == 1) & env.pad_on_surface() & ((gel[:, 2] - z).abs() < PRESSED)
        self.goal_y = torch.where(pressed, gel[:, 1], self.goal_y)  # the slide starts where the pad touched
        self.advance(((ph == 0) & (err < REACHED)) | pressed | (sliding & (self.goal_y >= feature[:, 1])))
        return a
