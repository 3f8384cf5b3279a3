"""A compact pi0.5-style flow-matching policy (openpi ``models/pi0.py`` conventions, nanoGPT layout). No simulator.

Conventions, written once (openpi's): t = 1 is noise and t = 0 is data; x_t = t * noise + (1 - t) * actions; the
network predicts the velocity u = noise - actions; sampling integrates from t = 1 to 0 with dt = -1 / num_steps.

Tokens. Prefix = [tokens of each sensor, in ``cfg.sensors`` order | language tokens | one state token], attended
bidirectionally; language padding and sensors whose ``image_mask`` is False are dropped from attention (their
tokens are still computed). Suffix = the H noisy action tokens, attending to the prefix and to each other; the
prefix never attends to the suffix (block-causal, ``make_attn_mask``). The action expert has its own weights of
the same depth and head layout, narrower, and attends jointly with the backbone layer by layer as in openpi's pi0.
Because of the block-causal mask the joint pass splits exactly in two: ``embed_prefix`` runs the backbone once
and keeps every layer's keys and values, and ``velocity`` runs the expert against them. Training reuses one
prefix for the clean flow loss and its consistency target; sampling reuses it for all Euler steps.

Re-encoding. ``embed_sensors`` is the shared image encoder alone, so a pass that corrupts some sensors
re-encodes only those and reuses the clean tokens of the rest. ``embed_prefix`` must still re-run in full for
that pass: with joint attention every prefix layer's activations depend on every prefix token.

Deviations from pi0.5, each for CPU training from scratch (sizes are noted next to ``PolicyConfig`` fields):
a 3-conv stem instead of SigLIP; fixed 2-D sin-cos patch positions plus a learned per-sensor embedding and
additive learned positions for language and actions instead of RoPE (the prefix cache then needs no positions);
the proprio state as one projected token instead of 256-bin discretised tokens in the prompt (a 32-dim state
would cost 32 tokens per frame here); a word-level tokenizer instead of PaliGemma's SentencePiece; GELU MLPs
instead of GeGLU; every weight trained from scratch (the paper warm-starts pi0.5 and trains LoRA only, Table 4).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from egr_ms.policy.config import PolicyConfig

# --- pure pieces: tokenizer, masks, flow maths -----------------------------------------------------------


class WordTokenizer:
    """Word-level tokenizer over a fixed vocabulary: lowercase, split on non-letters; id 0 PAD, id 1 UNK.

    >>> tok = WordTokenizer.build(["Pick the red cube", "push the cube"])
    >>> tok.vocab
    ['<pad>', '<unk>', 'cube', 'pick', 'push', 'red', 'the']
    >>> ids, mask = tok.encode(["pick the BLUE cube!"], max_len=6)
    >>> ids.tolist(), mask.tolist()
    ([[3, 6, 1, 2, 0, 0]], [[True, True, True, True, False, False]])
    >>> WordTokenizer.from_dict(tok.to_dict()).vocab == tok.vocab
    True
    """

    PAD, UNK = "<pad>", "<unk>"

    def __init__(self, vocab: Sequence[str]):
        if list(vocab[:2]) != [self.PAD, self.UNK]:
            raise ValueError(f"vocab must start with {self.PAD!r}, {self.UNK!r}; got {list(vocab[:2])}")
        self.vocab = list(vocab)
        self.index = {w: i for i, w in enumerate(self.vocab)}

    @staticmethod
    def words(text: str) -> list[str]:
        return re.findall(r"[a-z]+", text.lower())

    @classmethod
    def build(cls, texts: Sequence[str]) -> WordTokenizer:
        return cls([cls.PAD, cls.UNK, *sorted({w for t in texts for w in cls.words(t)})])

    def __len__(self) -> int:
        return len(self.vocab)

    def encode(self, texts: Sequence[str], max_len: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ids (B, max_len) long and mask (B, max_len) bool; longer prompts are truncated."""
        ids = torch.zeros(len(texts), max_len, dtype=torch.long)
        for b, text in enumerate(texts):
            row = [self.index.get(w, 1) for w in self.words(text)][:max_len]
            ids[b, : len(row)] = torch.tensor(row, dtype=torch.long)
        return ids, ids != 0

    def to_dict(self) -> dict:
        return {"vocab": list(self.vocab)}

    @classmethod
    def from_dict(cls, d: Mapping) -> WordTokenizer:
        return cls(d["vocab"])


