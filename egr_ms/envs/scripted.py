"""Privileged scripted motions shared by the tests, the pictures and the tactile references.

Proportional servos with the real action space (EE-delta actions), batched over envs. They know where
things are (privileged state); the scripted experts of the demonstrations build on them.
"""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.envs.robot import EE_STEP


def _servo(env, side: str, point, target: torch.Tensor, steps: int) -> tuple[dict, dict]:
    obs = info = None
    target = target.to(env.device).reshape(-1, 3).expand(env.num_envs, 3)
    for _ in range(steps):
        action = torch.zeros(env.num_envs, layout.ACTION_DIM, device=env.device)
        action[:, layout.ARM_SLICES[side]] = (env.agent.to_base_frame(target - point()) / EE_STEP).clamp(-1, 1)
        action[:, layout.LEFT_GRIPPER] = action[:, layout.RIGHT_GRIPPER] = layout.GRIPPER_OPEN
        obs, _, _, _, info = env.step(action)
    return obs, info


def servo_pad(env, target: torch.Tensor, steps: int) -> tuple[dict, dict]:
    """Drive the right pad's gel centre to ``target`` ((B, 3) or (3,) world xyz); grippers open.

    ``env`` is the unwrapped env. Returns the last step's observation and info.
    """
    return _servo(env, "right", env.agent.gel_centre, target, steps)


def servo_tcp(env, side: str, target: torch.Tensor, steps: int) -> tuple[dict, dict]:
    """Drive the tool centre of arm ``side`` to ``target`` ((B, 3) or (3,) world xyz); grippers open."""
    return _servo(env, side, lambda: env.agent.tcp[side].pose.p, target, steps)


def press_flat_face(env, depths_mm) -> list[dict]:
    """Press the pad on the flat probe of ``env`` (unwrapped EGR-SensorCheck-v0, after a reset) at each commanded
    depth (mm, of the undeformed gel surface below the face), from 1 cm above it, 20 steps each.

    Per depth: ``commanded_mm``, ``surface_depth_mm`` (the depth the gel surface reached, from the pad's pose),
    ``compression_mm`` (the sprung gel's travel), ``force_n`` (the normal force PhysX reports on the pad),
    ``image_indent_mm`` (the indentation the pad camera shows: the mean over its pressed pixels) and
    ``pressed_fraction`` (of the image).
    """
    from egr_ms import layout
    from egr_ms.envs import tactile

    face = torch.tensor(env.probe_pose("flat").p, dtype=torch.float32)
    servo_pad(env, face + torch.tensor([0, 0, 0.01]), steps=25)
    pad = env.scene.sensors[layout.TACTILE]
    rows = []
    for d in depths_mm:
        servo_pad(env, face - torch.tensor([0, 0, d / 1000]), steps=20)
        (position,) = pad.camera_sensor.camera.get_picture(["Position"])
        h = tactile.indentation(-position[0, ..., 2], pad.tactile_config)
        pressed = h > 0
        rows.append(dict(commanded_mm=float(d), surface_depth_mm=1000 * float(face[2] - env.agent.gel_centre()[0, 2]),
                         compression_mm=1000 * float(env.agent.gel_compression()[0]),
                         force_n=float(env.agent.pad_force()[0]),
                         image_indent_mm=1000 * float(h[pressed].mean()) if pressed.any() else 0.0,
                         pressed_fraction=float(pressed.float().mean())))
    return rows
