"""Publishing a run folder's small files into the committed results folder, merging with what is already there.

Shards of one study run on several machines (``--train-seed K``, ``--methods``), each in its own run folder, and
publish into one ``results/<profile>/``. Publishing therefore only adds and updates:

- a **run** (``train/<run>/``, ``eval/<run>/``, ``probe/<run>/`` of one run name, e.g. ``egr_seed1``) is copied
  whole; a run already published with other content (a file that differs, or one the run folder lacks) is refused
  with the files named, unless ``force`` (which replaces that run's files exactly);
- runs the folder does not have are never touched, whoever published them;
- every other file (the reports, the run folder's summaries, plots) is **shared**: copied over what is there,
  never deleted; ``stages.json`` (stage wall times) is merged key by key.

``published.json`` lists every run with its files, the profile and the code version (commit) that produced it,
and the shared files. A manifest of the older format (``published.txt``, one path a line) is read and replaced.
A lock file serialises two publishers of one results folder.

>>> import tempfile
>>> out, res = Path(tempfile.mkdtemp()), Path(tempfile.mkdtemp())
>>> _ = (out / "eval" / "egr").mkdir(parents=True), (out / "eval" / "egr" / "done.json").write_text("{}")
>>> [p.relative_to(res).as_posix() for p in publish(out, res)]
['eval/egr/done.json']
>>> sorted(json.loads((res / MANIFEST).read_text())["runs"])
['egr']
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from egr_ms.fileio import atomic_path, file_lock, write_json

SUFFIXES = {".json", ".jsonl", ".csv", ".md", ".tex", ".png", ".txt"}
MAX_BYTES = 2_000_000
UNPUBLISHED = {"demos", "benchmark"}  # big, and rebuilt by the stages (the benchmark also ships in the package)
PROGRESS_FILE = "progress.json"  # a run's live progress (pipeline._run_methods): not a result
RUN_FOLDERS = ("train", "eval", "probe")  # the pipeline's per-run stages: <stage>/<run>/...
MANIFEST = "published.json"
OLD_MANIFEST = "published.txt"
MERGED_JSON = {"stages.json"}  # shared files merged key by key: each shard times its own stages
LOCK = ".publish.lock"


class PublishConflict(ValueError):
    """A run is already published with other content."""


def run_of(rel: Path) -> str | None:
    """The run a results file belongs to (its name), or None for a shared file."""
    return rel.parts[1] if len(rel.parts) >= 3 and rel.parts[0] in RUN_FOLDERS else None


def unfinished(out: Path, rel: Path) -> bool:
    """A file of a run still training or evaluating (``train/<run>/`` without ``policy.pt``, ``eval/<run>/`` or
    ``probe/<run>/`` without ``done.json``): not a result yet (say, a shard running beside this one)."""
    if run_of(rel) is None:
        return False
    return not (out / rel.parts[0] / rel.parts[1] / ("policy.pt" if rel.parts[0] == "train" else "done.json")).exists()


def publishable(out: Path) -> list[Path]:
    """The files of ``out`` that publishing copies (relative paths): small results of finished runs."""
    files = []
    for src in sorted(out.rglob("*")):
        rel = src.relative_to(out)
        if (src.is_file() and src.suffix in SUFFIXES and rel.parts[0] not in UNPUBLISHED and src.name != PROGRESS_FILE
                and not src.name.startswith(".") and src.stat().st_size <= MAX_BYTES and not unfinished(out, rel)
                and rel.as_posix() not in (MANIFEST, OLD_MANIFEST)):
            files.append(rel)
    return files


def read_manifest(results: Path) -> dict:
    """``published.json`` ({"runs": {run: {"files", "profile", "commit"}}, "shared": [...]}), or the same read from
    an older ``published.txt``; empty when nothing was published."""
    if (results / MANIFEST).exists():
        return json.loads((results / MANIFEST).read_text())
    manifest: dict = {"runs": {}, "shared": []}
    if (results / OLD_MANIFEST).exists():
        for line in (results / OLD_MANIFEST).read_text().splitlines():
            run = run_of(Path(line))
            if run is None:
                manifest["shared"].append(line)
            else:
                manifest["runs"].setdefault(run, {"files": [], "profile": None, "commit": None})["files"].append(line)
    return manifest


def _run_files(results: Path, manifest: dict, run: str) -> set[str]:
    """Files of ``run`` published so far: the manifest's, and any under its folders (copied there by hand)."""
    listed = set(manifest["runs"].get(run, {}).get("files", []))
    on_disk = {p.relative_to(results).as_posix() for stage in RUN_FOLDERS for p in (results / stage / run).rglob("*")
               if p.is_file()}
    return listed | on_disk


