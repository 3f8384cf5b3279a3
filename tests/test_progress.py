"""Progress that a parent follows: the reporting bar, and the pipeline's one line per run."""

from __future__ import annotations

import json

import pytest

from egr_ms import pipeline
from egr_ms.profiles import PROFILES, STUDY_METHODS
from egr_ms.progress import ENV_VAR, progress_bar, read_progress


def test_bar_reports_its_count_even_when_silenced(tmp_path, monkeypatch):
    path = tmp_path / "p.json"
    monkeypatch.setenv(ENV_VAR, str(path))
    bar = progress_bar(total=7, desc="train vanilla", disable=True, initial=2)
    assert read_progress(path) == {"desc": "train vanilla", "n": 2, "total": 7}
    for _ in range(5):
        bar.update(1)
    bar.close()
    assert read_progress(path) == {"desc": "train vanilla", "n": 7, "total": 7}


def test_bar_without_the_variable_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.chdir(tmp_path)
    bar = progress_bar(total=3, disable=True)
    bar.update(3)
    bar.close()
    assert list(tmp_path.iterdir()) == []


CHILD = ("from egr_ms.progress import progress_bar\n"
         "import sys\n"
         "b = progress_bar(total=4, desc='suite 1', disable=True)\n"
         "b.update(4); b.close()\n"
         "b = progress_bar(total=3, desc='suite 2 x', disable=True)\n"
         "b.update(3); b.close()\n"
         "sys.exit(int(sys.argv[1] == 'egr'))\n")


def test_run_methods_follows_each_run_and_names_the_failed(tmp_path, capsys):
    out = tmp_path / "run"
    try:
        pipeline._run_methods(out, PROFILES["smoke"], "eval", lambda name: ["-c", CHILD, name])
    except RuntimeError as e:
        assert "['egr']" in str(e)
    else:
        raise AssertionError("a failing run must fail the stage")
    for name in STUDY_METHODS:  # each run's last bar, complete
        state = json.loads((out / "eval" / name / pipeline.PROGRESS_FILE).read_text())
        assert state == {"desc": "suite 2 x", "n": 3, "total": 3}
    err = capsys.readouterr()
    text = err.out + err.err
    assert text.count(": started") == len(STUDY_METHODS)
    assert "eval egr: FAILED (exit 1)" in text and "eval vanilla: done" in text


def test_publish_leaves_progress_files_out(tmp_path):
    out, results = tmp_path / "run", tmp_path / "results"
    (out / "train" / "vanilla").mkdir(parents=True)
    (out / "train" / "vanilla" / "metrics.csv").write_text("step\n1\n")
    (out / "train" / "vanilla" / "policy.pt").write_text("")
    (out / "train" / "vanilla" / pipeline.PROGRESS_FILE).write_text("{}")
    copies = pipeline.publish(out, results)
    assert [c.name for c in copies] == ["metrics.csv"]


def test_training_curves_draw_every_run_and_skip_missing_metrics(tmp_path):
    from egr_ms.analysis.tables import read_metrics, training_curves

    header = "step,loss,L_flow,L_inv,L_suff,lr\n"
    (tmp_path / "v.csv").write_text(header + "".join(f"{s},1,{1 / s},0.0,0.0,0.001\n" for s in range(10, 200, 10)))
    (tmp_path / "e.csv").write_text(header + "".join(f"{s},1,{1 / s},0.01,0.02,0.001\n" for s in range(10, 200, 10)))
    assert read_metrics(tmp_path / "v.csv")["L_flow"][0] == 0.1
    png = training_curves(tmp_path / "c.png", {"vanilla": tmp_path / "v.csv", "egr": tmp_path / "e.csv"})
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "empty.csv").write_text(header)
    with pytest.raises(ValueError, match="no logged steps"):
        training_curves(tmp_path / "d.png", {"x": tmp_path / "empty.csv"})


