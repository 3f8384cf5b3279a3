"""Corruption operators: the paper's rectangle erasures (appendix Tables 2 and 3), the probe's blur and colour shift,
and the registry evaluation looks operators up in. Pure torch, no simulator.

Every operator has the signature of ``Operator``: float images (B, C, H, W) normalised to [-1, 1] and a
``torch.Generator`` in, corrupted images of the same shape out. ``OPERATORS`` maps the names ``--operator`` takes to
them (erase, blur, color); ``register_operator`` adds one, and ``get_operator`` also takes a callable or a
``module:function`` reference (``python -m egr_ms.eval --operator mypkg.ops:salt_pepper``).

Two erasures act on each image independently:

- ``training_erasure`` (Table 2, the operator C_m inside L_inv and L_suff): 2-5 rectangles, total erased-area
  fraction U(0.30, 0.80), aspect exp(U(-1, 1)), top-left uniform, per-pixel U(-1, 1) noise fill.
- ``evaluation_erasure`` (Table 3, the NoUseless / UsefulOnly / SingleUseful regimes): 1-3 rectangles, total
  area U(0.30, 0.70), aspect U(0.5, 2.0), Gaussian placement about the centre (sigma 0.1 W, 0.1 H), black
  fill. The paper's "0 (black)" is a pixel value; in [-1, 1] normalisation black is -1, the default ``fill``.

The paper gives only the *total* area of the k rectangles. Our choices, which the tests pin down:
- the total is split over the k rectangles by a flat Dirichlet(1, ..., 1) draw (a uniform point on the simplex),
  so sizes vary from a large occluder plus slivers to k equal pieces; aspect = width / height, so a rectangle
  of area a has height sqrt(a / aspect) and width sqrt(a * aspect), rounded to whole pixels (at least 1);
- a side longer than the image is clipped to the image (the area shrinks; this keeps the drawn aspect for
  every rectangle that fits, and happens only for a large fraction at an extreme aspect);
- "top-left uniform" draws the top-left corner uniformly among the positions where the rectangle fits
  (torchvision's RandomErasing does the same), and the centre placement clips the rectangle to fit;
- rectangles may overlap, so the realised erased fraction is at most the drawn total (about 0.1 below it on
  average for the training operator; ``tests/test_corruption.py`` measures it).

>>> g = torch.Generator().manual_seed(0)
>>> x = torch.zeros(4, 3, 64, 64)
>>> y, m = training_erasure(x, g, return_mask=True)
>>> y.shape, m.shape
(torch.Size([4, 3, 64, 64]), torch.Size([4, 64, 64]))
>>> bool(((y == 0) | m[:, None]).all()), bool(y.abs().max() <= 1)  # only erased pixels change
(True, True)
>>> z = evaluation_erasure(x, g)
>>> sorted(z.unique().tolist())  # black rectangles on the grey image
[-1.0, 0.0]
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import torch

from egr_ms.choices import check_choice
from egr_ms.plugins import is_reference, load_reference, reference_of

PLACEMENTS = ("uniform", "center")


@dataclass(frozen=True)
class RectangleSpec:
    """Ranges of one rectangle-erasure operator; the defaults are the training operator (Table 2)."""

    count: tuple[int, int] = (2, 5)  # inclusive range of the number of rectangles, drawn uniformly
    area: tuple[float, float] = (0.30, 0.80)  # total erased-area fraction, drawn uniformly
    aspect: tuple[float, float] = (math.exp(-1.0), math.exp(1.0))  # width / height of each rectangle
    log_aspect: bool = True  # True: aspect = exp(U(log lo, log hi)) (Table 2); False: U(lo, hi) (Table 3)
    placement: str = "uniform"  # "uniform": top-left uniform where it fits; "center": Gaussian about the centre
    center_sigma: float = 0.10  # std of the centre placement as a fraction of H and W (Table 3)

    def __post_init__(self):
        if not 1 <= self.count[0] <= self.count[1]:
            raise ValueError(f"count must satisfy 1 <= lo <= hi, got {self.count}")
        if not 0.0 < self.area[0] <= self.area[1] <= 1.0:
            raise ValueError(f"area must satisfy 0 < lo <= hi <= 1, got {self.area}")
        if not 0.0 < self.aspect[0] <= self.aspect[1]:
            raise ValueError(f"aspect must satisfy 0 < lo <= hi, got {self.aspect}")
        if self.placement not in PLACEMENTS:
            raise ValueError(f"unknown placement {self.placement!r}; choose from {', '.join(PLACEMENTS)}")
        if self.center_sigma < 0:
            raise ValueError(f"center_sigma must be >= 0, got {self.center_sigma}")


TRAIN_SPEC = RectangleSpec()
EVAL_SPEC = RectangleSpec(count=(1, 3), area=(0.30, 0.70), aspect=(0.5, 2.0), log_aspect=False, placement="center")


@dataclass(frozen=True)
class Rectangles:
    """Rectangles drawn for N images; slot k of image n is used iff ``valid[n, k]``."""

    top: torch.Tensor  # (N, K) long, row of the top edge
    left: torch.Tensor  # (N, K) long, column of the left edge
    height: torch.Tensor  # (N, K) long, in pixels, 1..H
    width: torch.Tensor  # (N, K) long, in pixels, 1..W
    valid: torch.Tensor  # (N, K) bool, the first ``count`` slots
    area: torch.Tensor  # (N,) float, the drawn total area fraction
    aspect: torch.Tensor  # (N, K) float, the drawn width / height (before rounding and clipping)


def _uniform(n: tuple[int, ...], lo: float, hi: float, g: torch.Generator) -> torch.Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g, device=g.device)


def sample_rectangles(n: int, height: int, width: int, spec: RectangleSpec, generator: torch.Generator) -> Rectangles:
    """Draw the rectangles of ``n`` images of size (height, width); vectorised over images and slots."""
    g, k_max = generator, spec.count[1]
    count = torch.randint(spec.count[0], k_max + 1, (n,), generator=g, device=g.device)
    valid = torch.arange(k_max, device=g.device)[None] < count[:, None]  # (N, K)
    total = _uniform((n,), *spec.area, g)
    # Flat Dirichlet over the active slots: normalised Exp(1) draws (-log of a uniform in (0, 1]).
    e = -torch.log(1.0 - torch.rand(n, k_max, generator=g, device=g.device)) * valid
    share = e / e.sum(1, keepdim=True).clamp_min(1e-12)
    lo, hi = spec.aspect
    if spec.log_aspect:
        aspect = torch.exp(_uniform((n, k_max), math.log(lo), math.log(hi), g))
    else:
        aspect = _uniform((n, k_max), lo, hi, g)
    pixels = total[:, None] * share * (height * width)
    h = torch.sqrt(pixels / aspect).round().long().clamp(1, height)
    w = torch.sqrt(pixels * aspect).round().long().clamp(1, width)
    if spec.placement == "uniform":
        top = (torch.rand(n, k_max, generator=g, device=g.device) * (height - h + 1)).floor().long()
        left = (torch.rand(n, k_max, generator=g, device=g.device) * (width - w + 1)).floor().long()
    else:
        cy = height / 2 + spec.center_sigma * height * torch.randn(n, k_max, generator=g, device=g.device)
        cx = width / 2 + spec.center_sigma * width * torch.randn(n, k_max, generator=g, device=g.device)
        top = torch.minimum((cy - h / 2).round().long().clamp_min(0), height - h)
        left = torch.minimum((cx - w / 2).round().long().clamp_min(0), width - w)
    return Rectangles(top, left, h, w, valid, total, aspect)


def rectangle_mask(rects: Rectangles, height: int, width: int) -> torch.Tensor:
    """(N, H, W) bool: pixels covered by at least one valid rectangle."""
    rows = torch.arange(height, device=rects.top.device)[None, None, :, None]  # (1, 1, H, 1)
    cols = torch.arange(width, device=rects.top.device)[None, None, None, :]  # (1, 1, 1, W)
    top, left = rects.top[..., None, None], rects.left[..., None, None]  # (N, K, 1, 1)
    inside = (rows >= top) & (rows < top + rects.height[..., None, None])
    inside = inside & (cols >= left) & (cols < left + rects.width[..., None, None])
    return (inside & rects.valid[..., None, None]).any(1)


def erase(
    images: torch.Tensor, spec: RectangleSpec, generator: torch.Generator, fill: float | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Erase rectangles drawn from ``spec`` in each image; ``fill`` None means per-pixel U(-1, 1) noise.

    images: float (B, C, H, W) in [-1, 1]; returns the corrupted copy (B, C, H, W) and the mask (B, H, W).
    """
    if not images.is_floating_point():
        raise TypeError(f"images must be float in [-1, 1] (see policy.images_to_float), got {images.dtype}")
    b, _, h, w = images.shape
    mask = rectangle_mask(sample_rectangles(b, h, w, spec, generator), h, w).to(images.device)
    if fill is None:
        # Noise for every pixel, kept only under the mask: simpler than gathering masked pixels, and cheap.
        values = (torch.rand(images.shape, generator=generator, device=generator.device) * 2 - 1).to(images)
    else:
        values = torch.full_like(images, fill)
    return torch.where(mask[:, None], values, images), mask


