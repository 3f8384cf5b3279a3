"""Curate evaluation demonstrations into the benchmark of skill segments (paper appendix B).

Usage:
    python -m egr_ms.collect curate --data demos/eval [--out egr_ms/benchmark]

Every segment of every episode under ``--data`` is a candidate. Per segment and sensor, ``useless_sensors``
applies Table 4's thresholds: a sensor is useless when at least ``frac_threshold`` (75%) of the segment's frames
have ``E < useless_threshold`` (0.01), useful otherwise (the paper labels cameras; the pad gets the same rule).
Filters, exactly as appendix B defines them:

1. the global gate ``G_t = 1`` on at least ``g_threshold`` (80%) of the segment's frames;
2. the head camera is useful;
3. MAN: exactly one wrist camera is useless; NAV: at least one wrist camera is useless.

Touch tasks (the counterparts of the paper's vision-tactile platform: BoardCrack, RodCode) have their own row.
The paper curates only its vision benchmark, so their two stages are ours, the touch analogues of Filters 1-3:

T1. the pad touches the segment's task objects (focal or interaction) on at least ``g_threshold`` of the frames
    (the paper's gate asks that a sensor observe the task on a typical frame; the pad's phi_task evidence is only
    high on the feature itself, at a slide's end, so the gate cannot measure that for touch);
T2. every camera is useless by the paper's rule, so the pad is the one useful sensor (what SingleUseful needs).

The labels (``useful``, ``useless``, ``mean_evidence``) are what the evaluation regimes pick their corrupted sensors
from (``eval.regimes``, the registry that declares them), so a regime added later runs on a benchmark curated before
it. Each segment also records the sensors every registered regime of its kind corrupts (``regimes``, from
``eval.regimes.regime_sensors`` on the stored labels). ``build`` runs the whole curation and writes the benchmark
folder (``demos.benchmark`` reads it); a segment's kind (NAV, MAN or touch) comes from its task class
(``envs.tasks.segment_kind``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from egr_ms import layout, sensors
from egr_ms.demos import benchmark as bm
from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import find_episodes
from egr_ms.eval import regimes as rg
from egr_ms.fileio import atomic_path, write_json

# the sensors each filter reads, by their curation role in the sensor registry
HEAD = sensors.names(role="head")
WRISTS = sensors.names(role="wrist")
PADS = sensors.names(role="tactile")


@dataclass(frozen=True)
class CurationConfig:
    """Appendix B, Table 4."""

    useless_threshold: float = 0.01  # per frame and sensor: E below this does not see the focal object
    frac_threshold: float = 0.75  # fraction of such frames that makes a sensor useless on the segment
    g_threshold: float = 0.80  # Filter 1: minimum fraction of frames with G_t = 1


DEFAULT = CurationConfig()


def useless_sensors(E: np.ndarray, cfg: CurationConfig = DEFAULT) -> np.ndarray:
    """(M,) bool: sensor m is useless on a segment whose per-frame evidence is ``E`` (T, M).

    >>> E = np.array([[0.5, 0.0], [0.6, 0.0], [0.4, 0.02], [0.0, 0.0]])
    >>> useless_sensors(E).tolist()  # sensor 0 sees the object on 3 of 4 frames; sensor 1 on 1 of 4
    [False, True]
    """
    return (np.asarray(E) < cfg.useless_threshold).mean(0) >= cfg.frac_threshold


def filter1(G: np.ndarray, cfg: CurationConfig = DEFAULT) -> bool:
    """Filter 1: the global gate is open on at least ``g_threshold`` of the frames.

    >>> filter1(np.array([1, 1, 1, 1, 0], bool)), filter1(np.array([1, 1, 1, 0, 0], bool))
    (True, False)
    """
    return bool(np.asarray(G, dtype=float).mean() >= cfg.g_threshold)


def filter2(useless: np.ndarray) -> bool:
    """Filter 2: the head camera is useful. ``useless`` is (M,) over ``layout.SENSORS``."""
    return not any(bool(useless[layout.SENSORS.index(h)]) for h in HEAD)


def filter3(skill: str, useless: np.ndarray) -> bool:
    """Filter 3: MAN keeps exactly one useless wrist; NAV at least one.

    >>> u = np.array([False, True, False, True])  # head useful, left wrist useless, right wrist useful
    >>> filter3("MAN", u), filter3("NAV", u), filter3("MAN", np.array([False, True, True, True]))
    (True, True, False)
    """
    n = sum(bool(useless[layout.SENSORS.index(w)]) for w in WRISTS)
    return n == 1 if skill == "MAN" else n >= 1


def touch_filter1(pad_on_task: np.ndarray, cfg: CurationConfig = DEFAULT) -> bool:
    """T1: the pad touches a task object on at least ``g_threshold`` of the frames (``pad_on_task`` (T,) bool)."""
    return bool(np.asarray(pad_on_task, dtype=float).mean() >= cfg.g_threshold)


def touch_filter2(useless: np.ndarray) -> bool:
    """T2: every camera is useless, so the pad is the one sensor that can carry the task.

    >>> touch_filter2(np.array([True, True, True, True])), touch_filter2(np.array([False, True, True, True]))
    (True, False)
    """
    return all(bool(useless[layout.SENSORS.index(c)]) for c in layout.CAMERAS)


def classify(kind: str, E: np.ndarray, G: np.ndarray, pad_on_task: np.ndarray | None = None,
             cfg: CurationConfig = DEFAULT) -> tuple[int, np.ndarray]:
    """How many filters a segment passes in order (0..3; touch: 0..2, T1 and T2) and its (M,) useless flags.
    A segment is kept when it passes them all (3, or 2 for touch). Touch segments need ``pad_on_task`` (T,):
    they pass T1 on contact, and their pad is then labelled useful (its phi_task evidence is high only on the
    feature, so the 75% rule would call it useless on every slide).

    >>> E = np.zeros((10, 4)); G = np.zeros(10, bool)
    >>> classify("touch", E, G, pad_on_task=np.ones(10, bool))[0], classify("NAV", E, G)[0]
    (2, 0)
    """
    useless = useless_sensors(E, cfg)
    if kind == "touch":
        if pad_on_task is None:
            raise ValueError("touch segments need pad_on_task (per-frame contact with the task objects)")
        if not touch_filter1(pad_on_task, cfg):
            return 0, useless
        useless[[layout.SENSORS.index(p) for p in PADS]] = False
        return 1 + int(touch_filter2(useless)), useless
    if not filter1(G, cfg):
        return 0, useless
    if not filter2(useless):
        return 1, useless
    return 2 + int(filter3(kind, useless)), useless


def is_kept(kind: str, passed: int) -> bool:
    return passed == (2 if kind == "touch" else 3)


def funnel(rows: list[tuple[str, int]]) -> dict[str, list[int]]:
    """Counts per stage from (kind, filters passed) pairs: ``{"All"|"NAV"|"MAN": [input, F1, F2, F3],
    "touch": [input, T1, T2]}`` (All counts NAV + MAN, as the paper's table).

    >>> funnel([("NAV", 3), ("MAN", 1), ("MAN", 3), ("touch", 2), ("touch", 0)])
    {'All': [3, 3, 2, 2], 'NAV': [1, 1, 1, 1], 'MAN': [2, 2, 1, 1], 'touch': [2, 1, 1]}
    """
    out = {"All": [0] * 4, "NAV": [0] * 4, "MAN": [0] * 4, "touch": [0] * 3}
    for kind, passed in rows:
        for stage in range(len(out[kind])):
            if passed >= stage:
                out[kind][stage] += 1
                if kind != "touch":
                    out["All"][stage] += 1
    return out


def funnel_markdown(counts: dict[str, list[int]], tasks: int) -> str:
    """The funnel in the paper's layout (appendix B, Table 3), the touch tasks in their own row."""
    stages = [f"Input ({tasks} vision tasks)", "After Filter 1 (segment-level global-gate pass)",
              "After Filter 2 (head-camera useful)", "After Filter 3 (wrist-camera ablation criterion)"]
    lines = ["| Stage | All | NAV | MAN |", "| --- | ---: | ---: | ---: |"]
    lines += [f"| {s} | {counts['All'][i]} | {counts['NAV'][i]} | {counts['MAN'][i]} |" for i, s in enumerate(stages)]
    t = counts["touch"]
    lines += ["", "| Touch tasks (MAN) | Input | After T1 (pad on the task objects) | After T2 (no camera useful) |",
              "| --- | ---: | ---: | ---: |", f"| touch segments | {t[0]} | {t[1]} | {t[2]} |"]
    return "\n".join(lines)


def build(data: Path, out: Path) -> dict:
    """Curate every segment of every episode under ``data``; write ``out/benchmark.json`` + ``snapshots.h5``.
    Returns the kept ``segments`` (``BenchmarkSegment``), the ``funnel`` counts and the numbers of
    ``vision_tasks`` and ``episodes``. A segment's kind comes from its task class (``envs.tasks.segment_kind``)."""
    from tqdm import tqdm

    from egr_ms.envs.tasks import is_touch_task, segment_kind
    from egr_ms.progress import quiet

    episodes = find_episodes(data)
    segments, passed_rows, states = [], [], {}
    for task, seed, json_path in tqdm(episodes, desc="curate", unit="ep", disable=quiet()):
        meta = tj.read_meta(json_path)["episodes"][0]
        with tj.reading(json_path.with_suffix(".h5"), seed) as g:  # a missing dataset: an error naming the file
            E, G, actions = g["evidence"][:], g["gate"][:], g["actions"][:]
            contact_id = g["obs/extra/tactile_contact_id"][:]
            for s in meta["segments"]:
                kind = segment_kind(task, s["skill"])
                frames = slice(s["start"], s["end"])
                on_task = tj.pad_on_task(contact_id[frames], s)
                passed, useless = classify(kind, E[frames], G[frames], on_task)
                passed_rows.append((kind, passed))
                if not is_kept(kind, passed):
                    continue
                mean_e = E[frames].mean(0)
                seg = bm.BenchmarkSegment(
                    id=f"{task}_s{seed}_k{s['index']}", task=task, seed=seed, index=s["index"], name=s["name"],
                    skill=s["skill"], kind=kind, instruction=meta["instruction"], start=s["start"],
                    length=s["end"] - s["start"], budget=max(s["budget"], int(np.ceil(1.5 * (s["end"] - s["start"])))),
                    arm=s["arm"], relevant_dims=s["relevant_dims"], focal_ids=s["focal_ids"],
                    interaction_ids=s["interaction_ids"],
                    useful=[m for m, u in zip(layout.SENSORS, useless, strict=True) if not u],
                    useless=[m for m, u in zip(layout.SENSORS, useless, strict=True) if u],
                    mean_evidence={m: round(float(e), 4) for m, e in zip(layout.SENSORS, mean_e, strict=True)},
                    regimes={}, phase=segment_phase(kind, s))
                seg.regimes = rg.regime_sensors(seg)  # from the labels just stored, as evaluation reads them
                segments.append(seg)
                states[seg.id] = (tj.read_tree(g["env_states"], s["start"]),
                                  actions[s["start"]: min(len(actions), s["end"] + bm.CHUNK_MAX - 1)])
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "snapshots.h5") as tmp:
        with h5py.File(tmp, "w") as f:
            for sid, (state, acts) in states.items():
                grp = f.create_group(sid)
                tj.write_tree(grp.create_group("state"), state)
                grp.create_dataset("actions", data=acts)
    counts = funnel(passed_rows)
    vision_tasks = sorted({t for t, _, _ in episodes if not is_touch_task(t)})
    seeds = {t: sorted({s for tt, s, _ in episodes if tt == t}) for t in sorted({t for t, _, _ in episodes})}
    write_json(out / "benchmark.json", dict(
        schema=dict(name=bm.SCHEMA, version=bm.SCHEMA_VERSION), curation=asdict(DEFAULT), source=str(data),
        episode_seeds=seeds, funnel=counts,
        segments=[{k: v for k, v in asdict(s).items() if k != "snapshots_path"} for s in segments]))
    for s in segments:
        s.snapshots_path = str(out / "snapshots.h5")
    return dict(segments=segments, funnel=counts, vision_tasks=len(vision_tasks), episodes=len(episodes))


