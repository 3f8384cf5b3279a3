"""Train a policy on collected demonstrations: vanilla (default), ModDrop or EGR, plus the two ablations.

Usage:
    python -m egr_ms.train --pretrain [--data demos/pretrain] [--out runs/<profile>/base]   # the base, once
    python -m egr_ms.train [--egr | --moddrop | --augment] [--gating uniform] [--data demos/train] [--out DIR]
                           [--init BASE | --scratch] [--steps N] [--batch-size N] [--profile quick|smoke|paper]
                           [--threads N] [--resume]
    torchrun --nproc-per-node 2 -m egr_ms.train --egr ...    # DDP (gloo on the CPU, nccl on CUDA)
    python -m egr_ms.train --import mypkg.methods --l1 ...   # a method mypkg.methods registers (egr_ms.methods)

``--augment`` trains the flow loss on inputs corrupted by EGR's training operator with no consistency terms (is
EGR just augmentation?); ``--egr --gating uniform`` weights every sensor equally (does the evidence matter?).
Every method fine-tunes the profile's pretrained base (the paper's protocol, ``egr_ms.train.base``) with the
profile's fine-tuning recipe: by default the published base (``egr_ms/bases/<profile>.pt``) when its provenance is
what this checkout builds, else ``runs/<profile>/base/policy.pt`` when it is; ``--init PATH`` names another base,
``--scratch`` trains from random weights with the base's recipe (the from-scratch protocol). ``--pretrain`` trains
the base itself: vanilla, the profile's pretraining recipe, on its pretraining demos.
The run writes ``checkpoint.pt`` (atomic, for ``--resume``), ``metrics.csv`` and finally ``policy.pt``.
``--threads`` defaults to this process's share of the cores not held by other egr_ms training runs on the machine
(``egr_ms.train.threads``; capped by ``OMP_NUM_THREADS`` when set); the start line says what it chose.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict, replace
from pathlib import Path

from egr_ms import methods
from egr_ms.plugins import add_import_argument, import_plugins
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
    add_import_argument(parser, "a method (egr_ms.methods)")
    parser.add_argument("--gating", choices=["evidence", "uniform"], default=None,
                        help="EGR ablation: 'uniform' weights every sensor equally")
    parser.add_argument("--gate", choices=["evidence", "contact"], default=None,
                        help="EGR ablation: 'contact' also opens the global gate while the pad touches a task object")
    parser.add_argument("--estimator", choices=["is", "full"], default=None,
                        help="EGR: importance-sampled (paper) or full sum over sensors")
    parser.add_argument("--grad-through-clean", action="store_true",
                        help="EGR: let the consistency terms' gradient flow into the clean prediction too")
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
    if method != methods.PROPOSED and (args.gating or args.gate or args.estimator or args.grad_through_clean):
        parser.error("--gating, --gate, --estimator and --grad-through-clean only apply to --egr")
    egr = cfg.egr
    egr = replace(egr, **{k: v for k, v in dict(gating=args.gating, gate=args.gate, estimator=args.estimator).items()
                          if v})
    if args.grad_through_clean:
        egr = replace(egr, detach_clean=False)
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
        cfg = replace(cfg, method=method, egr=egr, **overrides)
    except ValueError as e:
        parser.error(str(e))
    name = methods.run_name(method, asdict(egr))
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
    from egr_ms.train.base import build_provenance
    from egr_ms.train.trainer import train

    parser, cfg, args, out = parse_config(argv)
    try:
        init = resolve_init(args, args.profile_obj)
        prov = build_provenance(args.profile_obj, cfg, args.data) if args.pretrain else None
        summary = train(cfg, args.data, out, resume=args.resume, threads=args.threads, keep_every=args.keep_every,
                        init=init, provenance=prov)
    except (CheckpointError, TrajectoryError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    if "policy" in summary:
        keys = ("method", "steps", "base", "loss", "L_flow", "L_inv", "L_suff", "median_step_s", "policy")
        width = max(len(k) for k in keys)
        for k in keys:
            v = summary.get(k)
            print(f"{k.ljust(width)}  {v:.4f}" if isinstance(v, float) else f"{k.ljust(width)}  {v}")
    return summary


if __name__ == "__main__":
    main(sys.argv[1:])
