"""GelSight-style tactile images from the pad's depth camera (the Taxim / TACTO recipe). Pure torch.

depth (metres along the pad camera's axis) -> gel indentation height map (clipped to the gel's travel and
smoothed, as the elastomer spreads a press) -> surface normals -> Phong-style shading under three coloured
lights at low elevation, as a GelSight sensor's LEDs light its gel from the sides. A flat press reads as a
uniform tint over the contact patch, an edge as a bright/dark ridge, a small bump as a coloured ring.

>>> cfg = TactileConfig()
>>> depth = torch.full((1, 32, 32), cfg.gel_depth)   # nothing pressed: the camera sees the gel surface
>>> img, h = gelsight_image(depth, cfg)
>>> tuple(img.shape), img.dtype, float(h.abs().max())
((1, 32, 32, 3), torch.uint8, 0.0)
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from egr_ms.envs import robot_urdf as U


@dataclass(frozen=True)
class TactileConfig:
    gel_depth: float = U.PAD_DEPTH  # camera to undeformed gel surface (m)
    max_indent: float = U.GEL_TRAVEL  # the gel's travel before the rigid backing (m)
    pad_width: float = 2 * 0.95 * U.PAD_HALF  # width seen by the camera at the gel surface (m)
    blur_sigma_px: float = 1.0  # elastomer spreading, in pixels
    light_elevation: float = math.radians(30.0)
    light_azimuths: tuple[float, float, float] = (0.0, 2 * math.pi / 3, 4 * math.pi / 3)
    light_colors: tuple[tuple[float, float, float], ...] = ((1.0, 0.15, 0.1), (0.1, 1.0, 0.2), (0.15, 0.2, 1.0))
    background: tuple[float, float, float] = (0.42, 0.45, 0.50)  # flat gel, lights on
    shading_gain: float = 0.9
    press_tint: tuple[float, float, float] = (0.20, 0.16, 0.08)  # brightening of a fully pressed patch
    contact_fraction: float = 0.3  # indentation, as a fraction of max_indent, that counts as contact


DEFAULT = TactileConfig()


def indentation(depth: torch.Tensor, cfg: TactileConfig) -> torch.Tensor:
    """(B, H, W) gel indentation in metres from (B, H, W) depth; depth 0 (nothing rendered) is no contact."""
    h = (cfg.gel_depth - depth).clamp(0.0, cfg.max_indent)
    return torch.where(depth > 0, h, torch.zeros_like(h))


def _gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return x
    r = max(1, int(math.ceil(2.5 * sigma)))
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    y = F.pad(x[:, None], (r, r, r, r), mode="replicate")
    y = F.conv2d(y, k.view(1, 1, 1, -1))
    y = F.conv2d(y, k.view(1, 1, -1, 1))
    return y[:, 0]


def normals(height: torch.Tensor, pixel_size: float) -> torch.Tensor:
    """(B, H, W, 3) unit normals of the gel surface z = height(x, y)."""
    hp = F.pad(height[:, None], (1, 1, 1, 1), mode="replicate")[:, 0]
    dx = (hp[:, 1:-1, 2:] - hp[:, 1:-1, :-2]) / (2 * pixel_size)
    dy = (hp[:, 2:, 1:-1] - hp[:, :-2, 1:-1]) / (2 * pixel_size)
    n = torch.stack([-dx, -dy, torch.ones_like(dx)], -1)
    return n / n.norm(dim=-1, keepdim=True)


@functools.lru_cache(maxsize=8)
def _lights(cfg: TactileConfig, dtype: torch.dtype, device: torch.device):
    """Light directions (L, 3), colours (L, 3), background (3,) and press tint (3,) as tensors, made once."""
    ce, se = math.cos(cfg.light_elevation), math.sin(cfg.light_elevation)
    dirs = [[ce * math.cos(a), ce * math.sin(a), se] for a in cfg.light_azimuths]
    return tuple(torch.tensor(v, dtype=dtype, device=device)
                 for v in (dirs, cfg.light_colors, cfg.background, cfg.press_tint))


def shade(height: torch.Tensor, cfg: TactileConfig) -> torch.Tensor:
    """(B, H, W, 3) float image in [0, 1] from a (B, H, W) height map."""
    dirs, colors, background, tint = _lights(cfg, height.dtype, height.device)
    n = normals(height, cfg.pad_width / height.shape[-1])
    lambert = (n @ dirs.T).clamp(min=0.0) - math.sin(cfg.light_elevation)  # (B, H, W, L); zero on flat gel
    img = background + cfg.shading_gain * lambert @ colors
    img = img + (height / cfg.max_indent)[..., None] * tint
    return img.clamp(0.0, 1.0)


def gelsight_image(depth: torch.Tensor, cfg: TactileConfig = DEFAULT) -> tuple[torch.Tensor, torch.Tensor]:
    """GelSight-style RGB image (B, H, W, 3) uint8 and the smoothed height map (B, H, W) in metres."""
    h = _gaussian_blur(indentation(depth.float(), cfg), cfg.blur_sigma_px)
    return (shade(h, cfg) * 255).round().to(torch.uint8), h


def contact(height: torch.Tensor, segmentation: torch.Tensor, cfg: TactileConfig = DEFAULT):
    """Per-frame contact signal from a raw (unsmoothed) indentation map.

    Returns ``(in_contact (B,) bool, contact_id (B,) int64, pressed_fraction (B,) float)``: the id is the
    segmentation id at the pixel pressed deepest into the gel, -1 without contact.
    """
    b = height.shape[0]
    flat_h = height.reshape(b, -1)
    pressed = flat_h > cfg.contact_fraction * cfg.max_indent
    in_contact = pressed.any(-1)
    deepest = flat_h.argmax(-1, keepdim=True)
    ids = segmentation.reshape(b, -1).long().gather(-1, deepest)[:, 0]
    ids = torch.where(in_contact, ids, torch.full_like(ids, -1))
    return in_contact, ids, pressed.float().mean(-1)
