"""The inference object (egr_ms.policy.runner): select_action's action queue, reset, and its input checks."""

import pytest
import torch

from egr_ms.demos.dataset import STATE_DIM
from egr_ms.eval.policies import untrained_checkpoint
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.runner import PolicyRunner

TINY = PolicyConfig(chunk=6, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return untrained_checkpoint(tmp_path_factory.mktemp("runner") / "policy.pt", ["push the block"],
                                policy_config=TINY, perturb=0.05)


def observation(b: int = 2, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    images = {s: torch.randint(0, 256, (b, *hw, 3), dtype=torch.uint8, generator=g)
              for s, hw in zip(TINY.sensors, TINY.image_sizes, strict=True)}
    return dict(images=images, state=torch.randn(b, STATE_DIM, generator=g), instruction="push the block")


def counting(runner: PolicyRunner) -> list:
    """Count the runner's chunk predictions."""
    calls, predict = [], runner.predict
    runner.predict = lambda *a, **k: calls.append(1) or predict(*a, **k)
    return calls


def test_select_action_pops_the_predicted_chunk_then_replans(ckpt):
    runner = PolicyRunner.load(ckpt, n_action_steps=4)
    obs = observation()
    chunk = runner.predict(obs["images"], obs["state"], [obs["instruction"]] * 2,
                           generator=torch.Generator().manual_seed(7))  # (2, 6, 12)
    calls = counting(runner)
    first = runner.select_action(obs, generator=torch.Generator().manual_seed(7))
    assert first.shape == (2, 12) and torch.equal(first, chunk[:, 0])
    rest = [runner.select_action(observation(seed=1)) for _ in range(3)]  # from the queue: new frames unused
    assert torch.equal(torch.stack(rest, 1), chunk[:, 1:4]) and len(calls) == 1
    runner.select_action(obs)  # 4 actions executed: a new chunk
    assert len(calls) == 2


def test_reset_empties_the_queue(ckpt):
    runner = PolicyRunner.load(ckpt)  # n_action_steps: the whole chunk
    assert runner.n_action_steps == TINY.chunk
    calls = counting(runner)
    runner.select_action(observation())
    runner.select_action(observation())
    assert len(calls) == 1
    runner.reset()
    again = runner.select_action(observation(), generator=torch.Generator().manual_seed(3))
    assert len(calls) == 2
    obs = observation()
    assert torch.equal(again, runner.predict(obs["images"], obs["state"], ["push the block"] * 2,
                                             generator=torch.Generator().manual_seed(3))[:, 0])


def test_select_action_names_bad_input(ckpt):
    runner = PolicyRunner.load(ckpt)
    obs = observation()
    with pytest.raises(KeyError, match="lacks \\['instruction'\\]"):
        runner.select_action({k: v for k, v in obs.items() if k != "instruction"})
    with pytest.raises(ValueError, match="state must be batched"):
        runner.select_action({**obs, "state": obs["state"][0]})
    runner.select_action(obs)
    with pytest.raises(ValueError, match="call reset\\(\\) when the batch changes"):
        runner.select_action(observation(b=3))
    with pytest.raises(ValueError, match="n_action_steps must be in 1..6"):
        PolicyRunner.load(ckpt, n_action_steps=7)
