"""The cluster launcher (egr_ms.launch): SLURM submission through submitit, and the same jobs run locally."""

import os
import re
import stat

import pytest

from egr_ms import launch


def _fake_slurm(folder):
    """sbatch that keeps the submitted script and answers as SLURM does; srun that runs its command."""
    folder.mkdir()
    (folder / "sbatch").write_text('#!/bin/sh\nn=$(( $(ls "$FAKE_SBATCH_DIR" | wc -l) + 101 ))\n'
                                   'cp "$1" "$FAKE_SBATCH_DIR/job$n.sh"\necho "Submitted batch job $n"\n')
    (folder / "srun").write_text('#!/bin/sh\nexec "$@"\n')
    for f in ("sbatch", "srun"):
        (folder / f).chmod((folder / f).stat().st_mode | stat.S_IEXEC)


def test_slurm_submits_shared_then_shards_then_report_with_dependencies(tmp_path, monkeypatch, capsys):
    _fake_slurm(tmp_path / "bin")
    (tmp_path / "scripts").mkdir()
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}{os.pathsep}{os.environ['PATH']}")
    monkeypatch.setenv("FAKE_SBATCH_DIR", str(tmp_path / "scripts"))
    ids = launch.main(["--profile", "smoke", "--train-seeds", "0-1", "--methods", "vanilla,egr", "--executor",
                       "slurm", "--partition", "cpu", "--cpus-per-task", "4", "--time", "90",
                       "--out", str(tmp_path / "run"), "--results", str(tmp_path / "results")])
    assert ids == {"shared": "101", "seed0": "102", "seed1": "103", "final": "104"}
    scripts = {int(p.stem[3:]): p.read_text() for p in (tmp_path / "scripts").glob("job*.sh")}
    for text in scripts.values():
        assert "#SBATCH --partition=cpu" in text and "#SBATCH --cpus-per-task=4" in text
        assert "#SBATCH --time=90" in text and f"--output={tmp_path / 'run' / 'launch'}/%j_0_log.out" in text
    deps = {k: re.findall(r"#SBATCH --dependency=(\S+)", t) for k, t in scripts.items()}
    assert deps == {101: [], 102: ["afterok:101"], 103: ["afterok:101"], 104: ["afterok:102:103"]}
    assert "seed1: job 103 after 101" in capsys.readouterr().out
    plan = launch.jobs("smoke", [0, 1], ["vanilla", "egr"], tmp_path / "run", tmp_path / "results")
    assert plan["shards"][1][plan["shards"][1].index("--train-seed") + 1] == "1"
    assert all("--with-published" in argv for argv in plan["shards"].values())  # the seed's published runs too
    assert "--with-published" in plan["final"] and "publish" in plan["final"][plan["final"].index("--stages") + 1]


def test_the_launcher_names_bad_input(capsys):
    for argv, message in ((["--train-seeds", "3-1"], "'3-1' is not a seed K or a range K-L"),
                          (["--train-seeds", "0", "--executor", "slurmm"], "unknown executor 'slurmm'"),
                          (["--train-seeds", "0", "--methods", "egrr"], "unknown method 'egrr'")):
        with pytest.raises(SystemExit):
            launch.main(argv)
        assert message in capsys.readouterr().err


def _local_executor(monkeypatch, tmp_path, stop_at: str | None = None) -> list[str]:
    """A stand-in for submitit's local executor: the launch's events ("start seed0", "done seed0", "cancel seed1")
    in order. The job named ``stop_at`` sends this process SIGTERM while the launch waits for it."""
    import os
    import signal
    from types import SimpleNamespace

    events: list[str] = []

    class Job:
        def __init__(self, name):
            self.name, self.job_id = name, name
            self.paths = SimpleNamespace(stdout=tmp_path / "log.out", stderr=tmp_path / "log.err")

        def result(self):  # asked again later, a finished job answers at once
            if self.name == stop_at:
                os.kill(os.getpid(), signal.SIGTERM)
            if not self.done():
                events.append(f"done {self.name}")

        def done(self, force_check=False):
            return f"done {self.name}" in events or f"cancel {self.name}" in events

        def cancel(self):
            events.append(f"cancel {self.name}")

    class Executor:
        name = None

        def update_parameters(self, name, **_):
            self.name = name.removeprefix("egr_ms-smoke-")

        def submit(self, fn, argv):
            events.append(f"start {self.name}")
            return Job(self.name)

    monkeypatch.setattr(launch, "make_executor", lambda kind, folder, args: Executor())
    return events


def _launch_smoke(tmp_path, *args: str) -> None:
    launch.main(["--profile", "smoke", "--executor", "local", "--out", str(tmp_path / "run"),
                 "--results", str(tmp_path / "results"), *args])


def test_the_local_executor_runs_one_shard_at_a_time(tmp_path, monkeypatch):
    """Each shard fills the machine already (the profile's parallel runs): locally the next is submitted only when
    the one before has finished, so that a launch cut short leaves finished shards, not every shard half done."""
    events = _local_executor(monkeypatch, tmp_path)
    _launch_smoke(tmp_path, "--train-seeds", "0-2")
    names = [e.split()[1] for e in events]
    assert events[::2] == [e.replace("done", "start") for e in events[1::2]]  # each job finished before the next
    assert names[::2] == ["shared", "seed0", "seed1", "seed2", "report+publish"]


