"""Two run folders of one profile, field by field: every evaluation record (Suite 1 and 2, eval/ and probe/) and
every checkpoint's weights. What a refactor must leave alone (issue 27: the smoke profile before and after).

Usage:
    python scripts/diagnosis/compare_runs.py BEFORE AFTER [--new-fields env_options,distractors]

Records are matched by (method, segment, regime, trial); ``ckpt`` and ``ckpt_id`` (a checkpoint's folder and file
hash) are not compared; fields in ``--new-fields`` that BEFORE's records lack are counted, not called differences.
Exits 1 if anything differs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from egr_ms.train.base import weights_id

IGNORE = {"ckpt", "ckpt_id"}


def records(path: Path) -> dict:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[(r["method"], r["segment"], r["regime"], r.get("trial", -1))] = r
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("before", type=Path)
    p.add_argument("after", type=Path)
    p.add_argument("--new-fields", default="env_options,distractors")
    args = p.parse_args(argv)
    new = set(args.new_fields.split(",")) if args.new_fields else set()
    compared, added, diffs = 0, {}, []
    for f in sorted(args.before.glob("*/*/suite*.jsonl")):
        g = args.after / f.relative_to(args.before)
        if not g.exists():
            diffs.append(f"{g} is missing")
            continue
        a, b = records(f), records(g)
        if a.keys() != b.keys():
            diffs.append(f"{f.relative_to(args.before)}: {len(a)} records before, {len(b)} after")
        for k in a.keys() & b.keys():
            compared += 1
            for field in (a[k].keys() | b[k].keys()) - IGNORE:
                if field in new and field not in a[k]:
                    added[field] = added.get(field, 0) + 1
                elif a[k].get(field) != b[k].get(field):
                    was, now = a[k].get(field), b[k].get(field)
                    diffs.append(f"{f.relative_to(args.before)} {k} {field}: {was!r} -> {now!r}")
    print(f"records compared: {compared}; fields added: {added}; differences: {len(diffs)}")
    for d in diffs[:20]:
        print("  ", d)
    for f in sorted([*args.before.glob("train/*/policy.pt"), *args.before.glob("base/policy.pt")]):
        g = args.after / f.relative_to(args.before)
        wa = weights_id(torch.load(f, weights_only=False, map_location="cpu")["model"])
        wb = weights_id(torch.load(g, weights_only=False, map_location="cpu")["model"]) if g.exists() else None
        print(f"{f.relative_to(args.before)}: {wa} -> {wb} {'same' if wa == wb else 'DIFFERENT'}")
        if wa != wb:
            diffs.append(str(f))
    return 1 if diffs else 0


if __name__ == "__main__":
    sys.exit(main())