def training_erasure(
    images: torch.Tensor, generator: torch.Generator, *, spec: RectangleSpec = TRAIN_SPEC, return_mask: bool = False
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """The training operator C_m (Table 2): noise-filled rectangles. images (B, C, H, W) float in [-1, 1]."""
    out, mask = erase(images, spec, generator, fill=None)
    return (out, mask) if return_mask else out


def evaluation_erasure(
    images: torch.Tensor,
    generator: torch.Generator,
    *,
    fill: float = -1.0,
    spec: RectangleSpec = EVAL_SPEC,
    return_mask: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """The deployment operator (Table 3): centre-biased rectangles of ``fill`` (-1 = black in [-1, 1])."""
    out, mask = erase(images, spec, generator, fill=fill)
    return (out, mask) if return_mask else out


class Operator(Protocol):
    """A corruption operator: ``operator(images, generator) -> corrupted``.

    images: float (B, C, H, W) in [-1, 1] (``policy.images_to_float``); generator: the source of every random draw,
    so that a seed fixes the result; returns a new tensor of the same shape and dtype, in [-1, 1], leaving the input
    as it is. Each row (image) gets its own draw. In evaluation the rows of one call are consecutive frames of one
    sensor, in time order: a Suite 1 segment's frames in one call, a Suite 2 trial's current frame at each call.

    Stateful operators (a frozen frame, a camera that drops out for k frames) define ``fresh() -> Operator``,
    which returns an operator with empty state. Evaluation calls it once per sequence and sensor (each Suite 1
    (segment, regime), each Suite 2 trial; ``start_sequence``) and gives that operator only that sensor's frames of
    that sequence: trials stay independent, and with the per-trial generator deterministic given the seed. An
    operator without ``fresh`` is stateless and used as it is.
    """

    def __call__(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor: ...


def corrupt_sensors(
    images: Mapping[str, torch.Tensor],
    corrupt: torch.Tensor,
    sensors: Sequence[str],
    operator: Operator | Mapping[str, Operator],
    generator: torch.Generator,
) -> dict[str, torch.Tensor]:
    """Apply ``operator`` (or ``operator[sensor]``, one per sensor) to sensor ``sensors[i]`` of sample b wherever
    ``corrupt[b, i]``.

    images: {sensor: (B, C, H, W)}; corrupt: (B, M) bool with M = len(sensors). Each (sample, sensor) gets its
    own draw. Sensors not in ``sensors`` pass through; the inputs are not modified. The caller keeps
    ``image_mask`` True for corrupted sensors (the paper's ``set_mask = False``, Table 1).

    >>> g = torch.Generator().manual_seed(0)
    >>> imgs = {"head": torch.zeros(2, 3, 8, 8), "tactile": torch.zeros(2, 3, 8, 8)}
    >>> out = corrupt_sensors(imgs, torch.tensor([[True, False], [False, False]]), ["head", "tactile"],
    ...                       evaluation_erasure, g)
    >>> [bool((out["head"][b] != 0).any()) for b in range(2)], bool((out["tactile"] != 0).any())
    ([True, False], False)
    """
    if corrupt.shape[1] != len(sensors):
        raise ValueError(f"corrupt has {corrupt.shape[1]} columns for {len(sensors)} sensors {tuple(sensors)}")
    out = dict(images)
    for i, name in enumerate(sensors):
        rows = corrupt[:, i].nonzero().squeeze(1)
        if rows.numel():
            op = operator[name] if isinstance(operator, Mapping) else operator
            out[name] = images[name].index_copy(0, rows, op(images[name][rows], generator))
    return out


# --- corruptions no policy sees in training: the generalisation probe -------------------------------------------


def gaussian_blur(images: torch.Tensor, generator: torch.Generator, sigma: tuple[float, float] = (1.5, 3.0)
                  ) -> torch.Tensor:
    """Blur each image of (B, C, H, W) with a Gaussian of std ~ U(sigma) pixels (separable, reflect padding).

    >>> g = torch.Generator().manual_seed(0)
    >>> x = torch.zeros(2, 3, 32, 32); x[:, :, 16, 16] = 1.0
    >>> y = gaussian_blur(x, g)
    >>> bool(y[:, :, 16, 16].max() < 0.2), bool(torch.allclose(y.sum((2, 3)), x.sum((2, 3)), atol=1e-4))
    (True, True)
    """
    b, c, h, w = images.shape
    s = _uniform((b,), *sigma, generator).to(images.device)  # (B,)
    r = int(math.ceil(3 * sigma[1]))
    k = torch.exp(-0.5 * (torch.arange(-r, r + 1, device=images.device)[None] / s[:, None]) ** 2)
    k = (k / k.sum(1, keepdim=True)).to(images.dtype)  # (B, 2r+1)
    x = torch.nn.functional.pad(images.reshape(1, b * c, h, w), (r, r, r, r), mode="reflect")
    kc = k.repeat_interleave(c, 0)  # one kernel per (image, channel) group
    x = torch.nn.functional.conv2d(x, kc[:, None, None, :], groups=b * c)  # along W
    x = torch.nn.functional.conv2d(x, kc[:, None, :, None], groups=b * c)  # along H
    return x.reshape(b, c, h, w)


def color_shift(images: torch.Tensor, generator: torch.Generator, gain: tuple[float, float] = (0.6, 1.4),
                offset: tuple[float, float] = (-0.3, 0.3)) -> torch.Tensor:
    """Per image and channel, x * U(gain) + U(offset) on [-1, 1] images, clipped: a white-balance / exposure shift.

    >>> g = torch.Generator().manual_seed(0)
    >>> y = color_shift(torch.zeros(2, 3, 4, 4), g)
    >>> bool(y.abs().max() <= 0.3), bool((y[:, :, 0, 0] == y[:, :, 3, 3]).all())  # uniform per channel
    (True, True)
    """
    b, c = images.shape[:2]
    a = _uniform((b, c), *gain, generator).to(images.device, images.dtype)[..., None, None]
    o = _uniform((b, c), *offset, generator).to(images.device, images.dtype)[..., None, None]
    return (images * a + o).clamp(-1.0, 1.0)


# --- the registry -----------------------------------------------------------------------------------------------

# Operators by name: the paper's deployment erasure (appendix Table 3; black fill, -1 in [-1, 1]), what evaluation
# corrupts with; its training operator C_m (Table 2, noise-filled rectangles), what EGR and augment train with
# (``objective.EGRConfig.operator``); and two corruptions no policy saw in training (the generalisation probe:
# does the robustness to erased rectangles carry over?)
TRAINING_OPERATOR = "noise_rect"
OPERATORS: dict[str, Operator] = {"erase": evaluation_erasure, TRAINING_OPERATOR: training_erasure,
                                  "blur": gaussian_blur, "color": color_shift}


def register_operator(name: str, operator: Operator, *, replace: bool = False) -> Operator:
    """Make ``operator`` available by ``name`` (``--operator NAME``, ``Suite2Config(operator=NAME)``); returns it."""
    if not callable(operator):
        raise ValueError(f"corruption operator {name!r} must be callable (images, generator) -> images, "
                         f"got {type(operator).__name__}")
    if is_reference(name) or not name:
        raise ValueError(f"corruption operator name {name!r} must be a plain name (module:function is a reference)")
    if name in OPERATORS and not replace:
        raise ValueError(f"a corruption operator called {name!r} is registered already (replace=True overwrites it)")
    OPERATORS[name] = operator
    return operator


def get_operator(operator: str | Operator) -> Operator:
    """The operator a name (``OPERATORS``), a ``module:function`` reference or a callable stands for; a clear error
    for an unknown name, a missing module or attribute, or an object that is not callable."""
    if isinstance(operator, str):
        if not is_reference(operator):
            return OPERATORS[check_choice("corruption operator", operator, OPERATORS)]
        op = load_reference(operator, "corruption operator")
        if not callable(op):
            raise ValueError(f"corruption operator {operator!r} is a {type(op).__name__}, not a callable "
                             "(images, generator) -> images")
        return op
    if not callable(operator):
        raise ValueError(f"a corruption operator must be a name, module:function or a callable, got {operator!r}")
    return operator


def operator_id(operator: str | Operator) -> str:
    """The operator's identity in evaluation records, stable across runs: its registered name, else the
    ``module:function`` reference it was given as, else ``plugins.reference_of`` the callable. A run refuses to
    resume into records made with another identity, so give an operator the same way each time."""
    op = get_operator(operator)
    name = next((n for n, o in OPERATORS.items() if o is op), None)
    if name is not None:
        return name
    return operator if isinstance(operator, str) else reference_of(op)


def start_sequence(operator: Operator, sensors: Sequence[str]) -> dict[str, Operator]:
    """{sensor: operator} for one new sequence of frames: a ``fresh()`` one per sensor for a stateful operator,
    the operator itself for a stateless one (``Operator``)."""
    fresh = getattr(operator, "fresh", None)
    return {s: fresh() if fresh is not None else operator for s in sensors}
