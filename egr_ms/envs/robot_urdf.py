"""URDF of the mobile bimanual robot, built from primitives so software rendering stays fast.

An R1-like layout: a holonomic base (virtual x / y / yaw joints, as ManiSkill's Fetch does it), a torso
lift, a head camera mount, and two 6-DoF arms (yaw, pitch, pitch, roll, pitch, roll) with parallel-jaw
grippers. The right gripper's first finger carries a tactile pad at its tip that faces along the approach
axis, so the pad can be pressed on and slid along a surface with end-effector position control alone. The pad's
gel is compliant: a slab on a sprung slide along the pad normal (``_tactile_pad``).

No simulator import: the module only writes XML. ``write_urdfs()`` puts the full robot and one IK chain per
arm (rooted at the torso, the frame the arm controllers act in) into a cache folder.

Geometry (metres, robot frame: x forward, y left, z up; arm link frames: x along the link):
the shoulder sits ``SHOULDER_Z`` above the floor at torso lift 0, upper arm ``UPPER_ARM``, forearm
``FOREARM``, wrist-to-hand ``WRIST``, hand to the point between the fingertips ``TCP_OFFSET``.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from egr_ms import sensors
from egr_ms.fileio import atomic_path

ROBOT_UID = "egr_bimanual"  # the robot, with the compliant tactile pad
RIGID_PAD_UID = "egr_bimanual_rigid_pad"  # the same robot with the rigid pad it had before (a control)
ROBOT_UIDS = (ROBOT_UID, RIGID_PAD_UID)

# --- dimensions -------------------------------------------------------------------------------------- #
BASE_SIZE = (0.50, 0.42, 0.22)  # base box; its bottom floats 1 cm above the floor (the base is driven)
BASE_Z = 0.01 + BASE_SIZE[2] / 2
TORSO_RANGE = (-0.25, 0.25)  # lift travel around the nominal height
TORSO_SIZE = (0.18, 0.26, 0.90)
TORSO_X = -0.06
TORSO_Z = BASE_SIZE[2] + 0.01 + TORSO_SIZE[2] / 2  # torso column centre above the floor at lift 0
SHOULDER_Z = 1.02  # shoulder height above the floor at lift 0
SHOULDER_Y = 0.23
SHOULDER_X = 0.04  # relative to the torso column's centre line
UPPER_ARM = 0.32
FOREARM = 0.30
WRIST = 0.07
HAND = 0.05  # palm box length
FINGER_LEN = 0.055
TCP_OFFSET = WRIST + HAND + FINGER_LEN - 0.01  # j6 origin -> point between the fingertips
FINGER_RANGE = (0.0, 0.04)  # each finger's travel from the centre line
HEAD_Z = SHOULDER_Z + 0.32
HEAD_PITCH = 0.70  # rad, head camera pitched down

# Tactile pad at the fingertip of the right gripper's first finger.
PAD_HALF = 0.011  # half side of the square gel
PAD_DEPTH = 0.012  # from the camera plane (pad back) to the gel's outer surface
GEL_TRAVEL = 0.002  # how far the gel surface can be pushed in before it meets the pad's rigid backing
GEL_THICKNESS = 0.003  # the compliant pad's gel slab (collision only: the housing's box is what cameras see)
# The slab's face edges are rounded: a square edge of a slightly tilted slab dips into BoardCrack's 2 mm slot and
# catches its far wall, stalling the expert's slides (results/touch_pad/README.md, "The gel catching on the crack")
GEL_EDGE_RADIUS = 0.0015
GEL_MASS = 0.01  # kg
GEL_JOINT = "right_tactile_gel_joint"  # the gel slab's sprung slide along the pad normal (no actuator)
GEL_LINK = "right_tactile_gel"
PAD_BACK_X = FINGER_LEN  # pad starts at the finger's tip (finger link frame)
FINGER_HALF_WIDTH = 0.006  # finger box half extent along the closing direction
# The pad is wider than the finger: shift it outward so its inner face is flush with the finger's and a
# grasped object still meets the finger (finger1 opens toward +y).
PAD_Y = PAD_HALF - FINGER_HALF_WIDTH

ARM_JOINTS = ("yaw", "shoulder", "elbow", "forearm_roll", "wrist_pitch", "wrist_roll")
SIDES = ("left", "right")

COLORS = {
    "base": (0.25, 0.27, 0.30, 1.0),
    "torso": (0.80, 0.80, 0.82, 1.0),
    "arm": (0.92, 0.92, 0.94, 1.0),
    "joint": (0.20, 0.22, 0.25, 1.0),
    "finger": (0.15, 0.15, 0.16, 1.0),
    "pad": (0.75, 0.70, 0.55, 1.0),
    "camera": (0.05, 0.05, 0.05, 1.0),
}


def arm_joint_names(side: str) -> list[str]:
    return [f"{side}_{j}_joint" for j in ARM_JOINTS]


def finger_joint_names(side: str) -> list[str]:
    return [f"{side}_finger1_joint", f"{side}_finger2_joint"]


BASE_JOINTS = ["root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"]
TORSO_JOINT = "torso_lift_joint"
TORSO_LINK = "torso_link"
# the sensors' mount links, named in the sensor registry (the wrist cameras sit on ``hand_link``)
HEAD_CAMERA_LINK = sensors.get("head").mount
TACTILE_LINK = sensors.get("tactile").mount


def tcp_link(side: str) -> str:
    return f"{side}_tcp"


def hand_link(side: str) -> str:
    return f"{side}_hand"


# --- XML helpers ------------------------------------------------------------------------------------- #
def _f(v) -> str:
    return " ".join(f"{x:.6g}" for x in v)


@dataclass(frozen=True)
class Shape:
    kind: str  # box | cylinder | sphere
    size: tuple  # box: (x, y, z); cylinder: (radius, length); sphere: (radius,)
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    color: str = "arm"

    def geometry(self) -> str:
        if self.kind == "box":
            return f'<box size="{_f(self.size)}"/>'
        if self.kind == "cylinder":
            return f'<cylinder radius="{self.size[0]:.6g}" length="{self.size[1]:.6g}"/>'
        return f'<sphere radius="{self.size[0]:.6g}"/>'

    def origin(self) -> str:
        return f'<origin xyz="{_f(self.xyz)}" rpy="{_f(self.rpy)}"/>'


def _link(name: str, visuals=(), collisions=(), mass: float = 0.5) -> str:
    parts = [f'  <link name="{name}">']
    i = 0.002 * mass  # a small diagonal inertia is enough: gravity is off and joints are PD driven
    parts.append(
        f'    <inertial><origin xyz="0 0 0"/><mass value="{mass}"/>'
        f'<inertia ixx="{i}" ixy="0" ixz="0" iyy="{i}" iyz="0" izz="{i}"/></inertial>'
    )
    for s in visuals:
        parts.append(
            f'    <visual>{s.origin()}<geometry>{s.geometry()}</geometry>'
            f'<material name="{s.color}"/></visual>'
        )
    for s in collisions:
        parts.append(f"    <collision>{s.origin()}<geometry>{s.geometry()}</geometry></collision>")
    parts.append("  </link>")
    return "\n".join(parts)


def _joint(name, kind, parent, child, xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1), limits=None) -> str:
    s = f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    s += f'<origin xyz="{_f(xyz)}" rpy="{_f(rpy)}"/>'
    if kind != "fixed":
        s += f'<axis xyz="{_f(axis)}"/>'
    if limits is not None:
        s += f'<limit lower="{limits[0]:.6g}" upper="{limits[1]:.6g}" effort="1000" velocity="10"/>'
    return s + "</joint>"


def _materials() -> str:
    return "\n".join(f'  <material name="{k}"><color rgba="{_f(v)}"/></material>' for k, v in COLORS.items())


# --- robot parts ------------------------------------------------------------------------------------- #
def _arm(side: str, parent: str, shoulder_xyz: tuple, compliant_pad: bool = True) -> list[str]:
    """Links and joints of one arm from the torso to the fingertips."""
    j = arm_joint_names(side)
    lim = [(-2.9, 2.9), (-2.0, 2.2), (-0.3, 2.8), (-3.0, 3.0), (-2.2, 2.2), (-3.0, 3.0)]
    r_up, r_fore = 0.045, 0.038
    p = f"{side}_"
    out = [
        _link(p + "shoulder_link", [Shape("cylinder", (0.055, 0.10), color="joint")],
              [Shape("cylinder", (0.05, 0.10))], 1.0),
        _joint(j[0], "revolute", parent, p + "shoulder_link", shoulder_xyz, axis=(0, 0, 1), limits=lim[0]),
        _link(p + "upper_arm", [Shape("box", (UPPER_ARM, 2 * r_up, 2 * r_up), (UPPER_ARM / 2, 0, 0))],
              [Shape("box", (UPPER_ARM - 0.06, 2 * r_up, 2 * r_up), (UPPER_ARM / 2, 0, 0))], 1.0),
        _joint(j[1], "revolute", p + "shoulder_link", p + "upper_arm", axis=(0, 1, 0), limits=lim[1]),
        _link(p + "forearm", [Shape("box", (FOREARM, 2 * r_fore, 2 * r_fore), (FOREARM / 2, 0, 0)),
                              Shape("cylinder", (0.045, 0.1), rpy=(1.5708, 0, 0), color="joint")],
              [Shape("box", (FOREARM - 0.06, 2 * r_fore, 2 * r_fore), (FOREARM / 2, 0, 0))], 0.8),
        _joint(j[2], "revolute", p + "upper_arm", p + "forearm", (UPPER_ARM, 0, 0), axis=(0, 1, 0),
               limits=lim[2]),
        _link(p + "wrist_roll_link", [Shape("cylinder", (0.034, 0.03), rpy=(0, 1.5708, 0), color="joint")],
              [], 0.3),
        _joint(j[3], "revolute", p + "forearm", p + "wrist_roll_link", (FOREARM, 0, 0), axis=(1, 0, 0),
               limits=lim[3]),
        _link(p + "wrist_pitch_link", [Shape("cylinder", (0.032, 0.07), rpy=(1.5708, 0, 0), color="joint")],
              [], 0.3),
        _joint(j[4], "revolute", p + "wrist_roll_link", p + "wrist_pitch_link", axis=(0, 1, 0), limits=lim[4]),
        _link(hand_link(side),
              [Shape("box", (HAND, 0.10, 0.045), (WRIST + HAND / 2, 0, 0)),
               Shape("cylinder", (0.03, WRIST), (WRIST / 2, 0, 0), (0, 1.5708, 0), color="joint"),
               Shape("box", (0.02, 0.03, 0.025), (WRIST + HAND - 0.01, 0, 0.035), color="camera")],
              [Shape("box", (HAND, 0.10, 0.045), (WRIST + HAND / 2, 0, 0))], 0.5),
        _joint(j[5], "revolute", p + "wrist_pitch_link", hand_link(side), axis=(1, 0, 0), limits=lim[5]),
        _link(tcp_link(side), [], [], 0.01),
        _joint(p + "tcp_joint", "fixed", hand_link(side), tcp_link(side), (TCP_OFFSET, 0, 0)),
    ]
    finger_x = WRIST + HAND
    for k, sign in ((1, 1.0), (2, -1.0)):
        name = f"{p}finger{k}"
        size = (FINGER_LEN, 2 * FINGER_HALF_WIDTH, 0.03)
        visuals = [Shape("box", size, (FINGER_LEN / 2, 0, 0), color="finger")]
        collisions = [Shape("box", size, (FINGER_LEN / 2, 0, 0))]
        out.append(_link(name, visuals, collisions, 0.1))
        # finger joints open symmetrically: +q moves finger1 to +y and finger2 to -y
        out.append(_joint(f"{name}_joint", "prismatic", hand_link(side), name, (finger_x, 0, 0),
                          axis=(0, sign, 0), limits=FINGER_RANGE))
    if side == "right":
        out += _tactile_pad(f"{p}finger1", compliant_pad)
    return out


def _rounded_slab(thickness: float, half: float, r: float, face_x: float) -> list[Shape]:
    """Collision shapes of a square slab (normal +x, face at ``face_x``) whose face edges are rounded by ``r``:
    a flat face inset by ``r``, the back part at full width, a cylinder along each face edge, a sphere per corner."""
    inner, back = half - r, thickness - r
    shapes = [Shape("box", (thickness, 2 * inner, 2 * inner), (face_x - thickness / 2, 0, 0)),
              Shape("box", (back, 2 * half, 2 * half), (face_x - r - back / 2, 0, 0))]
    for sign in (1, -1):
        shapes.append(Shape("cylinder", (r, 2 * inner), (face_x - r, sign * inner, 0)))  # along z
        shapes.append(Shape("cylinder", (r, 2 * inner), (face_x - r, 0, sign * inner), (1.5707963, 0, 0)))  # y
    shapes += [Shape("sphere", (r,), (face_x - r, sy * inner, sz * inner)) for sy in (1, -1) for sz in (1, -1)]
    return shapes


def _tactile_pad(finger: str, compliant: bool = True) -> list[str]:
    """The gel pad at the fingertip. Its camera sits at the pad's back plane and looks along +x.

    The housing's visual box fills the pad so other cameras see it; the pad camera's near plane clips the box's
    back face, and its front face (the undeformed gel surface) reads as zero indentation.

    Compliant (the robot): the gel is a slab whose outer face is the gel surface, on a prismatic joint along the
    pad normal. The joint has a spring and a damper (``robot.GEL_STIFFNESS``, ``GEL_DAMPING``) and no actuator,
    so a press pushes the slab in until the spring balances it; the joint's limit ``GEL_TRAVEL`` in is the rigid
    backing. The slab has no visual: the pad camera sees the pressed object itself, as far in as the slab was
    pushed, so the tactile image's indentation is the gel's compression.

    Rigid (``RIGID_PAD_UID``, the pad before): one fixed box whose collision ends ``GEL_TRAVEL`` behind the gel
    surface, so a pressed object enters the rendered gel freely, without any force, until it meets the backing.
    """
    vis = Shape("box", (PAD_DEPTH, 2 * PAD_HALF, 2 * PAD_HALF), (PAD_DEPTH / 2, 0, 0), color="pad")
    mount = _joint("right_tactile_joint", "fixed", finger, TACTILE_LINK, (PAD_BACK_X, PAD_Y, 0.0))
    if not compliant:
        col_len = PAD_DEPTH - GEL_TRAVEL
        col = Shape("box", (col_len, 2 * PAD_HALF, 2 * PAD_HALF), (col_len / 2, 0, 0))
        return [_link(TACTILE_LINK, [vis], [col], 0.05), mount]
    slab = _rounded_slab(GEL_THICKNESS, PAD_HALF, GEL_EDGE_RADIUS, PAD_DEPTH)
    return [
        _link(TACTILE_LINK, [vis], [], 0.05 - GEL_MASS),
        mount,
        _link(GEL_LINK, [], slab, GEL_MASS),
        # q <= 0: the slab pushed in by -q; at q = -GEL_TRAVEL it sits on the backing
        _joint(GEL_JOINT, "prismatic", TACTILE_LINK, GEL_LINK, axis=(1, 0, 0), limits=(-GEL_TRAVEL, 0.0)),
    ]


def robot_uid(compliant_pad: bool = True) -> str:
    """The robot's uid: with the compliant pad, or the rigid pad control."""
    return ROBOT_UID if compliant_pad else RIGID_PAD_UID


