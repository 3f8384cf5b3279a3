"""Train a policy on collected demonstrations: vanilla (default), ModDrop or EGR, plus the two ablations.

Usage:
    python -m egr_ms.train --pretrain [--data demos/pretrain] [--out runs/<profile>/base]   # the base, once
    python -m egr_ms.train [--egr | --moddrop | --augment] [--egr.gating uniform] [--data demos/train] [--out DIR]
                           [--init BASE | --scratch] [--steps N] [--batch-size N] [--profile quick|smoke|paper]
                           [--threads N] [--resume]
    python -m egr_ms.train --egr --egr.lambda_inv 2.0 --egr.lambda_suff 1.0   # a method's own settings
    torchrun --nproc-per-node 2 -m egr_ms.train --egr ...    # DDP (gloo on the CPU, nccl on CUDA)
    python -m egr_ms.train --import mypkg.methods --l1 --l1.weight 0.3  # a method mypkg.methods registers

Each method's settings are flags ``--<method>.<field>``, one per field of its config dataclass
(``egr_ms.policy.methods``; ``--help`` lists them with their defaults). ``--augment`` trains the flow loss on inputs
corrupted by EGR's training operator with no consistency terms (is EGR just augmentation?); ``--egr --egr.gating
uniform`` weights every sensor equally (does the evidence matter?).
Every method fine-tunes the profile's pretrained base (the paper's protocol, ``egr_ms.train.base``) with the
profile's fine-tuning recipe: by default the published base (``egr_ms/bases/<profile>.pt``) when its provenance is
what this checkout builds, else ``runs/<profile>/base/policy.pt`` when it is; ``--init PATH`` names another base,
``--scratch`` trains from random weights with the base's recipe (the from-scratch protocol). ``--pretrain`` trains
the base itself: vanilla, the profile's pretraining recipe, on its pretraining demos.
The run writes ``checkpoint.pt`` (atomic, for ``--resume``), ``metrics.csv`` and finally ``policy.pt``.
``--threads`` defaults to this process's share of the cores not held by other egr_ms training runs on the machine
(``egr_ms.train.threads``; capped by ``OMP_NUM_THREADS`` when set); the start line says what it chose. A base
(``--pretrain``) takes ``PretrainConfig.threads`` (``threads.all_threads``: every usable core) for its whole
build instead, so that other runs beside it do not change its weights.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, replace
from pathlib import Path

from egr_ms.plugins import add_import_argument, import_plugins
from egr_ms.policy import methods
from egr_ms.train.checkpoint import CheckpointError


def parse_config(argv: list[str] | None = None):
    from egr_ms.profiles import get_profile

    argv = list(sys.argv[1:] if argv is None else argv)
    import_plugins(argv)
    parser = argparse.ArgumentParser(prog="python -m egr_ms.train", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    method = parser.add_mutually_exclusive_group()
    for m in methods.METHODS.values():  # one flag per trainable method of the registry
        if m.flags and not m.is_variant:
            method.add_argument(m.flags[0], action="store_const", dest="method", const=m.name, help=m.help or None)
    add_import_argument(parser, "a method (egr_ms.policy.methods)")
    start = parser.add_mutually_exclusive_group()
    start.add_argument("--pretrain", action="store_true",
                       help="train the profile's base (vanilla, its pretraining recipe; default --data demos/pretrain)")
    start.add_argument("--init", default=None, metavar="BASE",
                       help="fine-tune the base checkpoint BASE (default: the profile's base)")
    start.add_argument("--scratch", action="store_true",
                       help="train from random weights with the base's recipe, not fine-tune")
    parser.add_argument("--profile", default="quick", help="quick (CPU), smoke (toy) or paper")
    parser.add_argument("--data", default=None, help="demo folder (default demos/train; --pretrain: demos/pretrain)")
    parser.add_argument("--out", default=None, help="default runs/<profile>/train/<method>")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--num-workers", type=int, default=None)
    parser.add_argument("--keep-every", type=int, default=None,
                        help="also keep out/policy_step<N>.pt every N steps (learning curves)")
    parser.add_argument("--flow-samples", type=int, default=None, help="(noise, time) draws per sample")
    parser.add_argument("--keypoints", type=int, default=None, help="spatial-softmax keypoints per image (0: off)")
    parser.add_argument("--balance", type=float, default=None,
                        help="sample segment types (task, segment) with weight n^-BALANCE: 0 uniform frames, 1 equal")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads of this process (default: its share of the cores other runs leave free)")
    parser.add_argument("--resume", action="store_true", help="continue out/checkpoint.pt on the same schedule")
    settings = methods.config_flags(parser)  # --<method>.<field>, from each method's config dataclass
    args = parser.parse_args(argv)
    if args.threads is not None and args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    if args.keep_every is not None and args.keep_every < 1:
        parser.error(f"--keep-every must be >= 1, got {args.keep_every}")
    try:
        profile = get_profile(args.profile)
    except ValueError as e:
        parser.error(str(e))
    cfg = profile.pretrain.train if args.pretrain or args.scratch else profile.train
    method = args.method or methods.BASELINE
    if args.pretrain and method != methods.BASELINE:
        parser.error(f"--pretrain trains the base with the flow loss alone (vanilla), not {method}")
    given = {field: v for dest, (m, field) in settings.items() if (v := getattr(args, dest)) is not None
             and m == method}
    foreign = sorted(f"--{m}.{field}" for dest, (m, field) in settings.items()
                     if getattr(args, dest) is not None and m != method)
    if foreign:
        parser.error(f"{', '.join(foreign)} set{'s' if len(foreign) == 1 else ''} another method's config, not "
                     f"{method}'s")
    try:
        method_config = methods.make_config(method, cfg.method_config if cfg.method == method else None)
        if given:
            method_config = replace(method_config, **given)
    except ValueError as e:
        parser.error(str(e))
    overrides = dict(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                     num_workers=args.num_workers, flow_samples=args.flow_samples,
                     balance=args.balance)
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if args.keypoints is not None:
        try:
            overrides["policy"] = replace(cfg.policy, keypoints=args.keypoints)
        except ValueError as e:
            parser.error(str(e))
    if overrides.get("steps", cfg.steps) <= cfg.warmup_steps:  # a short --steps run keeps 10% warmup
        overrides["warmup_steps"] = overrides["steps"] // 10
    try:
        cfg = replace(cfg, method=method, method_config=method_config, **overrides)
    except ValueError as e:
        parser.error(str(e))
    name = methods.run_name(method, asdict(method_config) if method_config is not None else {})
    out = args.out or (f"runs/{profile.name}/base" if args.pretrain else
                       f"runs/{profile.name}/{'scratch' if args.scratch else 'train'}/{name}")
    args.data = args.data or ("demos/pretrain" if args.pretrain else "demos/train")
    args.profile_obj = profile
    return parser, cfg, args, out


def resolve_init(args, profile) -> str | None:
    """The base this run starts from (None: random weights, for --pretrain and --scratch)."""
    from egr_ms.train import base

    if args.pretrain or args.scratch:
        return None
    if args.init is not None:
        ckpt = base.load_base(args.init)
        why = (base.provenance_diff(ckpt["provenance"], base.provenance(profile))
               if ckpt.get("provenance") else ["no provenance recorded"])
        if why:  # the user's choice: said, not refused
            print(f"note: the base {args.init} is not what this checkout builds for profile {profile.name!r}: "
                  f"{'; '.join(why[:4])}", flush=True)
        return args.init
    found, why = base.usable_base(profile, [base.published_path(profile.name),
                                            Path(f"runs/{profile.name}/base/policy.pt")])
    if found is None:
        raise CheckpointError(f"no base for profile {profile.name!r}" + (f" ({' | '.join(why)})" if why else "")
                              + ": build it with `python -m egr_ms.pipeline --profile " + profile.name
                              + " --stages pretrain`, or pass --init PATH or --scratch")
    return str(found)


def main(argv: list[str] | None = None) -> dict:
    from egr_ms.demos.trajectory import TrajectoryError
    from egr_ms.train.base import build_provenance, build_threads
    from egr_ms.train.trainer import train

    parser, cfg, args, out = parse_config(argv)
    try:
        init = resolve_init(args, args.profile_obj)
        prov = build_provenance(args.profile_obj, cfg, args.data) if args.pretrain else None
        threads = args.threads
        if args.pretrain and threads is None:  # a base's build keeps one thread count throughout
            threads = build_threads(args.profile_obj)
        summary = train(cfg, args.data, out, resume=args.resume, threads=threads, keep_every=args.keep_every,
                        init=init, provenance=prov)
    except (CheckpointError, TrajectoryError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    if "policy" in summary:
        keys = ("method", "steps", "base", "loss", *(k for k in summary if k.startswith("L_")), "median_step_s",
                "policy")
        width = max(len(k) for k in keys)
        for k in keys:
            v = summary.get(k)
            print(f"{k.ljust(width)}  {v:.4f}" if isinstance(v, float) else f"{k.ljust(width)}  {v}")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
