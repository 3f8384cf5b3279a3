"""Drive to a console, press the button on its top with the arm on the button's side, then let go."""

from __future__ import annotations

import torch
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.robot_urdf import PAD_DEPTH
from egr_ms.envs.task_base import ARMS, Segment, SegmentedTask

CONSOLE_HALF = (0.20, 0.45, 0.29)  # a kinematic box; its top is at 2 * CONSOLE_HALF[2]
CONSOLE_COLOR = (0.35, 0.37, 0.40, 1.0)
BUTTON_HALF = (0.03, 0.03, 0.01)  # top 6 cm below the open grippers' tips at rest
BUTTON_X = 0.14  # button centre behind the console's front edge, in front of the shoulders at the work place
BUTTON_Y = 0.23  # and beside the centre line, in front of its side's arm
STANDOFF = 0.35  # base centre to the console's front edge at the work place
RELEASE = 0.05  # how far the pressing point must leave the button
FINGERTIP = 0.01  # the TCP sits this far behind the fingertips, along the approach axis


@register_env("EGR-PressButton-v0", max_episode_steps=300)
class PressButtonEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives to a console and presses the coloured button on its top with the arm on the button's
    side: the right arm with the tactile pad at its fingertip, the left arm with its fingertips. It then
    lifts the hand away from the button.

    **Randomizations:**
    - console front centre x in [1.0, 1.8] m, y in [-1.0, 1.0] m, yaw in [-0.3, 0.3] rad
    - robot start x in [-1.6, -0.6] m, y in [-1.0, 1.0] m, yaw in [-0.6, 0.6] rad
    - side (left / right arm) uniform; button offset +-4 cm along both console axes; button colour from the
      training palette

    **Success Conditions:**
    - drive_to_console: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the console
    - press: the active arm touches the button (the right arm with its pad); ``pressed`` latches
    - release: the button was pressed and the active arm's pressing point is 5 cm or more from it
    """
    EXPERT = "egr_ms.demos.experts.press_button:PressButtonExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_console", "NAV", focal=("console",), budget=160),
        Segment("press", "MAN", focal=("button",), interaction=("console",), arm="episode", budget=80),
        Segment("release", "MAN", focal=("button",), interaction=("console",), arm="episode", budget=40,
                starts_in_contact=True),
    )
    INSTRUCTION = "press the {color} button with the {arm} hand"
    COLOR_SLOTS = {"color": "color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        self.console = room.build_compound(self.scene, "console", [(list(CONSOLE_HALF), [CONSOLE_HALF[0], 0,
                                                                                          CONSOLE_HALF[2]])],
                                           CONSOLE_COLOR)
        self.button = room.build_compound(self.scene, "button", [(list(BUTTON_HALF), [0, 0, 0])],
                                          room.TRAIN_PALETTE["red"])

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            c_xy, c_yaw = self._place_on_floor("console", env_idx, (1.0, 1.8), (-1.0, 1.0), (-0.3, 0.3))
            side, sign = self._draw_side(env_idx)  # sign: +1 for the left arm (at +y)
            local = torch.stack([BUTTON_X + self._rand(env_idx, -0.04, 0.04),
                                 sign * BUTTON_Y + self._rand(env_idx, -0.04, 0.04)], -1)
            button_xyz = torch.cat([room.local_to_world(c_xy, c_yaw, local),
                                    torch.full((b, 1), 2 * CONSOLE_HALF[2] + BUTTON_HALF[2])], -1)
            room.place(self.button, button_xyz, c_yaw)
            self.set_var("nav_goal", room.work_place(c_xy, c_yaw, -STANDOFF), env_idx)
            self.set_var("button_xyz", button_xyz, env_idx)
            self.set_var("pressed", torch.zeros(b, dtype=torch.bool), env_idx)
            start = self._rand_pose(env_idx, (-1.6, -0.6), (-1.0, 1.0), (-0.6, 0.6))
            self._reset_robot(env_idx, start)
            self.draw_colors(env_idx, "color", ("button",))
            self._begin_episode(env_idx, arm=side)

    def _touching(self) -> torch.Tensor:
        """(B,) the active arm touches the button: the left arm with a finger, the right arm with its pad."""
        pad = torch.linalg.norm(self.scene.get_pairwise_contact_forces(self.agent.gel_link, self.button), dim=-1)
        return torch.where(self.active_arm == ARMS.index("right"), pad > 1e-3,
                           self.agent.is_touching("left", self.button))

    def _press_point(self) -> torch.Tensor:
        """(B, 3) world position of the active arm's pressing point: the pad's surface or the fingertips."""
        pad = self.agent.tactile_link.pose
        tip = self.agent.tcp["left"].pose
        right = (self.active_arm == ARMS.index("right"))[:, None]
        p = torch.where(right, pad.p, tip.p)
        q = torch.where(right, pad.q, tip.q)  # both links look along their x axis, the approach axis
        w, x, y, z = q.unbind(-1)
        approach = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)
        return p + torch.where(right, PAD_DEPTH, FINGERTIP) * approach

    def _button_distance(self) -> torch.Tensor:
        """(B,) distance from the pressing point to the button's box (0 inside it)."""
        d = self._press_point() - self.button.pose.p
        yaw = self.task_vars["nav_goal"][:, 2]  # the button turns with the console
        c, s = torch.cos(yaw), torch.sin(yaw)
        local = torch.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], -1)
        return torch.linalg.norm((local.abs() - torch.tensor(BUTTON_HALF, device=self.device)).clamp(min=0), dim=-1)

    def evaluate(self):
        if "pressed" in self.task_vars:  # latches: a press of one step is enough
            self.task_vars["pressed"] |= self._touching()
        return super().evaluate()

    def segment_success(self, k: int) -> torch.Tensor:
        if k == 0:
            return self.base_near(self.task_vars["nav_goal"])
        if k == 1:
            return self.task_vars["pressed"] & self._touching()
        return self.task_vars["pressed"] & (self._button_distance() >= RELEASE)

    def _task_metrics(self) -> dict:
        return dict(button_pressed=self.task_vars["pressed"].clone(), press_point_to_button=self._button_distance())

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of console / button, work place
        if self.privileged_obs:  # the latch: whether the release segment's press happened is not in the poses
            obs.update(press_point_to_button=self.button.pose.p - self._press_point(),
                       pressed=self.task_vars["pressed"][:, None].float())
        return obs
