"""Evaluate checkpoints on the benchmark: Suite 1 (inference only) and Suite 2 (rollouts), then the report.

Usage:
    python -m egr_ms.eval --ckpt runs/quick/train/vanilla/policy.pt --ckpt egr=runs/quick/train/egr/policy.pt \\
        [--suite 1|2|all] [--regime NAME|all] [--import MODULE] \\
        [--trials 20] [--num-envs 2] [--vector auto|sync|async] [--stride S] [--segments K] [--kinds NAV,MAN,touch] \\
        [--benchmark DIR] [--train-data DIR] [--operator erase|blur|color|module:function] \\
        [--distractors ood|NAME|module:function] [--record] [--out runs/quick/eval]
    python -m egr_ms.eval --regime NAME   # every runs/quick/train/<method>/policy.pt -> runs/quick/eval
    python -m egr_ms.eval --import mypkg.regimes --regime HeadOnly   # a regime mypkg.regimes registers
    python -m egr_ms.eval --regime RealDistractor --distractors mypkg.sets:cones   # a distractor set of your own
    python -m egr_ms.eval report --results runs/quick/eval [more folders ...] --out runs/quick/report

``--regime all`` evaluates each segment under every registered regime that applies to its kind (``eval.regimes``;
``--help`` lists them, with the kinds each applies to); ``--import MODULE`` first imports a module that registers
more. ``--distractors`` picks the distractor set RealDistractor places (``envs.distractors``: a registered name,
listed by ``--help``, or ``module:function`` returning a ``DistractorSet``; default ``ood``, the benchmark's capsule,
ring and cross); its records store the set's identity in ``distractors``. ``--segments K`` keeps K segments of each
kind, one per task in turn (a quick run). Records go to ``OUT/suite1.jsonl`` and ``OUT/suite2.jsonl``; a re-run
skips what is there, so an interrupted evaluation resumes, and refuses to resume into records made with another
operator, stride or distractor set. Suite 1's constant baseline (``mse_const``) is the mean training chunk per
segment type, from ``--train-data`` (default: the folder each checkpoint was trained on, when it is still there;
otherwise ``mse_const`` is null, with a warning). ``--record`` writes
``OUT/videos/<method>/<segment>__<regime>__tNNN.mp4``: the views the policy saw at each replanning step (corrupted),
head | left wrist | right wrist | pad. Unless ``--no-report``, the run ends with ``OUT/report.md`` / ``report.tex``
over everything in OUT.
A method is named after its training config (vanilla, moddrop, egr, augment, egr_uniform) or by NAME=PATH.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from egr_ms.env_options import add_env_option_argument, parse_env_options
from egr_ms.eval import regimes as rg
from egr_ms.plugins import add_import_argument, import_plugins
from egr_ms.train.checkpoint import CheckpointError

log = logging.getLogger(__name__)


def first_per_kind(segments: list, k: int | None) -> list:
    """``k`` segments of each kind, spread over the tasks: the first segment of every task of that kind, then the
    second, ... (benchmark order within a task); all of them for None. The result keeps benchmark order."""
    if k is None:
        return list(segments)
    rank: dict[tuple[str, str], int] = {}
    keyed = []
    for i, s in enumerate(segments):
        r = rank[s.kind, s.task] = rank.get((s.kind, s.task), -1) + 1
        keyed.append((s.kind, r, i))
    chosen: set[int] = set()
    for kind in rg.KINDS:
        chosen |= {i for _, _, i in sorted(x for x in keyed if x[0] == kind)[:k]}
    return [s for i, s in enumerate(segments) if i in chosen]


def suite1_constants(policies: Sequence, tasks: Sequence[str], train_data: str | None
                     ) -> list[tuple[list, Mapping | None]]:
    """[(policies, constant baseline or None)]: Suite 1's ``const`` per group of checkpoints.

    With ``train_data`` every checkpoint gets its constants (an unreadable folder is an error: it was asked for).
    Without, each checkpoint's own training folder (``PolicyRunner.data``), grouped by folder; a checkpoint
    without one, or whose folder is gone, gets None and a warning, never an error."""
    from egr_ms.demos.trajectory import TrajectoryError
    from egr_ms.eval.baselines import train_constants

    chunk = max(p.chunk for p in policies)
    if train_data is not None:
        return [(list(policies), train_constants(train_data, chunk, tasks))]
    by_data: dict[str | None, list] = {}
    for p in policies:
        by_data.setdefault(p.runner.data, []).append(p)
    out = []
    for data, group in by_data.items():
        const = None
        if data is None:
            log.warning("%s stores no training-data folder: pass --train-data for Suite 1's constant baseline",
                        ", ".join(p.path for p in group))
        else:
            try:
                const = train_constants(data, chunk, tasks)
            except (TrajectoryError, OSError) as e:
                log.warning("no constant baseline from %s's training data: %s; pass --train-data",
                            ", ".join(p.path for p in group), e)
        out.append((group, const))
    return out


def default_checkpoints(profile: str) -> list[str]:
    """The policies ``python -m egr_ms.train`` wrote with its default ``--out`` (runs/<profile>/train/<method>/),
    in name order."""
    return [str(p) for p in sorted(Path("runs", profile, "train").glob("*/policy.pt"))]


def build_parser() -> argparse.ArgumentParser:
    from egr_ms.envs.distractors import DEFAULT, DISTRACTOR_SETS

    regimes = "\n".join(f"  {n} ({', '.join(rg.kinds_of(n))}): {rg.get_regime(n).help}" for n in rg.regime_names())
    sets = "\n".join(f"  {n}: {d.help}" for n, d in DISTRACTOR_SETS.items())
    p = argparse.ArgumentParser(prog="python -m egr_ms.eval", description=__doc__,
                                epilog=f"regimes:\n{regimes}\n\ndistractor sets (--distractors):\n{sets}",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", action="append", default=None, metavar="[NAME=]PATH",
                   help="a checkpoint (policy.pt), or ws://HOST:PORT, a policy served over openpi's websocket "
                        "protocol (python -m egr_ms.serve); repeat for several methods (default: every "
                        "runs/<profile>/train/<method>/policy.pt, where `python -m egr_ms.train` writes them)")
    p.add_argument("--profile", default="quick", help="the run folder of the defaults: runs/<profile>/")
    p.add_argument("--suite", choices=["1", "2", "all"], default="all")
    p.add_argument("--regime", default=rg.ALL, help="a regime (listed below) or 'all' (each segment's own regimes)")
    add_import_argument(p, "a regime (egr_ms.eval.regimes), a corruption operator or a distractor set")
    p.add_argument("--trials", type=int, default=20, help="Suite 2 rollouts per (segment, regime) (paper: 20)")
    p.add_argument("--num-envs", type=int, default=2, help="Suite 2 trials in flight")
    p.add_argument("--vector", choices=["auto", "sync", "async"], default="auto",
                   help="Suite 2 envs in this process (sync) or one worker process each (async; auto: n > 1)")
    p.add_argument("--stride", type=int, default=None, help="actions executed per policy call (default chunk / 2)")
    p.add_argument("--out", default=None, help="default runs/<profile>/eval")
    p.add_argument("--benchmark", default=None, help="benchmark folder (default: the package's)")
    p.add_argument("--train-data", default=None, metavar="DIR",
                   help="training demos for Suite 1's constant baseline (default: each checkpoint's own)")
    p.add_argument("--segments", type=int, default=None, metavar="K",
                   help="only K segments per kind, spread over the tasks")
    p.add_argument("--kinds", default=",".join(rg.KINDS), help="comma-separated subset of NAV, MAN, touch")
    p.add_argument("--operator", default="erase", metavar="NAME|MODULE:FUNCTION",
                   help="corruption: erase (paper Table 3), or blur / color, never seen in training (generalisation "
                        "probe; write it to its own --out), or your own as module:function (corruption.Operator)")
    placing = ", ".join(n for n in rg.regime_names() if rg.places_distractors(n)) or "none registered"
    p.add_argument("--distractors", default=DEFAULT, metavar="NAME|MODULE:FUNCTION",
                   help=f"the distractor set the regimes that place one use ({placing}): a registered set (listed "
                        f"below; default {DEFAULT}), or your own as module:function returning an "
                        "envs.distractors.DistractorSet")
    add_env_option_argument(p)
    p.add_argument("--record", action="store_true", help="Suite 2: a video of the policy's views per trial")
    p.add_argument("--threads", type=int, default=1, help="torch threads for the policy (1: no oversubscription)")
    p.add_argument("--no-report", action="store_true", help="skip OUT/report.md")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def main(argv: list[str] | None = None) -> dict:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["report"]:
        from egr_ms.analysis.report import main as report_main

        return report_main(argv[1:])
    import_plugins(argv)
    import torch

    from egr_ms.analysis.report import render
    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.envs.distractors import get_distractor_set
    from egr_ms.eval.policies import load_policies
    from egr_ms.eval.suite1 import run_suite1
    from egr_ms.eval.suite2 import Suite2Config, run_suite2
    from egr_ms.policy.corruption import get_operator

    parser = build_parser()
    args = parser.parse_args(argv)
    if args.ckpt is None:
        args.ckpt = default_checkpoints(args.profile)
        if not args.ckpt:
            parser.exit(2, f"error: no trained policy under runs/{args.profile}/train/<method>/policy.pt; train one "
                           "with `python -m egr_ms.train`, or pass --ckpt\n")
    args.out = args.out or f"runs/{args.profile}/eval"
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    bad = [k for k in kinds if k not in rg.KINDS]
    if bad or not kinds:
        parser.exit(2, f"error: unknown segment kinds {bad}; choose from {', '.join(rg.KINDS)}\n")
    if args.segments is not None and args.segments < 1:
        parser.exit(2, f"error: --segments must be >= 1, got {args.segments}\n")
    try:
        rg.check_regime(args.regime)
        get_operator(args.operator)
        get_distractor_set(args.distractors)
        env_options = parse_env_options(args.env_option)
        cfg2 = Suite2Config(trials=args.trials, stride=args.stride, num_envs=args.num_envs, vector=args.vector,
                            record=args.record, operator=args.operator, distractors=args.distractors,
                            env_options=env_options)
        policies = load_policies(args.ckpt)
        segments = first_per_kind(load_benchmark(args.benchmark, kinds=kinds), args.segments)
        pairs = rg.applicable(segments, args.regime)
        if args.suite in ("1", "all"):
            const_groups = suite1_constants(policies, sorted({s.task for s, _ in pairs}), args.train_data)
    except (ValueError, FileNotFoundError, CheckpointError) as e:
        parser.exit(2, f"error: {e}\n")
    logging.getLogger("mani_skill").setLevel(logging.ERROR)
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    summary: dict = dict(out=str(out), segments=len(segments), pairs=len(pairs),
                         methods=[p.name for p in policies])
    try:
        if args.suite in ("1", "all"):
            summary["suite1_written"] = sum(len(run_suite1(group, pairs, out, progress=not args.quiet,
                                                           operator=args.operator, const=const,
                                                           distractors=args.distractors,
                                                           env_options=env_options))
                                            for group, const in const_groups)
        if args.suite in ("2", "all"):
            summary["suite2_written"] = len(run_suite2(policies, pairs, cfg2, out, progress=not args.quiet))
        if not args.no_report:
            summary["report"] = str(render([out], out)["md"])
    except ValueError as e:  # e.g. resuming into records made with another stride or distractor set
        parser.exit(2, f"error: {e}\n")
    for k, v in summary.items():
        print(f"{k}: {v}")
    return summary