def test_the_local_executor_runs_one_method_shards_side_by_side(tmp_path, monkeypatch):
    """A one-method shard is one run on one core: two of them fill smoke's two parallel runs, so seeds 0 and 1 run
    together, then seed 2; the three-run shards above still run one at a time."""
    events = _local_executor(monkeypatch, tmp_path)
    _launch_smoke(tmp_path, "--train-seeds", "0-2", "--methods", "egr_x10")
    assert events == ["start shared", "done shared", "start seed0", "start seed1", "done seed0", "done seed1",
                      "start seed2", "done seed2", "start report+publish", "done report+publish"]


def test_a_stopped_local_launch_cancels_its_unfinished_jobs(tmp_path, monkeypatch):
    """SIGTERM while a shard runs: the launch cancels that job (submitit's local job ignores SIGTERM, so it once
    ran on and started the next training), not the finished one, submits nothing more, and exits 143."""
    import signal

    events = _local_executor(monkeypatch, tmp_path, stop_at="seed1")
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(SystemExit) as stopped:
        _launch_smoke(tmp_path, "--train-seeds", "0-2")
    assert stopped.value.code == 128 + signal.SIGTERM
    assert events == ["start shared", "done shared", "start seed0", "done seed0", "start seed1", "cancel seed1"]
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def _artefacts(out) -> None:
    """The run folder's pictures and speed benchmarks, which no shard reads: made here so the test runs only the
    stages the shards need (demos, benchmark, base, fine-tuning, evaluation, report, publish)."""
    import json

    from egr_ms.envs import TASK_IDS

    (out / "evidence").mkdir(parents=True)
    for rel in ["sensors.png", *(f"evidence/{t}.png" for t in TASK_IDS)]:
        (out / rel).write_bytes(b"")
    (out / "bench_env.json").write_text(json.dumps({"ours_steps_per_s": 1.0, "stock_steps_per_s": 1.0, "ratio": 1}))
    (out / "bench_tasks.json").write_text("{}")
    (out / "bench_train.json").write_text(json.dumps({"inference_egr_over_vanilla": 1.0}))


def _tables(report) -> list[str]:
    """A report without its sources and checkpoint table (paths, and file hashes: a checkpoint records the folder
    it was trained in); the runs' weights are compared on their own."""
    return [line for line in report.read_text().splitlines()
            if not line.startswith("Sources:") and not line.endswith("policy.pt |")]


def test_local_launch_of_two_seeds_equals_its_shards_run_alone(tmp_path, monkeypatch):
    """submitit's local executor runs the shared job, two one-method shards side by side in one folder and the
    report and publish job; the merged report covers both seeds and is the report of seed 0's runs followed by seed
    1's shard run alone in another folder (which starts from the launch's demos, benchmark and base: the shards'
    inputs), and seed 1's weights equal. Seed 0 is not run again: both shards ran side by side, so one of them
    shows whether a shard run beside another is the shard run alone, and a shard less is a minute less. The tiny
    profile: smoke's sizes with one demo per task and one MAN segment evaluated."""
    import shutil

    import torch

    from egr_ms import pipeline
    from egr_ms.train.checkpoint import load_checkpoint

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    a, b, results = tmp_path / "a", tmp_path / "b", tmp_path / "results"
    _artefacts(a)
    launch.main(["--profile", "tiny", "--train-seeds", "0-1", "--methods", "vanilla", "--executor", "local",
                 "--out", str(a), "--results", str(results)])
    merged = a / "report" / "all_seeds" / "report.md"
    text = merged.read_text()
    assert "| vanilla | 0 |" in text and "| vanilla | 1 |" in text and "| base |" in text
    for run in ("vanilla", "vanilla_seed1", "base"):
        record = f"eval/{run}/suite2.jsonl"
        assert (results / record).read_bytes() == (a / record).read_bytes()
    assert sorted(p.name for p in (a / "launch").glob("*_log.out"))  # a log per job
    # seed 1's shard alone, from the launch's shared outputs and seed 0's runs (the base's evaluation among them)
    _artefacts(b)
    for rel in ("demos", "benchmark", "base", "train/vanilla", "eval/vanilla", "probe/vanilla", "eval/base",
                "probe/base"):
        shutil.copytree(a / rel, b / rel)
    for rel in ("base.json", "demos_train.json", "demos_pretrain.json", "funnel.md", "profile.json"):
        shutil.copy(a / rel, b / rel)
    pipeline.main(["--profile", "tiny", "--out", str(b), "--quiet", "--stages", "train,eval,probe,report",
                   "--train-seed", "1", "--methods", "vanilla", "--results", str(tmp_path / "unused")])
    assert _tables(merged) == _tables(b / "report" / "all_seeds" / "report.md")
    study = "report/all_seeds/study.md"
    assert (a / study).read_text() == (b / study).read_text()
    wa, wb = (load_checkpoint(f / "train" / "vanilla_seed1" / "policy.pt")["model"] for f in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    # a second launch finds both shards finished and submits none of them again
    ids = launch.main(["--profile", "tiny", "--train-seeds", "0-1", "--methods", "vanilla", "--executor", "local",
                       "--out", str(a), "--results", str(results)])
    assert sorted(ids) == ["final", "shared"]
