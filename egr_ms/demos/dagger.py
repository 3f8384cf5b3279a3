"""DAgger recovery data (Ross et al. 2011): a policy drives, the scripted expert labels every state it visits.

``python -m egr_ms.collect --dagger POLICY`` runs the usual collection with a trained checkpoint at the wheel. Every
``hold`` control steps a coin picks who executes the next ``hold`` steps: the expert with probability ``beta``
(DAgger's mixture), else the policy, which predicts a chunk and executes its first ``hold`` actions open-loop, as
Suite 2 executes ``stride`` actions per call. Only in the segments whose skill is in ``skills``; elsewhere the
expert drives. The labels (``expert_actions``, ``trajectory.label_key``) are always the expert's command at the
visited state: the scripted experts are closed-loop (they read the state each step), so where the policy left
the robot off the demonstrations' path, the label says how to come back. ``actions`` holds what was executed, so
ManiSkill's replay reproduces the episode.

As with plain demos, an episode is kept only when the task succeeded (its segment annotations need every segment
done; ``beta`` > 0 lets the expert finish what the policy cannot), and it is deterministic given its seed: the
coin and the policy's flow noise are drawn from generators seeded by it. The episode records the policy's weights
(their hash, ``train.base.weights_id``), ``beta``, ``hold`` and ``skills``; resuming a folder collected with
another policy or mixture is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

SKILLS = ("NAV", "MAN")


@dataclass(frozen=True)
class DAgger:
    """Who drives a DAgger episode: ``policy`` (a checkpoint path) with probability ``1 - beta`` per ``hold`` steps
    in the segments of ``skills``, else the expert."""

    policy: str
    beta: float = 0.5  # the expert's share (DAgger's mixture; 1: plain demos, 0: the policy alone where it may)
    hold: int = 8  # control steps per coin: the quick profile's policy executes 8 actions per call (Suite 2)
    skills: tuple[str, ...] = SKILLS

    def __post_init__(self):
        if not 0.0 <= self.beta <= 1.0 or self.hold < 1:
            raise ValueError(f"DAgger needs 0 <= beta <= 1 and hold >= 1, got beta {self.beta}, hold {self.hold}")
        unknown = [s for s in self.skills if s not in SKILLS]
        if unknown or not self.skills:
            raise ValueError(f"DAgger skills must be among {list(SKILLS)}, got {list(self.skills)}")

    def record(self, weights: str) -> dict:
        """What an episode's metadata says of its driver: the policy's weights hash, not its path."""
        return dict(policy_weights=weights, beta=self.beta, hold=self.hold, skills=list(self.skills))


class PolicyDriver:
    """Per-episode executor: ``driver(label, obs)`` returns the action to execute for the expert's ``label``."""

    def __init__(self, cfg: DAgger, runner, env, seed: int):
        self.cfg, self.runner, self.env = cfg, runner, env
        self.coin = torch.Generator().manual_seed(seed * 7919 + 29)
        self.flow = torch.Generator().manual_seed(seed * 104729 + 3)
        self.queue: list[torch.Tensor] = []  # the policy's actions still to execute before the next coin
        self.policy_drives = False
        self.t = 0
        self.policy_steps = 0  # control steps the policy executed (reported in the episode's metadata)

    def __call__(self, label: torch.Tensor, obs: dict) -> torch.Tensor:
        cfg, env = self.cfg, self.env
        if self.t % cfg.hold == 0:
            self.policy_drives = bool(torch.rand((), generator=self.coin) >= cfg.beta)
            self.queue = []
        left = cfg.hold - self.t % cfg.hold  # steps until the next coin
        self.t += 1
        k = int(env.segment[0])
        if not self.policy_drives or k >= len(env.SEGMENTS) or env.SEGMENTS[k].skill not in cfg.skills:
            self.queue = []
            return label
        if not self.queue:
            self.queue = list(self._chunk(obs)[:left])
        self.policy_steps += 1
        return self.queue.pop(0)[None].clamp(-1.0, 1.0)  # as Suite 2 executes them

    def _chunk(self, obs: dict) -> torch.Tensor:
        from egr_ms.demos.dataset import state_vector

        r = self.runner
        images = {s: obs["sensor_data"][s]["rgb"][:1].cpu() for s in r.sensors}
        noise = torch.randn(1, r.cfg.chunk, r.cfg.action_dim, generator=self.flow)
        return r.predict(images, state_vector(obs["agent"])[:1], [self.env.instructions[0]], noise=noise)[0]