def make_attn_mask(pad_mask: torch.Tensor, ar_mask: torch.Tensor) -> torch.Tensor:
    """Attention mask (B, N, N), True where query i may attend to key j (openpi / big_vision convention).

    pad_mask: (B, N) bool, valid tokens. ar_mask: (N,) or (B, N) bool; a True starts a new block that earlier
    tokens cannot see: i attends to j iff cumsum(ar)[j] <= cumsum(ar)[i] and both are valid.

    All False is bidirectional; all True is causal. The policy's layout is [prefix | suffix] with ar True only
    on the first suffix token: the prefix sees the valid prefix, the suffix sees the valid prefix and itself.
    Here two prefix tokens, one padded prefix token, two action tokens:

    >>> pad = torch.tensor([[True, True, False, True, True]])
    >>> ar = torch.tensor([False, False, False, True, False])
    >>> make_attn_mask(pad, ar)[0].int()
    tensor([[1, 1, 0, 0, 0],
            [1, 1, 0, 0, 0],
            [0, 0, 0, 0, 0],
            [1, 1, 0, 1, 1],
            [1, 1, 0, 1, 1]], dtype=torch.int32)
    >>> make_attn_mask(torch.ones(1, 3, dtype=torch.bool), torch.ones(3, dtype=torch.bool))[0].int()
    tensor([[1, 0, 0],
            [1, 1, 0],
            [1, 1, 1]], dtype=torch.int32)
    """
    assert pad_mask.dim() == 2, pad_mask.shape
    cum = ar_mask.long().broadcast_to(pad_mask.shape).cumsum(1)  # (B, N)
    causal = cum[:, None, :] <= cum[:, :, None]  # (B, N, N)
    valid = pad_mask[:, None, :] & pad_mask[:, :, None]
    return causal & valid


def randn(shape, generator: torch.Generator | None, device=None) -> torch.Tensor:
    """Standard normal draws made where the generator lives, returned on ``device``."""
    return torch.randn(shape, generator=generator, device=generator.device if generator else device).to(device)