def segment_phase(kind: str, segment: dict) -> str | None:
    """A MAN-kind segment's phase from its annotation: "in_contact" when it starts holding or pressing its object,
    "approach" otherwise; None for the other kinds."""
    if kind != "MAN":
        return None
    if "starts_in_contact" not in segment:
        raise tj.TrajectoryError(f"segment {segment['name']!r} has no starts_in_contact annotation: the episode "
                                 "was collected before it existed; recollect the evaluation episodes")
    return "in_contact" if segment["starts_in_contact"] else "approach"


def main(argv: list[str] | None = None) -> dict:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m egr_ms.collect curate", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default="demos/eval", help="collected evaluation demonstrations")
    parser.add_argument("--out", default=str(bm.PACKAGE_DIR), help="benchmark folder to (re)write")
    args = parser.parse_args(argv)
    try:
        bench = build(Path(args.data), Path(args.out))
    except (tj.TrajectoryError, ValueError) as e:
        parser.exit(2, f"error: {e}\n")
    print(funnel_markdown(bench["funnel"], bench["vision_tasks"]))
    segs = bench["segments"]
    print(f"\nkept {len(segs)} segments ({', '.join(f'{k} {sum(s.kind == k for s in segs)}' for k in rg.KINDS)})"
          f" from {bench['episodes']} episodes -> {args.out}")
    return bench
