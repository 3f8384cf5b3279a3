"""Training on real (collected) demos: the loop, exact resume, config / data checks, DDP with two processes."""

import os
import subprocess
import sys
from dataclasses import replace

import pytest
import torch

from egr_ms.demos.collect import collect
from egr_ms.demos.dataset import STATE_DIM
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.runner import PolicyRunner
from egr_ms.train import trainer
from egr_ms.train.checkpoint import CheckpointError, load_checkpoint

TASK = "EGR-PushBlock-v0"
TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)


def tiny(method="vanilla", **kw) -> trainer.TrainConfig:
    return trainer.TrainConfig(method=method, steps=6, batch_size=4, lr=1e-3, warmup_steps=2, num_workers=0,
                               log_every=1, ckpt_every=3, policy=TINY, **kw)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("train_demos")
    collect([TASK], episodes=1, seed=300, out=out, progress=False)
    return out


pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


@pytest.fixture(autouse=True)
def _one_thread_runs(monkeypatch, tmp_path):
    """Each training run's default thread count is 1 (OMP_NUM_THREADS caps it), claimed in a private registry."""
    from egr_ms.train import threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setattr(threads, "REGISTRY", tmp_path / "thread_registry")


@pytest.mark.parametrize("method", ["vanilla", "moddrop", "egr", "augment"])
def test_each_method_trains_and_writes_a_runnable_policy(demos, tmp_path, method, capsys):
    summary = trainer.train(tiny(method), demos, tmp_path / "run", progress=False)
    start = capsys.readouterr().out
    assert f"train {method}:" in start and "1 torch thread per rank (default: " in start
    assert "GiB of frames in memory" in start
    assert summary["steps"] == 6 and summary["L_flow"] > 0
    if method == "egr":
        assert summary["corrupted_passes"] >= 1  # the pushes carry evidence: some rows are regularised
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    # the columns are the metrics the method returns: EGR's terms for EGR only
    assert rows[0].startswith("step,loss,L_flow," + ("L_inv,L_suff," if method == "egr" else "")) and len(rows) == 7
    assert ("L_inv" in rows[0]) == (method == "egr") and rows[0].endswith("lr,grad_norm,step_time")
    runner = PolicyRunner.load(tmp_path / "run" / "policy.pt")
    assert runner.method == method
    imgs = {s: torch.zeros(2, *hw, 3, dtype=torch.uint8) for s, hw in zip(TINY.sensors, TINY.image_sizes,
                                                                          strict=True)}
    acts = runner.predict(imgs, torch.zeros(2, STATE_DIM), ["push the block"] * 2,
                          generator=torch.Generator().manual_seed(0))
    assert acts.shape == (2, 8, 12) and torch.isfinite(acts).all()
    with pytest.raises(CheckpointError, match="lack \\['tactile'\\]"):
        runner.check_sensors(["head", "left_wrist", "right_wrist"])