def test_a_seed_shard_trains_and_evaluates_its_own_runs(tmp_path, monkeypatch):
    """--train-seed K: each run trains with --seed K into train/<method>_seed<K>, and is evaluated under its
    method's name (records carry the seed), into eval/<method>_seed<K>; seed 0 keeps the plain names."""
    from dataclasses import replace

    seen = {}
    def run_methods(out, profile, stage, command, finish=None):
        for run in profile.runs:
            seen[stage, run] = command(run)
            if finish is not None:
                finish(run)

    monkeypatch.setattr(pipeline, "_run_methods", run_methods)
    smoke = PROFILES["smoke"]
    shard = replace(smoke, train=replace(smoke.train, seed=2), methods=("vanilla", "egr"))
    assert shard.runs == {"vanilla_seed2": "vanilla", "egr_seed2": "egr"}
    with pytest.raises(RuntimeError, match="run the pretrain stage first"):
        pipeline.stage_train(tmp_path, shard)
    (tmp_path / "base.json").write_text(json.dumps(dict(path="BASE.pt", weights="0123456789abcdef")))
    pipeline.stage_train(tmp_path, shard)
    pipeline.stage_eval(tmp_path, shard)
    train = seen["train", "egr_seed2"]
    assert train[train.index("--seed") + 1] == "2" and "--egr" in train
    assert train[train.index("--init") + 1] == "BASE.pt"  # every method fine-tunes the run folder's base
    assert train[train.index("--out") + 1] == str(tmp_path / "train" / "egr_seed2")
    ev = seen["eval", "egr_seed2"]
    assert ev[ev.index("--ckpt") + 1] == f"egr={tmp_path / 'train' / 'egr_seed2' / 'policy.pt'}"
    assert ev[ev.index("--out") + 1] == str(tmp_path / "eval" / "egr_seed2")
    assert (tmp_path / "eval" / "egr_seed2" / "done.json").exists()
    assert list(smoke.runs) == list(STUDY_METHODS)  # seed 0: the plain method names
    with pytest.raises(ValueError, match="unknown method"):
        replace(smoke, methods=("vanila",))


def test_pipeline_refuses_a_negative_seed_and_unknown_methods(tmp_path, capsys):
    for flags in (["--train-seed", "-1"], ["--methods", "vanilla,nope"]):
        with pytest.raises(SystemExit):
            pipeline.main(["--out", str(tmp_path), "--stages", "publish", *flags])
    err = capsys.readouterr().err
    assert "--train-seed must be >= 0" in err and "unknown method 'nope'" in err


def test_a_shards_report_covers_its_seed_and_all_seeds_beside_it(tmp_path, monkeypatch):
    from dataclasses import replace

    from egr_ms.analysis import report, study

    calls = []
    monkeypatch.setattr(report, "render", lambda results, out: calls.append((sorted(p.name for p in results),
                                                                             out)) or {"md": out / "report.md"})
    studies = []
    monkeypatch.setattr(study, "write_study", lambda results, out, ratio: studies.append(
        (sorted(p.name for p in results), out)))
    for run in ("vanilla", "vanilla_seed1"):
        (tmp_path / "eval" / run).mkdir(parents=True)
        (tmp_path / "eval" / run / "done.json").write_text("{}")
    smoke = PROFILES["smoke"]
    pipeline.stage_report(tmp_path, replace(smoke, train=replace(smoke.train, seed=1), methods=("vanilla",)))
    assert (["vanilla", "vanilla_seed1"], tmp_path / "report" / "all_seeds") in calls
    assert (["vanilla_seed1"], tmp_path / "report" / "seed1") in calls
    assert studies == [(["vanilla_seed1"], tmp_path / "report" / "seed1"),
                       (["vanilla", "vanilla_seed1"], tmp_path / "report" / "all_seeds")]  # verdicts over all seeds


