"""EGR's regularisers measured on any checkpoint, trained on or not (issue 26, item 6): is EGR's loss binding?

Usage:
    python scripts/regulariser_probe.py --data runs/quick/demos/train --out results/base/regularisers \\
        base=runs/quick/base/policy.pt vanilla=runs/quick/train/vanilla/policy.pt egr=runs/quick/train/egr/policy.pt

For each checkpoint, on the same fixed frames of the fine-tuning demos (``--batches`` batches of ``--batch-size``,
drawn with ``--seed``) and the same noise, time and corruption draws: L_flow, and EGR's L_inv and L_suff with the
paper's gates and lambdas, summed over every sensor (the "full" estimator: the expectation the training's
importance-sampled terms estimate, without its sampling noise). A vanilla or ModDrop policy's L_inv says how far
its prediction moves when a low-evidence sensor is corrupted, the thing EGR trains down; the share
(lambda_inv L_inv + lambda_suff L_suff) / total says how much of EGR's loss the regularisers are. No gradient is
taken. ``--operator NAME`` corrupts with a registered evaluation operator (``corruption.get_operator``: erase is
the deployment erasure of Suite 1 and Suite 2) instead of EGR's training operator, to see whether an invariance
trained under one operator holds under the other. Writes ``OUT/regularisers[_<operator>].md`` and prints it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from egr_ms.analysis import tables
from egr_ms.demos.dataset import DemoDataset
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.model import FlowPolicy, WordTokenizer
from egr_ms.policy.normalize import QuantileNormalizer
from egr_ms.policy.objective import EGRConfig, egr_loss, method_loss
from egr_ms.train.checkpoint import load_checkpoint
from egr_ms.train.trainer import Collate

HEADER = ["checkpoint", "method", "L_flow", "L_inv", "L_suff", "lambda-weighted share %", "frames"]


def probe(path: Path, data: DemoDataset, indices: list[list[int]], cfg: EGRConfig, seed: int) -> dict:
    ckpt = load_checkpoint(path)
    pcfg = PolicyConfig(**ckpt["policy_config"])
    policy = FlowPolicy(pcfg).eval()
    policy.load_state_dict(ckpt["model"])
    norms = [QuantileNormalizer.from_state_dict(ckpt[k]) for k in ("state_norm", "action_norm")]
    collate = Collate(WordTokenizer.from_dict(ckpt["tokenizer"]), *norms, pcfg.max_lang_len)
    sums = {"L_flow": 0.0, "L_inv": 0.0, "L_suff": 0.0}
    with torch.no_grad():
        for k, batch_idx in enumerate(indices):
            batch = collate([data[i] for i in batch_idx])
            g = torch.Generator().manual_seed(seed * 1_000_003 + k)  # the same draws for every checkpoint
            _, m = method_loss(policy, batch, egr_loss, cfg, g)
            for key in sums:
                sums[key] += m[key] / len(indices)
    reg = cfg.lambda_inv * sums["L_inv"] + cfg.lambda_suff * sums["L_suff"]
    return {**sums, "share": 100 * reg / (sums["L_flow"] + reg), "method": ckpt["train_config"]["method"],
            "frames": sum(map(len, indices))}


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("ckpts", nargs="+", metavar="NAME=PATH")
    p.add_argument("--data", required=True, help="demo folder (the fine-tuning demos)")
    p.add_argument("--out", required=True)
    p.add_argument("--batches", type=int, default=16)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--operator", default=None, help="an evaluation operator instead of EGR's training operator")
    args = p.parse_args(argv)
    if any("=" not in c for c in args.ckpts):
        p.error("give checkpoints as NAME=PATH")
    torch.set_num_threads(1)
    first = load_checkpoint(args.ckpts[0].split("=", 1)[1])
    pcfg = PolicyConfig(**first["policy_config"])
    data = DemoDataset(args.data, horizon=pcfg.chunk, sensors=pcfg.sensors)
    g = torch.Generator().manual_seed(args.seed)
    order = torch.randperm(len(data), generator=g)[: args.batches * args.batch_size].tolist()
    indices = [order[i:i + args.batch_size] for i in range(0, len(order), args.batch_size)]
    # the paper's gates and lambdas; every sensor, no sampling; C_m: EGR's training operator unless --operator
    cfg = EGRConfig(estimator="full", **({"operator": args.operator} if args.operator else {}))
    rows = []
    for spec in args.ckpts:
        name, path = spec.split("=", 1)
        r = probe(Path(path), data, indices, cfg, args.seed)
        rows.append({"checkpoint": name, "method": r["method"], "L_flow": f"{r['L_flow']:.4f}",
                     "L_inv": f"{r['L_inv']:.5f}", "L_suff": f"{r['L_suff']:.5f}",
                     "lambda-weighted share %": f"{r['share']:.1f}", "frames": r["frames"]})
        print(f"{name}: {rows[-1]}", flush=True)
    text = tables.markdown_table(HEADER, rows)
    op = args.operator or "EGR's training operator"
    tables.write_atomic(Path(args.out) / f"regularisers{'_' + args.operator if args.operator else ''}.md",
                        f"Data: {args.data}; lambda_inv {cfg.lambda_inv}, lambda_suff {cfg.lambda_suff}, full sum "
                        f"over sensors; corruption: {op}\n\n{text}\n")
    print(text)
    return rows


if __name__ == "__main__":
    main()