def robot_urdf(compliant_pad: bool = True) -> str:
    """The full robot: virtual base joints, base, torso, head mount and both arms."""
    parts = ['<?xml version="1.0"?>', f'<robot name="{robot_uid(compliant_pad)}">', _materials()]
    parts += [
        _link("root", [], [], 0.1),
        _link("root_x_link", [], [], 0.1),
        _link("root_y_link", [], [], 0.1),
        _joint(BASE_JOINTS[0], "prismatic", "root", "root_x_link", axis=(1, 0, 0), limits=(-100, 100)),
        _joint(BASE_JOINTS[1], "prismatic", "root_x_link", "root_y_link", axis=(0, 1, 0), limits=(-100, 100)),
        _link("base_link",
              [Shape("box", BASE_SIZE, (0, 0, BASE_Z), color="base"),
               Shape("box", (0.08, 0.44, 0.08), (0.18, 0, 0.06), color="joint")],
              [Shape("box", BASE_SIZE, (0, 0, BASE_Z))], 20.0),
        _joint(BASE_JOINTS[2], "continuous", "root_y_link", "base_link", axis=(0, 0, 1)),
        _link(TORSO_LINK,
              [Shape("box", TORSO_SIZE, (TORSO_X, 0, 0), color="torso"),
               Shape("box", (0.12, 2 * SHOULDER_Y - 0.05, 0.10), (SHOULDER_X, 0, SHOULDER_Z - TORSO_Z), color="torso"),
               Shape("cylinder", (0.03, HEAD_Z - SHOULDER_Z), (TORSO_X + 0.06, 0, (HEAD_Z + SHOULDER_Z) / 2 - TORSO_Z),
                     color="joint")],
              [Shape("box", TORSO_SIZE, (TORSO_X, 0, 0))], 5.0),
        _joint(TORSO_JOINT, "prismatic", "base_link", TORSO_LINK, (0, 0, TORSO_Z), axis=(0, 0, 1),
               limits=TORSO_RANGE),
        _link("head_link", [Shape("box", (0.10, 0.16, 0.10), color="joint"),
                            Shape("box", (0.03, 0.05, 0.03), (0.06, 0, 0), color="camera")], [], 0.5),
        _joint("head_joint", "fixed", TORSO_LINK, "head_link", (TORSO_X + 0.06, 0, HEAD_Z - TORSO_Z)),
        _link(HEAD_CAMERA_LINK, [], [], 0.01),
        _joint("head_camera_joint", "fixed", "head_link", HEAD_CAMERA_LINK, (0.08, 0, 0), (0, HEAD_PITCH, 0)),
    ]
    for side, y in (("left", SHOULDER_Y), ("right", -SHOULDER_Y)):
        parts += _arm(side, TORSO_LINK, (SHOULDER_X, y, SHOULDER_Z - TORSO_Z), compliant_pad)
    parts.append("</robot>")
    return "\n".join(parts)