def test_a_clone_adds_its_shard_to_the_published_study(tmp_path, monkeypatch):
    """A clone holds seed 0 published (results/) and runs seed 1: --with-published reports both seeds in
    report/all_seeds; a run in both places with other records is refused."""
    import json
    from dataclasses import replace

    from egr_ms.analysis import study

    monkeypatch.setattr(study, "write_study", lambda results, out, ratio: None)
    out, results = tmp_path / "run", tmp_path / "results"
    rec = dict(suite=2, method="vanilla", segment="nav0", kind="NAV", regime="Clean", trial=0, success=True, ec=None,
               dist=0.1)
    for folder, run, seed in ((results, "vanilla", 0), (out, "vanilla_seed1", 1)):
        (folder / "eval" / run).mkdir(parents=True)
        (folder / "eval" / run / "done.json").write_text("{}")
        (folder / "eval" / run / "suite2.jsonl").write_text(json.dumps(rec | dict(ckpt_id=f"c{seed}", train_seed=seed))
                                                            + "\n")
    smoke = PROFILES["smoke"]
    seed1 = replace(smoke, train=replace(smoke.train, seed=1), methods=("vanilla",))
    pipeline.stage_report(out, seed1)
    assert not (out / "report" / "all_seeds").exists()  # the run folder alone holds one seed
    pipeline.stage_report(out, seed1, published=results)
    md = (out / "report" / "all_seeds" / "report.md").read_text()
    assert "| vanilla | 0 | c0 |" in md and "| vanilla | 1 | c1 |" in md
    # the same run in both places, with another record: refused
    (out / "eval" / "vanilla").mkdir()
    (out / "eval" / "vanilla" / "done.json").write_text("{}")
    (out / "eval" / "vanilla" / "suite2.jsonl").write_text(json.dumps(rec | dict(ckpt_id="c0", train_seed=0,
                                                                                  success=False)) + "\n")
    with pytest.raises(ValueError, match=r"disagree on the record .* \(fields \['success'\]\)"):
        pipeline.stage_report(out, seed1, published=results)


def test_the_ablations_shard_joins_its_seeds_report_profile_record_and_timings(tmp_path, monkeypatch):
    """``--methods augment,egr_contact`` at seed 0 beside the paper's three: seed 0's report covers all five runs
    (not the ablations alone), profile.json lists the union of the methods, and stages.json times the call under
    its own key rather than overwriting the main shard's."""
    from dataclasses import replace

    from egr_ms.analysis import report, study

    calls = []
    monkeypatch.setattr(report, "render", lambda results, out: calls.append(([p.name for p in results], out))
                        or {"md": out / "report.md"})
    monkeypatch.setattr(study, "write_study", lambda results, out, ratio: None)
    for run in ("vanilla", "moddrop", "egr", "augment", "egr_contact", "egr_seed1"):
        (tmp_path / "eval" / run).mkdir(parents=True)
        (tmp_path / "eval" / run / "done.json").write_text("{}")
    ablations = replace(PROFILES["quick"], methods=("augment", "egr_contact"))
    pipeline.stage_report(tmp_path, ablations)
    assert (["vanilla", "moddrop", "egr", "augment", "egr_contact"], tmp_path / "report") in calls

    monkeypatch.setattr(pipeline, "stage_runs", lambda out, profile, stages: out)
    quick = ["--profile", "quick", "--out", str(tmp_path / "run"), "--stages", "train,eval", "--quiet"]
    pipeline.main(quick)
    pipeline.main(quick + ["--methods", "augment,egr_contact"])
    record = json.loads((tmp_path / "run" / "profile.json").read_text())
    assert record["methods"] == ["vanilla", "moddrop", "egr", "augment", "egr_contact"]
    times = json.loads((tmp_path / "run" / "stages.json").read_text())
    assert set(times) == {"train+eval", "train+eval[augment,egr_contact]"}
    reports = []
    monkeypatch.setitem(pipeline.STAGES, "report", (pipeline.STAGES["report"][0],
                                                    lambda out, profile: reports.append(profile.methods) or out))
    for f in ("report.md", "study.md"):  # the seed's report exists, yet new runs re-render it
        (tmp_path / "run" / "report").mkdir(exist_ok=True)
        (tmp_path / "run" / "report" / f).write_text("")
    pipeline.main(quick[:-2] + ["train,eval,report", "--quiet", "--methods", "egr_uniform"])
    pipeline.main(quick[:-2] + ["report", "--quiet"])  # no new runs: the report stands
    assert reports == [("egr_uniform",)]


