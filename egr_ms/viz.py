"""Small numpy / OpenCV helpers for the pictures the package writes (contact sheets, strips)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from egr_ms.fileio import atomic_path


def to_numpy_image(x) -> np.ndarray:
    """(H, W, C) uint8 numpy array from a torch / numpy image, dropping a leading batch dim of 1."""
    a = x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)
    if a.ndim == 4:
        a = a[0]
    return a


def colorize_segmentation(seg: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 colours for an (H, W) or (H, W, 1) id image; id 0 (background) is black.

    Colours come from a fixed hash of the id, so an object keeps its colour across frames and cameras.
    """
    ids = np.asarray(seg).reshape(seg.shape[0], seg.shape[1]).astype(np.int64)
    h = (ids * 2654435761) % (2**32)
    rgb = np.stack([(h >> 8) & 255, (h >> 16) & 255, (h >> 24) & 255], -1).astype(np.uint8)
    rgb = (rgb // 2 + 96).astype(np.uint8)
    rgb[ids == 0] = 0
    return rgb


def upscale(img: np.ndarray, size: int) -> np.ndarray:
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_NEAREST)


def label(img: np.ndarray, text: str, scale: float = 0.4) -> np.ndarray:
    """Image with a dark caption bar on top."""
    bar = np.zeros((16, img.shape[1], 3), np.uint8)
    cv2.putText(bar, text, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], 0)


def grid(rows: list[list[np.ndarray]], pad: int = 2) -> np.ndarray:
    """Tile equally sized RGB images into one picture."""
    h, w = rows[0][0].shape[:2]
    out = np.full((len(rows) * (h + pad) + pad, max(map(len, rows)) * (w + pad) + pad, 3), 40, np.uint8)
    for r, row in enumerate(rows):
        for c, img in enumerate(row):
            y, x = pad + r * (h + pad), pad + c * (w + pad)
            out[y : y + h, x : x + w] = img
    return out


def write_png(path: str | os.PathLike, rgb: np.ndarray) -> Path:
    """Write an RGB image atomically (a crash never leaves half a PNG)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(rgb[..., ::-1])):
            raise OSError(f"could not write {path}")
    return path
