"""Shared part of the rich-contact touch tasks (board crack, rod code): the paper's tactile platform.

The right arm lowers its fingertip pad onto a surface (``touch_down``, sparse contact), slides it along +y
and stops with the pad on a feature only touch can find (rich contact: phi_task against the shipped
reference signatures, built by ``python -m egr_ms.envs.tactile_refs``). A task sets the surface geometry
constants and the task variables ``FEATURE_VAR`` (the feature's y) and ``ACROSS_VAR`` (the surface centre
line's x).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from egr_ms import evidence as ev
from egr_ms.envs import robot_urdf as U
from egr_ms.envs import tactile
from egr_ms.envs.task_base import SegmentedTask

ASSETS = Path(__file__).parent / "assets"  # shipped reference signatures, one .npz per task
PAD_REST_Y = -(U.SHOULDER_Y - U.FINGER_RANGE[1]) + U.PAD_Y  # the right pad's y at rest, robot at the origin
CONTACT_INDENT = tactile.DEFAULT.contact_fraction * tactile.DEFAULT.max_indent  # the sensor's contact threshold
# The scripted presses hold the gel this far into the surface: past the contact threshold (0.6 mm) and short
# of the rigid backing (2 mm). On the compliant gel that is about 0.27 N of normal force, whose friction the arm
# overcomes without dragging the base far (results/touch_pad/README.md); a press that reaches the backing is the
# arm's push, many newtons, whose friction stalls the slide and twists the wrist.
PRESS = 0.0012


def signatures(data: dict[str, np.ndarray], background: str = "background") -> tuple[torch.Tensor, torch.Tensor]:
    """``(references (R, D), background (H, W, 3))`` of saved presses, relative to ``data[background]``."""
    bg = torch.as_tensor(data[background])
    return ev.tactile_signature(torch.as_tensor(data["images"]), bg), bg


def load(task: str, folder: Path = ASSETS) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``(references (R, D), background (H, W, 3))`` of ``task`` from its file (written by
    ``python -m egr_ms.envs.tactile_refs``), None without one."""
    path = Path(folder) / f"{task}.npz"
    if not path.exists():
        return None
    with np.load(path) as data:
        return signatures(dict(data))


class SlideToFeatureTask(SegmentedTask):
    TOUCH = True  # the vision-tactile platform's counterparts: their segments are of the touch kind
    EXPERT = "egr_ms.demos.experts.touch:SlideToFeatureExpert"  # one expert slides to every task's feature
    TACTILE_TASK: str = ""  # name of the shipped reference signatures (``tactile_refs``)
    SURFACE_TOP: float = 0.0  # height of the surface the pad slides on (m)
    SURFACE_HALF_X: float = 0.0  # its half width across the slide axis (m)
    FEATURE_VAR = "feature_y"
    ACROSS_VAR = "surface_x"
    SUCCESS_TOL = 0.006  # pad centre to the feature along the slide axis (m)
    STILL_SPEED = 0.01  # gel speed (m/s) below which the pad counts as stopped
    # The slide succeeds on its first still step, so a demo without settle frames shows its stop in 1-2 frames of
    # ~110, and the pad already feels the feature in the sliding frames before them: policies learnt to slide
    # on (results/diagnosis/README.md, section 7). 10 frames (0.5 s) of the expert holding on the feature
    SETTLE_STEPS = 10

    def __init__(self, *args, **kwargs):
        self.tactile_references = load(self.TACTILE_TASK)
        super().__init__(*args, **kwargs)

    def feature_xyz(self) -> torch.Tensor:
        """(B, 3) the feature's centre on the surface's centre line, at the top (for privileged presses)."""
        x = self.task_vars[self.ACROSS_VAR]
        return torch.stack([x, self.task_vars[self.FEATURE_VAR], torch.full_like(x, self.SURFACE_TOP)], -1)

    def press_depth(self) -> torch.Tensor:
        """(B,) how far the undeformed gel surface is below the surface's top (m; negative: above it)."""
        return self.SURFACE_TOP - self.agent.gel_centre()[:, 2]

    def pad_on_surface(self) -> torch.Tensor:
        """(B,) bool: the gel is pressed into the surface past the tactile contact threshold. From the pose:
        ``evaluate`` runs before this step's tactile picture is taken."""
        over = (self.agent.gel_centre()[:, 0] - self.task_vars[self.ACROSS_VAR]).abs() < self.SURFACE_HALF_X
        return over & (self.press_depth() > CONTACT_INDENT)

    def pad_to_feature(self) -> torch.Tensor:
        """(B,) signed distance along the slide axis from the feature to the pad centre (m)."""
        return self.agent.gel_centre()[:, 1] - self.task_vars[self.FEATURE_VAR]

    def _before_control_step(self):
        super()._before_control_step()
        self._gel_before = self.agent.gel_centre().clone()

    def pad_speed(self) -> torch.Tensor:
        """(B,) speed of the gel centre over the last control step (m/s). The links' own velocity is read
        after the arm controller has settled within the step and shows about a quarter of a slide's speed."""
        before = getattr(self, "_gel_before", None)
        if before is None:  # no step since the reset
            return torch.zeros(self.num_envs, device=self.device)
        return torch.linalg.norm(self.agent.gel_centre() - before, dim=-1) / self.control_timestep

    def segment_success(self, k: int) -> torch.Tensor:
        if k == 0:
            return self.pad_on_surface()
        still = self.pad_speed() < self.STILL_SPEED
        return self.pad_on_surface() & (self.pad_to_feature().abs() < self.SUCCESS_TOL) & still

    def _task_metrics(self) -> dict:
        return dict(pad_on_surface=self.pad_on_surface(), pad_to_feature=self.pad_to_feature(),
                    pad_speed=self.pad_speed())

    def _get_obs_extra(self, info: dict) -> dict:
        obs = super()._get_obs_extra(info)  # segment, arm, poses of the surface's parts and of the feature
        if self.privileged_obs:
            gel = self.agent.gel_centre()
            obs.update(feature_pos=self.feature_xyz(), gel_pos=gel, gel_to_feature=self.feature_xyz() - gel)
        return obs
