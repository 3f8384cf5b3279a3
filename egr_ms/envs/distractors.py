"""Distractor sets for the RealDistractor regime: a registry of named sets of out-of-distribution actors.

A ``DistractorSet`` declares its actors (each a few primitives, ``Part``: box, capsule, cylinder or sphere, with
their sizes, and one colour) and how they are placed (``Placement``: where, in which camera's view, how many of
them). The built-in set ``ood`` (``OOD``) is the benchmark's: a capsule, a ring and a cross in colours no training
scene uses (``room.OOD_PALETTE``), two of them beside the task objects in the right wrist camera's view. A task env
builds the actors of the set it was made with (``gym.make(task, distractors=NAME | "module:function" | set)``,
default ``ood``) together with its scene; ``python -m egr_ms.eval --distractors NAME|module:function`` picks the
set RealDistractor places, and its records store the set's identity (``distractor_set_id``).

The actors are kinematic, so they stay where they are put on either backend; between uses they are parked under
the floor (on ``physx_cuda`` actors cannot be removed, only moved), where no camera sees them. Placement happens
after a reset or a snapshot restore (``SegmentedTask.place_distractors``): either where a chosen camera's optical
axis meets the support surface (so the object rests in that camera's view), or on the work surface near the
segment's focal object. Their poses are simulator state, so snapshots keep them; a snapshot saved with another set
restores without that set's actors (``drop_other_distractors``: parked or placed, they mean nothing here).

Adding a set: declare its actors (origin at the centre of the footprint, z up, parts above z = 0) and register it,
or name a function returning it by reference (``--distractors mypkg.sets:cones``, which worker processes import
too):

>>> cone = DistractorActor("cone", (1.0, 0.55, 0.75, 1.0),  # pink: in no training palette
...                        [Part("cylinder", (0.03, 0.01), at=(0, 0, 0.01), quat=UPRIGHT),
...                         Part("cylinder", (0.018, 0.015), at=(0, 0, 0.035), quat=UPRIGHT),
...                         Part("sphere", (0.01,), at=(0, 0, 0.055))])
>>> _ = register_distractor_set(DistractorSet("cones", [cone], Placement("beside", "right_wrist", count=1)))
>>> get_distractor_set("cones").placement.count, distractor_set_id("cones")
(1, 'cones')
>>> unregister_distractor_set("cones").name
'cones'
>>> get_distractor_set("odd")
Traceback (most recent call last):
...
ValueError: unknown distractor set 'odd' (did you mean 'ood'?); choose from ood
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from mani_skill.utils.structs import Actor

from egr_ms import layout
from egr_ms.choices import check_choice
from egr_ms.envs import room
from egr_ms.plugins import is_reference, load_reference, reference_of

PARK = (0.0, 0.0, -10.0)  # under the floor
PREFIX = "distractor_"  # the scene's name of a set's actor: PREFIX + its name
PLACEMENTS = ("camera", "beside", "surface")  # ``SegmentedTask.place_distractors``'s ``where``
SHAPES = {"box": 3, "capsule": 2, "cylinder": 2, "sphere": 1}  # shape -> how many numbers its size takes
UPRIGHT = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # a capsule's or cylinder's x axis turned up
DEFAULT = "ood"  # the benchmark's set, the default of every env and of --distractors
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")


def z_turn(angle: float) -> tuple[float, float, float, float]:
    """The wxyz quaternion of a turn by ``angle`` about z (a part's ``quat``)."""
    return (math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2))


@dataclass(frozen=True)
class Part:
    """One primitive of a distractor actor, in the actor's frame (origin: the centre of its footprint, z up).

    ``size``: a box's half sizes (x, y, z); a capsule's or cylinder's (radius, half length), its axis along the
    part's x (``quat=UPRIGHT`` stands it up); a sphere's (radius,)."""

    shape: str
    size: tuple[float, ...]
    at: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the part's centre
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # its orientation (wxyz)

    def __post_init__(self):
        check_choice("distractor part shape", self.shape, SHAPES)
        for f in ("size", "at", "quat"):  # lists given are stored as the tuples they stand for (hashable)
            object.__setattr__(self, f, tuple(float(x) for x in getattr(self, f)))
        if len(self.size) != SHAPES[self.shape] or min(self.size) <= 0:
            raise ValueError(f"a {self.shape} part takes {SHAPES[self.shape]} positive size numbers, got {self.size}")
        if len(self.at) != 3 or len(self.quat) != 4:
            raise ValueError(f"a part's at is (x, y, z) and its quat (w, x, y, z), got {self.at}, {self.quat}")

    def add_to(self, builder, material: sapien.render.RenderMaterial) -> None:
        """Add the part's collision and visual shape to an actor builder."""
        pose = sapien.Pose(list(self.at), list(self.quat))
        if self.shape == "box":
            builder.add_box_collision(pose, half_size=list(self.size))
            builder.add_box_visual(pose, half_size=list(self.size), material=material)
        elif self.shape == "sphere":
            builder.add_sphere_collision(pose, radius=self.size[0])
            builder.add_sphere_visual(pose, radius=self.size[0], material=material)
        else:
            add_collision, add_visual = ((builder.add_capsule_collision, builder.add_capsule_visual)
                                         if self.shape == "capsule" else
                                         (builder.add_cylinder_collision, builder.add_cylinder_visual))
            add_collision(pose, radius=self.size[0], half_length=self.size[1])
            add_visual(pose, radius=self.size[0], half_length=self.size[1], material=material)