def test_the_ablations_shard_on_a_fresh_machine_reports_its_seed_with_the_published_runs(tmp_path, monkeypatch):
    """The ablations' shard in a new run folder, seed 0's paper methods published before: with --with-published the
    seed's report (and its probe and curves) covers all of them, read from where each run is, so publishing does
    not replace the complete seed-0 report with one of the ablations alone; without it, the folder's runs only."""
    from dataclasses import replace

    from egr_ms.analysis import report, study, tables

    calls, curves = [], []
    monkeypatch.setattr(report, "render", lambda results, out: calls.append((sorted(map(str, results)), out))
                        or {"md": out / "report.md"})
    monkeypatch.setattr(study, "write_study", lambda results, out, ratio: None)
    monkeypatch.setattr(tables, "training_curves", lambda path, runs: curves.append(sorted(map(str, runs.values()))))
    out, results = tmp_path / "run", tmp_path / "results"
    for folder, runs in ((out, ("augment", "base")), (results, ("vanilla", "egr", "base", "vanilla_seed1"))):
        for run in runs:
            for stage in ("eval", "probe"):
                (folder / stage / run).mkdir(parents=True)
                (folder / stage / run / "done.json").write_text("{}")
            (folder / "train" / run).mkdir(parents=True)
            (folder / "train" / run / "metrics.csv").write_text("step\n")
    (results / "probe" / "egr" / "done.json").unlink()  # a run not probed: left out of the probe alone
    ablations = replace(PROFILES["quick"], methods=("augment",))
    pipeline.stage_report(out, ablations)
    assert ([str(out / "eval" / r) for r in ("augment", "base")], out / "report") in calls
    calls.clear()
    pipeline.stage_report(out, ablations, published=results)
    seed0 = [(results, "vanilla"), (results, "egr"), (out, "augment"), (out, "base")]  # the base: found here first

    def paths(stage: str, runs: list, name: str = "") -> list[str]:
        return sorted(str(folder / stage / run / name) for folder, run in runs)

    assert (paths("eval", seed0), out / "report") in calls
    assert (paths("probe", [r for r in seed0 if r[1] != "egr"]), out / "report" / "probe") in calls
    assert curves[-1] == paths("train", seed0, "metrics.csv")
    every = [c for c in calls if c[1] == out / "report" / "all_seeds"]
    assert every and any(d.endswith("vanilla_seed1") for d in every[0][0])  # the other seed: in all_seeds only


def test_quiet_silences_bars_made_after_tqdm_was_imported(tmp_path, monkeypatch, capsys):
    """--quiet sets TQDM_DISABLE after tqdm is imported, which tqdm itself reads only at import: our bars check it."""
    from egr_ms.progress import follow

    monkeypatch.setenv("TQDM_DISABLE", "1")
    monkeypatch.delenv(ENV_VAR, raising=False)
    assert progress_bar(total=3).disable
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"desc": "train egr", "n": 2, "total": 4}))
    follow({"egr": path}, running=lambda: False)
    captured = capsys.readouterr()
    assert "train egr" not in captured.out + captured.err
    monkeypatch.delenv("TQDM_DISABLE")
    follow({"egr": path}, running=lambda: False)
    assert "egr: train egr" in capsys.readouterr().err


def test_the_pipeline_starts_the_costliest_runs_first(tmp_path, monkeypatch):
    """With one run at a time the order is the whole story: EGR and its variants (step_cost 2.8) before the rest,
    ties in registration order."""
    from dataclasses import replace

    started = []
    monkeypatch.setattr(pipeline._Processes, "run", lambda self, argv, **kw: started.append(argv[-1]) or 0)
    profile = replace(PROFILES["smoke"], parallel_runs=1, methods=("vanilla", "moddrop", "egr", "egr_contact"))
    pipeline._run_methods(tmp_path, profile, "train", lambda name: ["-c", "pass", name])
    assert started == ["egr", "egr_contact", "vanilla", "moddrop"]


def test_evaluations_fill_the_cores_the_cheap_trainings_leave(tmp_path, monkeypatch):
    """train, eval and probe in one queue: on two cores EGR trains on one while the other trains vanilla, then
    evaluates and probes it, before EGR's training ends; a failed training runs none of its run's later stages."""
    import threading
    from dataclasses import replace

    vanilla_probed = threading.Event()
    ended, finished = [], []

    def fake_run(argv, **kw):
        stage, name = argv[-2], argv[-1]
        if (stage, name) == ("train", "egr"):
            vanilla_probed.wait(10)  # EGR's training is the long one: it ends once the other core probed vanilla
        if (stage, name) == ("probe", "vanilla"):
            vanilla_probed.set()
        ended.append((stage, name))
        return int((stage, name) == ("train", "moddrop"))

    def job(stage):
        return (lambda name: ["-c", "pass", stage, name]), (lambda name: finished.append((stage, name)))

    monkeypatch.setattr(pipeline._Processes, "run", lambda self, argv, **kw: fake_run(argv))
    profile = replace(PROFILES["smoke"], parallel_runs=2, methods=("vanilla", "moddrop", "egr"))
    with pytest.raises(RuntimeError, match=r"train failed for \['moddrop'\]"):
        pipeline._run_stages(tmp_path, profile, {s: job(s) for s in ("train", "eval", "probe")})
    assert ended.index(("probe", "vanilla")) < ended.index(("train", "egr"))
    assert ended[-2:] == [("eval", "egr"), ("probe", "egr")]
    assert not {("eval", "moddrop"), ("probe", "moddrop")} & set(ended)
    assert sorted(finished) == sorted(set(ended) - {("train", "moddrop")})  # finish: after each success only


