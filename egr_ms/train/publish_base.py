"""Publish a built base as its profile's: ``python -m egr_ms.train.publish_base runs/quick/base/policy.pt
--profile quick`` checks that its provenance is what this checkout builds, then writes ``egr_ms/bases/quick.pt``
(weights, normalisers, tokenizer, provenance; no optimizer) and ``quick.json`` (the provenance, readable).

``--attest WHY`` publishes a base whose only difference is the source hash (code changed since it was built, but
not what it computes), recording WHY, the evidence, in its provenance (``train.base.attested``)."""

from __future__ import annotations

import argparse
from pathlib import Path

from egr_ms.profiles import get_profile
from egr_ms.train import base
from egr_ms.train.checkpoint import CheckpointError


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(prog="python -m egr_ms.train.publish_base", description=__doc__)
    parser.add_argument("path", help="the base's policy.pt")
    parser.add_argument("--profile", default="quick")
    parser.add_argument("--dest", default=str(base.PUBLISHED), help="where bases are published (default: the package)")
    parser.add_argument("--attest", metavar="WHY", default=None,
                        help="the base's code changed but not what it computes: WHY is the evidence, recorded")
    args = parser.parse_args(argv)
    prov = None
    try:
        profile = get_profile(args.profile)
        if args.attest:
            prov = base.attested(base.load_base(args.path), profile, args.attest)
        else:
            base.check_provenance(args.path, profile)
    except (ValueError, CheckpointError) as e:
        parser.exit(2, f"error: {e}\n")
    out = base.publish_base(args.path, profile.name, Path(args.dest), prov)
    print(f"published {args.path} as {out} ({out.stat().st_size / 2**20:.1f} MiB)")
    return out


if __name__ == "__main__":
    main()