@dataclass(frozen=True)
class DistractorActor:
    """One kinematic actor of a set: its parts, all in one colour."""

    name: str  # the scene calls it PREFIX + name
    color: tuple[float, float, float, float]  # rgba in [0, 1]
    parts: tuple[Part, ...]

    def __post_init__(self):
        if not _NAME.match(self.name):
            raise ValueError(f"distractor actor name {self.name!r} may use only letters, digits and _ . + -")
        color = tuple(float(c) for c in self.color)
        if len(color) == 3:
            color += (1.0,)
        if len(color) != 4 or not all(0.0 <= c <= 1.0 for c in color):
            raise ValueError(f"distractor actor {self.name}: colour is rgb or rgba in [0, 1], got {self.color}")
        object.__setattr__(self, "color", color)
        object.__setattr__(self, "parts", tuple(self.parts))
        if not self.parts or not all(isinstance(p, Part) for p in self.parts):
            raise ValueError(f"distractor actor {self.name}: give its parts (Part), got {self.parts}")

    def build(self, scene) -> Actor:
        """The kinematic actor, parked under the floor."""
        b = scene.create_actor_builder()
        for part in self.parts:  # a material per visual, as ManiSkill's builders make them
            part.add_to(b, sapien.render.RenderMaterial(base_color=list(self.color)))
        b.initial_pose = sapien.Pose(PARK)
        return b.build_kinematic(PREFIX + self.name)


@dataclass(frozen=True)
class Placement:
    """How a set's actors are placed (``SegmentedTask.place_distractors``): ``where`` (one of ``PLACEMENTS``), in
    ``camera``'s view (None for "surface"), the first ``count`` actors."""

    where: str = "beside"
    camera: str | None = "right_wrist"
    count: int = 2

    def __post_init__(self):
        check_choice("distractor placement", self.where, PLACEMENTS)
        if self.where != "surface":
            check_choice(f"camera of distractor placement {self.where!r}", self.camera, layout.CAMERAS)
        if self.count < 1:
            raise ValueError(f"a placement puts at least one actor, got count={self.count}")


@dataclass(frozen=True)
class DistractorSet:
    """A named set of distractor actors and their placement."""

    name: str  # --distractors NAME; the records' ``distractors`` for a registered set
    actors: tuple[DistractorActor, ...]
    placement: Placement = Placement()
    help: str = ""  # one line for ``python -m egr_ms.eval --help``

    def __post_init__(self):
        if not _NAME.match(self.name):
            raise ValueError(f"distractor set name {self.name!r} may use only letters, digits and _ . + -")
        object.__setattr__(self, "actors", tuple(self.actors))
        if not self.actors or not all(isinstance(a, DistractorActor) for a in self.actors):
            raise ValueError(f"distractor set {self.name}: give its actors (DistractorActor), got {self.actors}")
        names = [a.name for a in self.actors]
        if len(set(names)) != len(names):
            raise ValueError(f"distractor set {self.name}: actor names must differ, got {names}")
        if self.placement.count > len(self.actors):
            raise ValueError(f"distractor set {self.name}: its placement puts {self.placement.count} actors, it has "
                             f"{len(self.actors)}")


# --- the benchmark's set: what the scenes have always built, in the same order, shapes and colours ---------------

def _ring_parts(n: int = 8, radius: float = 0.045) -> tuple[Part, ...]:
    angles = [2 * math.pi * k / n for k in range(n)]
    return tuple(Part("box", (0.008, 0.02, 0.012), at=(radius * math.cos(a), radius * math.sin(a), 0.012),
                      quat=z_turn(a)) for a in angles)


OOD = DistractorSet(
    DEFAULT,
    (DistractorActor("capsule", room.OOD_PALETTE["magenta"], (Part("capsule", (0.025, 0.03), at=(0, 0, 0.025),
                                                                   quat=UPRIGHT),)),
     DistractorActor("ring", room.OOD_PALETTE["cyan"], _ring_parts()),
     DistractorActor("cross", room.OOD_PALETTE["lime"], (Part("box", (0.05, 0.012, 0.03), at=(0, 0, 0.03)),
                                                         Part("box", (0.012, 0.05, 0.03), at=(0, 0, 0.03))))),
    # "beside": in a camera's view, off the task objects ("camera": across its picture's middle; "surface": next to
    # the focal object). Why beside: placed across the right wrist's view, the actors land on the board or rod and
    # block the scripted expert's slide; beside, the expert succeeds, so what they change in a policy's outcome is
    # distraction, not blocking (results/diagnosis/README.md, section 12). The right
    # wrist: the camera of the touch slides' arm (both slide with the right pad), the view a slide's policy could be
    # distracted in; the head camera (the benchmark's placement before) takes them where the wrist sees nothing but
    # the task object (BoardCrack, ``place_distractors``)
    Placement("beside", "right_wrist", count=2),
    help="a capsule, a ring and a cross in OOD colours; two beside the task objects in the right wrist's view")


