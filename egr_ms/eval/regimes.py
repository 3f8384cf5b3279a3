"""Evaluation regimes (paper Sec. 4.2): which sensors a regime corrupts on a segment, and the corruption itself.

Pure torch, no simulator. The curated benchmark fixes, per segment, the sensors each applicable regime corrupts
(``BenchmarkSegment.regimes``, written by ``demos.curate.regime_sensors``); evaluation only reads them:

- ``Clean``: nothing; ``NoUseless``: the segment's useless sensors; ``UsefulOnly``: all but its most informative
  useful sensor; ``SingleUseful``: all but the only useful one (head for NAV, the pad for touch); ``OneUseless``
  (touch, ours): the active arm's wrist camera only;
- ``RealDistractor``: nothing synthetic; out-of-distribution actors are placed in the scene at every trial's reset
  (``DISTRACTORS``: two objects in the right wrist camera's view beside the board or rod the pad slides on, so
  that for the touch tasks, where the cameras carry no evidence, they sit in the view the policy could be
  distracted by and out of the pad's way).

Which regimes apply to which kind of segment: NAV Clean + SingleUseful; MAN Clean + NoUseless + UsefulOnly; touch
Clean + OneUseless + SingleUseful + RealDistractor (``KIND_REGIMES``). A corrupted sensor is blacked out by the
evaluation operator (appendix Table 3, ``corruption.evaluation_erasure``; or another, ``corruption.get_operator``)
with its own draw per sensor and per frame; its image_mask stays True (the policy still attends to the corrupted
view, as in the paper).

>>> seg = type("Seg", (), dict(id="s", kind="MAN", regimes={"Clean": [], "NoUseless": ["left_wrist", "tactile"]}))
>>> regime_mask(seg, "NoUseless").tolist()  # over layout.SENSORS: head, left_wrist, right_wrist, tactile
[False, True, False, True]
>>> check_regime("UsefullOnly")
Traceback (most recent call last):
...
ValueError: unknown regime 'UsefullOnly' (did you mean 'UsefulOnly'?); choose from Clean, NoUseless, UsefulOnly, \
SingleUseful, OneUseless, RealDistractor, all
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import torch

from egr_ms import layout
from egr_ms.choices import check_choice
from egr_ms.corruption import Operator, corrupt_sensors, get_operator, start_sequence
from egr_ms.demos.curate import KIND_REGIMES, REGIMES

ALL = "all"
SYNTHETIC = ("NoUseless", "UsefulOnly", "SingleUseful", "OneUseless")  # regimes that corrupt images with the operator


@dataclass(frozen=True)
class DistractorConfig:
    """RealDistractor placement (``SegmentedTask.place_distractors``), redrawn for every trial."""

    # "beside": in a camera's view, off the task objects ("camera": across its picture's middle; "surface": next
    # to the focal object). Why beside: placed across the right wrist's view, the actors land on the board or rod
    # and stop the scripted expert's slide in 20 of 20 trials; beside, the expert succeeds in 20 of 20, so what
    # they change in a policy's outcome is distraction, not blocking (results/diagnosis, touch distractors)
    where: str = "beside"
    # the camera whose view receives them: the wrist camera of the touch slides' arm (both slide with the right
    # pad), the view a slide's policy could be distracted in. The head camera (the benchmark's placement before)
    # takes them where the wrist sees nothing but the task object (BoardCrack, ``place_distractors``)
    camera: str = "right_wrist"
    count: int = 2  # of the 3 distractor actors (capsule, ring, cross)


DISTRACTORS = DistractorConfig()


def stable_seed(*parts: object) -> int:
    """A seed in [0, 2^62) from the parts' text: the same on every machine and Python run (unlike ``hash``).

    >>> stable_seed("seg", 3) == stable_seed("seg", 3), stable_seed("seg", 3) == stable_seed("seg", 4)
    (True, False)
    """
    digest = hashlib.sha256("\x1f".join(str(p) for p in parts).encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 2


def distractor_seed(*parts: object) -> int:
    """A seed for ``place_distractors``, which seeds numpy RandomStates with ``seed * 1000 + env`` (< 2^32)."""
    return stable_seed("distractors", *parts) % 4_000_000


def check_regime(name: str) -> str:
    """``name`` if it is a regime or ``all``; else a ValueError with a did-you-mean and the choices."""
    return check_choice("regime", name, (*REGIMES, ALL))


def kinds_of(regime: str) -> list[str]:
    """The segment kinds a regime applies to, e.g. ``kinds_of("SingleUseful") == ["NAV", "touch"]``."""
    return [k for k, regimes in KIND_REGIMES.items() if regime in regimes]


def applicable(segments: Sequence, regime: str) -> list[tuple[object, str]]:
    """(segment, regime) pairs to evaluate: every segment with its own regimes for ``all``, else the segments the
    regime applies to. A regime that applies to none of them is an error naming the kinds it applies to."""
    check_regime(regime)
    if regime == ALL:
        return [(s, r) for s in segments for r in s.regimes]
    pairs = [(s, regime) for s in segments if regime in s.regimes]
    if not pairs:
        have = sorted({s.kind for s in segments})
        applies = " and ".join(f"{k} ({'+'.join(KIND_REGIMES[k])})" for k in kinds_of(regime))
        raise ValueError(f"regime {regime!r} applies to none of the {len(segments)} selected segments (kinds "
                         f"{', '.join(have)}); it applies to {applies} segments")
    return pairs


def regime_mask(seg, regime: str, sensors: Sequence[str] = layout.SENSORS) -> torch.Tensor:
    """(M,) bool over ``sensors``: True where ``regime`` corrupts that sensor on segment ``seg``.

    Read from ``seg.regimes``; a regime that does not apply to the segment's kind is an error.
    """
    check_regime(regime)
    if regime not in seg.regimes:
        raise ValueError(f"regime {regime!r} does not apply to {seg.kind} segment {seg.id}; its regimes are "
                         f"{', '.join(seg.regimes)}")
    names = seg.regimes[regime]
    unknown = [n for n in names if n not in layout.SENSORS]
    if unknown:
        raise ValueError(f"segment {seg.id}: regime {regime} names unknown sensors {unknown}")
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