def test_resume_gives_the_same_result_as_an_uninterrupted_run(demos, tmp_path, monkeypatch):
    cfg = tiny("egr")
    trainer.train(cfg, demos, tmp_path / "straight", progress=False)
    real_lr = trainer.learning_rate

    def crash_at_4(c, step):
        if step == 4:
            raise KeyboardInterrupt  # killed after the step-3 checkpoint
        return real_lr(c, step)

    monkeypatch.setattr(trainer, "learning_rate", crash_at_4)
    with pytest.raises(KeyboardInterrupt):
        trainer.train(cfg, demos, tmp_path / "resumed", progress=False)
    monkeypatch.setattr(trainer, "learning_rate", real_lr)
    assert load_checkpoint(tmp_path / "resumed" / "checkpoint.pt")["step"] == 3
    with pytest.raises(CheckpointError, match="--resume"):
        trainer.train(cfg, demos, tmp_path / "resumed", progress=False)
    # resumed reading frames per sample (the first part decoded them into memory): the same bytes, the same run
    trainer.train(replace(cfg, cache_images=False), demos, tmp_path / "resumed", resume=True, progress=False)
    a = load_checkpoint(tmp_path / "straight" / "policy.pt")["model"]
    b = load_checkpoint(tmp_path / "resumed" / "policy.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    log = (tmp_path / "resumed" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in log[1:]] == [str(s) for s in range(1, 7)]  # no duplicated rows
    # another config or other data cannot resume this run
    with pytest.raises(CheckpointError, match="another config"):
        trainer.train(replace(cfg, lr=5e-4), demos, tmp_path / "resumed", resume=True, progress=False)


def test_a_sigkilled_training_process_resumes_to_the_same_weights(demos, tmp_path):
    """A real kill (SIGKILL: no finally, no flush) after the first checkpoint, then --resume: the same final
    weights as an uninterrupted run, and metrics.csv holds every step once (the rows after the last checkpoint,
    unwritten when the process died, are recomputed)."""
    import signal
    import time

    env = dict(os.environ, OMP_NUM_THREADS="1")
    steps = 60  # the smoke recipe checkpoints every 20 steps

    def cmd(out, *extra):
        return [sys.executable, "-m", "egr_ms.train", "--profile", "smoke", "--scratch", "--steps", str(steps),
                "--num-workers", "0", "--threads", "1", "--data", str(demos), "--out", str(out), *extra]

    subprocess.run(cmd(tmp_path / "straight"), check=True, capture_output=True, env=env, timeout=600)
    proc = subprocess.Popen(cmd(tmp_path / "killed"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    ckpt = tmp_path / "killed" / "checkpoint.pt"
    deadline = time.monotonic() + 600
    while not ckpt.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and not (tmp_path / "killed" / "policy.pt").exists()
    assert load_checkpoint(ckpt)["step"] < steps
    subprocess.run(cmd(tmp_path / "killed", "--resume"), check=True, capture_output=True, env=env, timeout=600)
    a = load_checkpoint(tmp_path / "straight" / "policy.pt")["model"]
    b = load_checkpoint(tmp_path / "killed" / "policy.pt")["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    logged = {run: [r.split(",")[0] for r in (tmp_path / run / "metrics.csv").read_text().splitlines()[1:]]
              for run in ("straight", "killed")}
    assert logged["killed"] == logged["straight"] and logged["killed"][-1] == str(steps)  # each logged step once


def test_training_refuses_benchmark_episodes_and_bad_configs(tmp_path):
    bench_seed = 100000
    out = tmp_path / "demos"
    collect(["EGR-BoardCrack-v0"], episodes=1, seed=bench_seed, out=out, progress=False)
    with pytest.raises(ValueError, match="benchmark episodes"):
        trainer.train(tiny(), out, tmp_path / "run", progress=False)
    with pytest.raises(ValueError, match="unknown method 'egrr'"):
        tiny("egrr")


def test_cli_errors_name_the_problem(capsys):
    from egr_ms.train.__main__ import main

    with pytest.raises(SystemExit):
        main(["--profile", "quik"])
    assert "unknown profile 'quik' (did you mean 'quick'?)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--moddrop", "--egr.gating", "uniform"])
    assert "--egr.gating sets another method's config, not moddrop's" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--egr", "--egr.gating", "random"])
    assert "invalid choice: 'random'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--egr", "--egr.tau_low", "0.7"])
    assert "need 0 < tau_low < tau_high < 1" in capsys.readouterr().err
    for flags, message in ((["--keep-every", "0"], "--keep-every must be >= 1, got 0"),
                           (["--flow-samples", "0"], "flow_samples must be >= 1, got 0"),
                           (["--keypoints", "-1"], "keypoints must be >= 0, got -1")):
        with pytest.raises(SystemExit):
            main(flags)
        assert message in capsys.readouterr().err


def test_ddp_with_two_cpu_processes(demos, tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2", "--master-port", "29517",
           "-m", "egr_ms.train", "--profile", "smoke", "--scratch", "--steps", "2", "--batch-size", "4",
           "--num-workers", "0", "--data", str(demos), "--out", str(tmp_path / "ddp")]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "1 torch thread per rank (default: " in res.stdout and "2 ranks" in res.stdout  # rank 0's start line
    ckpt = load_checkpoint(tmp_path / "ddp" / "policy.pt")
    assert ckpt["step"] == 2 and ckpt["train_config"]["batch_size"] == 4


def test_learning_curve_snapshots_and_the_action_span_floor(demos, tmp_path):
    """--keep-every leaves loadable policy_step<N>.pt snapshots before the end (not at it: that is policy.pt), and
    the action normaliser fitted for the run never magnifies a dim more than 2 / action_min_span."""
    trainer.train(tiny(), demos, tmp_path / "run", progress=False, keep_every=2)
    snaps = sorted(p.name for p in (tmp_path / "run").glob("policy_step*.pt"))
    assert snaps == ["policy_step2.pt", "policy_step4.pt"]
    runner = PolicyRunner.load(tmp_path / "run" / "policy_step4.pt")
    norm = runner.action_norm
    assert ((norm.q99 - norm.q01) >= 1.0 - 1e-6).all()


