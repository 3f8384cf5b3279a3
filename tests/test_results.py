"""Evaluation record files survive a kill at any byte: a torn last line is redone, a whole one is kept."""

import json

from egr_ms.eval.results import JsonlLog, read_jsonl

KEY = ("segment", "trial")


def _write(path, records, tail=b""):
    path.write_bytes(b"".join(json.dumps(r).encode() + b"\n" for r in records) + tail)


def test_a_torn_last_line_is_dropped_and_its_unit_redone(tmp_path):
    path = tmp_path / "r.jsonl"
    _write(path, [{"segment": "a", "trial": 0}], tail=b'{"segment": "a", "tri')
    log = JsonlLog(path, KEY)
    assert not log.done(("a", 1)) and log.done(("a", 0))
    log.append({"segment": "a", "trial": 1})
    assert [r["trial"] for r in read_jsonl(path)] == [0, 1]


def test_a_whole_last_record_without_its_newline_is_kept(tmp_path):
    path = tmp_path / "r.jsonl"
    _write(path, [{"segment": "a", "trial": 0}], tail=json.dumps({"segment": "a", "trial": 1}).encode())
    log = JsonlLog(path, KEY)
    assert log.done(("a", 1))
    log.append({"segment": "b", "trial": 0})
    assert [(r["segment"], r["trial"]) for r in read_jsonl(path)] == [("a", 0), ("a", 1), ("b", 0)]
    assert path.read_bytes().endswith(b"\n") and path.read_bytes().count(b"\n") == 3


def test_a_cut_multibyte_character_is_a_torn_line(tmp_path):
    path = tmp_path / "r.jsonl"
    _write(path, [{"segment": "a", "trial": 0}], tail='{"segment": "é'.encode()[:-1])
    log = JsonlLog(path, KEY)
    assert len(log.records) == 1
    log.append({"segment": "b", "trial": 0})
    assert len(read_jsonl(path)) == 2


def test_the_report_refuses_to_pool_records_made_under_other_env_options_or_distractor_sets(tmp_path):
    from pathlib import Path

    import pytest

    from egr_ms.analysis.report import load_records

    def folder(name: str, **fields) -> Path:
        d = tmp_path / name
        d.mkdir()
        rec = dict(suite=1, ckpt_id=name, ckpt=f"{name}.pt", method=name, train_seed=0, segment="s", task="t",
                   kind="touch", regime="RealDistractor", **fields)
        (d / "suite1.jsonl").write_text(json.dumps(rec) + "\n")
        return d

    old = folder("old")  # from before either field: the defaults and the built-in set
    same = folder("same", env_options={"base_deadband": 0.0, "plain_tables": False}, distractors="ood")
    assert len(load_records([old, same])[0]) == 2
    plain = folder("plain", env_options={"plain_tables": True})
    with pytest.raises(ValueError, match="different env options"):
        load_records([old, plain])
    cones = folder("cones", distractors="cones")
    with pytest.raises(ValueError, match="regime RealDistractor were made with distractor sets cones, ood"):
        load_records([old, cones])