def test_a_finished_training_does_not_put_its_evaluation_ahead_of_a_training_still_to_run(tmp_path, monkeypatch):
    """Resuming a shard whose EGR and vanilla trainings are done: ModDrop's training starts first. (It once waited
    behind both evaluations: a skipped stage chained its successor before the other runs' first stages were
    queued.)"""
    import concurrent.futures
    import threading
    import time
    from dataclasses import replace

    started = []
    monkeypatch.setattr(pipeline._Processes, "run", lambda self, argv, **kw: started.append((argv[-2], argv[-1]))
                        or 0)

    def job(stage):
        done = {"egr", "vanilla"} if stage == "train" else set()
        return (lambda name: None if name in done else ["-c", "pass", stage, name]), None

    class SlowToQueue(concurrent.futures.ThreadPoolExecutor):  # the worker skips egr's training before vanilla's
        def submit(self, *args, **kwargs):                       # and moddrop's trainings are queued
            future = super().submit(*args, **kwargs)
            if threading.current_thread() is threading.main_thread():
                time.sleep(0.2)
            return future

    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", SlowToQueue)
    profile = replace(PROFILES["smoke"], parallel_runs=1, methods=("vanilla", "moddrop", "egr"))
    pipeline._run_stages(tmp_path, profile, {s: job(s) for s in ("train", "eval")})
    assert started[0] == ("train", "moddrop")
    assert sorted(started[1:]) == [("eval", "egr"), ("eval", "moddrop"), ("eval", "vanilla")]


def test_an_interrupted_queue_ends_its_running_processes_and_starts_no_more(tmp_path, monkeypatch):
    """Ctrl-C, or the launcher cancelling the job, raises KeyboardInterrupt in the main thread only: the running
    training (a real process) is ended, and the runs still queued are never started. (The worker threads' processes
    once ran on, and the pool started the queued trainings after them.)"""
    import os
    import time
    from dataclasses import replace

    from egr_ms import progress

    def sleeper(stage):  # writes its pid, then trains "forever"
        return (lambda name: ["-c", "import os, sys, time; open(sys.argv[1], 'w').write(str(os.getpid())); "
                              "time.sleep(120)", str(tmp_path / f"{stage}.{name}.pid")]), None

    def interrupt_once_started(files, running, poll_s=1.0):
        for _ in range(600):
            if list(tmp_path.glob("*.pid")) and list(tmp_path.glob("*.pid"))[0].read_text():
                raise KeyboardInterrupt
            time.sleep(0.05)
        raise AssertionError("no run started")

    monkeypatch.setattr(progress, "follow", interrupt_once_started)
    profile = replace(PROFILES["smoke"], parallel_runs=1, methods=("vanilla", "moddrop", "egr"))
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        pipeline._run_stages(tmp_path, profile, {s: sleeper(s) for s in ("train", "eval")})
    assert time.perf_counter() - t0 < 60  # it did not wait out the 120-s training
    pids = list(tmp_path.glob("*.pid"))
    assert [p.name for p in pids] == ["train.egr.pid"]  # the costliest first; nothing after it
    with pytest.raises(ProcessLookupError):
        os.kill(int(pids[0].read_text()), 0)


