"""DART's action noise as a config (``egr_ms.demos.collect`` injects it): simulator-free, so profiles can hold it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ActionNoise:
    """DART noise on the executed action (egr_ms.demos.collect's docstring); all zero: plain demonstrations."""

    base: float = 0.0  # std of the base command's noise (normalised units, NAV segments)
    arm: float = 0.0  # std of the active arm's EE-delta noise (normalised units, MAN segments)
    hold: int = 8  # control steps each draw is held (the quick policy executes 8 actions per plan)

    def __post_init__(self):
        if self.base < 0 or self.arm < 0 or self.hold < 1:
            raise ValueError(f"noise stds must be >= 0 and hold >= 1, got {self}")

    @property
    def active(self) -> bool:
        return self.base > 0 or self.arm > 0


NO_NOISE = ActionNoise()  # plain demonstrations
