"""Building blocks of the scripted experts: privileged, closed-loop, in the real action space.

An expert is a small state machine over phases, batched over envs (one phase index per env). Each control
step it reads privileged state (object poses, work places, the task's segment index) and writes a normalised
12-dim action (``egr_ms.layout``): base velocity toward a work place, EE deltas toward targets, gripper
commands. All experts share these primitives, gains and speeds, so demonstrations have one "operator style"
(homogeneous, like real teleoperated data).
"""

from __future__ import annotations

import torch

from egr_ms import layout
from egr_ms.envs.robot import BASE_VEL, EE_STEP
from egr_ms.envs.room import wrap_angle
from egr_ms.envs.task_base import ARMS, SegmentedTask

DRIVE_GAIN = 3.0  # 1/s: base speed per metre of remaining distance (slows down on arrival; a brisk arrival keeps
# the final approach, where the wrist cameras see the furniture, to a short part of a NAV segment)
TURN_GAIN = 2.0  # 1/s: yaw rate per radian of heading error
FACE_GOAL_FROM = 0.5  # m: farther than this the base drives facing its goal, nearer it turns to the goal yaw
ARM_GAIN = 0.8  # fraction of the remaining EE error commanded per step (capped at EE_STEP)
REACHED = 0.012  # m: a waypoint counts as reached
CLOSE_STEPS = 8  # control steps a gripper gets to close before the arm moves on
RELEASE_STEPS = 10  # control steps a gripper gets to open before the arm moves on


# The experts park more precisely than a NAV segment's success asks (SegmentedTask.NAV_POS_TOL, 8 cm): they drive
# on into the next segment until this near, so its arm work starts where it was designed to (parked 8 cm short of
# the table, TidyBlock's picks fail: results/diagnosis/README.md, section 7)
PARK_POS_TOL = 0.04  # m
PARK_YAW_TOL = 0.1  # rad


def drive_action(env: SegmentedTask, goal: torch.Tensor) -> torch.Tensor:
    """(B, 3) normalised base command toward ``goal`` (B, 3: x, y, yaw)."""
    base = env.agent.base_pose
    d = torch.cat([goal[:, :2] - base[:, :2], torch.zeros_like(goal[:, :1])], -1)
    dist = torch.linalg.norm(d[:, :2], dim=-1)
    heading = torch.atan2(d[:, 1], d[:, 0])
    want_yaw = torch.where(dist > FACE_GOAL_FROM, heading, goal[:, 2])
    v = env.agent.to_base_frame(d)[:, :2] * DRIVE_GAIN
    speed = torch.linalg.norm(v, dim=-1, keepdim=True).clamp(min=1e-6)
    v = v * (speed.clamp(max=BASE_VEL[0]) / speed)  # keep the direction, cap the speed
    w = (TURN_GAIN * wrap_angle(want_yaw - base[:, 2])).clamp(-BASE_VEL[2], BASE_VEL[2])
    return torch.cat([v / BASE_VEL[0], w[:, None] / BASE_VEL[2]], -1).clamp(-1, 1)


def arm_action(env: SegmentedTask, side: torch.Tensor | str, target: torch.Tensor) -> torch.Tensor:
    """(B, 3) normalised EE delta moving arm ``side`` (name, or (B,) index into ARMS) toward ``target``."""
    tcp = tcp_of(env, side)
    return (env.agent.to_base_frame(target - tcp) * ARM_GAIN / EE_STEP).clamp(-1, 1)


def tcp_of(env: SegmentedTask, side: torch.Tensor | str) -> torch.Tensor:
    """(B, 3) world tool-centre position of arm ``side`` (a name or a (B,) index into ARMS)."""
    if isinstance(side, str):
        return env.agent.tcp[side].pose.p
    both = torch.stack([env.agent.tcp[s].pose.p for s in ARMS], 1)
    return both[torch.arange(env.num_envs, device=env.device), side]


class Expert:
    """A batched phase machine. Subclasses implement ``act`` and use ``phase`` (B,) and ``timer`` (B,)."""

    def __init__(self, env: SegmentedTask):
        self.env = env
        self.phase = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)
        self.timer = torch.zeros(env.num_envs, dtype=torch.long, device=env.device)

    def reset(self) -> None:
        self.phase.zero_()
        self.timer.zero_()

    def advance(self, mask: torch.Tensor) -> None:
        """Move the envs in ``mask`` to their next phase and restart their phase timers."""
        self.phase = torch.where(mask, self.phase + 1, self.phase)
        self.timer = torch.where(mask, torch.zeros_like(self.timer), self.timer + 1)

    def parked(self, k: int) -> torch.Tensor:
        """(B,) bool: NAV segment k is done and the base is parked at its work place (``PARK_POS_TOL``)."""
        env = self.env
        return (env.segment > k) & env.base_near(env.nav_goal(k), PARK_POS_TOL, PARK_YAW_TOL)

    def new_action(self) -> torch.Tensor:
        """(B, 12) zero action with both grippers open (the experts' neutral command)."""
        a = torch.zeros(self.env.num_envs, layout.ACTION_DIM, device=self.env.device)
        a[:, layout.LEFT_GRIPPER] = a[:, layout.RIGHT_GRIPPER] = layout.GRIPPER_OPEN
        return a

    def set_arm(self, a: torch.Tensor, side: torch.Tensor, arm: torch.Tensor, gripper: torch.Tensor | float,
                mask: torch.Tensor | None = None) -> None:
        """Write the EE delta (B, 3) and gripper command of the arm ``side`` ((B,) index) into ``a``."""
        mask = torch.ones_like(side, dtype=torch.bool) if mask is None else mask
        grip = torch.as_tensor(gripper, dtype=a.dtype, device=a.device).expand(a.shape[0])
        for k, name in enumerate(ARMS):
            m = mask & (side == k)
            a[:, layout.ARM_SLICES[name]] = torch.where(m[:, None], arm, a[:, layout.ARM_SLICES[name]])
            g = layout.GRIPPER_SLICES[name]
            a[:, g] = torch.where(m[:, None], grip[:, None], a[:, g])

    def act(self) -> torch.Tensor:
        raise TypeError(f"{type(self).__name__} must implement act()")

