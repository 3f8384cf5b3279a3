"""Drive to a shelf, reach into the cell on one arm's side, grasp the can there and pull it out."""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.task_base import Segment, SegmentedTask

SHELF_HALF_W = 0.45
SHELF_DEPTH = 0.30
BOARD = 0.02  # board and panel thickness
LOW_TOP = 0.70  # top of the lower board the can stands on
CELL_H = 0.17  # lower board top to the upper board's underside
# A square-section can (boxes grasp and render cheaper than cylinders). Turned by up to 0.2 rad it passes 5 mm
# clear of the right fingertip's tactile pad, which stands 5 mm proud of the finger's inner face; a grasp with
# the TCP 1.5 cm past the can's centre keeps the can on the fingers, which is what ``is_grasping`` measures.
CAN_HALF = (0.02, 0.02, 0.055)
CAN_Y = 0.23  # can centre from the shelf's centre line: in front of the shoulder of its side's arm
DEPTH = (0.06, 0.20)  # can centre behind the shelf's front edge; deep cans hide under the upper board
STANDOFF = 0.52  # base centre to the shelf's front edge at the work place
PULL = 0.08  # how far the can must come out toward the robot
# Arms carried with the grippers pointing forward, TCP 0.45 m ahead and 0.77 m high (the can's height): a
# shelf cell is entered from the front, and the rest pose's downward grippers would not fit under the board.
CARRY_ARM = dict(yaw=0.0, shoulder=-0.13, elbow=1.936, forearm_roll=0.0, wrist_pitch=-1.806, wrist_roll=0.0)


@register_env("EGR-ShelfReach-v0", max_episode_steps=400)
class ShelfReachEnv(SegmentedTask):
    """
    **Task Description:**
    The robot drives to a two-cell shelf, reaches into the cell on the side of one arm, grasps the coloured can
    standing there and pulls it out toward itself. Deep cans sit under the upper board, which hides them from
    the head camera, while the wrist camera of the active arm still sees them; a divider keeps the can out of
    the other wrist camera's view.

    **Randomizations:**
    - shelf front centre x in [1.2, 1.8] m, y in [-1.0, 1.0] m, yaw in [-0.3, 0.3] rad
    - robot start x in [-1.6, -0.6] m, y in [-1.0, 1.0] m, yaw in [-0.6, 0.6] rad
    - side (left / right arm) uniform; can depth in [0.06, 0.20] m behind the front edge (reset option
      ``can_depth`` fixes it), lateral offset +-2 cm, yaw +-0.2 rad; can colour from the training palette

    **Success Conditions:**
    - drive_to_shelf: base within the NAV tolerance (8 cm, 0.15 rad) of the work place in front of the shelf
    - grasp: the active arm grasps the can
    - retrieve: the can, still grasped, has come 8 cm out of the cell toward the robot
    """
    EXPERT = "egr_ms.demos.experts.shelf_reach:ShelfReachExpert"  # its scripted expert (demos.experts.expert_class)

    SEGMENTS = (
        Segment("drive_to_shelf", "NAV", focal=("shelf",), budget=160),
        Segment("grasp", "MAN", focal=("can",), interaction=("shelf",), arm="episode", budget=100),
        Segment("retrieve", "MAN", focal=("can",), interaction=("shelf",), arm="episode", budget=60,
                starts_in_contact=True),
    )
    INSTRUCTION = "take the {color} can off the shelf with the {arm} hand"
    COLOR_SLOTS = {"color": "color"}

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        d, w, t, top = SHELF_DEPTH / 2, SHELF_HALF_W, BOARD / 2, LOW_TOP + CELL_H + BOARD
        boxes = [([d, t, top / 2], [d, s * (w - t), top / 2]) for s in (-1, 1)]  # side panels
        boxes += [([d, w - 2 * t, t], [d, 0, LOW_TOP - t]),  # lower board
                  ([d, w - 2 * t, t], [d, 0, top - t]),  # upper board
                  ([d, t, CELL_H / 2], [d, 0, LOW_TOP + CELL_H / 2]),  # divider between the two cells
                  ([t, w - 2 * t, top / 2], [SHELF_DEPTH - t, 0, top / 2])]  # back
        self.shelf = room.build_compound(self.scene, "shelf", boxes)
        self.can = actors.build_box(self.scene, list(CAN_HALF), room.TRAIN_PALETTE["red"], "can",
                                    initial_pose=sapien.Pose([0, 0, -4]))

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            s_xy, s_yaw = self._place_on_floor("shelf", env_idx, (1.2, 1.8), (-1.0, 1.0), (-0.3, 0.3))
            side, sign = self._draw_side(env_idx)  # sign: +1 for the left arm (at +y)
            depth = self._rand(env_idx, *DEPTH)  # drawn even when fixed, so the other draws stay the same
            if options.get("can_depth") is not None:
                depth = torch.full((b,), float(options["can_depth"]))
            can_local = torch.stack([depth, sign * CAN_Y + self._rand(env_idx, -0.02, 0.02)], -1)
            can_z = torch.full((b, 1), LOW_TOP + CAN_HALF[2])
            can_xyz = torch.cat([room.local_to_world(s_xy, s_yaw, can_local), can_z], -1)
            room.place(self.can, can_xyz, s_yaw + self._rand(env_idx, -0.2, 0.2))
            self.set_var("nav_goal", room.work_place(s_xy, s_yaw, -STANDOFF), env_idx)
            self.set_var("can_start", can_xyz, env_idx)
            self.set_var("can_depth", depth, env_idx)
            start = self._rand_pose(env_idx, (-1.6, -0.6), (-1.0, 1.0), (-0.6, 0.6))
            self._reset_robot(env_idx, start, arm_pose=CARRY_ARM)
            self.draw_colors(env_idx, "color", ("can",))
            self._begin_episode(env_idx, arm=side)

    def _pulled(self) -> torch.Tensor:
        """(B,) how far the can has come out of the cell toward the robot (along the shelf's -x axis)."""
        yaw = self.task_vars["nav_goal"][:, 2]
        d = self.task_vars["can_start"][:, :2] - self.can.pose.p[:, :2]
        return d[:, 0] * torch.cos(yaw) + d[:, 1] * torch.sin(yaw)

    def segment_success(self, k: int) -> torch.Tensor:
        if k == 0:
            return self.base_near(self.nav_goal(0))
        if k == 1:
            return self.grasped_by_active_arm(self.can)
        return self.grasped_by_active_arm(self.can) & (self._pulled() >= PULL)

    def _task_metrics(self) -> dict:
        return dict(can_grasped=self.grasped_by_active_arm(self.can), can_pulled=self._pulled(),
                    tcp_to_can=torch.linalg.norm(self.active_tcp() - self.can.pose.p, dim=-1))

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of shelf / can, work place
        if self.privileged_obs:
            obs.update(tcp_to_can=self.tcp_to(self.can), can_pulled=self._pulled()[:, None])
        return obs
