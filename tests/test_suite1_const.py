"""Suite 1's targets stop at the segment's end, and its constant baseline (the mean training chunk per segment type):
hand-computed masks, means, fallback and MSEs, the CLI's --train-data wiring, and the report's n/a for old records."""

import json
import logging
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from egr_ms.analysis import report
from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import STATE_DIM, EpisodeActions
from egr_ms.eval import baselines, cli, suite1
from egr_ms.eval.policies import Policy, untrained_checkpoint
from egr_ms.eval.results import read_jsonl
from egr_ms.policy.config import PolicyConfig

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py

TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
PRESS = "EGR-PressButton-v0_s100000_k1"  # the 13-frame press segment: its last 7 frames' chunks reach release


# ------------------------------------------------------------------ masking at the segment's end
class ZeroRunner:
    """A stand-in policy that always predicts zeros: its MSE is the mean squared target over the scored steps."""

    def __init__(self, chunk: int, action_dim: int = 12):
        self.cfg = SimpleNamespace(chunk=chunk, action_dim=action_dim)
        self.sensors = ("head",)
        self.train_config = {}  # the runner interface's training config: no seed to report

    def predict(self, images, state, instructions, noise=None):
        return torch.zeros(state.shape[0], self.cfg.chunk, self.cfg.action_dim)


def _segment(length: int, stored: int, dims=(0, 1)):
    """A segment whose stored actions run ``stored - length`` steps past its end; action t is t + 1 in every dim."""
    actions = np.repeat(np.arange(1.0, stored + 1)[:, None], 12, axis=1)
    return SimpleNamespace(id="seg", task="T", name="press", kind="MAN", phase="approach", skill="MAN", length=length,
                           actions=actions,
                           relevant_dims=list(dims), regimes={"Clean": []})


def _evaluate(seg, chunk: int, const=None) -> dict:
    views = {"head": torch.zeros(seg.length, 3, 2, 2)}
    clean = dict(instruction="x", state=torch.zeros(seg.length, STATE_DIM))
    pol = Policy("zero", "zero.pt", "id0", ZeroRunner(chunk))
    (rec,) = suite1._evaluate(pol, seg, clean, views, {"Clean": (views, clean["state"])}, ["Clean"], const=const)
    return rec


def test_target_chunks_stop_at_the_segment_end():
    gt, mask = suite1.target_chunks(np.arange(1.0, 6.0)[:, None], frames=3, chunk=4, end=3)
    assert mask.tolist() == [[True, True, True, False], [True, True, False, False], [True, False, False, False]]
    assert gt[..., 0].tolist() == [[1, 2, 3, 0], [2, 3, 0, 0], [3, 0, 0, 0]]  # 4 and 5 (next segment) never used


def test_a_chunk_crossing_the_segment_end_scores_only_in_segment_steps():
    # L = 3 frames, 5 stored actions (2 of the next segment), chunk 4; zero predictions, targets 1, 2, 3 inside
    rec = _evaluate(_segment(length=3, stored=5), chunk=4)
    # frame 0: steps 0..2 (1 + 4 + 9) / 3; frame 1: steps 0..1 (4 + 9) / 2; frame 2: step 0, 9
    assert rec["mse_full"] == pytest.approx((14 / 3 + 13 / 2 + 9) / 3)
    assert rec["scored_steps"] == 3 + 2 + 1
    assert rec["mse_corrupt"] == rec["mse_full"] and rec["mse_const"] is None


def test_mse_const_is_the_constant_chunk_against_the_masked_targets():
    seg = _segment(length=3, stored=5)
    c = torch.tensor([1.0, 2.0, 3.0, 100.0, 100.0, 100.0])[:, None].repeat(1, 12)  # longer than the chunk: sliced
    rec = _evaluate(seg, chunk=4, const={("T", "press"): c})
    # frame 0: targets 1, 2, 3 vs 1, 2, 3 -> 0; frame 1: 2, 3 vs 1, 2 -> 1; frame 2: 3 vs 1 -> 4; step 3 never counts
    assert rec["mse_const"] == pytest.approx((0 + 1 + 4) / 3)
    assert _evaluate(seg, chunk=4, const={("T", "other"): c})["mse_const"] is None  # no such training frames
    with pytest.raises(ValueError, match="has 2 chunk steps, the policy needs 4"):
        _evaluate(seg, chunk=4, const={("T", "press"): c[:2]})