def _same(a: Path, b: Path) -> bool:
    return a.exists() and b.exists() and a.stat().st_size == b.stat().st_size and a.read_bytes() == b.read_bytes()


def _run_origin(out: Path, run: str) -> dict:
    """The profile and the code version of a run: the seed's ``profile*.json`` and its evaluation's ``done.json``
    (written by the pipeline), else the publishing checkout's commit."""
    from egr_ms.train.base import git_commit

    seed = re.search(r"_seed(\d+)$", run)
    profile_file = out / (f"profile_seed{seed.group(1)}.json" if seed else "profile.json")
    profile = json.loads(profile_file.read_text()).get("name") if profile_file.exists() else None
    done = out / "eval" / run / "done.json"
    commit = json.loads(done.read_text()).get("commit") if done.exists() else None
    return {"profile": profile, "commit": commit or git_commit(), "commit_from": "evaluation" if commit else
            "publishing checkout"}


def _copy(src: Path, dst: Path) -> None:
    if dst.name in MERGED_JSON and dst.exists():
        write_json(dst, json.loads(dst.read_text()) | json.loads(src.read_text()))
        return
    with atomic_path(dst) as tmp:
        shutil.copyfile(src, tmp)


def publish(out: str | os.PathLike, results: str | os.PathLike, force: bool = False) -> list[Path]:
    """Merge the small result files of the run folder ``out`` into ``results`` (same layout); returns the copies.
    Refuses (``PublishConflict``, nothing changed) a run published before with other content, unless ``force``."""
    out, results = Path(out), Path(results)
    files = publishable(out)
    runs: dict[str, list[str]] = {}
    for rel in files:
        if (run := run_of(rel)) is not None:
            runs.setdefault(run, []).append(rel.as_posix())
    with file_lock(results / LOCK):
        manifest = read_manifest(results)
        conflicts, stale = {}, []
        for run, mine in runs.items():
            before = _run_files(results, manifest, run)
            differ = [f for f in mine if (results / f).exists() and not _same(out / f, results / f)]
            gone = sorted(before - set(mine))
            if differ or gone:
                conflicts[run] = [f"{f} (differs)" for f in differ] + [f"{f} (not in {out})" for f in gone]
                stale += gone
        if conflicts and not force:
            lines = "\n".join(f"  {run}: {', '.join(fs[:4])}{' ...' if len(fs) > 4 else ''}"
                              for run, fs in sorted(conflicts.items()))
            raise PublishConflict(f"{results} already holds these runs with other content:\n{lines}\nnothing was "
                                  "published; pass --force to replace them, or publish into another --results")
        copies = []
        for rel in files:
            _copy(out / rel, results / rel)
            copies.append(results / rel)
        for f in stale:  # --force: the replaced runs' files the run folder no longer has
            (results / f).unlink(missing_ok=True)
        for run, mine in runs.items():
            manifest["runs"][run] = {"files": sorted(mine), **_run_origin(out, run)}
        shared = {rel.as_posix() for rel in files if run_of(rel) is None}
        manifest["shared"] = sorted(set(manifest["shared"]) | shared)
        manifest["runs"] = dict(sorted(manifest["runs"].items()))
        write_json(results / MANIFEST, manifest)
        (results / OLD_MANIFEST).unlink(missing_ok=True)
    return copies