def arm_ik_urdf(side: str, compliant_pad: bool = True) -> str:
    """One arm's kinematic chain rooted at the torso link, for the end-effector controllers' IK."""
    y = SHOULDER_Y if side == "left" else -SHOULDER_Y
    parts = ['<?xml version="1.0"?>', f'<robot name="{robot_uid(compliant_pad)}_{side}_arm">', _materials(),
             _link(TORSO_LINK, [], [], 5.0)]
    parts += _arm(side, TORSO_LINK, (SHOULDER_X, y, SHOULDER_Z - TORSO_Z), compliant_pad)
    parts.append("</robot>")
    return "\n".join(parts)


def write_urdfs(folder: str | os.PathLike | None = None, compliant_pad: bool = True) -> dict[str, Path]:
    """Write the robot and the two IK chains (content-addressed, atomically); return their paths."""
    texts = {"robot": robot_urdf(compliant_pad), "left": arm_ik_urdf("left", compliant_pad),
             "right": arm_ik_urdf("right", compliant_pad)}
    uid = robot_uid(compliant_pad)
    digest = hashlib.sha1("".join(texts.values()).encode()).hexdigest()[:12]
    root = Path(folder) if folder else Path(tempfile.gettempdir()) / f"egr_ms_urdf_{digest}"
    root.mkdir(parents=True, exist_ok=True)
    paths = {}
    for key, text in texts.items():
        path = root / f"{uid}_{key}.urdf"
        if not path.exists() or path.read_text() != text:
            with atomic_path(path) as tmp:
                tmp.write_text(text)
        paths[key] = path
    return paths