# ------------------------------------------------------------------ the constant chunks
def _ep(task, actions, segments):
    return EpisodeActions(task, 0, np.asarray(actions, dtype=np.float64), segments)


def test_constant_chunks_hand_computed_with_fallback():
    a = [[1.0, 10.0], [3.0, 30.0], [5.0, 50.0], [7.0, 70.0], [9.0, 90.0]]
    eps = [_ep("T", a, [dict(name="reach", start=0, end=2), dict(name="grasp", start=2, end=5)]),
           _ep("T", [[2.0, 20.0], [4.0, 40.0]],
               [dict(name="reach", start=0, end=1), dict(name="grasp", start=1, end=2)]),
           _ep("U", [[100.0, 0.0]], [dict(name="reach", start=0, end=1), dict(name="empty", start=1, end=1)])]
    c = baselines.constant_chunks(eps, chunk=3)
    assert set(c) == {("T", "reach"), ("T", "grasp"), ("U", "reach")}  # a 0-frame segment has no frames
    # T/reach frames: ep0 t=0 (1, 3 | end 2), t=1 (3 | ), ep1 t=0 (2 | end 1)
    #   step 0: mean(1, 3, 2) = 2; step 1: 3 (only ep0 t=0 reaches it); step 2: nobody -> mean(1, 3, 2, 3) = 2.25
    assert c["T", "reach"][:, 0].tolist() == pytest.approx([2.0, 3.0, 2.25])
    assert c["T", "reach"][:, 1].tolist() == pytest.approx([20.0, 30.0, 22.5])
    # T/grasp frames: ep0 t=2..4 (5, 7, 9 | end 5), ep1 t=1 (4 | end 2)
    #   step 0: mean(5, 7, 9, 4) = 6.25; step 1: mean(7, 9) = 8; step 2: 9
    assert c["T", "grasp"][:, 0].tolist() == pytest.approx([6.25, 8.0, 9.0])
    assert c["U", "reach"].tolist() == [[100.0, 0.0]] * 3  # one entry: the fallback everywhere
    assert c["T", "reach"].dtype == torch.float32 and c["T", "reach"].shape == (3, 2)


def test_constant_chunks_equal_the_brute_force_masked_mean_and_nest_across_chunks():
    rng = np.random.default_rng(0)
    eps = [_ep("T", rng.normal(size=(n, 3)), [dict(name="a", start=0, end=n - 4), dict(name="b", start=n - 4, end=n)])
           for n in (7, 9, 12)]
    const = baselines.constant_chunks(eps, chunk=6)
    for name in ("a", "b"):
        gts, masks = zip(*(suite1.target_chunks(ep.actions[s["start"]:], s["end"] - s["start"], 6,
                                                end=s["end"] - s["start"])
                           for ep in eps for s in ep.segments if s["name"] == name), strict=True)
        gt, m = torch.cat(gts).double(), torch.cat(masks)
        cnt = m.sum(0)
        expected = (gt * m[..., None]).sum(0) / cnt.clamp_min(1)[:, None]
        expected[cnt == 0] = (gt * m[..., None]).sum((0, 1)) / m.sum()  # b has 4 frames: steps 4, 5 fall back
        assert torch.allclose(const["T", name].double(), expected, atol=1e-6)
    short = baselines.constant_chunks(eps, chunk=3)
    assert all(torch.allclose(short[k], const[k][:3]) for k in const)  # one table serves every chunk


def test_constant_chunks_name_a_segment_outside_its_episode():
    with pytest.raises(ValueError, match="spans frames 0..4, outside the episode's 2 actions"):
        baselines.constant_chunks([_ep("T", np.zeros((2, 1)), [dict(name="a", start=0, end=4)])], chunk=2)