def test_balanced_sampling_gives_each_segment_type_its_share():
    """balance 1 draws each segment type equally often whatever its frame count; 0 keeps the uniform draw (the
    same indices as before the option existed); a draw depends only on (seed, step)."""
    import numpy as np

    groups = np.array([0] * 90 + [1] * 9 + [2] * 1)
    assert trainer.balanced_weights(groups, 0.0) is None
    w = trainer.balanced_weights(groups, 1.0)
    assert torch.allclose(torch.stack([w[torch.from_numpy(groups == g)].sum() for g in range(3)]),
                          torch.full((3,), 1 / 3))
    half = trainer.balanced_weights(groups, 0.5)
    assert half[0] < half[90] < half[99]  # rarer types weigh more per frame, but less than fully balanced
    draws = torch.tensor([i for b in trainer.StepBatches(100, 300, seed=0, start=0, steps=20, weights=w) for i in b])
    share = torch.bincount(torch.from_numpy(groups)[draws], minlength=3) / len(draws)
    assert torch.allclose(share, torch.full((3,), 1 / 3), atol=0.03)
    uniform = list(trainer.StepBatches(100, 8, seed=3, start=5, steps=6))
    assert uniform == [torch.randint(100, (8,), generator=torch.Generator().manual_seed(3 * 1_000_003 + 5)).tolist()]
    again = list(trainer.StepBatches(100, 8, seed=3, start=0, steps=6, weights=w))
    assert again[5] == list(trainer.StepBatches(100, 8, seed=3, start=5, steps=6, weights=w))[0]
    with pytest.raises(ValueError, match="weights must have shape"):
        trainer.StepBatches(10, 4, seed=0, start=0, steps=1, weights=w)
    with pytest.raises(ValueError, match="balance must be in"):
        tiny(balance=1.5)


def test_balanced_training_run_draws_by_segment_type(demos, tmp_path):
    from egr_ms.demos.dataset import DemoDataset

    types = DemoDataset(demos).segment_types()
    assert len(set(types.tolist())) == 2  # PushBlock: drive_to_table, push
    summary = trainer.train(tiny(balance=1.0), demos, tmp_path / "run", progress=False)
    assert summary["steps"] == 6
    assert load_checkpoint(tmp_path / "run" / "policy.pt")["train_config"]["balance"] == 1.0


# Run as a script in a fresh interpreter: a finder that refuses the simulator's packages, then the module.
BLOCK_SIMULATOR = """
import importlib.abc, runpy, sys

class NoSimulator(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("mani_skill", "sapien"):
            raise ImportError(f"{name} is blocked: this run must not need the simulator")
        return None

sys.meta_path.insert(0, NoSimulator())
module, sys.argv = sys.argv[1], sys.argv[1:]
runpy.run_module(module, run_name="__main__", alter_sys=True)
"""


def _without_simulator(module: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK_SIMULATOR, module, *args], capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)


def test_training_runs_with_the_simulator_blocked(demos, tmp_path):
    """A base and its fine-tuning, both without the simulator."""
    small = ["--steps", "2", "--batch-size", "2", "--num-workers", "0", "--threads", "1"]
    out = _without_simulator("egr_ms.train", "--pretrain", "--profile", "smoke", "--data", str(demos), "--out",
                             str(tmp_path / "base"), *small)
    assert out.returncode == 0, out.stderr[-3000:]
    assert load_checkpoint(tmp_path / "base" / "policy.pt")["provenance"]["data"]["custom"] == str(demos)
    out = _without_simulator("egr_ms.train", "--egr", "--profile", "smoke", "--data", str(demos), "--out",
                             str(tmp_path / "run"), "--init", str(tmp_path / "base" / "policy.pt"), *small)
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "run" / "policy.pt").exists() and "L_flow" in out.stdout
    assert "is not what this checkout builds for profile 'smoke': data.custom" in out.stdout  # a note, not refusal
    # the blocker works: the env side cannot be imported under it
    refused = _without_simulator("egr_ms.envs.robot")
    assert refused.returncode != 0 and "ImportError: sapien is blocked" in refused.stderr
