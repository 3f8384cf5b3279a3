"""Evaluation records: one JSON object per line, appended as each unit of work finishes (diffusion_policy's habit:
per-episode records in files, every table recomputed from them).

Suite 1 writes one record per (checkpoint, segment, regime) to ``suite1.jsonl``, Suite 2 one per (checkpoint,
segment, regime, trial) to ``suite2.jsonl``. An append is one ``write`` of a whole line followed by flush and fsync,
so a killed run loses at most the line it was writing; ``JsonlLog`` drops such a torn last line when it opens the
file (the unit of work is then redone) and keeps a whole last record that lacks only its newline. Re-running skips
every record whose key is already there.

>>> import tempfile, pathlib
>>> log = JsonlLog(pathlib.Path(tempfile.mkdtemp()) / "r.jsonl", key=("segment", "trial"))
>>> log.append({"segment": "a", "trial": 0, "success": True})
>>> log.done(("a", 0)), log.done(("a", 1)), len(JsonlLog(log.path, key=log.key).records)
(True, False, 1)
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

log = logging.getLogger(__name__)

SUITE1_FILE = "suite1.jsonl"
SUITE2_FILE = "suite2.jsonl"
SUITE1_KEY = ("ckpt_id", "segment", "regime")
SUITE2_KEY = ("ckpt_id", "segment", "regime", "trial")


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """Every complete record of a JSONL file; a torn (unparsable) last line is ignored, one elsewhere is an error."""
    path = Path(path)
    if not path.exists():
        return []
    lines = path.read_bytes().splitlines()
    out = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except ValueError as e:  # JSONDecodeError, or UnicodeDecodeError where a kill cut a multi-byte character
            if i == len(lines) - 1:
                log.warning("%s: ignoring a torn last line (an interrupted write)", path)
                break
            raise ValueError(f"{path}, line {i + 1}, is not JSON ({e}); the file is damaged") from e
    return out


class JsonlLog:
    """An append-only record file keyed by ``key`` (field names); opening it repairs a torn last line."""

    def __init__(self, path: str | os.PathLike, key: Sequence[str]):
        self.path, self.key = Path(path), tuple(key)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.records = read_jsonl(self.path)
        self._truncate_torn_tail()
        self._keys = {self.key_of(r) for r in self.records}

    def _truncate_torn_tail(self) -> None:
        # Cut a torn last line, so the next append does not glue onto half a record; a last record that is whole
        # but lacks its newline (killed between the two) is kept, and its newline written.
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        end = data.rfind(b"\n") + 1
        if end == len(data):
            return
        try:
            json.loads(data[end:])
            whole = True
        except ValueError:  # JSONDecodeError, or a UnicodeDecodeError from a cut multi-byte character
            whole = False
        with open(self.path, "r+b") as f:
            if whole:
                f.seek(0, os.SEEK_END)
                f.write(b"\n")
            else:
                f.truncate(end)

    def key_of(self, record: dict) -> tuple:
        return tuple(record[k] for k in self.key)

    def done(self, key: tuple) -> bool:
        return tuple(key) in self._keys

    def append(self, record: dict) -> None:
        """Write one record as one line, flushed and fsynced before returning."""
        k = self.key_of(record)
        if k in self._keys:
            raise ValueError(f"{self.path} already holds a record for {dict(zip(self.key, k, strict=True))}")
        line = json.dumps(record, sort_keys=True) + "\n"
        with open(self.path, "a") as f:
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
        self.records.append(record)
        self._keys.add(k)


def file_id(path: str | os.PathLike) -> str:
    """The first 16 hex digits of a file's SHA-256: a checkpoint's identity in the records (names can repeat)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def check_settings(records: Iterable[dict], ckpt_id: str, settings: dict, path: Path) -> None:
    """Refuse to resume into a file whose records for this checkpoint were made with other settings (e.g. another
    replanning stride): the tables would silently mix two protocols."""
    for r in records:
        if r.get("ckpt_id") != ckpt_id:
            continue
        diff = {k: (r[k], v) for k, v in settings.items() if k in r and r[k] != v}  # older records lack new keys
        if diff:
            raise ValueError(f"{path} holds records of this checkpoint made with other settings (file, now): {diff}; "
                             "choose another --out")
        return


def check_distractor_set(records: Iterable[dict], set_id: str, path: Path, regimes: Iterable[str],
                         older: str = "ood") -> None:
    """Refuse to resume into a file holding records of ``regimes`` (those placing the env's distractor set) made
    with another set than ``set_id``, whichever checkpoint they are of: a table would compare methods, or pool
    segments, under two sets. Records of them without a ``distractors`` field predate it, when the built-in
    ``older`` was the only set."""
    regimes = set(regimes)
    for r in records:
        if r.get("regime") not in regimes:
            continue
        made = r.get("distractors", older)
        if made != set_id:
            raise ValueError(f"{path} holds {r['regime']} records made with distractor set {made!r}, this run places "
                             f"{set_id!r}: the tables would mix two sets; resume with --distractors {made}, or "
                             "choose another --out")
