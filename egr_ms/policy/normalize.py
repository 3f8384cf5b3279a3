"""Quantile normalisation of states and actions, pi0.5's convention (openpi ``transforms.Normalize``).

    y = (x - q01) / (q99 - q01 + 1e-6) * 2 - 1,    x = (y + 1) / 2 * (q99 - q01 + 1e-6) + q01

so the central 98% of each dimension maps into [-1, 1]; values outside are not clipped (as in openpi).

>>> x = torch.linspace(0, 10, 101)[:, None].repeat(1, 2)
>>> norm = QuantileNormalizer.fit(x)
>>> [round(v, 3) for v in norm.q01.tolist()], [round(v, 3) for v in norm.q99.tolist()]
([0.1, 0.1], [9.9, 9.9])
>>> bool(torch.allclose(norm.inverse(norm(x)), x, atol=1e-5))
True
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

EPS = 1e-6  # openpi's stabiliser
MIN_SPAN = 1e-4  # narrower q01..q99 ranges count as constant dimensions


def quantile(x: torch.Tensor, q: float) -> torch.Tensor:
    """Per-column q-quantile of x (N, D) with linear interpolation (numpy's default); no size limit, unlike
    ``torch.quantile``."""
    s = x.sort(0).values
    pos = q * (s.shape[0] - 1)
    lo = int(pos)
    hi = min(lo + 1, s.shape[0] - 1)
    return s[lo] + (pos - lo) * (s[hi] - s[lo])


class QuantileNormalizer:
    """Per-dimension q01 / q99 normalisation; fit on (..., D) data, applied to (..., D) tensors."""

    def __init__(self, q01: torch.Tensor, q99: torch.Tensor):
        if q01.shape != q99.shape or q01.dim() != 1:
            raise ValueError(f"q01 {tuple(q01.shape)} and q99 {tuple(q99.shape)} must be equal 1-D shapes")
        self.q01, self.q99 = q01.float(), q99.float()

    @classmethod
    def fit(cls, x: torch.Tensor, min_span: float = 0.0) -> QuantileNormalizer:
        """Fit from any (..., D) tensor, all leading dimensions pooled. ``min_span`` widens a narrower q01..q99
        range about its centre to that width, so no dimension is magnified more than 2 / min_span.

        >>> n = QuantileNormalizer.fit(torch.tensor([[0.0], [0.1]]), min_span=1.0)
        >>> [round(v, 3) for v in n.q01.tolist() + n.q99.tolist()]
        [-0.45, 0.55]
        """
        flat = x.reshape(-1, x.shape[-1]).float()
        if flat.shape[0] == 0:
            raise ValueError("cannot fit a normalizer to an empty tensor")
        q01, q99 = quantile(flat, 0.01), quantile(flat, 0.99)
        mid, half = (q01 + q99) / 2, ((q99 - q01) / 2).clamp_min(min_span / 2)
        return cls(mid - half, mid + half)

    def _scale(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if x.shape[-1] != self.q01.shape[0]:
            raise ValueError(f"last dim {x.shape[-1]} != normalizer dim {self.q01.shape[0]}")
        q01 = self.q01.to(x.device, x.dtype)
        span = self.q99.to(x.device, x.dtype) - q01
        # a dimension constant in the training data (e.g. the torso in tasks that never use it) is only centred:
        # openpi's 1e-6 span would turn a tiny deviation at evaluation time into a huge input
        return q01, torch.where(span < MIN_SPAN, torch.full_like(span, 2.0), span + EPS)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        q01, span = self._scale(x)
        return (x - q01) / span * 2 - 1

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        q01, span = self._scale(y)
        return (y + 1) / 2 * span + q01

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"q01": self.q01.clone(), "q99": self.q99.clone()}

    @classmethod
    def from_state_dict(cls, d: Mapping[str, torch.Tensor]) -> QuantileNormalizer:
        return cls(torch.as_tensor(d["q01"]), torch.as_tensor(d["q99"]))