# ------------------------------------------------------------------ reading the training demos
def _write_demos(root, task: str, episodes: list[tuple[np.ndarray, list[dict]]]) -> None:
    for seed, (actions, segments) in enumerate(episodes):
        tj.write_episode(root / task, seed, {"actions": actions}, dict(instruction="x", segments=segments),
                         dict(env_id=task))


def test_training_demos_load_without_the_simulator(tmp_path):
    _write_demos(tmp_path, "EGR-PressButton-v0",
                 [(np.full((4, 12), 0.5, np.float32), [dict(name="press", start=0, end=4)])])
    code = ("import sys; from egr_ms.eval import baselines; c = baselines.train_constants(sys.argv[1], 2); "
            "assert 'mani_skill' not in sys.modules and 'sapien' not in sys.modules, 'simulator imported'; "
            "print(sorted(c), c['EGR-PressButton-v0', 'press'][:, 0].tolist())")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[('EGR-PressButton-v0', 'press')] [0.5, 0.5]"
    # an episode collected with action noise: the labels (expert_actions) count, not the executed actions
    push = "EGR-PushBlock-v0"
    tj.write_episode(tmp_path / push, 0, {"actions": np.ones((2, 12)), "expert_actions": np.zeros((2, 12))},
                     dict(instruction="x", segments=[dict(name="push", start=0, end=2)]), dict(env_id=push))
    assert baselines.train_constants(tmp_path, 2, [push])[push, "push"].abs().max() == 0
    # a task id is checked against the tasks the folder holds
    with pytest.raises(tj.TrajectoryError, match="no episodes under .* for tasks \\['EGR-PushBlok-v0'\\]: unknown "
                       "task 'EGR-PushBlok-v0' \\(did you mean 'EGR-PushBlock-v0'\\?\\); choose from EGR-PressButton"):
        baselines.train_constants(tmp_path, 2, ["EGR-PushBlok-v0"])
    (tmp_path / "EGR-CrossRoom-v0").mkdir()  # a task folder without finished episodes
    with pytest.raises(tj.TrajectoryError, match="no episodes under .* for tasks \\['EGR-CrossRoom-v0'\\] "
                       "\\(the training demos for the constant baseline\\)"):
        baselines.train_constants(tmp_path, 2, ["EGR-CrossRoom-v0"])
    with pytest.raises(tj.TrajectoryError, match="no demonstration folder"):
        baselines.train_constants(tmp_path / "nope", 2)


# ------------------------------------------------------------------ the CLI end to end
@pytest.fixture(scope="module")
def press_bench(benchmark_of):
    """A benchmark folder holding one press segment of the shipped benchmark."""
    return benchmark_of([PRESS])  # conftest.py


