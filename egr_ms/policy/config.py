"""The policy's configuration: its inputs, outputs and sizes (``model.FlowPolicy`` builds from it). No torch, so a
checkpoint's config can be read and checked without the model.

Sizes are the CPU profile's next to the paper's (pi0.5), each deviation with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass

from egr_ms import layout
from egr_ms.sensors import image_sizes as rendered_sizes


@dataclass(frozen=True)
class PolicyConfig:
    # --- inputs ---
    sensors: tuple[str, ...] = layout.SENSORS  # sensor names, in the order of image_mask / evidence columns
    image_sizes: tuple[tuple[int, int], ...] = rendered_sizes(layout.SENSORS)  # (H, W) per sensor (egr_ms.sensors)
    patch: int = 16  # stride of the conv stem: 64x64 -> 16 tokens (pi0.5: SigLIP /14 at 224 -> 256; CPU budget)
    stem_channels: int = 32  # channels of the stem's first conv (doubled in the second)
    # spatial-softmax keypoints (robomimic / diffusion_policy's image head at 84-96 px): K expected (x, y) feature
    # positions of the stem's H/4 map, one extra token per sensor; 0 turns it off. Why: see ``ConvStem``
    keypoints: int = 32  # with the action span floor (results/history.md, "the action span floor and the keypoints")
    vocab_size: int = 128  # >= len(WordTokenizer); words of a few task instructions (pi0.5: 257k SentencePiece)
    max_lang_len: int = 16  # language tokens per prompt (pi0.5: 200, state tokens included)
    state_dim: int = 33  # proprio state (demos.dataset.state_vector), one projected token (pi0.5: 256-bin tokens)
    # --- outputs ---
    action_dim: int = layout.ACTION_DIM  # 12, layout.ACTION_SLICES
    chunk: int = 32  # action horizon H (paper: 32, training-config table; the CPU profiles use 16)
    # --- transformers ---
    width: int = 128  # backbone width (paper: gemma 2B, 2048)
    expert_width: int = 64  # action expert width (paper: gemma 300M, 1024)
    depth: int = 4  # layers of each (paper: 18)
    n_heads: int = 4  # shared head layout of both (paper: 8)
    head_dim: int = 32  # (paper: 256)
    mlp_ratio: int = 4  # hidden width / width of each MLP (gemma: 8)
    # --- flow matching ---
    num_steps: int = 10  # Euler steps at inference (pi0.5)

    def __post_init__(self):
        # Lists from a JSON checkpoint become tuples, so a round trip through ``dataclasses.asdict`` is exact.
        object.__setattr__(self, "sensors", tuple(self.sensors))
        object.__setattr__(self, "image_sizes", tuple(tuple(hw) for hw in self.image_sizes))
        if len(self.sensors) == 0 or len(set(self.sensors)) != len(self.sensors):
            raise ValueError(f"sensors must be non-empty and unique, got {self.sensors}")
        if len(self.image_sizes) != len(self.sensors):
            raise ValueError(f"image_sizes {self.image_sizes} must give one (H, W) per sensor {self.sensors}")
        if self.patch < 4 or self.patch % 4:
            raise ValueError(f"patch must be a multiple of 4 (two stride-2 convs, then patch/4), got {self.patch}")
        for name, (h, w) in zip(self.sensors, self.image_sizes, strict=True):
            if h % self.patch or w % self.patch:
                raise ValueError(f"image size {(h, w)} of sensor {name!r} is not a multiple of patch {self.patch}")
        if self.width % 4:
            raise ValueError(f"width must be a multiple of 4 (2-D sin-cos positions), got {self.width}")
        if self.expert_width % 2:
            raise ValueError(f"expert_width must be even (sin-cos time embedding), got {self.expert_width}")
        if self.keypoints < 0:
            raise ValueError(f"keypoints must be >= 0, got {self.keypoints}")
        for field in ("vocab_size", "max_lang_len", "state_dim", "action_dim", "chunk", "depth", "n_heads",
                      "head_dim", "mlp_ratio", "num_steps", "stem_channels"):
            if getattr(self, field) < 1:
                raise ValueError(f"{field} must be >= 1, got {getattr(self, field)}")
        if self.vocab_size < 2:
            raise ValueError(f"vocab_size must hold PAD and UNK, got {self.vocab_size}")
