"""The main job: run the pipeline's stages in order, resumably, and summarise them.

Usage:
    python -m egr_ms.pipeline [--out results] [--force]

Stages that exist so far (later issues add collect, curate, train, eval and report):
- ``sensors``: the contact sheet of every sensor (``sensors.png``);
- ``bench_env``: the env step-rate benchmark against ManiSkill's stock two-Panda env (``bench_env.json``).
A stage whose output exists is skipped unless ``--force``; outputs are written atomically.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(obj, indent=2) + "\n")
    os.replace(tmp, path)


def stage_sensors(out: Path) -> Path:
    from egr_ms.envs.contact_sheet import make_contact_sheet

    return Path(make_contact_sheet(str(out / "sensors.png")))


def stage_bench_env(out: Path) -> Path:
    from egr_ms.bench import bench_env

    path = out / "bench_env.json"
    _write_json(path, bench_env())
    return path


STAGES: dict[str, tuple[str, Callable[[Path], Path]]] = {
    "sensors": ("sensors.png", stage_sensors),
    "bench_env": ("bench_env.json", stage_bench_env),
}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="results", help="folder for the stage outputs")
    parser.add_argument("--force", action="store_true", help="re-run stages whose output exists")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {}
    for name, (filename, run) in STAGES.items():
        target = out / filename
        if target.exists() and not args.force:
            summary[name] = ("skipped (done)", 0.0, target)
            continue
        t0 = time.perf_counter()
        path = run(out)
        summary[name] = ("ran", time.perf_counter() - t0, path)
    print(f"\n{'stage':<12} {'status':<16} {'wall s':>8}  output")
    for name, (status, wall, path) in summary.items():
        print(f"{name:<12} {status:<16} {wall:8.1f}  {path}")
    bench = out / "bench_env.json"
    if bench.exists():
        b = json.loads(bench.read_text())
        print(f"\nenv: ours {b['ours_steps_per_s']:.1f} steps/s, stock {b['stock_steps_per_s']:.2f} steps/s, "
              f"ratio {b['ratio']:.1f}x")
    return summary


if __name__ == "__main__":
    main()
