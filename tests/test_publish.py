"""Publishing merges shards into one results folder and never loses a record (egr_ms.publish)."""

import json

import pytest

from egr_ms.publish import MANIFEST, OLD_MANIFEST, PublishConflict, publish


def _shard(folder, seed: int, records: str = "") -> None:
    """A finished shard of training seed ``seed``: a run per method in train/eval, its report and stage times."""
    tag = f"_seed{seed}" if seed else ""
    (folder / f"profile{tag}.json").parent.mkdir(parents=True, exist_ok=True)
    (folder / f"profile{tag}.json").write_text(json.dumps({"name": "smoke"}))
    for m in ("vanilla", "egr"):
        run = f"{m}{tag}"
        (folder / "train" / run).mkdir(parents=True)
        (folder / "train" / run / "policy.pt").write_bytes(b"weights")
        (folder / "train" / run / "metrics.csv").write_text(f"step,loss\n1,{seed + 0.5}\n")
        (folder / "eval" / run).mkdir(parents=True)
        (folder / "eval" / run / "suite2.jsonl").write_text(json.dumps({"method": m, "seed": seed}) + records + "\n")
        (folder / "eval" / run / "done.json").write_text(json.dumps({"trials": 1, "commit": f"c{seed}"}))
    (folder / "report" / f"seed{seed}").mkdir(parents=True)
    (folder / "report" / f"seed{seed}" / "report.md").write_text(f"seed {seed}\n")
    (folder / "stages.json").write_text(json.dumps({f"train_seed{seed}": 1.0 + seed}))


def _tree(folder) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and not p.name.startswith(".")}


def test_two_shards_from_two_folders_both_stay_published_byte_for_byte(tmp_path):
    a, b, results = tmp_path / "a", tmp_path / "b", tmp_path / "results"
    _shard(a, 0)
    _shard(b, 1)
    publish(a, results)
    publish(b, results)
    have = _tree(results)
    for folder in (a, b):
        for rel, data in _tree(folder).items():
            if rel.endswith(".pt"):
                assert rel not in have
            elif rel != "stages.json":
                assert have[rel] == data, rel
    assert json.loads(have["stages.json"]) == {"train_seed0": 1.0, "train_seed1": 2.0}  # merged, not replaced
    manifest = json.loads(have[MANIFEST])
    assert sorted(manifest["runs"]) == ["egr", "egr_seed1", "vanilla", "vanilla_seed1"]
    assert manifest["runs"]["egr_seed1"]["commit"] == "c1" and manifest["runs"]["egr_seed1"]["profile"] == "smoke"
    assert "eval/egr_seed1/suite2.jsonl" in manifest["runs"]["egr_seed1"]["files"]
    assert {"report/seed0/report.md", "report/seed1/report.md"} <= set(manifest["shared"])
    # re-publishing a shard unchanged is a no-op on the records
    publish(a, results)
    assert _tree(results) == have | {"stages.json": _tree(results)["stages.json"]}


def test_a_changed_record_is_refused_and_changes_nothing_unless_forced(tmp_path):
    a, a2, results = tmp_path / "a", tmp_path / "a2", tmp_path / "results"
    _shard(a, 0)
    _shard(tmp_path / "b", 1)
    publish(a, results)
    publish(tmp_path / "b", results)
    before = _tree(results)
    _shard(a2, 0, records="\n" + json.dumps({"method": "egr", "seed": 0, "again": True}))
    (a2 / "train" / "vanilla" / "metrics.csv").unlink()
    with pytest.raises(PublishConflict) as e:
        publish(a2, results)
    message = str(e.value)
    assert "eval/egr/suite2.jsonl (differs)" in message and "train/vanilla/metrics.csv (not in" in message
    assert "--force" in message and _tree(results) == before
    publish(a2, results, force=True)
    after = _tree(results)
    assert after["eval/egr/suite2.jsonl"] == (a2 / "eval" / "egr" / "suite2.jsonl").read_bytes()
    assert "train/vanilla/metrics.csv" not in after  # the replaced run is exactly the new one
    assert after["eval/egr_seed1/suite2.jsonl"] == before["eval/egr_seed1/suite2.jsonl"]  # the other shard kept


def test_unfinished_runs_wait_and_an_old_manifest_is_read(tmp_path):
    a, results = tmp_path / "a", tmp_path / "results"
    _shard(a, 0)
    (a / "eval" / "egr" / "done.json").unlink()  # still evaluating
    (results / "eval" / "moddrop").mkdir(parents=True)
    (results / "eval" / "moddrop" / "suite2.jsonl").write_text("{}\n")
    (results / OLD_MANIFEST).write_text("eval/moddrop/suite2.jsonl\nfunnel.md\n")
    copies = {p.relative_to(results).as_posix() for p in publish(a, results)}
    assert "eval/egr/suite2.jsonl" not in copies and "eval/vanilla/suite2.jsonl" in copies
    manifest = json.loads((results / MANIFEST).read_text())
    assert manifest["runs"]["moddrop"]["files"] == ["eval/moddrop/suite2.jsonl"] and "funnel.md" in manifest["shared"]
    assert (results / "eval" / "moddrop" / "suite2.jsonl").exists() and not (results / OLD_MANIFEST).exists()
