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
