"""Out-of-distribution distractor actors for the RealDistractor regime.

Shapes (a capsule, a ring, a cross) and colours (``room.OOD_PALETTE``) that no training scene uses. They are
kinematic, so they stay where they are put on either backend; between uses they are parked under the floor
(on ``physx_cuda`` actors cannot be removed, only moved), where no camera sees them.

Placement happens after a reset or a snapshot restore (``SegmentedTask.place_distractors``): either where a
chosen camera's optical axis meets the support surface (so the object rests in that camera's view), or on
the work surface near the segment's focal object. Their poses are simulator state, so snapshots keep them.
"""

from __future__ import annotations

import math

import numpy as np
import sapien
import torch
from mani_skill.utils.structs import Actor, Pose

from egr_ms.envs import room

PARK = (0.0, 0.0, -10.0)  # under the floor


def _mat(rgba) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(rgba))


def _capsule(scene, name: str) -> Actor:
    b = scene.create_actor_builder()
    pose = sapien.Pose([0, 0, 0.025], [math.cos(math.pi / 4), 0, math.sin(math.pi / 4), 0])  # axis up
    b.add_capsule_collision(pose, radius=0.025, half_length=0.03)
    b.add_capsule_visual(pose, radius=0.025, half_length=0.03, material=_mat(room.OOD_PALETTE["magenta"]))
    b.initial_pose = sapien.Pose(PARK)
    return b.build_kinematic(name)


def _ring(scene, name: str, n: int = 8, radius: float = 0.045) -> Actor:
    b = scene.create_actor_builder()
    for k in range(n):
        a = 2 * math.pi * k / n
        pose = sapien.Pose([radius * math.cos(a), radius * math.sin(a), 0.012],
                           [math.cos(a / 2), 0, 0, math.sin(a / 2)])
        b.add_box_collision(pose, half_size=[0.008, 0.02, 0.012])
        b.add_box_visual(pose, half_size=[0.008, 0.02, 0.012], material=_mat(room.OOD_PALETTE["cyan"]))
    b.initial_pose = sapien.Pose(PARK)
    return b.build_kinematic(name)


def _cross(scene, name: str) -> Actor:
    b = scene.create_actor_builder()
    for half in ([0.05, 0.012, 0.03], [0.012, 0.05, 0.03]):
        b.add_box_collision(sapien.Pose([0, 0, 0.03]), half_size=half)
        b.add_box_visual(sapien.Pose([0, 0, 0.03]), half_size=half, material=_mat(room.OOD_PALETTE["lime"]))
    b.initial_pose = sapien.Pose(PARK)
    return b.build_kinematic(name)


class Distractors:
    """A fixed set of OOD actors built with the scene. Their origin is the centre of their footprint."""

    def __init__(self, scene):
        self.actors: list[Actor] = [_capsule(scene, "distractor_capsule"), _ring(scene, "distractor_ring"),
                                    _cross(scene, "distractor_cross")]

    def __len__(self) -> int:
        return len(self.actors)

    def park(self, env_idx: torch.Tensor) -> None:
        for a in self.actors:
            room.place(a, torch.tensor(PARK, device=env_idx.device).expand(len(env_idx), 3).clone())

    def put(self, k: int, xyz: torch.Tensor, yaw: torch.Tensor) -> None:
        """Put distractor k at (b, 3) positions (footprint centre) with (b,) yaws."""
        room.place(self.actors[k], xyz, yaw)


def axis_hits_plane(cam_pose: Pose, plane_z: torch.Tensor, max_dist: float = 3.0) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each camera's optical axis (+x of a SAPIEN camera) meets the plane z = plane_z.

    Returns ``(points (B, 3), hit (B,) bool)``; no hit when the camera looks away from the plane or the
    point is farther than ``max_dist``.
    """
    forward = room.quat_x_axis(cam_pose.q)
    origin = cam_pose.p
    t = (plane_z - origin[:, 2]) / forward[:, 2].clamp(max=-1e-6)
    hit = (forward[:, 2] < -1e-3) & (t > 0) & (t < max_dist)
    return origin + t[:, None] * forward, hit


def scatter_offsets(rng: np.random.RandomState, n: int, r_min: float, r_max: float) -> np.ndarray:
    """(n, 2) planar offsets at radii in [r_min, r_max], spread around the circle."""
    base = rng.uniform(0, 2 * math.pi)
    ang = base + 2 * math.pi * np.arange(n) / n + rng.uniform(-0.4, 0.4, n)
    r = rng.uniform(r_min, r_max, n)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], -1)
