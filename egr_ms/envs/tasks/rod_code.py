"""Lower the tactile pad onto a rod, slide it along the rod and stop on a raised code only touch can find."""

from __future__ import annotations

import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.registration import register_env

from egr_ms.envs import room
from egr_ms.envs.task_base import Segment
from egr_ms.envs.touch_task import PAD_REST_Y, SlideToFeatureTask

TABLE_HALF = (0.22, 0.70)
TABLE_X = 0.62
TABLE_TOP = 0.55
ROD_X = 0.52  # rod axis x, under the right pad at rest (robot at the origin)
# A square-section rod with a flat top 3 cm wide, wider than the pad's 2.1 cm gel: the plain rod then presses
# the gel evenly wherever the pad sits across it. On a round rod the contact stripe moves over the gel with
# the pad's offset across the rod, and 2 mm of offset changed the tactile image more than the code does.
ROD_HALF = (0.015, 0.40, 0.0075)  # x (across), y (along), z
ROD_TOP = 0.603  # 4 cm under the pad at rest: the arm is far from full reach
STAND_Y = (-0.30, 0.30)  # the two supports, relative to the rod centre
STAND_HALF = (0.012, 0.010)  # support half sizes in x, y
# The code: three 1.5 mm cubes on the rod's top, 4 mm apart, in the rod's colour.
BUMP_HALF = (0.00075, 0.00075)
BUMP_HEIGHT = 0.0015
BUMP_EMBED = 0.0005  # how far each bump reaches into the rod (no coplanar faces)
BUMP_Y = (-0.004, 0.0, 0.004)
CODE_RANGE = (0.03, 0.12)  # code centre y minus the right pad's rest y: always in the slide direction (+y)
ROD_JITTER = 0.03


@register_env("EGR-RodCode-v0", max_episode_steps=300)
class RodCodeEnv(SlideToFeatureTask):
    """
    **Task Description:**
    The robot stands at a table (no navigation: the paper's tactile platform is a fixed arm) with a square
    rod (3 cm wide) held horizontally on two supports under the right gripper, along the y axis. A raised
    code of three tiny bumps in the rod's colour sits on the rod's top somewhere to the left (+y) of the pad,
    like the serial code on a pencil. The right arm lowers its fingertip tactile pad onto the rod, slides it
    along the rod and stops with the pad on the code. The bumps are 1.5 mm cubes, below what the 64x64
    cameras resolve; the pad reads them as three dots on the rod's even contact.

    **Randomizations:**
    - rod axis x in [0.49, 0.55] m and rod centre y in [-0.22, -0.16] m (+-3 cm); its colour from the
      training palette (the code shares it)
    - code centre y in [rest + 0.03, rest + 0.12] m, rest = the right pad's rest y (-0.19 m)

    **Success Conditions:**
    - touch_down: the pad's gel is pressed into the rod (indentation past the tactile contact threshold)
    - slide_to_code: the pad is in contact with the rod, its centre within 6 mm of the code's centre along
      the rod, and the right TCP moves slower than 0.01 m/s
    """

    SEGMENTS = (
        Segment("touch_down", "MAN", focal=("rod",), arm="right", touch="sparse", budget=60),
        Segment("slide_to_code", "MAN", focal=("code",), interaction=("rod",), arm="right", touch="rich",
                budget=160),
    )
    INSTRUCTION = "find the raised code on the {color} rod with the {arm} hand's touch pad and stop on it"
    COLOR_SLOTS = {"color": "color"}
    TACTILE_TASK = "rod_code"  # name of the shipped reference signatures (``tactile_refs``)
    SURFACE_TOP, SURFACE_HALF_X = ROD_TOP, ROD_HALF[0]
    FEATURE_VAR, ACROSS_VAR = "code_y", "rod_x"

    def _load_scene(self, options: dict):
        room.build_room(self.scene)
        self.table = room.build_table(self.scene, "table", TABLE_HALF, TABLE_TOP, patterned=not self.plain_tables)
        color = room.TRAIN_PALETTE["red"]
        self.rod = actors.build_box(self.scene, list(ROD_HALF), color, "rod", body_type="kinematic",
                                    initial_pose=sapien.Pose(room.PARKED))
        half_h = (ROD_TOP - 2 * ROD_HALF[2] - TABLE_TOP) / 2
        self.stand = room.build_compound(self.scene, "stand", [([*STAND_HALF, half_h], [0, y, half_h])
                                                               for y in STAND_Y])
        # Visual only: the gel wraps around bumps this small; as rigid boxes they would catch the pad's rigid
        # backing, which this pad model puts 2 mm behind the gel surface, and stop the slide.
        h = (BUMP_HEIGHT + BUMP_EMBED) / 2
        self.code = room.build_compound(self.scene, "code", [([*BUMP_HALF, h], [0, y, h - BUMP_EMBED])
                                                             for y in BUMP_Y], color, collision=False)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            room.place(self.table, torch.tensor([[TABLE_X, 0.0, 0.0]]).expand(b, 3))
            x = ROD_X + self._rand(env_idx, -ROD_JITTER, ROD_JITTER)
            y = PAD_REST_Y + self._rand(env_idx, -ROD_JITTER, ROD_JITTER)
            code_y = PAD_REST_Y + self._rand(env_idx, *CODE_RANGE)

            def at(y, z):
                return torch.stack([x, y, torch.full((b,), z)], -1)

            room.place(self.rod, at(y, ROD_TOP - ROD_HALF[2]))
            room.place(self.stand, at(y, TABLE_TOP))
            room.place(self.code, at(code_y, ROD_TOP))
            self.set_var("code_y", code_y, env_idx)
            self.set_var("rod_x", x, env_idx)
            self._reset_robot(env_idx)
            self.draw_colors(env_idx, "color", ("rod", "code"))
            self._begin_episode(env_idx, arm=torch.ones(b, dtype=torch.long))