def sample_time(n: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """(n,) flow times t ~ Beta(1.5, 1) * 0.999 + 0.001 (openpi). Beta(a, 1) is U^(1/a) by inverting its CDF."""
    u = torch.rand(n, generator=generator, device=generator.device if generator else device).to(device)
    return u ** (1 / 1.5) * 0.999 + 0.001


def interpolate(actions: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """x_t = t * noise + (1 - t) * actions; actions, noise (B, H, A), t (B,)."""
    t = t[:, None, None]
    return t * noise + (1 - t) * actions


def flow_target(actions: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """The velocity to regress, u = noise - actions = d x_t / d t."""
    return noise - actions


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, per_sample: bool = False):
    """Mean squared error over the valid chunk steps; pred, target (B, H, A), mask (B, H) bool.

    per_sample: return (B,) (mean over each sample's valid steps and dims) instead of the batch mean over all
    valid elements. A sample with no valid step counts 0.
    """
    m = mask[..., None].to(pred.dtype)  # (B, H, 1)
    se = (pred - target).square() * m
    if per_sample:
        return se.sum((1, 2)) / (m.sum((1, 2)) * pred.shape[-1]).clamp_min(1)
    return se.sum() / (m.sum() * pred.shape[-1]).clamp_min(1)


def euler_sample(velocity_fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], noise: torch.Tensor,
                 num_steps: int = 10) -> torch.Tensor:
    """Integrate dx/dt = velocity_fn(x, t) from t = 1 (x = noise) to t = 0 with dt = -1 / num_steps.

    >>> round(euler_sample(lambda x, t: torch.full_like(x, 2.0), torch.zeros(1, 1, 1)).item(), 5)  # 0 - 1 * 2
    -2.0
    """
    dt, x = -1.0 / num_steps, noise
    for i in range(num_steps):
        t = torch.full((noise.shape[0],), 1.0 + i * dt, device=noise.device, dtype=noise.dtype)
        x = x + dt * velocity_fn(x, t)
    return x


def images_to_float(images: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """{sensor: uint8 (B, H, W, 3)} -> {sensor: float (B, 3, H, W) in [-1, 1]}."""
    out = {}
    for name, x in images.items():
        if x.dtype != torch.uint8 or x.dim() != 4 or x.shape[-1] != 3:
            raise ValueError(f"image {name!r} must be uint8 (B, H, W, 3), got {x.dtype} {tuple(x.shape)}")
        out[name] = x.permute(0, 3, 1, 2).float() / 127.5 - 1.0
    return out


def float_to_uint8(x: torch.Tensor) -> torch.Tensor:
    """``images_to_float``'s inverse for one image or a batch: float (..., 3, H, W) in [-1, 1] -> uint8 (..., H, W, 3),
    clipped and rounded to the nearest level (exact for views made from uint8 pictures, and for the -1 fill).

    >>> u = torch.tensor([0, 1, 128, 255], dtype=torch.uint8).view(1, 1, 4, 1).expand(1, 1, 4, 3).contiguous()
    >>> bool((float_to_uint8(images_to_float({"x": u})["x"]) == u).all())
    True
    """
    return ((x.float().clamp(-1.0, 1.0) + 1.0) * 127.5).round().to(torch.uint8).movedim(-3, -1)


def sincos_2d(gh: int, gw: int, dim: int) -> torch.Tensor:
    """(gh * gw, dim) fixed 2-D sin-cos positions of a patch grid (MAE/ViT style)."""
    y, x = torch.meshgrid(torch.arange(gh), torch.arange(gw), indexing="ij")
    omega = 1.0 / 10000 ** (torch.arange(dim // 4) / (dim // 4))  # (dim/4,)
    y, x = y.flatten()[:, None] * omega, x.flatten()[:, None] * omega
    return torch.cat([y.sin(), y.cos(), x.sin(), x.cos()], 1)


def time_embedding(t: torch.Tensor, dim: int, min_period: float = 4e-3, max_period: float = 4.0) -> torch.Tensor:
    """(B, dim) sin-cos embedding of flow time t (B,), openpi's ``posemb_sincos`` periods."""
    period = min_period * (max_period / min_period) ** torch.linspace(0, 1, dim // 2, device=t.device)
    arg = t[:, None] * (2 * math.pi / period)[None]
    return torch.cat([arg.sin(), arg.cos()], -1)


# --- modules, bottom-up ------------------------------------------------------------------------------------


class ConvStem(nn.Module):
    """The one image encoder shared by all sensors: (N, 3, H, W) -> (N, (H/p) * (W/p) [+ 1], width).

    Patch tokens, plus (``cfg.keypoints`` > 0) one keypoint token: a spatial softmax over K feature maps of the H/4
    grid gives each map's expected (x, y), projected to a token. Why: a NAV policy must turn toward where the work
    place is in the head view, and a reach must move toward where the object is in the wrist view; patch tokens
    carry position only through the positions added to them, while keypoints are image coordinates themselves.
    """

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        c, k = cfg.stem_channels, cfg.patch // 4
        self.features = nn.Sequential(nn.Conv2d(3, c, 3, 2, 1), nn.GELU(), nn.Conv2d(c, 2 * c, 3, 2, 1), nn.GELU())
        self.to_patches = nn.Conv2d(2 * c, cfg.width, k, k)
        self.keypoints = cfg.keypoints
        if cfg.keypoints:
            self.to_maps = nn.Conv2d(2 * c, cfg.keypoints, 1)
            self.to_token = nn.Linear(2 * cfg.keypoints, cfg.width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        f = self.features(x)  # (N, 2c, H/4, W/4)
        tokens = self.to_patches(f).flatten(2).transpose(1, 2)  # (N, gh*gw, width)
        if not self.keypoints:
            return tokens
        return torch.cat([tokens, self.to_token(spatial_softmax(self.to_maps(f)))[:, None]], 1)


def spatial_softmax(maps: torch.Tensor) -> torch.Tensor:
    """(N, K, h, w) -> (N, 2K): each map's softmax-weighted mean (x, y) in [-1, 1] (Levine et al. 2016).

    >>> m = torch.full((1, 1, 3, 3), -1e4); m[0, 0, 0, 2] = 0.0  # all the mass in the top-right cell
    >>> spatial_softmax(m).tolist()
    [[1.0, -1.0]]
    """
    n, k, h, w = maps.shape
    p = maps.flatten(2).softmax(-1).view(n, k, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=maps.device, dtype=maps.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=maps.device, dtype=maps.dtype)
    return torch.stack([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], -1).flatten(1)


class RMSNorm(nn.Module):
    """Gemma's RMSNorm (scale 1 + s, s zero-initialised). With ``cond_dim`` it is pi0.5's adaptive RMSNorm:
    a zero-initialised linear map of the condition gives (scale, shift[, gate]), so it starts as the plain
    normalisation and the residual branch it gates starts at zero (each block starts as the identity)."""

    def __init__(self, dim: int, cond_dim: int | None = None, with_gate: bool = True):
        super().__init__()
        self.n_mod = 3 if with_gate else 2
        if cond_dim is None:
            self.scale, self.mod = nn.Parameter(torch.zeros(dim)), None
        else:
            self.mod = nn.Linear(cond_dim, self.n_mod * dim)
            nn.init.zeros_(self.mod.weight)
            nn.init.zeros_(self.mod.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None = None):
        """x (B, N, dim), cond (B, cond_dim) -> (normalised x, gate (B, 1, dim) or None)."""
        y = x * torch.rsqrt(x.square().mean(-1, keepdim=True) + 1e-6)
        if self.mod is None:
            return y * (1 + self.scale), None
        parts = self.mod(cond)[:, None].chunk(self.n_mod, -1)  # each (B, 1, dim)
        return y * (1 + parts[0]) + parts[1], (parts[2] if self.n_mod == 3 else None)


def _gated(y: torch.Tensor, gate: torch.Tensor | None) -> torch.Tensor:
    return y if gate is None else y * gate


class Block(nn.Module):
    """One layer of one expert (backbone or action expert). The attention is joint, so it is done by the caller
    between ``project`` and ``update``. ``kv_only``: the backbone's last layer, of which the action expert only
    needs keys and values (not creating the rest leaves no parameter without a gradient, as DDP wants)."""

    def __init__(self, width: int, cfg: PolicyConfig, cond_dim: int | None = None, kv_only: bool = False):
        super().__init__()
        inner, self.nh, self.kv_only = cfg.n_heads * cfg.head_dim, cfg.n_heads, kv_only
        self.norm1 = RMSNorm(width, cond_dim)
        self.kv = nn.Linear(width, 2 * inner, bias=False)
        if not kv_only:
            self.q = nn.Linear(width, inner, bias=False)
            self.o = nn.Linear(inner, width, bias=False)
            self.norm2 = RMSNorm(width, cond_dim)
            self.mlp = nn.Sequential(nn.Linear(width, cfg.mlp_ratio * width), nn.GELU(approximate="tanh"),
                                     nn.Linear(cfg.mlp_ratio * width, width))

    def _heads(self, x: torch.Tensor) -> torch.Tensor:  # (B, N, nh*hd) -> (B, nh, N, hd)
        return x.view(x.shape[0], x.shape[1], self.nh, -1).transpose(1, 2)

    def project(self, x: torch.Tensor, cond: torch.Tensor | None = None):
        """x (B, N, width) -> q (B, nh, N, hd) or None if kv_only, k, v (B, nh, N, hd), attention gate."""
        h, gate = self.norm1(x, cond)
        k, v = self.kv(h).chunk(2, -1)
        q = None if self.kv_only else self._heads(self.q(h))
        return q, self._heads(k), self._heads(v), gate

    def update(self, x: torch.Tensor, attn: torch.Tensor, gate: torch.Tensor | None,
               cond: torch.Tensor | None = None) -> torch.Tensor:
        """Residual updates of x (B, N, width) from the attention output attn (B, nh, N, hd)."""
        x = x + _gated(self.o(attn.transpose(1, 2).flatten(2)), gate)
        h, gate2 = self.norm2(x, cond)
        return x + _gated(self.mlp(h), gate2)


def attend(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Scaled dot-product attention; q (B, nh, Nq, hd), k, v (B, nh, Nk, hd), mask (B, Nq, Nk) bool."""
    return F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None])


@dataclass
class Prefix:
    """What the action expert needs of the prefix: every backbone layer's keys/values and the valid tokens."""

    kv: tuple[tuple[torch.Tensor, torch.Tensor], ...]  # per layer: k, v (B, n_heads, Np, head_dim)
    mask: torch.Tensor  # (B, Np) bool, False for language padding and dropped sensors

    def select(self, rows: torch.Tensor) -> Prefix:
        """The prefix of a subset of samples (rows: (K,) long or (B,) bool)."""
        return Prefix(tuple((k[rows], v[rows]) for k, v in self.kv), self.mask[rows])


class FlowPolicy(nn.Module):
    """Backbone over the prefix + action expert; see the module docstring for the token layout."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        d, de, m = cfg.width, cfg.expert_width, len(cfg.sensors)
        self.sensor_index = {s: i for i, s in enumerate(cfg.sensors)}
        self.encoder = ConvStem(cfg)
        self.sensor_embed = nn.Parameter(0.02 * torch.randn(m, d))  # which sensor a token comes from
        self.mask_token = nn.Parameter(0.02 * torch.randn(m, d))  # ModDrop's replacement, one per sensor
        for i, (h, w) in enumerate(cfg.image_sizes):
            pos = sincos_2d(h // cfg.patch, w // cfg.patch, d)  # the keypoint token has no grid position
            pos = torch.cat([pos, torch.zeros(1, d)]) if cfg.keypoints else pos
            self.register_buffer(f"pos_{i}", pos, persistent=False)
        self.lang_embed = nn.Embedding(cfg.vocab_size, d)
        self.lang_pos = nn.Parameter(0.02 * torch.randn(cfg.max_lang_len, d))
        self.state_proj = nn.Linear(cfg.state_dim, d)
        self.backbone = nn.ModuleList([Block(d, cfg, kv_only=i == cfg.depth - 1) for i in range(cfg.depth)])
        self.action_in = nn.Linear(cfg.action_dim, de)
        self.action_pos = nn.Parameter(0.02 * torch.randn(cfg.chunk, de))
        self.time_mlp = nn.Sequential(nn.Linear(de, de), nn.SiLU(), nn.Linear(de, de), nn.SiLU())
        self.expert = nn.ModuleList([Block(de, cfg, cond_dim=de) for _ in range(cfg.depth)])
        self.final_norm = RMSNorm(de, de, with_gate=False)
        self.action_out = nn.Linear(de, cfg.action_dim)

    def _pos(self, i: int) -> torch.Tensor:
        return getattr(self, f"pos_{i}")

    def _index(self, name: str) -> int:
        if name not in self.sensor_index:
            raise KeyError(f"unknown sensor {name!r}; choose from {', '.join(self.cfg.sensors)}")
        return self.sensor_index[name]

    def embed_sensors(self, images: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """{sensor: float (B, 3, H, W) in [-1, 1]} -> {sensor: tokens (B, N_m, width)}, for any subset of sensors."""
        out = {}
        for name, x in images.items():
            i = self._index(name)
            if tuple(x.shape[-2:]) != tuple(self.cfg.image_sizes[i]):
                raise ValueError(f"sensor {name!r}: image {tuple(x.shape)}, config says {self.cfg.image_sizes[i]}")
            out[name] = self.encoder(x) + self._pos(i) + self.sensor_embed[i]
        return out

    def drop_sensor_tokens(self, tokens: Mapping[str, torch.Tensor], drop: torch.Tensor) -> dict[str, torch.Tensor]:
        """ModDrop: where drop[b, m], sensor m's tokens of sample b become its mask token (+ patch positions).

        tokens: {sensor: (B, N_m, width)}; drop: (B, M) bool in ``cfg.sensors`` order.
        """
        out = {}
        for name, tok in tokens.items():
            i = self._index(name)
            repl = (self.mask_token[i] + self._pos(i)).expand_as(tok)
            out[name] = torch.where(drop[:, i, None, None], repl, tok)
        return out

    def prefix_inputs(self, sensor_tokens: Mapping[str, torch.Tensor], image_mask: torch.Tensor | None,
                      lang_tokens: torch.Tensor, lang_mask: torch.Tensor,
                      state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The prefix's input tokens x (B, Np, width) and valid-token mask pad (B, Np); args as ``embed_prefix``."""
        cfg, b = self.cfg, state.shape[0]
        missing = [s for s in cfg.sensors if s not in sensor_tokens]
        if missing:
            raise KeyError(f"sensor tokens missing for {missing}; the prefix needs all of {cfg.sensors}")
        if lang_tokens.shape[1] > cfg.max_lang_len:
            raise ValueError(f"{lang_tokens.shape[1]} language tokens > max_lang_len {cfg.max_lang_len}")
        if image_mask is None:
            image_mask = torch.ones(b, len(cfg.sensors), dtype=torch.bool, device=state.device)
        img = [sensor_tokens[s] for s in cfg.sensors]
        lang = self.lang_embed(lang_tokens) + self.lang_pos[: lang_tokens.shape[1]]  # (B, L, D)
        x = torch.cat([*img, lang, self.state_proj(state)[:, None]], 1)  # (B, Np, D)
        pad = torch.cat([image_mask[:, i, None].expand(-1, t.shape[1]) for i, t in enumerate(img)]
                        + [lang_mask.bool(), torch.ones(b, 1, dtype=torch.bool, device=x.device)], 1)  # (B, Np)
        return x, pad

    def embed_prefix(self, sensor_tokens: Mapping[str, torch.Tensor], image_mask: torch.Tensor | None,
                     lang_tokens: torch.Tensor, lang_mask: torch.Tensor, state: torch.Tensor) -> Prefix:
        """Run the backbone over the prefix once.

        sensor_tokens: every sensor's (B, N_m, width); image_mask: (B, M) bool or None (all True);
        lang_tokens, lang_mask: (B, L) long / bool with L <= max_lang_len; state: (B, state_dim).
        """
        x, pad = self.prefix_inputs(sensor_tokens, image_mask, lang_tokens, lang_mask, state)
        n = x.shape[1]
        mask = make_attn_mask(pad, torch.zeros(n, dtype=torch.bool, device=x.device))  # (B, Np, Np)
        # A padded query's row is all False; some SDPA backends (and torch < 2.5) return NaN for it, which would
        # leak into valid rows through 0 * NaN. Letting each token see itself only changes those padded rows.
        mask = mask | torch.eye(n, dtype=torch.bool, device=x.device)
        kv = []
        for blk in self.backbone:
            q, k, v, _ = blk.project(x)
            kv.append((k, v))
            if q is not None:
                x = blk.update(x, attend(q, k, v, mask), None)
        return Prefix(tuple(kv), pad)

    def velocity(self, prefix: Prefix, x_t: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Velocity (B, H, A) of noisy actions x_t (B, H, A) at times t (B,), given the prefix of those samples."""
        b, h, _ = x_t.shape
        assert h <= self.cfg.chunk and prefix.mask.shape[0] == b, (x_t.shape, prefix.mask.shape)
        x = self.action_in(x_t) + self.action_pos[:h]  # (B, H, De)
        cond = self.time_mlp(time_embedding(t.to(x.dtype), self.cfg.expert_width))  # (B, De)
        n = prefix.mask.shape[1]
        pad = torch.cat([prefix.mask, torch.ones(b, h, dtype=torch.bool, device=x.device)], 1)
        ar = torch.zeros(n + h, dtype=torch.bool, device=x.device)
        ar[n] = True  # the suffix starts a new block: the prefix cannot see it
        mask = make_attn_mask(pad, ar)[:, n:]  # (B, H, Np + H), the suffix rows of the joint mask
        for blk, (pk, pv) in zip(self.expert, prefix.kv, strict=True):
            q, k, v, gate = blk.project(x, cond)
            out = attend(q, torch.cat([pk, k], 2), torch.cat([pv, v], 2), mask)
            x = blk.update(x, out, gate, cond)
        return self.action_out(self.final_norm(x, cond)[0])

    def _prefix_of(self, batch: Mapping) -> Prefix:
        tokens = self.embed_sensors(images_to_float(batch["images"]))
        return self.embed_prefix(tokens, batch.get("image_mask"), batch["lang_tokens"], batch["lang_mask"],
                                 batch["state"])

    def forward(self, batch: Mapping, generator: torch.Generator | None = None):
        """Vanilla flow-matching loss of a collated batch (see ``egr_ms.policy.objective`` for the batch keys).

        Returns (loss, metrics); ``methods.training_loss`` adds ModDrop and EGR on top of the same pieces.
        """
        actions = batch["actions"]
        noise = randn(actions.shape, generator, actions.device)
        t = sample_time(actions.shape[0], generator, actions.device)
        v = self.velocity(self._prefix_of(batch), interpolate(actions, noise, t), t)
        loss = masked_mse(v, flow_target(actions, noise), batch["action_mask"])
        return loss, {"L_flow": loss.item()}

    @torch.no_grad()
    def sample_actions(self, prefix: Prefix, noise: torch.Tensor | None = None,
                       generator: torch.Generator | None = None, num_steps: int | None = None) -> torch.Tensor:
        """Action chunk (B, chunk, A): Euler steps from t = 1 to 0 against one precomputed prefix."""
        b = prefix.mask.shape[0]
        if noise is None:
            noise = randn((b, self.cfg.chunk, self.cfg.action_dim), generator, prefix.mask.device)
        return euler_sample(lambda x, t: self.velocity(prefix, x, t), noise, num_steps or self.cfg.num_steps)

    @torch.no_grad()
    def predict_action_chunk(self, batch: Mapping, generator: torch.Generator | None = None) -> torch.Tensor:
        """Normalised action chunk (B, chunk, A) for a collated observation batch (no actions needed)."""
        return self.sample_actions(self._prefix_of(batch), generator=generator)