def test_cli_writes_mse_const_from_train_data_or_null(press_bench, tmp_path, caplog, capsys):
    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.train.checkpoint import load_checkpoint, save_checkpoint

    (seg,) = load_benchmark(press_bench)
    demos = tmp_path / "demos"
    # training "press" segments of actions 0.5 (every dim): the constant is 0.5 at every step
    _write_demos(demos, seg.task, [(np.full((6, 12), 0.5, np.float32), [dict(name="press", start=1, end=5)])])
    bare = untrained_checkpoint(tmp_path / "bare.pt", [seg.instruction], method="vanilla", policy_config=TINY)
    trained = tmp_path / "trained.pt"  # the same weights, but it knows its training folder
    save_checkpoint(trained, **{k: v for k, v in load_checkpoint(bare).items() if k != "format"}, data=str(demos))
    base = ["--benchmark", str(press_bench), "--regime", "Clean", "--suite", "1", "--quiet", "--no-report"]
    with caplog.at_level(logging.WARNING):
        summary = cli.main(["--ckpt", f"bare={bare}", "--ckpt", f"own={trained}", *base, "--out", str(tmp_path / "a")])
    assert summary["suite1_written"] == 2
    recs = {r["method"]: r for r in read_jsonl(tmp_path / "a" / "suite1.jsonl")}
    # hand computation straight from the stored actions: frame t scores steps t + h < length on the MAN dims
    a = seg.actions
    per_frame = [np.mean([(0.5 - a[t + h, d]) ** 2 for h in range(8) if t + h < seg.length for d in seg.relevant_dims])
                 for t in range(seg.length)]
    assert recs["own"]["mse_const"] == pytest.approx(float(np.mean(per_frame)), rel=1e-5)
    assert recs["bare"]["mse_const"] is None and "no constant baseline" in caplog.text
    in_segment = sum(min(8, seg.length - t) for t in range(seg.length))  # chunk 8, masked at the segment's end
    assert recs["own"]["scored_steps"] == recs["bare"]["scored_steps"] == in_segment
    assert recs["own"]["mse_full"] == recs["bare"]["mse_full"] > 0  # same weights, same noise
    # --train-data overrides the checkpoints' own (an explicit folder without episodes is an error that names it)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit) as e:
        cli.main(["--ckpt", str(bare), *base, "--train-data", str(empty), "--out", str(tmp_path / "b")])
    assert e.value.code == 2 and f"no episodes under {empty}" in capsys.readouterr().err
    # records scored before the mask (no scored_steps) are not resumed into
    old = {k: v for k, v in recs["bare"].items() if k not in ("scored_steps", "mse_const")}
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "suite1.jsonl").write_text(json.dumps(old) + "\n")
    with pytest.raises(SystemExit):
        cli.main(["--ckpt", f"bare={bare}", *base, "--train-data", str(demos), "--out", str(tmp_path / "c")])
    assert "run past the segment's end" in capsys.readouterr().err


# ------------------------------------------------------------------ report
def test_report_puts_mse_const_beside_mse_full_and_old_records_read_na(tmp_path):
    full = [0.10, 0.20, 0.30, 0.40]
    const = {"vanilla": [0.15, 0.10, 0.35, None], "egr": [None] * 4}  # egr: an older run without mse_const
    for m in ("vanilla", "egr"):
        recs = [dict(suite=1, ckpt_id=f"id_{m}", ckpt=f"{m}.pt", method=m, segment=f"man{i}", kind="MAN",
                     regime="Clean", mse_full=full[i], mse_corrupt=full[i], **({} if m == "egr" else
                                                                                {"mse_const": const[m][i]}))
                for i in range(4)]
        (tmp_path / m).mkdir()
        (tmp_path / m / "suite1.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    md = report.render([tmp_path / "vanilla", tmp_path / "egr"], tmp_path / "rep")["md"].read_text()
    assert "## Suite 1 Clean against the constant baseline" in md
    rows = {tuple(r[:2]): r for r in ([c.strip() for c in line.strip().strip("|").split(" | ")]
                                      for line in md.splitlines() if line.startswith("| MAN / Clean"))}
    # vanilla: Full over 4 segments; Const over the 3 with a value, mean(0.15, 0.10, 0.35) = 0.2; beats it on 2 of 3
    assert rows["MAN / Clean", "vanilla"][2:] == ["4", "0.2500 ± 0.0645", "3", "0.2000 ± 0.0764", "2/3 (67%)"]
    assert rows["MAN / Clean", "egr"][2:] == ["4", "0.2500 ± 0.0645", "0", "n/a", "n/a"]
    assert r"\label{tab:suite1-const}" in (tmp_path / "rep" / "report.tex").read_text()


def test_pipeline_eval_passes_its_training_demos(tmp_path, monkeypatch):
    from egr_ms import pipeline
    from egr_ms.profiles import PROFILES

    seen = {}
    monkeypatch.setattr(pipeline, "_run_methods", lambda out, profile, stage, command, finish=None: seen.update(
        {stage: command("egr")}))
    (tmp_path / "demos" / "train").mkdir(parents=True)
    pipeline.stage_eval(tmp_path, PROFILES["smoke"])
    pipeline.stage_probe(tmp_path, PROFILES["smoke"])
    for stage in ("eval", "probe"):
        argv = seen[stage]
        assert argv[argv.index("--train-data") + 1] == str(tmp_path / "demos" / "train")
