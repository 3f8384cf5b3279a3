"""The commands' main() functions on tiny inputs."""

import json
import os

import cv2
import pytest

from egr_ms import pipeline, publish
from egr_ms.envs import contact_sheet, evidence_strip
from egr_ms.profiles import PROFILES


def test_contact_sheet_writes_a_picture_of_every_sensor(tmp_path):
    out = tmp_path / "sheet.png"
    contact_sheet.main(["--out", str(out), "--size", "48"])
    img = cv2.imread(str(out))
    # 4 rows (rest, flat, edge, bump) of 8 tiles (rgb + segmentation of 4 sensors), 16 px caption bars
    assert img.shape[0] == 4 * (48 + 16 + 2) + 2 and img.shape[1] == 8 * (48 + 2) + 2


def test_evidence_strip_for_one_task(tmp_path):
    paths = evidence_strip.main(["--task", "EGR-PushBlock-v0", "--out", str(tmp_path), "--size", "48"])
    assert [p.name for p in paths] == ["EGR-PushBlock-v0.png"]
    img = cv2.imread(str(paths[0]))
    assert img.shape[1] == 4 * (48 + 2) + 2  # one tile per sensor
    assert img.shape[0] > 3 * 48  # reset + one row per segment


def test_evidence_strip_rejects_unknown_tasks(capsys):
    with pytest.raises(SystemExit):
        evidence_strip.main(["--task", "EGR-PushBlok-v0"])
    assert "unknown task 'EGR-PushBlok-v0' (did you mean 'EGR-PushBlock-v0'?)" in capsys.readouterr().err


def test_pipeline_skips_stages_whose_outputs_exist_and_publishes_the_small_files(tmp_path, capsys, monkeypatch):
    out, results = tmp_path / "run", tmp_path / "results"
    monkeypatch.setattr(pipeline, "_base_current", lambda out, profile: True)  # base.json below names no real base
    for outputs, _ in pipeline.STAGES.values():
        for rel in outputs(PROFILES["quick"]) if outputs else []:
            path = out / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"ours_steps_per_s": 1.0, "stock_steps_per_s": 1.0, "ratio": 1.0})
                            if rel == "bench_env.json" else "{}")
    (out / "train" / "egr" / "metrics.csv").write_text("step,loss\n")
    (out / "demos" / "train").mkdir(parents=True)
    (out / "demos" / "train" / "summary.json").write_text("{}")
    (out / "report" / "big.png").write_bytes(b"0" * (publish.MAX_BYTES + 1))
    summary = pipeline.main(["--out", str(out), "--results", str(results)])
    assert {status for name, (status, _, _) in summary.items() if name != "publish"} == {"skipped (done)"}
    published = {p.relative_to(results).as_posix() for p in results.rglob("*") if p.is_file()}
    assert {"bench_env.json", "eval/egr/done.json", "report/study.md", "train/egr/metrics.csv"} <= published
    assert not any(p.startswith(("demos/", "benchmark/")) or p.endswith((".pt", "big.png")) for p in published)
    # a re-run whose run no longer has a file is refused (nothing changes); --force replaces the run's files, and
    # leaves a file put there by hand
    (out / "train" / "egr" / "metrics.csv").unlink()
    (results / "NOTES.md").write_text("mine")
    with pytest.raises(SystemExit) as e:
        pipeline.main(["--out", str(out), "--results", str(results), "--stages", "publish"])
    assert e.value.code == 2 and "train/egr/metrics.csv (not in" in capsys.readouterr().err
    assert (results / "train" / "egr" / "metrics.csv").exists()
    pipeline.main(["--out", str(out), "--results", str(results), "--stages", "publish", "--force"])
    assert not (results / "train" / "egr" / "metrics.csv").exists() and (results / "NOTES.md").exists()
    assert (results / "report" / "study.md").exists()
    # the main job in a clone, whose committed results/quick/ holds the project's study with other records: it
    # finishes with its summary, and says where its own results are; nothing published changes
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results" / "quick" / "eval" / "egr").mkdir(parents=True)
    (tmp_path / "results" / "quick" / "eval" / "egr" / "done.json").write_text('{"commit": "theirs"}')
    summary = pipeline.main(["--out", str(out)])
    assert summary["publish"][0] == "skipped (published differ)"
    text = capsys.readouterr().out
    assert "this run is not published into results/quick" in text and "eval/egr/done.json (differs)" in text
    assert f"results are complete in {out}" in text
    assert (tmp_path / "results" / "quick" / "eval" / "egr" / "done.json").read_text() == '{"commit": "theirs"}'


def test_the_three_user_commands_chain_with_their_default_folders(tmp_path):
    """collect -> train -> eval with size options only (and a base: the smoke profile publishes none): train
    reads collect's demos/train, eval the policies under train's runs/<profile>/train/ and writes
    runs/<profile>/eval."""
    import subprocess
    import sys

    def run(*argv: str) -> None:
        r = subprocess.run([sys.executable, "-m", *argv], cwd=tmp_path, capture_output=True,
                           text=True, timeout=900, env=dict(os.environ, OMP_NUM_THREADS="1"))
        assert r.returncode == 0, f"{' '.join(argv)} failed:\n{r.stderr[-3000:]}"

    run("egr_ms.collect", "--task", "EGR-PressButton-v0", "--episodes", "1", "--num-workers", "1")
    run("egr_ms.collect", "--task", "EGR-PressButton-v0", "--episodes", "1", "--seed", "20000", "--out",
        "demos/pretrain")
    run("egr_ms.train", "--pretrain", "--profile", "smoke", "--steps", "5")
    run("egr_ms.train", "--egr", "--profile", "smoke", "--steps", "5", "--init", "runs/smoke/base/policy.pt")
    run("egr_ms.eval", "--regime", "UsefulOnly", "--profile", "smoke", "--segments", "1", "--kinds", "MAN",
        "--trials", "1", "--quiet")
    runs = tmp_path / "runs" / "smoke"
    assert (runs / "train" / "egr" / "policy.pt").exists()
    for suite in ("suite1", "suite2"):
        recs = [json.loads(line) for line in (runs / "eval" / f"{suite}.jsonl").read_text().splitlines()]
        assert recs and {(r["method"], r["regime"], r["kind"]) for r in recs} == {("egr", "UsefulOnly", "MAN")}
