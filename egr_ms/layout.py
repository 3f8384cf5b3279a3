"""Named slices of the robot's action and proprio-state vectors. No simulator import.

Action layout of the default control mode ``pd_ee_delta_pos`` (``envs.robot``'s controllers, in this order):
base (x, y, yaw velocity in the base frame), torso lift, left arm EE delta position, left gripper, right arm EE
delta position, right gripper. The rest of the package (experts, policy, Suite 1's relevant dims) uses these
names, never bare indices.

>>> ACTION_DIM, BASE, RIGHT_GRIPPER
(12, slice(0, 3, None), slice(11, 12, None))
>>> relevant_dims("NAV"), relevant_dims("MAN")
([0, 1, 2], [3, 4, 5, 6, 8, 9, 10])
"""

from __future__ import annotations

from egr_ms import sensors

BASE = slice(0, 3)
TORSO = slice(3, 4)
LEFT_ARM = slice(4, 7)
LEFT_GRIPPER = slice(7, 8)
RIGHT_ARM = slice(8, 11)
RIGHT_GRIPPER = slice(11, 12)
ACTION_DIM = 12
CONTROL_FREQ = 20  # Hz: control steps (actions, recorded frames) per second; the envs' SimConfig

ACTION_SLICES = {
    "base": BASE,
    "torso": TORSO,
    "left_arm": LEFT_ARM,
    "left_gripper": LEFT_GRIPPER,
    "right_arm": RIGHT_ARM,
    "right_gripper": RIGHT_GRIPPER,
}
ARM_SLICES = {"left": LEFT_ARM, "right": RIGHT_ARM}
GRIPPER_SLICES = {"left": LEFT_GRIPPER, "right": RIGHT_GRIPPER}

# Relevant action dims per skill type, as in the paper: base for NAV; torso and both arms for MAN.
RELEVANT = {"NAV": ("base",), "MAN": ("torso", "left_arm", "right_arm")}

# Gripper command convention (ManiSkill's normalised gripper action): -1 closes, +1 opens.
GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0

# Sensor names, in the order the policy and the evidence use them (their facts: ``egr_ms.sensors``).
SENSORS = sensors.names()
CAMERAS = sensors.names(kind="camera")
(TACTILE,) = sensors.names(kind="tactile")  # the evidence and the touch curation know one pad


def _indices(s: slice) -> list[int]:
    return list(range(s.start, s.stop))


def relevant_dims(skill: str) -> list[int]:
    """Indices of the action dims that matter for a skill type ('NAV' or 'MAN')."""
    if skill not in RELEVANT:
        raise ValueError(f"unknown skill type {skill!r}; choose from {', '.join(RELEVANT)}")
    return [i for name in RELEVANT[skill] for i in _indices(ACTION_SLICES[name])]
