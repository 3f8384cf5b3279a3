"""Evaluation regimes (paper Sec. 4.2), each declared once: name -> segment kinds, corrupted sensors, study role, scene.

A ``Regime`` declares the segment kinds it applies to (``KINDS``: NAV, MAN, touch), how it picks the sensors the
evaluation operator corrupts from a segment's stored per-sensor statistics (curation's labels, ``demos.curate``:
``seg.useful``, ``seg.useless``, ``seg.mean_evidence``, with ``seg.kind`` and ``seg.arm``), whether the study
counts it as a corrupted-input regime (claim 2) and as one that corrupts only sensors the segment does not need
(claim 1, entanglement), and optionally a scene hook that changes the scene after the snapshot restore.
Everything that names a regime reads this registry: curation (each segment's ``regimes`` record), Suite 1, Suite 2,
the study's panels and claims, the report's panel order and ``python -m egr_ms.eval --regime``. The sensors are
picked here, at evaluation time, from the stored statistics, so a regime registered after curation runs on the
shipped benchmark as it is; for the built-ins they are the sensors curation stored (``tests/test_eval.py`` checks).

The built-ins, in registry order (the order of the tables and of a segment's regimes):

- ``Clean`` (``CLEAN``; every kind): nothing, the reference the other regimes are compared with;
- ``NoUseless`` (MAN): the segment's useless sensors;
- ``UsefulOnly`` (MAN): all but its most informative useful sensor (the highest mean evidence; the paper keeps
  "the single useful one", and with two useful sensors we keep the more informative);
- ``OneUseless`` (touch, ours): the active arm's wrist camera, the useless view nearest the contact (it sees the
  board or rod the pad slides on). SingleUseful erases all three cameras on a slide, a shift no method trains on;
  erasing one useless camera is the milder shift, and the one EGR's invariance term trains for;
- ``SingleUseful`` (NAV, touch): all but the only useful one (the head for NAV, the pad for touch);
- ``RealDistractor`` (touch): nothing synthetic; its scene hook places out-of-distribution actors at every
  trial's reset (``DISTRACTORS``): those of the env's distractor set, as the set declares (``envs.distractors``;
  ``python -m egr_ms.eval --distractors NAME|module:function`` picks it, the records' ``distractors`` name it).
  The built-in set ``ood`` puts two objects in the right wrist camera's view beside the board or rod the pad
  slides on, so that for the touch tasks, where the cameras carry no evidence, they sit in the view the policy
  could be distracted by and out of the pad's way.

A corrupted sensor is blacked out by the evaluation operator (appendix Table 3, ``corruption.evaluation_erasure``;
or another, ``corruption.get_operator``) with its own draw per sensor and per frame; its image_mask stays True
(the policy still attends to the corrupted view, as in the paper).

Adding a regime: a function from a segment to the sensors it corrupts, registered with the kinds it applies to;
``python -m egr_ms.eval --import mypkg.regimes --regime HeadOnly`` then evaluates it:

>>> seg = type("Seg", (), dict(id="s", kind="MAN", arm="right", useful=["head", "right_wrist"],
...                            useless=["left_wrist", "tactile"], mean_evidence={"head": 0.2, "right_wrist": 1.0}))
>>> _ = register_regime(Regime("HeadOnly", KINDS, corrupts=lambda seg: [s for s in layout.SENSORS if s != "head"]))
>>> corrupted_sensors(seg, "HeadOnly"), corrupted_sensors(seg, "UsefulOnly")
(['left_wrist', 'right_wrist', 'tactile'], ['head', 'left_wrist', 'tactile'])
>>> regime_mask(seg, "NoUseless").tolist()  # over layout.SENSORS: head, left_wrist, right_wrist, tactile
[False, True, False, True]
>>> unregister_regime("HeadOnly").name
'HeadOnly'
>>> check_regime("UsefullOnly")
Traceback (most recent call last):
...
ValueError: unknown regime 'UsefullOnly' (did you mean 'UsefulOnly'?); choose from Clean, NoUseless, UsefulOnly, \
OneUseless, SingleUseful, RealDistractor, all
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from egr_ms import layout, sensors
from egr_ms.choices import check_choice
from egr_ms.policy.corruption import Operator, corrupt_sensors, get_operator, start_sequence

ALL = "all"  # --regime all: every segment under each registered regime that applies to its kind
CLEAN = "Clean"  # the uncorrupted reference: the study's SR changes and claim 3; no Suite 1 Ratio (0 by construction)
KINDS = ("NAV", "MAN", "touch")  # segment kinds (``envs.tasks.segment_kind``), in table order
_NAME = re.compile(r"^[A-Za-z0-9_.+-]+$")  # a regime's name goes into file names (Suite 2's videos)

# segment -> the sensors the operator corrupts on it. The segment is a ``demos.benchmark.BenchmarkSegment`` (or
# anything with its fields); read its stored statistics: kind, arm, useful, useless (lists of sensor names, together
# ``layout.SENSORS``) and mean_evidence ({sensor: the mean E over the segment's frames}).
Picker = Callable[[Any], Iterable[str]]
# (task env, seed) -> None: changes the scene of a ``SegmentedTask`` after the snapshot restore, the same way for
# the same seed (``scene_seed``). Suite 2 sends it to its worker processes: it must pickle (a module-level function,
# or an instance of a module-level class such as ``DistractorConfig``).
SceneHook = Callable[[Any, int], None]


@dataclass(frozen=True)
class Regime:
    """One evaluation regime of the benchmark."""

    name: str  # the records' ``regime``, the tables' panels, ``--regime NAME``
    kinds: tuple[str, ...]  # the segment kinds it applies to (of KINDS)
    corrupts: Picker  # the sensors the evaluation operator corrupts on a segment (``Picker``)
    corrupted_input: bool = True  # study claim 2 compares EGR's success under it with vanilla's and ModDrop's
    useless_only: bool = False  # it corrupts only sensors the segment does not need: study claim 1 (entanglement)
    scene: SceneHook | None = None  # a physical change of the scene at each trial's reset (``SceneHook``)
    help: str = ""  # one line for ``python -m egr_ms.eval --help``

    def __post_init__(self):
        if not _NAME.match(self.name) or self.name == ALL:
            raise ValueError(f"regime name {self.name!r} may use only letters, digits and _ . + -, and is not "
                             f"{ALL!r} (--regime {ALL} means every regime)")
        object.__setattr__(self, "kinds", tuple(self.kinds))  # a list given is stored as the tuple it stands for
        if not self.kinds or len(set(self.kinds)) != len(self.kinds):
            raise ValueError(f"regime {self.name}: give the segment kinds it applies to, each once, got {self.kinds}")
        for k in self.kinds:
            check_choice(f"segment kind of regime {self.name!r}", k, KINDS)
        if not callable(self.corrupts):
            raise ValueError(f"regime {self.name}: corrupts must be callable segment -> sensor names, got "
                             f"{type(self.corrupts).__name__}")
        if self.scene is not None and not callable(self.scene):
            raise ValueError(f"regime {self.name}: scene must be callable (env, seed) -> None or None, got "
                             f"{type(self.scene).__name__}")
        if self.useless_only and not self.corrupted_input:
            raise ValueError(f"regime {self.name}: useless_only regimes corrupt inputs (corrupted_input=True)")


REGIMES: dict[str, Regime] = {}  # name -> Regime, in registration order (the tables' order)


def register_regime(regime: Regime, *, replace: bool = False) -> Regime:
    """Add ``regime`` to the registry (``replace=True`` to overwrite one of the same name); returns it."""
    if regime.name in REGIMES and not replace:
        raise ValueError(f"a regime called {regime.name!r} is registered already (replace=True overwrites it)")
    REGIMES[regime.name] = regime
    return regime


def unregister_regime(name: str) -> Regime:
    """Remove and return a registered regime."""
    return REGIMES.pop(get_regime(name).name)


def get_regime(name: str) -> Regime:
    """The regime called ``name``; a did-you-mean error naming the choices otherwise."""
    return REGIMES[check_choice("regime", name, REGIMES)]


def check_regime(name: str) -> str:
    """``name`` if it is a regime or ``all``; else a ValueError with a did-you-mean and the choices."""
    return check_choice("regime", name, (*REGIMES, ALL))


def regime_names(kind: str | None = None) -> tuple[str, ...]:
    """The registered regimes (that apply to segments of ``kind``), in registry order."""
    return tuple(n for n, r in REGIMES.items() if kind is None or kind in r.kinds)


def kinds_of(regime: str) -> list[str]:
    """The segment kinds a regime applies to, e.g. ``kinds_of("SingleUseful") == ["NAV", "touch"]``."""
    return [k for k in KINDS if k in get_regime(regime).kinds]


def panels() -> list[tuple[str, str]]:
    """(kind, regime) of every registered regime and kind it applies to: kinds in ``KINDS`` order, then regimes in
    registry order (the study's tables)."""
    return [(k, n) for k in KINDS for n in regime_names(k)]


def regime_order(names: Iterable[str]) -> list[str]:
    """Distinct ``names`` in table order: registered regimes in registry order, then the others by name (records of
    a regime this process did not register: ``--import`` its module to give it its place).

    >>> regime_order(["SingleUseful", "Zeta", "Clean", "Alpha"])
    ['Clean', 'SingleUseful', 'Alpha', 'Zeta']
    """
    rank = {n: i for i, n in enumerate(REGIMES)}
    return sorted(set(names), key=lambda n: (rank.get(n, len(rank)), n))


def corrupted_sensors(seg, regime: str) -> list[str]:
    """The sensors ``regime`` corrupts on segment ``seg``, in ``layout.SENSORS`` order (its ``Regime.corrupts``).
    A regime that does not apply to the segment's kind, or that names a sensor there is not, is an error."""
    r = get_regime(regime)
    if seg.kind not in r.kinds:
        raise ValueError(f"regime {regime!r} does not apply to {seg.kind} segment {seg.id}; its regimes are "
                         f"{', '.join(regime_names(seg.kind))}")
    names = set(r.corrupts(seg))
    unknown = sorted(names - set(layout.SENSORS))
    if unknown:
        raise ValueError(f"segment {seg.id}: regime {regime} names unknown sensors {unknown}")
    return [s for s in layout.SENSORS if s in names]


def regime_sensors(seg) -> dict[str, list[str]]:
    """{regime: the sensors it corrupts} for every registered regime that applies to ``seg``'s kind (what curation
    stores in ``BenchmarkSegment.regimes``)."""
    return {r: corrupted_sensors(seg, r) for r in regime_names(seg.kind)}


def applicable(segments: Sequence, regime: str) -> list[tuple[object, str]]:
    """(segment, regime) pairs to evaluate: every segment with each regime that applies to its kind for ``all``,
    else the segments the regime applies to. A regime that applies to none of them is an error naming the kinds it
    applies to."""
    check_regime(regime)
    if regime == ALL:
        return [(s, r) for s in segments for r in regime_names(s.kind)]
    kinds = kinds_of(regime)
    pairs = [(s, regime) for s in segments if s.kind in kinds]
    if not pairs:
        have = sorted({s.kind for s in segments})
        applies = " and ".join(f"{k} ({'+'.join(regime_names(k))})" for k in kinds)
        raise ValueError(f"regime {regime!r} applies to none of the {len(segments)} selected segments (kinds "
                         f"{', '.join(have)}); it applies to {applies} segments")
    return pairs


def regime_mask(seg, regime: str, sensors: Sequence[str] = layout.SENSORS) -> torch.Tensor:
    """(M,) bool over ``sensors``: True where ``regime`` corrupts that sensor on segment ``seg``
    (``corrupted_sensors``)."""
    names = corrupted_sensors(seg, regime)
    return torch.tensor([s in names for s in sensors], dtype=torch.bool)


def corrupt_views(images: Mapping[str, torch.Tensor], mask: torch.Tensor, sensors: Sequence[str],
                  generator: torch.Generator, operator: str | Operator | Mapping[str, Operator] = "erase"
                  ) -> dict[str, torch.Tensor]:
    """The views a policy sees under a regime: the evaluation operator on the masked sensors of every frame.

    images: {sensor: float (B, 3, H, W) in [-1, 1]}, B consecutive frames of one sequence; mask: (M,) bool over
    ``sensors`` (``regime_mask``), the same for every frame b; each (frame, sensor) gets its own draw from
    ``generator``. ``operator``: a name, ``module:function`` or callable (``corruption.get_operator``), whose state,
    if it keeps any, starts afresh in this call; or {sensor: operator} carrying a sequence's state across calls
    (``corruption.start_sequence``, as Suite 2 does per trial). Unmasked sensors and the input dict are left as
    they are.
    """
    if mask.shape != (len(sensors),):
        raise ValueError(f"mask has shape {tuple(mask.shape)} for {len(sensors)} sensors {tuple(sensors)}")
    ops = operator if isinstance(operator, Mapping) else start_sequence(get_operator(operator), sensors)
    if not bool(mask.any()):
        return dict(images)
    b = next(iter(images.values())).shape[0]
    return corrupt_sensors(images, mask[None].expand(b, -1), sensors, ops, generator)


def stable_seed(*parts: object) -> int:
    """A seed in [0, 2^62) from the parts' text: the same on every machine and Python run (unlike ``hash``).

    >>> stable_seed("seg", 3) == stable_seed("seg", 3), stable_seed("seg", 3) == stable_seed("seg", 4)
    (True, False)
    """
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 2


def scene_seed(*parts: object) -> int:
    """The seed a scene hook gets (Suite 1: from the segment; Suite 2: from the trial's seed), below 4e6 because
    ``place_distractors`` seeds numpy RandomStates with ``seed * 1000 + env`` (< 2^32). Salted "distractors": the
    seeds RealDistractor's placements have always had."""
    return stable_seed("distractors", *parts) % 4_000_000


# --- the built-in regimes' pickers and scene -------------------------------------------------------------------

HEAD = sensors.names(role="head")[0]
PAD = sensors.names(role="tactile")[0]
PRIMARY = {"NAV": HEAD, "touch": PAD}  # the one sensor SingleUseful keeps: what curation requires useful there


def no_sensors(seg) -> tuple[str, ...]:
    """Clean, RealDistractor: nothing."""
    return ()


def useless_of(seg) -> list[str]:
    """NoUseless: the segment's useless sensors."""
    return list(seg.useless)


def all_but_most_informative(seg) -> list[str]:
    """UsefulOnly: every sensor but the useful one with the highest mean evidence (all of them with none useful)."""
    keep = max(seg.useful, key=lambda s: seg.mean_evidence[s]) if seg.useful else None
    return [s for s in layout.SENSORS if s != keep]


def all_but_primary(seg) -> list[str]:
    """SingleUseful: every sensor but the kind's only useful one (``PRIMARY``: the head for NAV, the pad for touch)."""
    if seg.kind not in PRIMARY:
        raise ValueError(f"segment {seg.id}: {seg.kind} segments have no single useful sensor (kinds with one: "
                         f"{', '.join(f'{k} {s}' for k, s in PRIMARY.items())})")
    return [s for s in layout.SENSORS if s != PRIMARY[seg.kind]]


def active_wrist(seg) -> list[str]:
    """OneUseless: the wrist camera on the hand of the segment's arm, from the sensor registry's mounts.

    >>> active_wrist(type("Seg", (), dict(arm="right")))
    ['right_wrist']
    """
    wrists = sensors.names(role="wrist")
    found = [m for m in wrists if sensors.get(m).mount == f"{seg.arm}_hand"]
    if len(found) != 1:
        raise ValueError(f"no single wrist camera on the {seg.arm!r} hand (wrist cameras: {', '.join(wrists)})")
    return found


@dataclass(frozen=True)
class DistractorConfig:
    """RealDistractor's scene hook: ``SegmentedTask.place_distractors``, redrawn for every trial, with the env's
    distractor set (chosen when the env is made: ``--distractors``). Each field None is the set's own
    ``Placement`` (the built-in ``ood``: beside the task objects in the right wrist's view, 2 of its 3 actors,
    with the reasons in ``envs.distractors``); a value overrides it for every set."""

    where: str | None = None  # "camera", "beside" or "surface"
    camera: str | None = None  # the camera whose view receives them
    count: int | None = None  # how many of the set's actors
    # the regime places the env's distractor set: its records store the set's identity (``places_distractors``)
    places_distractors: ClassVar[bool] = True

    def __call__(self, env, seed: int) -> None:
        env.place_distractors(self.where, camera=self.camera, count=self.count, seed=seed)


DISTRACTORS = DistractorConfig()


def places_distractors(regime: str) -> bool:
    """Whether ``regime``'s scene hook places the env's distractor set (a hook with ``places_distractors = True``,
    as ``DistractorConfig``): its records store the set's identity, and resuming with another set is refused."""
    return bool(getattr(get_regime(regime).scene, "places_distractors", False))


register_regime(Regime(CLEAN, KINDS, no_sensors, corrupted_input=False, help="nothing corrupted"))
register_regime(Regime("NoUseless", ("MAN",), useless_of, useless_only=True,
                       help="the segment's useless sensors"))
register_regime(Regime("UsefulOnly", ("MAN",), all_but_most_informative, useless_only=True,
                       help="all but the most informative useful sensor"))
register_regime(Regime("OneUseless", ("touch",), active_wrist, useless_only=True,
                       help="the active arm's wrist camera"))
register_regime(Regime("SingleUseful", ("NAV", "touch"), all_but_primary, useless_only=True,
                       help="all but the only useful sensor (NAV: the head, touch: the pad)"))
register_regime(Regime("RealDistractor", ("touch",), no_sensors, scene=DISTRACTORS,
                       help="the distractor set's out-of-distribution actors (--distractors), as it places them"))

# the paper's Tables 1 (Suite 1 Ratio %) and 2 (Suite 2 SR %) per (kind, regime) and method, for the study's headline
# (BEHAVIOR-1K, pi0.5 fine-tuned with LoRA; NAV n = 11, MAN n = 36)
PAPER_SUITE1 = {("NAV", "SingleUseful"): {"vanilla": 31.4, "moddrop": 37.4, "egr": 15.8},
                ("MAN", "NoUseless"): {"vanilla": 12.7, "moddrop": 10.9, "egr": 5.1},
                ("MAN", "UsefulOnly"): {"vanilla": 158.5, "moddrop": 137.7, "egr": 121.8}}
PAPER_SUITE2 = {("NAV", CLEAN): {"vanilla": 42.27, "moddrop": 40.00, "egr": 40.91},
                ("NAV", "SingleUseful"): {"vanilla": 15.45, "moddrop": 15.45, "egr": 37.27},
                ("MAN", CLEAN): {"vanilla": 12.50, "moddrop": 7.50, "egr": 16.39},
                ("MAN", "NoUseless"): {"vanilla": 9.44, "moddrop": 6.81, "egr": 16.53},
                ("MAN", "UsefulOnly"): {"vanilla": 2.78, "moddrop": 2.78, "egr": 6.11}}