def test_main_runs_the_due_per_run_stages_as_one_queue(tmp_path, monkeypatch):
    groups = []
    monkeypatch.setattr(pipeline, "stage_runs", lambda out, profile, stages: groups.append(stages) or out)
    pipeline.main(["--profile", "smoke", "--out", str(tmp_path), "--stages", "train,eval,probe", "--quiet"])
    (tmp_path / "train").mkdir()
    for run in PROFILES["smoke"].runs:  # trained: the next call evaluates and probes only
        (tmp_path / "train" / run).mkdir()
        (tmp_path / "train" / run / "policy.pt").write_text("")
    summary = pipeline.main(["--profile", "smoke", "--out", str(tmp_path), "--stages", "train,eval,probe", "--quiet"])
    assert groups == [["train", "eval", "probe"], ["eval", "probe"]]
    assert summary["train"][0] == "skipped (done)" and summary["probe"][0] == "ran (eval+probe)"
    times = json.loads((tmp_path / "stages.json").read_text())
    assert set(times) == {"train+eval+probe", "eval+probe"}


def test_publish_leaves_out_runs_not_yet_finished(tmp_path):
    out, results = tmp_path / "run", tmp_path / "results"
    for run in ("vanilla", "egr_seed2"):
        (out / "train" / run).mkdir(parents=True)
        (out / "train" / run / "metrics.csv").write_text("step\n1\n")
        (out / "eval" / run).mkdir(parents=True)
        (out / "eval" / run / "suite1.jsonl").write_text("{}\n")
    (out / "train" / "vanilla" / "policy.pt").write_text("")
    (out / "eval" / "vanilla" / "done.json").write_text("{}")
    copies = {c.relative_to(results).as_posix() for c in pipeline.publish(out, results)}
    assert copies == {"train/vanilla/metrics.csv", "eval/vanilla/suite1.jsonl", "eval/vanilla/done.json"}


def test_the_base_is_evaluated_beside_the_runs_and_trained_by_none_of_them(tmp_path, monkeypatch):
    """With base.json, the queue evaluates and probes the base (run and method "base") once, after the runs'
    trainings; no training is started for it."""
    import subprocess
    from dataclasses import replace

    started = []
    monkeypatch.setattr(subprocess, "run", lambda argv, **kw: subprocess.CompletedProcess(argv, 0))  # done.json's
    monkeypatch.setattr(pipeline._Processes, "run", lambda self, argv, **kw: started.append(argv) or 0)  # commit
    (tmp_path / "base.json").write_text(json.dumps(dict(path="BASE.pt", weights="0123456789abcdef")))
    profile = replace(PROFILES["smoke"], parallel_runs=1, methods=("vanilla", "egr"))
    pipeline.stage_runs(tmp_path, profile, ["train", "eval", "probe"])
    stages = [(a[2], a[a.index("--out") + 1].split("/")[-1]) for a in started]
    assert ("egr_ms.train", "base") not in stages and stages.count(("egr_ms.eval", "base")) == 2  # eval, probe
    ckpts = [a[a.index("--ckpt") + 1] for a in started if a[a.index("--out") + 1].endswith("/base")]
    assert ckpts == ["base=BASE.pt"] * 2
    assert (tmp_path / "eval" / "base" / "done.json").exists() and (tmp_path / "probe" / "base" / "done.json").exists()
    started.clear()
    pipeline.stage_runs(tmp_path, profile, ["train", "eval", "probe"])  # again: the base's evaluations are done
    assert started and not [a for a in started if a[a.index("--out") + 1].endswith("/base")]


def test_every_shards_report_has_the_base_beside_its_runs(tmp_path, monkeypatch):
    from dataclasses import replace

    from egr_ms.analysis import report, study

    calls = []
    monkeypatch.setattr(report, "render", lambda results, out: calls.append((sorted(p.name for p in results),
                                                                             out)) or {"md": out / "report.md"})
    monkeypatch.setattr(study, "write_study", lambda results, out, ratio: None)
    for run in ("vanilla", "vanilla_seed1", "base"):
        (tmp_path / "eval" / run).mkdir(parents=True)
        (tmp_path / "eval" / run / "done.json").write_text("{}")
    smoke = PROFILES["smoke"]
    pipeline.stage_report(tmp_path, replace(smoke, train=replace(smoke.train, seed=1), methods=("vanilla",)))
    assert (["base", "vanilla_seed1"], tmp_path / "report" / "seed1") in calls
    assert (["base", "vanilla", "vanilla_seed1"], tmp_path / "report" / "all_seeds") in calls