DISTRACTOR_SETS: dict[str, DistractorSet] = {}  # name -> DistractorSet, in registration order


def register_distractor_set(dset: DistractorSet, *, replace: bool = False) -> DistractorSet:
    """Add ``dset`` to the registry (``replace=True`` to overwrite one of the same name); returns it."""
    if not isinstance(dset, DistractorSet):
        raise ValueError(f"register a DistractorSet, got {type(dset).__name__}")
    if dset.name in DISTRACTOR_SETS and not replace:
        raise ValueError(f"a distractor set called {dset.name!r} is registered already (replace=True overwrites it)")
    DISTRACTOR_SETS[dset.name] = dset
    return dset


def unregister_distractor_set(name: str) -> DistractorSet:
    """Remove and return a registered distractor set."""
    if name == DEFAULT:
        raise ValueError(f"the built-in distractor set {DEFAULT!r} stays registered (every env's default)")
    return DISTRACTOR_SETS.pop(check_choice("distractor set", name, DISTRACTOR_SETS))


def distractor_set_names() -> tuple[str, ...]:
    return tuple(DISTRACTOR_SETS)


def get_distractor_set(spec: str | DistractorSet | Callable[[], DistractorSet]) -> DistractorSet:
    """The set a registered name, a ``module:function`` reference (to a function returning a set, or to a set), a
    callable returning one, or a set stands for; a did-you-mean error for an unknown name."""
    if isinstance(spec, DistractorSet):
        return spec
    if isinstance(spec, str):
        if not is_reference(spec):
            return DISTRACTOR_SETS[check_choice("distractor set", spec, DISTRACTOR_SETS)]
        obj = load_reference(spec, "distractor set")
    else:
        obj = spec
    if not isinstance(obj, DistractorSet) and callable(obj):
        obj = obj()
    if not isinstance(obj, DistractorSet):
        raise ValueError(f"distractor set {spec!r} is a {type(obj).__name__}, not a DistractorSet (or a function "
                         "returning one)")
    return obj


def distractor_set_id(spec: str | DistractorSet | Callable[[], DistractorSet]) -> str:
    """The set's identity in evaluation records, stable across runs: its registered name (the set registered under
    it), else the ``module:function`` reference it was given as, else ``plugins.reference_of`` the callable, else
    the set's own name. A run refuses to resume into records made with another identity (``eval.results``)."""
    dset = get_distractor_set(spec)
    name = next((n for n, s in DISTRACTOR_SETS.items() if s is dset), None)
    if name is not None:
        return name
    if isinstance(spec, str):
        return spec
    return dset.name if isinstance(spec, DistractorSet) else reference_of(spec)


def drop_other_distractors(state: dict, actors: Iterable[str]) -> dict:
    """``state`` (a state dict) without the distractor actors (``PREFIX``) that are not among ``actors``, the
    names of this scene's: a snapshot saved in a scene with another set restores into this one. The same dict when
    there is nothing to drop."""
    saved = state.get("actors")
    if not isinstance(saved, Mapping):
        return state
    have = set(actors)
    other = [k for k in saved if k.startswith(PREFIX) and k not in have]
    if not other:
        return state
    return {**state, "actors": {k: v for k, v in saved.items() if k not in other}}


register_distractor_set(OOD)


class Distractors:
    """The actors of a distractor set, built with the scene. Their origin is the centre of their footprint."""

    def __init__(self, scene, dset: DistractorSet = OOD):
        self.set = dset
        self.actors: list[Actor] = [a.build(scene) for a in dset.actors]

    def __len__(self) -> int:
        return len(self.actors)

    def park(self, env_idx: torch.Tensor) -> None:
        for a in self.actors:
            room.place(a, torch.tensor(PARK, device=env_idx.device).expand(len(env_idx), 3).clone())

    def put(self, k: int, xyz: torch.Tensor, yaw: torch.Tensor) -> None:
        """Put distractor k at (b, 3) positions (footprint centre) with (b,) yaws."""
        room.place(self.actors[k], xyz, yaw)


def scatter_offsets(rng: np.random.RandomState, n: int, r_min: float, r_max: float) -> np.ndarray:
    """(n, 2) planar offsets at radii in [r_min, r_max], spread around the circle."""
    base = rng.uniform(0, 2 * math.pi)
    ang = base + 2 * math.pi * np.arange(n) / n + rng.uniform(-0.4, 0.4, n)
    r = rng.uniform(r_min, r_max, n)
    return np.stack([r * np.cos(ang), r * np.sin(ang)], -1)

