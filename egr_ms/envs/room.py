"""Scene pieces for the household tasks, all boxes and cylinders (software rendering cost is per draw).

Furniture is kinematic, so tasks can move it per episode on both backends (static bodies cannot move once
the GPU simulation is initialised). Colours of task objects come from ``TRAIN_PALETTE``; the built-in distractor
set (``egr_ms.envs.distractors``) uses ``OOD_PALETTE``, whose colours never appear in a training scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import sapien
import torch
from mani_skill.utils.building import actors
from mani_skill.utils.structs import Actor, Pose

# Object colours used in training scenes (name -> rgba). Instructions name the colour.
TRAIN_PALETTE: dict[str, tuple[float, float, float, float]] = {
    "red": (0.80, 0.12, 0.10, 1.0),
    "green": (0.15, 0.60, 0.20, 1.0),
    "blue": (0.12, 0.25, 0.80, 1.0),
    "yellow": (0.90, 0.80, 0.15, 1.0),
    "orange": (0.95, 0.50, 0.10, 1.0),
    "purple": (0.45, 0.20, 0.65, 1.0),
}
# Colours only distractors use (out of distribution for every trained policy).
OOD_PALETTE: dict[str, tuple[float, float, float, float]] = {
    "magenta": (1.0, 0.0, 1.0, 1.0),
    "cyan": (0.0, 1.0, 1.0, 1.0),
    "lime": (0.6, 1.0, 0.0, 1.0),
    "white": (1.0, 1.0, 1.0, 1.0),
}
WOOD = (0.55, 0.38, 0.22, 1.0)
WALL = (0.82, 0.80, 0.74, 1.0)
# The floor: two alternating tile tones in stripes across the room's x axis. The wrist cameras see them
# while driving, a view that carries no task signal but correlates with progress in homogeneous demos.
FLOOR_TONES = ((0.60, 0.55, 0.48, 1.0), (0.42, 0.38, 0.33, 1.0))

COLOR_NAMES = tuple(TRAIN_PALETTE)
ROOM_HALF = 3.0  # the room spans [-3, 3] m in x and y
# The household table most tasks use: its top 11 cm under the grippers at rest, so a block on it is a
# 9 cm reach down; the robot's work place has the base centre STANDOFF behind the table's front edge, where
# the tool centres at rest are 17 cm over the table.
TABLE_HALF = (0.30, 0.60)
TABLE_TOP = 0.55
STANDOFF = 0.35
QUAD_OBJ = Path(__file__).parent / "assets" / "quad.obj"
TABLE_CELLS = (24, 48)  # 2.5 cm cells on the table top (x by y)
# Where furniture is built, under the floor, out of the way until ``_initialize_episode`` places it (ManiSkill warns
# about a builder without an initial pose, which it would put at the origin, inside the robot)
PARKED = (0.0, 0.0, -5.0)


def build_room(scene, stripe: float = 0.5) -> list[Actor]:
    """Striped floor and four walls; returns the floor actors (for segmentation: the floor ids)."""
    floor = []
    n = int(round(2 * ROOM_HALF / stripe))
    for i in range(n):
        x = -ROOM_HALF + (i + 0.5) * stripe
        floor.append(actors.build_box(scene, [stripe / 2, ROOM_HALF, 0.01], FLOOR_TONES[i % 2], f"floor_{i}",
                                      body_type="static", initial_pose=sapien.Pose([x, 0, -0.01])))
    for k, (x, y, hx, hy) in enumerate([(ROOM_HALF, 0, 0.05, ROOM_HALF), (-ROOM_HALF, 0, 0.05, ROOM_HALF),
                                        (0, ROOM_HALF, ROOM_HALF, 0.05), (0, -ROOM_HALF, ROOM_HALF, 0.05)]):
        actors.build_box(scene, [hx, hy, 0.6], WALL, f"wall_{k}", body_type="static",
                         initial_pose=sapien.Pose([x, y, 0.6]))
    return floor


def _material(rgba) -> sapien.render.RenderMaterial:
    return sapien.render.RenderMaterial(base_color=list(rgba))


def table_top_texture(cells: tuple[int, int] = TABLE_CELLS, seed: int = 0) -> np.ndarray:
    """(rows, cols, 4) uint8 wood-tone cells, the same for every table and episode.

    Why: a plain top makes the idle wrist's view constant, so corrupting it cannot change any policy and a
    manipulation benchmark cannot show entanglement. With fixed, non-periodic cells that view encodes where
    the base stands relative to the table: information that correlates with the actions (the parking error is
    as large as the objects' offsets) but that the evidence score rightly calls useless.
    """
    rng = np.random.default_rng(seed)
    tone = rng.uniform(0.35, 1.6, size=cells)[..., None] * np.array(WOOD[:3])
    rgb = np.clip(tone, 0, 1) * 255
    return np.concatenate([rgb, np.full((*cells, 1), 255.0)], -1).astype(np.uint8)


def _table_top_material() -> sapien.render.RenderMaterial:
    material = sapien.render.RenderMaterial(base_color=[1, 1, 1, 1])
    material.base_color_texture = sapien.render.RenderTexture2D(table_top_texture(), "R8G8B8A8Unorm",
                                                                 filter_mode="nearest")
    return material


def build_compound(scene, name: str, boxes: list[tuple[list[float], list[float]]], color=WOOD,
                   body_type: str = "kinematic", collision: bool = True, builder=None) -> Actor:
    """One actor from several boxes, each (half_size, centre) in the actor frame (``builder``: one that already
    holds other visuals)."""
    builder = builder or scene.create_actor_builder()
    for half, centre in boxes:
        pose = sapien.Pose(centre)
        if collision:
            builder.add_box_collision(pose, half_size=half)
        builder.add_box_visual(pose, half_size=half, material=_material(color))
    builder.initial_pose = sapien.Pose(PARKED)
    return builder.build_kinematic(name) if body_type == "kinematic" else builder.build_static(name)


def build_table(scene, name: str, half: tuple[float, float], height: float, color=WOOD, patterned: bool = True
                ) -> Actor:
    """Table whose origin is the centre of its top surface's footprint on the floor (top at ``height``);
    ``patterned=False``: a plain top (the env's ``plain_tables``, the texture control)."""
    hx, hy = half
    leg = 0.03
    boxes = [([hx, hy, 0.02], [0, 0, height - 0.02])]
    for sx in (-1, 1):
        for sy in (-1, 1):
            boxes.append(([leg, leg, (height - 0.04) / 2], [sx * (hx - leg), sy * (hy - leg), (height - 0.04) / 2]))
    builder = scene.create_actor_builder()
    if patterned:  # a textured square 1 mm over the top's surface
        builder.add_visual_from_file(str(QUAD_OBJ), sapien.Pose([0, 0, height + 0.001]), scale=(2 * hx, 2 * hy, 1),
                                     material=_table_top_material())
    return build_compound(scene, name, boxes, color, builder=builder)


def build_bin(scene, name: str, half: float = 0.09, height: float = 0.08, color=(0.3, 0.3, 0.35, 1)) -> Actor:
    """Open box whose origin is the centre of its floor."""
    t = 0.006
    boxes = [([half, half, t], [0, 0, t])]
    for sx, sy, hx, hy in [(1, 0, t, half), (-1, 0, t, half), (0, 1, half, t), (0, -1, half, t)]:
        boxes.append(([hx, hy, height / 2], [sx * (half - t), sy * (half - t), height / 2]))
    return build_compound(scene, name, boxes, color)


def build_block(scene, name: str, half: float, color) -> Actor:
    return actors.build_cube(scene, half, color, name, initial_pose=sapien.Pose([0, 0, -4]))


def yaw_quat(yaw: torch.Tensor) -> torch.Tensor:
    """(B, 4) wxyz quaternions of rotations about z."""
    return torch.stack([torch.cos(yaw / 2), torch.zeros_like(yaw), torch.zeros_like(yaw), torch.sin(yaw / 2)], -1)


def wrap_angle(a: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to [-pi, pi).

    >>> round(wrap_angle(torch.tensor([3.5 * torch.pi])).item(), 4)  # 3.5 pi is -0.5 pi
    -1.5708
    """
    return torch.remainder(a + torch.pi, 2 * torch.pi) - torch.pi


def quat_x_axis(q: torch.Tensor) -> torch.Tensor:
    """(B, 3) the x axis (R @ e_x) of (B, 4) wxyz rotations: a SAPIEN camera's view direction, the pad's
    outward normal."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)


def place(actor: Actor, xyz: torch.Tensor, yaw: torch.Tensor | None = None) -> None:
    """Set (B,) poses from (B, 3) positions and optional (B,) yaws."""
    if yaw is None:
        yaw = torch.zeros(xyz.shape[0], device=xyz.device)
    actor.set_pose(Pose.create_from_pq(xyz, yaw_quat(yaw)))


def local_to_world(origin_xy: torch.Tensor, yaw: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
    """(B, 2) world xy of points given in a frame at ``origin_xy`` turned by ``yaw``; local is (B, 2)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    return origin_xy + torch.stack([c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1]], -1)


def work_place(origin_xy: torch.Tensor, yaw: torch.Tensor, local_x: float, local_y=0.0) -> torch.Tensor:
    """(B, 3) base pose (x, y, yaw) at (local_x, local_y) in the frame of a piece of furniture at
    ``origin_xy`` turned by ``yaw``, facing the way it faces (the robot looks along the furniture's +x)."""
    b = origin_xy.shape[0]
    local = torch.stack([torch.full((b,), float(local_x), device=origin_xy.device),
                         torch.as_tensor(local_y, dtype=torch.float32, device=origin_xy.device).expand(b)], -1)
    return torch.cat([local_to_world(origin_xy, yaw, local), yaw[:, None]], -1)


def set_color(actor: Actor, rgba: torch.Tensor, env_idx: torch.Tensor) -> None:
    """Recolour ``actor`` in the envs ``env_idx``; ``rgba`` is (len(env_idx), 4). Colours are not sim state,
    so tasks keep them in their bookkeeping and re-apply them when a snapshot is restored."""
    for row, i in enumerate(env_idx.tolist()):
        obj = actor._objs[i] if len(actor._objs) > 1 else actor._objs[0]
        body = obj.find_component_by_type(sapien.render.RenderBodyComponent)
        for shape in body.render_shapes:
            parts = shape.parts if hasattr(shape, "parts") else [shape]
            for part in parts:
                part.material.set_base_color(rgba[row].tolist())


def palette_tensor(names: list[str], palette: dict = TRAIN_PALETTE) -> torch.Tensor:
    return torch.tensor(np.array([palette[n] for n in names]), dtype=torch.float32)
