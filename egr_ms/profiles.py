"""Run profiles: the paper's scale as the defaults, and the one place where the CPU profiles scale it down.

``paper`` is the study at the paper's size (meant for a GPU machine), ``quick`` the README's main job on a 2-core
CPU, ``smoke`` a toy-sized run of the same code path. Each stage's config is a dataclass whose defaults are the
paper's values; ``PROFILES`` overrides fields with the reason written next to them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from egr_ms.choices import check_choice
from egr_ms.demos.noise import ActionNoise
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.methods import PAPER_METHODS, runnable_flags, study_flags
from egr_ms.train.trainer import TrainConfig


@dataclass(frozen=True)
class DemoConfig:
    """Demonstration collection (``python -m egr_ms.collect``) and benchmark curation."""

    train_episodes: int = 200  # successful demos per task (BEHAVIOR-1K's challenge data: 200 per task)
    train_seed: int = 0  # training demos use seeds train_seed, train_seed + 1, ...
    # candidate pool for curation: the paper curates one episode of each of its 11 tasks (118 candidate segments);
    # our 8 tasks have 2-4 segments each, so 5 episodes per task give a pool of the paper's size
    eval_episodes: int = 5
    eval_seed: int = 100_000  # evaluation episodes: far from every training seed range
    num_workers: int = 2  # CPU processes (one scene each)

    def __post_init__(self):
        if self.train_seed + 2 * self.train_episodes + 10 > self.eval_seed:
            raise ValueError(f"training seeds {self.train_seed}.. (up to {2 * self.train_episodes + 10} tried) "
                             f"would reach the evaluation seeds {self.eval_seed}..")


@dataclass(frozen=True)
class PretrainConfig:
    """The base policy every method fine-tunes (``egr_ms.train.base``): its own demonstrations and a vanilla run.

    The paper fine-tunes pi0.5, whose base was pretrained on 10k+ hours of robot data. Ours pretrains on more
    demonstrations of the benchmark's tasks than the fine-tuning set has, from seeds disjoint from it and from
    the benchmark's (``Profile`` checks), with the flow loss alone."""

    episodes: int = 1_000  # successful demos per task (5x the fine-tuning set's 200)
    seed: int = 20_000  # pretraining demos use seeds seed, seed + 1, ...: apart from the fine-tuning and eval seeds
    noise: ActionNoise = field(default_factory=ActionNoise)  # DART recovery data (egr_ms.demos.collect); none
    train: TrainConfig = field(default_factory=lambda: TrainConfig(lr=1e-3))  # from random weights (CPU_TRAIN)
    # torch threads of the build, fixed for all of it (None: threads.all_threads, every usable core). Not the
    # default share, which rebalances as other runs start and end: the thread count splits the sums and so changes
    # their rounding (a smoke base built beside another build differed from step 10's grad norm on)
    threads: int | None = None

    def __post_init__(self):
        if self.train.method != "vanilla":
            raise ValueError(f"a base is pretrained with the flow loss alone (vanilla), got {self.train.method!r}")

    @property
    def seeds(self) -> range:
        """Every seed collection may try (it skips the expert's failures: at most 2 x episodes + 10)."""
        return range(self.seed, self.seed + 2 * self.episodes + 10)


@dataclass(frozen=True)
class EvalConfig:
    """Suite 1 and Suite 2 over the benchmark (``python -m egr_ms.eval``)."""

    trials: int = 20  # Suite 2 rollouts per (segment, regime) (paper: 20)
    segments_per_kind: int | None = None  # None: every benchmark segment; K: K per kind, spread over the tasks
    num_envs: int = 2  # Suite 2 trials in flight per evaluation process
    kinds: tuple[str, ...] | None = None  # None: every segment kind (NAV, MAN, touch); the tiny profile: MAN only


