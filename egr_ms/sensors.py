"""The robot's sensors, in one registry: name -> kind, resolution, mount and curation role. No simulator import.

The order of ``SENSORS`` is the order the policy, the evidence vector and every per-sensor column use
(``layout.SENSORS`` is its names). Everything else reads a sensor's facts from here: the robot's camera configs
(``envs.robot``: only the optics presets, field of view, clipping planes and pose on the mount, live there), the
policy's default image sizes (``PolicyConfig.image_sizes``), the images the benchmark envs render
(``eval.policies``), and the curation filters (``demos.curate``), which ask for a role, never for a name.

Curation roles (paper appendix B): ``head`` must be useful on a kept segment (Filter 2) and is NAV's single useful
sensor; a ``wrist`` camera is what Filter 3 ablates; ``tactile`` is the touch segments' single useful sensor.

>>> [s.name for s in SENSORS], get("tactile").size
(['head', 'left_wrist', 'right_wrist', 'tactile'], (32, 32))
>>> names(kind="camera"), names(role="wrist")
(('head', 'left_wrist', 'right_wrist'), ('left_wrist', 'right_wrist'))
>>> get("hed")
Traceback (most recent call last):
...
ValueError: unknown sensor 'hed' (did you mean 'head'?); choose from head, left_wrist, right_wrist, tactile
"""

from __future__ import annotations

from dataclasses import dataclass

from egr_ms.choices import check_choice

KINDS = ("camera", "tactile")  # camera: RGB + segmentation; tactile: a GelSight-style image of the pad camera
ROLES = ("head", "wrist", "tactile")


@dataclass(frozen=True)
class Sensor:
    name: str  # key of obs["sensor_data"] and of the policy's image dict
    kind: str  # one of KINDS
    size: tuple[int, int]  # (H, W) rendered pixels
    mount: str  # the robot link it is fixed to (envs.robot_urdf builds these links)
    role: str  # curation role, one of ROLES
    # its optics preset in envs.robot.CAMERA_OPTICS (pose on the mount, field of view, clipping planes); None: the
    # preset of its role. A camera with an existing preset is then this one line
    optics: str | None = None

    def __post_init__(self):
        check_choice(f"kind of sensor {self.name!r}", self.kind, KINDS)
        check_choice(f"curation role of sensor {self.name!r}", self.role, ROLES)
        if len(self.size) != 2 or min(self.size) < 1:
            raise ValueError(f"sensor {self.name!r}: size must be (H, W) with positive entries, got {self.size}")

    @property
    def optics_preset(self) -> str:
        return self.optics or self.role


SENSORS: tuple[Sensor, ...] = (
    Sensor("head", "camera", (64, 64), mount="head_camera_link", role="head"),
    Sensor("left_wrist", "camera", (64, 64), mount="left_hand", role="wrist"),
    Sensor("right_wrist", "camera", (64, 64), mount="right_hand", role="wrist"),
    # inside the right gripper's fingertip pad: a depth camera whose picture envs.tactile turns into the image
    Sensor("tactile", "tactile", (32, 32), mount="right_tactile_pad", role="tactile"),
)
if len({s.name for s in SENSORS}) != len(SENSORS):
    raise ValueError(f"sensor names must be unique: {[s.name for s in SENSORS]}")
BY_NAME: dict[str, Sensor] = {s.name: s for s in SENSORS}


def get(name: str) -> Sensor:
    """The sensor called ``name``; a did-you-mean error naming the choices otherwise."""
    return BY_NAME[check_choice("sensor", name, BY_NAME)]


def names(kind: str | None = None, role: str | None = None) -> tuple[str, ...]:
    """Names of the sensors of ``kind`` and / or ``role`` (all when both are None), in ``SENSORS`` order."""
    if kind is not None:
        check_choice("sensor kind", kind, KINDS)
    if role is not None:
        check_choice("sensor role", role, ROLES)
    return tuple(s.name for s in SENSORS if kind in (None, s.kind) and role in (None, s.role))


def image_sizes(sensor_names: tuple[str, ...] | None = None) -> tuple[tuple[int, int], ...]:
    """(H, W) of each of ``sensor_names`` (default: every sensor), in that order."""
    return tuple(get(n).size for n in (sensor_names if sensor_names is not None else names()))
