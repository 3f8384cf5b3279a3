"""Per-frame, per-sensor task evidence (paper Sec. 3.2; constants from appendix Table 1). Pure torch.

Vision: from instance segmentation and the current segment's focal / interaction object ids,
    a_focal[m] = sum_k (pixel fraction of focal object k in camera m), a_inter likewise,
    g[m] = 1[a_focal[m] > eps_focal]                      (interaction gate)
    s[m] = a_focal[m] + alpha * g[m] * a_inter[m]
    E[m] = s[m] / (max_m' s[m'] + 1e-8)                   (cross-camera normalisation)
    G = 1[max_m s[m] > eps_global]                        (global gate)
Tactile: sparse contact E = 1[contact with a task object]; rich contact E = phi_task(image) in [0, 1], the
similarity of the tactile image to reference signatures of the target feature taken from demonstrations.

Our extension for the tactile sensor (the paper defines G for vision only): G is 1 when any sensor's raw
score exceeds eps_global, the tactile score being its E. A touch search frame where neither the cameras
nor the pad sense the feature therefore has G = 0, as the paper's vision search frames do.

>>> seg = torch.zeros(1, 2, 4, 4, dtype=torch.long)   # (B, cameras, H, W)
>>> seg[0, 0, :2, :2] = 5                              # focal object id 5 covers 1/4 of camera 0
>>> a = area_fraction(seg, torch.tensor([[5]]))
>>> a.tolist()
[[0.25, 0.0]]
>>> E, G, s = vision_evidence(a, torch.zeros_like(a))
>>> [round(x, 6) for x in E[0].tolist()], G.tolist()
([1.0, 0.0], [True])
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class EvidenceConfig:
    alpha: float = 0.3  # weight of the gated interaction-object area (Table 1)
    eps_focal: float = 1e-3  # interaction gate threshold on the focal area (Table 1)
    eps_global: float = 1e-3  # global gate threshold on max_m s (Table 1)
    eps: float = 1e-8  # stabiliser of the cross-camera normalisation (Table 1)


DEFAULT = EvidenceConfig()


def area_fraction(seg: torch.Tensor, ids: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Summed pixel fraction of a set of objects in each camera.

    seg: (B, C, H, W) integer ids; ids: (B, K) object ids per env (pad with any value and mark ``valid``
    False, or with -1, which matches no pixel); returns (B, C) in [0, K].
    """
    b, c = seg.shape[:2]
    if valid is None:
        valid = ids >= 0
    flat = seg.reshape(b, c, -1).long()  # (B, C, P)
    hits = flat[:, :, :, None] == ids[:, None, None, :].long()  # (B, C, P, K)
    hits = hits & valid[:, None, None, :]
    return hits.float().mean(2).sum(-1)  # (B, C)


def vision_evidence(a_focal: torch.Tensor, a_inter: torch.Tensor, cfg: EvidenceConfig = DEFAULT):
    """Camera evidence from focal / interaction areas (each (B, C)).

    Returns ``E`` (B, C) in [0, 1], the global gate ``G`` (B,) bool and the raw scores ``s`` (B, C).
    """
    g = (a_focal > cfg.eps_focal).float()
    s = a_focal + cfg.alpha * g * a_inter
    s_max = s.amax(-1, keepdim=True)
    E = s / (s_max + cfg.eps)
    G = s_max[..., 0] > cfg.eps_global
    return E, G, s


def sparse_tactile_evidence(contact_id: torch.Tensor, task_ids: torch.Tensor) -> torch.Tensor:
    """(B,) 1[the pad touches one of the task objects]; contact_id (B,) (-1: none), task_ids (B, K)."""
    return ((contact_id[:, None] == task_ids) & (task_ids >= 0)).any(-1).float()


def tactile_signature(image: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
    """(B, D) unit-norm signature of tactile images (B, H, W, 3): the deviation from the unpressed gel."""
    d = (image.float() - background.float()).reshape(image.shape[0], -1)
    return d / (d.norm(dim=-1, keepdim=True) + 1e-6)


def rich_tactile_evidence(image: torch.Tensor, references: torch.Tensor, background: torch.Tensor,
                          min_norm: float = 2.0) -> torch.Tensor:
    """phi_task: (B,) max cosine similarity, clipped to [0, 1], of the images to reference signatures.

    image: (B, H, W, 3); references: (R, D) unit signatures (``tactile_signature`` of demo frames on the
    feature); background: (H, W, 3) unpressed image. An image within ``min_norm`` (mean absolute grey
    levels) of the background senses nothing and scores 0.
    """
    dev = (image.float() - background.float()).abs().mean(dim=(1, 2, 3))
    sim = tactile_signature(image, background) @ references.T  # (B, R)
    phi = sim.amax(-1).clamp(0.0, 1.0)
    return torch.where(dev > min_norm, phi, torch.zeros_like(phi))


def combine(E_cam: torch.Tensor, s_cam: torch.Tensor, E_tac: torch.Tensor, cfg: EvidenceConfig = DEFAULT):
    """Stack camera and tactile evidence into (B, C + 1) and recompute the gate over all sensors.

    Where no camera passes the vision gate (max s <= eps_global) the camera evidence is set to 0: the
    paper's gate would switch the losses off on such a frame, but the tactile score can keep it open, and
    the cross-camera normalisation would otherwise turn one stray pixel into E = 1.
    """
    seen = (s_cam.amax(-1, keepdim=True) > cfg.eps_global).float()
    E = torch.cat([E_cam * seen, E_tac[:, None]], -1)
    G = torch.maximum(s_cam.amax(-1), E_tac) > cfg.eps_global
    return E, G
