"""Lower the tactile pad onto a board, slide it along the board and stop on a hairline crack only touch can find."""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.task_base import Segment
from egr_ms.envs.touch_task import PAD_REST_Y, SlideToFeatureTask

TABLE_HALF = (0.22, 1.30)  # a long bench: the plank's ends stay out of every camera's view
TABLE_X = 0.62
TABLE_TOP = 0.59  # board top at 0.603 m, 4 cm under the pad at rest: the arm is far from full reach
BOARD_X = 0.52  # plank centre line, under the right pad at rest (robot at the origin)
BOARD_HALF_W = 0.06  # plank half width (x)
BASE_HALF_H = 0.004  # backing strip under the two top halves (8 mm)
TOP_HALF_H = 0.00175  # the two top halves (3.5 mm): the crack is a slot this deep, past the pad camera's far plane
TOP_HALF_L = 0.55  # each top half is 1.1 m long, so where they end says nothing about the crack
BASE_HALF_L = 1.17  # the backing strip, centred on the crack range, runs under both halves' full lengths
BOARD_TOP = TABLE_TOP + 2 * BASE_HALF_H + 2 * TOP_HALF_H
CRACK_GAP = 0.002  # slot width between the halves: the pad feels it as a line, the head camera rarely sees it
CRACK_DEPTH = 0.001  # the dark fissure sits this far below the slot floor, inside the backing: no camera sees it
CRACK_COLOR = (0.08, 0.06, 0.05, 1.0)
CRACK_RANGE = (0.045, 0.12)  # crack y minus the right pad's rest y: always in the slide direction (+y)
BOARD_JITTER = 0.03
HALVES = ("board_right", "board_left")  # -y and +y of the crack
BOARD = (*HALVES, "board_base")


@register_env("EGR-BoardCrack-v0", max_episode_steps=300)
class BoardCrackEnv(SlideToFeatureTask):
    """
    **Task Description:**
    The robot stands at a bench (no navigation: the paper's tactile platform is a fixed arm) with a long
    plank lying across it under the right gripper. The plank's top layer is split by a 2 mm crack running
    across it (along x) somewhere to the left (+y) of the pad. The right arm lowers its fingertip tactile pad
    onto the plank, slides it to the left and stops with the pad on the crack. The crack is a slot through the
    3.5 mm top layer with a dark fissure just below its floor, so no camera's segmentation sees the crack actor
    (a 2 mm slot of the plank's colour darkens one head-camera pixel in about one episode in ten); the pad
    reads it as an unpressed line across the gel. The top layer is two 1.1 m halves meeting at the crack, so
    their far ends, which move with the crack, stay out of every camera's view.

    **Randomizations:**
    - plank centre line x in [0.49, 0.55] m (+-3 cm); its colour from the training palette. Along y the plank
      looks the same everywhere, so its pose there is not drawn; the crack's is.
    - crack y in [rest + 0.045, rest + 0.12] m, rest = the right pad's rest y (about -0.19 m)

    **Success Conditions:**
    - touch_down: the pad's gel is pressed into the plank (indentation past the tactile contact threshold)
    - slide_to_crack: the pad is in contact with the plank, its centre within 6 mm of the crack line along
      y, and the right TCP moves slower than 0.01 m/s
    """

    SEGMENTS = (
        Segment("touch_down", "MAN", focal=BOARD, arm="right", touch="sparse", budget=60),
        Segment("slide_to_crack", "MAN", focal=("crack",), interaction=BOARD, arm="right", touch="rich",
                budget=160),
    )
    INSTRUCTION = "find the crack in the {color} board with the {arm} hand's touch pad and stop on it"
    COLOR_SLOTS = {"color": "color"}
    TACTILE_TASK = "board_crack"  # name of the shipped reference signatures (``tactile_refs``)
    SURFACE_TOP, SURFACE_HALF_X = BOARD_TOP, BOARD_HALF_W
    FEATURE_VAR, ACROSS_VAR = "crack_y", "board_x"

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        self.table = room.build_table(self.scene, "table", TABLE_HALF, TABLE_TOP, patterned=not self.plain_tables)
        color, parked = room.TRAIN_PALETTE["red"], sapien.Pose(room.PARKED)
        self.board_base = actors.build_box(self.scene, [BOARD_HALF_W, BASE_HALF_L, BASE_HALF_H], color,
                                           "board_base", body_type="kinematic", initial_pose=parked)
        for name in HALVES:
            setattr(self, name, actors.build_box(self.scene, [BOARD_HALF_W, TOP_HALF_L, TOP_HALF_H], color, name,
                                                 body_type="kinematic", initial_pose=parked))
        # shorter than the plank is wide, so its ends never share a face with the backing's sides
        self.crack = actors.build_box(self.scene, [BOARD_HALF_W - 0.003, CRACK_GAP / 2, 0.0005], CRACK_COLOR, "crack",
                                      body_type="kinematic", add_collision=False, initial_pose=parked)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            room.place(self.table, torch.tensor([[TABLE_X, 0.0, 0.0]]).expand(b, 3))
            x = BOARD_X + self._rand(env_idx, -BOARD_JITTER, BOARD_JITTER)
            crack_y = PAD_REST_Y + self._rand(env_idx, *CRACK_RANGE)

            def at(y, z):
                return torch.stack([x, y, torch.full((b,), z)], -1)

            base_top = TABLE_TOP + 2 * BASE_HALF_H
            base_y = PAD_REST_Y + sum(CRACK_RANGE) / 2
            room.place(self.board_base, at(torch.full((b,), base_y), TABLE_TOP + BASE_HALF_H))
            off = CRACK_GAP / 2 + TOP_HALF_L
            room.place(self.board_right, at(crack_y - off, base_top + TOP_HALF_H))
            room.place(self.board_left, at(crack_y + off, base_top + TOP_HALF_H))
            room.place(self.crack, at(crack_y, base_top - CRACK_DEPTH - 0.0005))
            self.set_var("crack_y", crack_y, env_idx)
            self.set_var("board_x", x, env_idx)
            self._reset_robot(env_idx)
            self.draw_colors(env_idx, "color", BOARD)
            self._begin_episode(env_idx, arm=torch.ones(b, dtype=torch.long))