# The policies the study trains: name -> ``python -m egr_ms.train`` flags, from the method registry (the paper's
# three, then the two ablations a reviewer asks for: is EGR just augmentation? does the evidence matter?)
STUDY_METHODS: dict[str, tuple[str, ...]] = study_flags()
# what ``--methods`` may name: every registered method and variant (``egr_x10``: EGR at 10x the paper's lambdas)
RUNNABLE_METHODS: dict[str, tuple[str, ...]] = runnable_flags()


@dataclass(frozen=True)
class Profile:
    name: str
    demos: DemoConfig = field(default_factory=DemoConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    train: TrainConfig = field(default_factory=TrainConfig)  # every method's fine-tuning from the base
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    parallel_runs: int = 1  # training / evaluation runs at once (the CPU profiles: one per core, one thread each)
    # the study methods this run trains and evaluates (``python -m egr_ms.pipeline --methods``); () for all of them
    methods: tuple[str, ...] = ()

    def __post_init__(self):
        for m in self.methods:
            check_choice("method", m, RUNNABLE_METHODS)
        d, seeds = self.demos, self.pretrain.seeds
        finetune = range(d.train_seed, d.train_seed + 2 * d.train_episodes + 10)
        if max(seeds.start, finetune.start) < min(seeds.stop, finetune.stop) or seeds.stop > d.eval_seed:
            raise ValueError(f"pretraining seeds {seeds.start}..{seeds.stop - 1} overlap the fine-tuning seeds "
                             f"{finetune.start}..{finetune.stop - 1} or reach the evaluation seeds {d.eval_seed}..")
        if self.pretrain.train.policy != self.train.policy:
            raise ValueError("the base and its fine-tuning must share one policy config")

    @property
    def shard(self) -> str:
        """The training seed's shard name: "" at seed 0 (the plain layout), ``seed<K>`` at seed K."""
        return "" if self.train.seed == 0 else f"seed{self.train.seed}"

    @property
    def runs(self) -> dict[str, str]:
        """run name -> study method, for this profile's training seed (``train.seed``): the run folder under
        train/, eval/ and probe/ is the method's name at seed 0 and ``<method>_seed<K>`` at seed K, so the shards
        of several seeds live side by side in one run folder."""
        return {self.run_name(m): m for m in (self.methods or tuple(STUDY_METHODS))}

    def run_name(self, method: str) -> str:
        """The run folder name of study method ``method`` at this profile's training seed."""
        return f"{method}_{self.shard}" if self.shard else method

    def shard_runs(self, names) -> list[str]:
        """Those of ``names`` (run folders) that are this training seed's runs of any study method, in the study's
        method order: a shard's report covers every run of its seed, whichever ``--methods`` call trained it (the
        ablations' shard at seed 0 beside the paper's three methods).

        >>> replace(PROFILES["quick"], methods=("egr_contact",)).shard_runs(["egr_seed1", "egr_contact", "egr"])
        ['egr', 'egr_contact']
        """
        names = set(names)
        return [self.run_name(m) for m in RUNNABLE_METHODS if self.run_name(m) in names]


# From scratch on a 2-core CPU (the paper fine-tunes LoRA adapters of a pretrained pi0.5 on 2 B200s): a 1.2 M
# parameter policy, a 16-step chunk (half the paper's 32: half the action tokens), batch 32 (paper 288), one
# loader worker per run so two runs can share the 2 cores. lr 1e-3 for random initial weights: it beat 3e-4 in loss
# and in rollouts (results/README.md, "Choosing the quick profile"). The other sizes are read off vanilla's learning
# curves (results/diagnosis/README.md, sections 9, 11 and 13):
# - steps: 5,000 (paper 50k). Success rises with the steps, but 10,000 steps of EGR do not fit a 2-hour shard on
#   2 cores (section 16), and touch falls there (section 13);
# - batch 32: at equal compute, batch 16 did no better (section 13);
# - frames drawn uniformly (balance 0, as the paper and openpi): it beat balance 1 at 5,000 steps (section 9);
# - 20 demos per task (DemoConfig below): more did not help (section 13).
CPU_TRAIN = TrainConfig(steps=5_000, batch_size=32, lr=1e-3, warmup_steps=100, num_workers=1, ckpt_every=250,
                        balance=0.0, policy=PolicyConfig(chunk=16))


# Fine-tuning from the base (the paper's protocol): every method starts from the base's weights, tokenizer and
# normalisers. 1,200 steps at lr 3e-4 (0.3x the base's lr, a 50-step warmup), chosen from the fine-tuning curve
# (results/base/README.md, "Vanilla fine-tuned from the base")
CPU_FINETUNE = replace(CPU_TRAIN, steps=1_200, lr=3e-4, warmup_steps=50)
# The base: the from-scratch recipe (CPU_TRAIN) on 60 demos per task (3x the fine-tuning set), 8,000 steps (about an
# hour on 2 cores). From the curve of base steps (results/base/README.md): MAN has flattened by 6,000 and NAV by
# 8,000 (44% at 8,000 and 39% at 12,000, 180 trials each); no recovery data (DART hurt, one DAgger round did not help)
CPU_PRETRAIN = PretrainConfig(episodes=60, seed=20_000, train=replace(CPU_TRAIN, steps=8_000))

SMOKE_TRAIN = replace(CPU_TRAIN, steps=40, batch_size=8, warmup_steps=4, ckpt_every=20, num_workers=0)

PROFILES: dict[str, Profile] = {
    # the paper's sizes. The base's lr: it starts from random weights, and at batch 32 1e-3 beat 3e-4 (CPU_TRAIN).
    # The fine-tuning lr: the paper's 2.5e-5 is for LoRA adapters of a 3B model; we fine-tune every weight of a
    # small one, at the quick profile's 3e-4 (not measured at batch 288)
    "paper": Profile("paper", train=replace(TrainConfig(), lr=3e-4)),
    # the README's main job, one training seed's shard on 2 CPU cores: the published base (or its build: 60 demos
    # per task and 8,000 steps, once), 20 fine-tuning demos per task (~19 k frames, ~4 min), 1,200 fine-tuning
    # steps of the paper's three methods (two runs at a time, EGR's the longest), then every benchmark segment with
    # each of its regimes: Suite 1, Suite 2 with 2 trials per (segment, regime) (paper: 20) and the blur probe. The
    # ablations are a shard of their own (``--methods augment,egr_uniform,egr_contact``)
    "quick": Profile("quick", demos=replace(DemoConfig(), train_episodes=20), pretrain=CPU_PRETRAIN,
                     train=CPU_FINETUNE, evaluation=EvalConfig(trials=2, segments_per_kind=None, num_envs=1),
                     parallel_runs=2, methods=PAPER_METHODS),
    # a first look in minutes: a handful of demos, a small candidate pool
    "smoke": Profile("smoke", demos=replace(DemoConfig(), train_episodes=2, eval_episodes=1),
                     pretrain=PretrainConfig(episodes=2, seed=20_000, train=SMOKE_TRAIN),
                     train=replace(SMOKE_TRAIN, steps=20, warmup_steps=2, ckpt_every=10, lr=3e-4),
                     evaluation=EvalConfig(trials=1, segments_per_kind=1, num_envs=1), parallel_runs=2),
    # smaller still, for the plumbing (the launcher's test, a first try of a cluster): one demo per task for the
    # base and for fine-tuning, one MAN segment evaluated under each of its regimes
    "tiny": Profile("tiny", demos=replace(DemoConfig(), train_episodes=1, eval_episodes=1),
                    pretrain=PretrainConfig(episodes=1, seed=20_000, train=replace(SMOKE_TRAIN, steps=10)),
                    train=replace(SMOKE_TRAIN, steps=10, warmup_steps=2, ckpt_every=5, lr=3e-4),
                    evaluation=EvalConfig(trials=1, segments_per_kind=1, num_envs=1, kinds=("MAN",)), parallel_runs=2),
}


def get_profile(name: str) -> Profile:
    """The profile called ``name``; a clear error naming the choices otherwise."""
    return PROFILES[check_choice("profile", name, PROFILES)]
