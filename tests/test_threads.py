"""Torch threads of a training run: the default's arithmetic, the per-machine registry and the CLI's checks."""

import json
import os
import subprocess
import sys

import pytest
import torch

from egr_ms.train import threads


@pytest.mark.parametrize("cores, world, claims, live, cap, expected", [
    (2, 1, {}, set(), None, 2),  # alone: every core
    (16, 2, {}, set(), None, 8),  # torchrun with 2 local ranks: half each
    (16, 2, {11: 8}, {11}, None, 8),  # the second rank: its half is still free
    (2, 1, {11: 2}, {11}, None, 1),  # another run holds both cores: one thread, never none
    (2, 1, {11: 1}, {11}, None, 1),  # another run holds one: the other
    (8, 1, {11: 3, 12: 2}, {11, 12}, None, 2),  # a third of the cores (3 are free)
    (8, 1, {11: 6, 12: 1}, {11, 12}, None, 1),  # what is free (less than a third)
    (16, 1, {11: 16}, {11}, None, 1),  # a newcomer beside a run with every core: 1 until that run rebalances ...
    (16, 1, {11: 1}, {11}, None, 8),  # ... to half, seeing the newcomer's 1 (the newcomer then takes the other half)
    (2, 1, {11: 2, 12: 2}, set(), None, 2),  # runs that are gone hold nothing
    (2, 1, {11: 2, 12: 1}, {12}, None, 1),  # only the live one counts
    (16, 1, {}, set(), 1, 1),  # OMP_NUM_THREADS=1 (the pipeline's runs)
    (3, 2, {}, set(), None, 1),  # 3 cores for 2 ranks: 1 each, not 1.5
])
def test_default_threads_takes_its_share_of_the_free_cores(cores, world, claims, live, cap, expected):
    assert threads.default_threads(cores, world, claims, alive=live.__contains__, cap=cap) == expected


def test_default_threads_rejects_nonsense():
    with pytest.raises(ValueError, match="cores"):
        threads.default_threads(0)
    with pytest.raises(ValueError, match="local_world"):
        threads.default_threads(4, 0)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture
def machine(monkeypatch, tmp_path):
    """A 4-core machine with an empty registry and no OMP_NUM_THREADS / LOCAL_WORLD_SIZE."""
    monkeypatch.setattr(threads, "REGISTRY", tmp_path / "registry")
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield tmp_path / "registry"
    torch.set_num_threads(n)


def test_claims_are_registered_seen_by_other_runs_and_removed(machine):
    # a live run (our parent, the test runner's shell or init) holds 1; a dead one 3 (ignored, tidied)
    other, dead = os.getppid(), _dead_pid()
    machine.mkdir(parents=True)
    (machine / f"{other}.json").write_text(json.dumps({"threads": 1, "start": threads._start_time(other)}))
    (machine / f"{dead}.json").write_text(json.dumps({"threads": 3, "start": None}))
    with threads.claim_threads() as claim:
        assert claim.threads == 2 and torch.get_num_threads() == 2  # 4 cores between 2 live runs
        assert "1 held by 1 other run" in claim.why
        assert json.loads((machine / f"{os.getpid()}.json").read_text())["threads"] == 2
        assert not (machine / f"{dead}.json").exists()
        assert threads.read_claims()[os.getpid()][0] == 2
    assert not (machine / f"{os.getpid()}.json").exists() and torch.get_num_threads() == 1  # released, restored


def test_a_reused_pid_is_not_the_run_that_held_it(machine):
    other = os.getppid()
    machine.mkdir(parents=True)
    (machine / f"{other}.json").write_text(json.dumps({"threads": 4, "start": "not-its-start-time"}))
    with threads.claim_threads() as claim:
        assert claim.threads == 4


def test_a_run_gives_threads_back_when_another_starts_and_takes_them_when_it_ends(machine):
    other = os.getppid()
    with threads.claim_threads() as claim:
        assert claim.threads == 4  # alone
        assert not claim.rebalance(force=True)  # (force: now, not a few seconds later)
        (machine / f"{other}.json").write_text(json.dumps({"threads": 1, "start": threads._start_time(other)}))
        assert not claim.rebalance()  # re-read only every few seconds
        assert claim.rebalance(force=True) and claim.threads == torch.get_num_threads() == 2  # a second run: half
        assert threads.read_claims()[os.getpid()][0] == 2  # the others see it
        (machine / f"{other}.json").unlink()
        assert claim.rebalance(force=True) and claim.threads == torch.get_num_threads() == 4  # alone again
    with threads.claim_threads(3) as claim:  # --threads: as asked, never rebalanced
        (machine / f"{other}.json").write_text(json.dumps({"threads": 4, "start": threads._start_time(other)}))
        assert not claim.rebalance(force=True) and claim.threads == torch.get_num_threads() == 3


def test_local_world_size_omp_cap_and_explicit_threads(machine, monkeypatch):
    monkeypatch.setenv("LOCAL_WORLD_SIZE", "2")
    assert threads.choose_threads()[0] == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    n, why = threads.choose_threads()
    assert n == 1 and "OMP_NUM_THREADS=1" in why
    assert threads.choose_threads(3) == (3, "--threads")  # explicit: as asked
    with pytest.raises(ValueError, match="--threads must be >= 1, got 0"):
        threads.choose_threads(0)
    monkeypatch.setenv("OMP_NUM_THREADS", "two")
    with pytest.raises(ValueError, match="OMP_NUM_THREADS='two'"):
        threads.choose_threads()


def test_cli_refuses_zero_threads(capsys):
    from egr_ms.train.__main__ import main

    with pytest.raises(SystemExit):
        main(["--threads", "0"])
    assert "--threads must be >= 1, got 0" in capsys.readouterr().err
