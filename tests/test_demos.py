"""Demonstrations: collection files, resume, the loader, curation filters and segment snapshots."""

import json

import h5py
import numpy as np
import pytest
import torch

from egr_ms import layout
from egr_ms.demos import benchmark, curate
from egr_ms.demos import collect as col
from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import STATE_DIM, DemoDataset

TASK = "EGR-PushBlock-v0"  # NAV + MAN, about 90 steps


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    summary = col.collect([TASK], episodes=2, seed=100, out=out, progress=False)
    return out, summary


def test_collection_writes_maniskill_layout_with_evidence_and_segments(demos):
    out, summary = demos
    assert summary[TASK]["kept"] == 2 and summary[TASK]["failed"] == 0
    assert tj.list_episodes(out / TASK) == [100, 101]
    meta = tj.read_meta(out / TASK / "traj_100.json")
    ep = meta["episodes"][0]
    assert meta["env_info"]["env_id"] == TASK and ep["reset_kwargs"] == {"seed": 100} and ep["success"]
    T = ep["elapsed_steps"]
    with h5py.File(out / TASK / "traj_100.h5") as f:
        g = f["traj_100"]
        assert g["actions"].shape == (T, layout.ACTION_DIM) and g["success"][-1] and not g["success"][:-1].any()
        for s in layout.SENSORS:
            rgb = g[f"obs/sensor_data/{s}/rgb"]
            assert rgb.shape[0] == T + 1 and rgb.chunks[0] == 1  # one chunk per frame: random access
        assert g["evidence"].shape == (T + 1, len(layout.SENSORS)) and g["gate"].shape == (T + 1,)
        assert g["focal_area"].shape == g["inter_area"].shape == (T + 1, 3)
        assert g["env_states/task/segment"].shape == (T + 1, 1)  # (T+1, D) like ManiSkill's own states
        seg = g["segment"][:]
    # segment annotations tile the episode: contiguous, in order, each ending where the next starts
    segs = ep["segments"]
    assert [s["skill"] for s in segs] == ["NAV", "MAN"] and segs[0]["start"] == 0 and segs[-1]["end"] == T
    assert all(a["end"] == b["start"] for a, b in zip(segs, segs[1:], strict=False))
    assert all((seg[s["start"]:s["end"]] == s["index"]).all() for s in segs)
    assert segs[0]["relevant_dims"] == layout.relevant_dims("NAV") and segs[1]["arm"] in ("left", "right")
    assert segs[1]["focal_ids"] and "push" in ep["instruction"]


def test_dataset_yields_observation_chunk_mask_evidence_and_skill(demos):
    out, _ = demos
    ds = DemoDataset(out, horizon=16)
    ep = tj.read_meta(out / TASK / "traj_100.json")["episodes"][0]
    T = ep["elapsed_steps"]
    assert len(ds) == T + tj.read_meta(out / TASK / "traj_101.json")["episodes"][0]["elapsed_steps"]
    last = ds[T - 1]  # the last action of episode 100: one real step, 15 padded
    assert last["seed"] == 100 and last["frame"] == T - 1
    assert last["action_mask"].tolist() == [True] + [False] * 15
    assert torch.equal(last["actions"][1:], last["actions"][:1].expand(15, -1))  # padding repeats the last action
    with h5py.File(out / TASK / "traj_100.h5") as f:
        g = f["traj_100"]
        first = ds[0]
        assert torch.equal(first["actions"], torch.from_numpy(g["actions"][:16]))
        assert torch.equal(first["images"]["head"], torch.from_numpy(g["obs/sensor_data/head/rgb"][0]))
        assert torch.equal(first["evidence"], torch.from_numpy(g["evidence"][0]))
    assert first["state"].shape == (STATE_DIM,) and first["skill"] == 0 and ds[T - 1]["skill"] == 1
    assert set(first["images"]) == set(layout.SENSORS) and first["images"]["tactile"].shape == (32, 32, 3)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, num_workers=1)))  # handles reopen per worker
    assert batch["images"]["left_wrist"].shape == (4, 64, 64, 3) and batch["actions"].shape == (4, 16, 12)
    with pytest.raises(ValueError, match="unknown sensors"):
        DemoDataset(out, sensors=("head", "wrist"))


def test_cached_frames_are_the_same_bytes_as_frames_read_per_sample(demos):
    out, _ = demos
    plain, cached = DemoDataset(out, horizon=16), DemoDataset(out, horizon=16, cache_images=True)
    frames = sum(ep.steps for ep in cached.episodes)
    assert plain.cache_bytes == 0 and cached.cache_bytes == frames * 3 * (3 * 64 * 64 + 32 * 32)
    for k in range(len(plain)):  # every sample, every field
        a, b = plain[k], cached[k]
        assert a.keys() == b.keys()
        for s in layout.SENSORS:
            assert b["images"][s].dtype == torch.uint8 and torch.equal(a["images"][s], b["images"][s])
        for key in a.keys() - {"images"}:
            assert torch.equal(a[key], b[key]) if torch.is_tensor(a[key]) else a[key] == b[key], key
    cached[0]["images"]["head"].fill_(0)  # a caller writing into its sample ...
    assert torch.equal(cached[0]["images"]["head"], plain[0]["images"]["head"])  # ... leaves the cache alone
    picks = list(range(0, len(plain), 7))
    loaded = [next(iter(torch.utils.data.DataLoader(ds, batch_size=len(picks), sampler=picks, num_workers=1)))
              for ds in (plain, cached)]  # forked workers serve the (shared) cache
    assert all(torch.equal(loaded[0]["images"][s], loaded[1]["images"][s]) for s in layout.SENSORS)


def test_resume_after_a_crash_redoes_only_the_unfinished_episode(demos, tmp_path, monkeypatch):
    src, _ = demos
    out = tmp_path / "demos"
    (out / TASK).mkdir(parents=True)
    for suffix in ("h5", "json"):  # episode 100 finished before the "crash"
        (out / TASK / f"traj_100.{suffix}").write_bytes((src / TASK / f"traj_100.{suffix}").read_bytes())
    # the crash: episode 101's h5 was renamed into place but its json never was, and a temporary was left
    (out / TASK / "traj_101.h5").write_bytes(b"half")
    (out / TASK / ".traj_101.tmp999.json").write_text("{")
    mtime = (out / TASK / "traj_100.h5").stat().st_mtime_ns
    summary = col.collect([TASK], episodes=2, seed=100, out=out, progress=False)
    assert summary[TASK]["kept"] == 2 and summary[TASK]["new_frames"] > 0
    assert (out / TASK / "traj_100.h5").stat().st_mtime_ns == mtime  # untouched
    assert not list((out / TASK).glob(".*tmp*"))
    assert (out / TASK / "traj_101.h5").read_bytes() == (src / TASK / "traj_101.h5").read_bytes()  # deterministic
    # a run killed inside an episode leaves nothing of it behind
    calls = {"n": 0}
    real_step = col.EpisodeRecorder.step

    def dying_step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] > 20:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    monkeypatch.setattr(col.EpisodeRecorder, "step", dying_step)
    with pytest.raises(KeyboardInterrupt):
        col.collect([TASK], episodes=3, seed=100, out=out, progress=False)
    assert tj.list_episodes(out / TASK) == [100, 101] and not (out / TASK / "traj_102.h5").exists()


def test_an_episode_does_not_depend_on_what_its_process_ran_before(demos, tmp_path):
    """Seed 101 recorded in a new env equals the fixture's, which ran after seed 100 in the same scene (with a plain
    reset the cup, block and arm drift apart: demos from 1 and 2 collection workers differed)."""
    import gymnasium as gym

    src, _ = demos
    env = gym.make(TASK, obs_mode=col.OBS_MODE, control_mode=col.CONTROL_MODE)
    try:
        assert col.record_episode(env, TASK, 101, tmp_path)["success"]
    finally:
        env.close()
    with h5py.File(src / TASK / "traj_101.h5") as a, h5py.File(tmp_path / "traj_101.h5") as b:
        for key in ("actions", "obs/agent/qpos", "env_states/actors/block", "obs/sensor_data/head/rgb", "evidence"):
            assert np.array_equal(a[f"traj_101/{key}"][()], b[f"traj_101/{key}"][()]), key


def test_failed_episodes_are_counted_not_kept_and_not_retried(demos, tmp_path, monkeypatch):
    calls = []

    def fake_record(env, task_id, seed, task_dir, *args):
        calls.append(seed)
        return dict(success=seed % 2 == 0, frames=10 if seed % 2 == 0 else 0, seconds=0.1)

    monkeypatch.setattr(col, "record_episode", fake_record)
    monkeypatch.setattr(col, "_episode_frames", lambda task_dir, seed: 10)
    monkeypatch.setattr(tj, "list_episodes", lambda d: [s for s in calls if s % 2 == 0])
    monkeypatch.setattr(tj, "read_meta", lambda p: {"env_info": {"env_id": TASK}, "episodes": [{}]})
    summary = col.collect([TASK], episodes=3, seed=0, out=tmp_path, progress=False)
    assert summary[TASK]["kept"] == 3 and summary[TASK]["failed"] == 2 and calls == [0, 1, 2, 3, 4]
    assert json.loads((tmp_path / TASK / "failed.json").read_text()) == {"seeds": [1, 3]}
    col.collect([TASK], episodes=3, seed=0, out=tmp_path, progress=False)
    assert calls == [0, 1, 2, 3, 4]  # nothing re-run


def test_corrupt_or_foreign_files_give_clear_errors(demos, tmp_path):
    src, _ = demos
    d = tmp_path / TASK
    d.mkdir()
    (d / "traj_5.json").write_text("{not json")
    with pytest.raises(tj.TrajectoryError, match="corrupt trajectory metadata"):
        col.collect([TASK], episodes=1, seed=5, out=tmp_path, progress=False)
    (d / "traj_5.json").write_text(json.dumps({"env_info": {}, "episodes": [{}]}))  # ManiSkill's, not ours
    with pytest.raises(tj.TrajectoryError, match="not an egr-ms trajectory"):
        tj.read_meta(d / "traj_5.json")
    meta = json.loads((src / TASK / "traj_100.json").read_text())
    meta["egr_schema"]["version"] = 99
    (d / "traj_5.json").write_text(json.dumps(meta))
    with pytest.raises(tj.TrajectoryError, match="schema version 99"):
        tj.read_meta(d / "traj_5.json")
    (d / "traj_5.h5").write_bytes(b"\x00" * 64)
    with pytest.raises(tj.TrajectoryError, match="corrupt or unreadable HDF5"):
        tj.open_h5(d / "traj_5.h5", 5)
    with pytest.raises(tj.TrajectoryError, match="no demonstration folder"):
        DemoDataset(tmp_path / "missing")


# ------------------------------------------------------------------ curation on synthetic evidence traces
def _trace(T, head, left, right, tactile=0.0, gate=1.0):
    """(T, 4) evidence where each sensor sees the object (E = 0.5) on the given fraction of frames."""
    E = np.zeros((T, 4))
    for m, frac in enumerate((head, left, right, tactile)):
        E[: int(round(frac * T)), m] = 0.5
    G = np.arange(T) < int(round(gate * T))
    return E, G


@pytest.mark.parametrize("kind, fracs, gate, passed, useless", [
    ("MAN", (0.5, 0.0, 1.0), 1.0, 3, [False, True, False, True]),  # the canonical kept MAN segment
    ("MAN", (0.5, 0.30, 1.0), 1.0, 2, [False, False, False, True]),  # both wrists useful: fails Filter 3
    ("MAN", (0.5, 0.0, 0.0), 1.0, 2, [False, True, True, True]),  # both wrists useless: fails Filter 3
    ("MAN", (0.20, 0.0, 1.0), 1.0, 1, [True, True, False, True]),  # head useless (sees it on < 25%): Filter 2
    ("MAN", (0.25, 0.0, 1.0), 1.0, 1, [True, True, False, True]),  # exactly 75% of frames below: useless
    ("MAN", (0.5, 0.0, 1.0), 0.75, 0, [False, True, False, True]),  # gate open on 75% < 80%: Filter 1
    ("NAV", (1.0, 0.0, 0.0), 0.8, 3, [False, True, True, True]),  # gate on exactly 80% passes
    ("NAV", (1.0, 0.5, 0.0), 1.0, 3, [False, False, True, True]),  # one useless wrist is enough for NAV
    ("NAV", (1.0, 0.5, 0.5), 1.0, 2, [False, False, False, True]),
])
def test_filters_on_synthetic_traces(kind, fracs, gate, passed, useless):
    E, G = _trace(20, *fracs, gate=gate)
    got, flags = curate.classify(kind, E, G)
    assert got == passed and flags.tolist() == useless


def test_useless_threshold_is_strictly_below_001_on_75_percent_of_frames():
    E = np.zeros((4, 4))
    E[0, 0] = 0.01  # exactly the threshold counts as seeing it: 3 of 4 frames below -> useless
    E[:2, 1] = 0.0099  # below on every frame
    assert curate.useless_sensors(E).tolist() == [True, True, True, True]
    E[1, 0] = 0.01  # now 2 of 4 below: useful
    assert curate.useless_sensors(E).tolist() == [False, True, True, True]


def test_touch_segments_need_the_pad_on_the_task_and_blind_cameras():
    E, G = _trace(20, 0.0, 0.0, 0.0, tactile=0.1, gate=0.1)  # phi_task only on the feature, at the end
    on = np.ones(20, bool)
    passed, useless = curate.classify("touch", E, G, on)
    assert passed == 2 and useless.tolist() == [True, True, True, False]  # the pad is useful by contact
    assert curate.classify("touch", E, G, np.arange(20) < 15)[0] == 0  # pad on the board 75% < 80%
    E2, _ = _trace(20, 0.0, 0.0, 0.6, tactile=0.1)
    assert curate.classify("touch", E2, G, on)[0] == 1  # a camera sees the focal object: fails T2


def test_funnel_counts_in_the_papers_layout():
    rows = [("NAV", 0), ("NAV", 3), ("MAN", 2), ("MAN", 3), ("MAN", 1), ("touch", 2)]
    counts = curate.funnel(rows)
    assert counts == {"All": [5, 4, 3, 2], "NAV": [2, 1, 1, 1], "MAN": [3, 3, 2, 1], "touch": [1, 1, 1]}
    table = curate.funnel_markdown(counts, tasks=6)
    assert "| After Filter 3 (wrist-camera ablation criterion) | 2 | 1 | 1 |" in table
    assert "| touch segments | 1 | 1 | 1 |" in table


# ------------------------------------------------------------------ benchmark snapshots
def test_benchmark_snapshot_restore_reproduces_the_segments_frames(demos, tmp_path):
    import gymnasium as gym

    src, _ = demos
    built = curate.build(src, tmp_path / "bench")
    segs = benchmark.load_benchmark(tmp_path / "bench")
    assert [s.id for s in segs] == [s.id for s in built["segments"]] and segs
    assert benchmark.benchmark_seeds(tmp_path / "bench") == {TASK: [100, 101]}
    seg = segs[-1]
    assert seg.regimes["Clean"] == [] and set(seg.useful) | set(seg.useless) == set(layout.SENSORS)
    env = gym.make(TASK)
    u = env.unwrapped
    from egr_ms.envs import restore

    obs = restore(u, seg)
    with h5py.File(src / TASK / f"traj_{seg.seed}.h5") as f:
        g = f[f"traj_{seg.seed}"]
        for s in layout.SENSORS:
            assert np.array_equal(obs["sensor_data"][s]["rgb"][0].numpy(), g[f"obs/sensor_data/{s}/rgb"][seg.start])
        assert int(u.segment[0]) == seg.index
        actions = seg.actions
        assert np.array_equal(actions[:3], g["actions"][seg.start: seg.start + 3])
        for k in range(3):  # replaying the demo's actions from the snapshot reproduces its next frames
            obs, *_ = u.step(torch.from_numpy(actions[k])[None])
            rec = g["obs/sensor_data/right_wrist/rgb"][seg.start + k + 1]
            assert np.abs(obs["sensor_data"]["right_wrist"]["rgb"][0].numpy().astype(int) - rec).max() <= 1
    env.close()
    with pytest.raises(FileNotFoundError, match="no benchmark"):
        benchmark.load_benchmark(tmp_path / "nothing")


def test_the_idle_wrist_sees_a_patterned_table_top(demos):
    """A plain table top would make the idle wrist's view constant, and no corruption of it could change a policy:
    the table's cells are what give that useless view structure that correlates with where the robot stands."""
    src, _ = demos
    seed = 100
    meta = tj.read_meta(src / TASK / f"traj_{seed}.json")
    nav, man = meta["episodes"][0]["segments"]
    idle = "left_wrist" if man["arm"] == "right" else "right_wrist"
    with h5py.File(src / TASK / f"traj_{seed}.h5") as f:
        g = f[f"traj_{seed}/obs/sensor_data/{idle}"]
        rgb, seg = g["rgb"][man["start"]], g["segmentation"][man["start"]][..., 0]
    table = seg == nav["focal_ids"][0]
    assert table.mean() > 0.3, "the idle wrist should look at the table top while the other arm works"
    assert rgb[table].astype(float).std(0).mean() > 8.0


def test_the_plain_tables_control_drops_only_the_pattern_and_is_an_env_option():
    import gymnasium as gym
    import sapien

    import egr_ms.envs  # noqa: F401  (registers the tasks)

    def table_shapes(**options) -> tuple[int, dict]:
        env = gym.make(TASK, **options)
        body = env.unwrapped.table._objs[0].find_component_by_type(sapien.render.RenderBodyComponent)
        n, recorded = len(body.render_shapes), env.unwrapped.env_options
        env.close()
        return n, recorded

    patterned, recorded = table_shapes()
    assert recorded == {"base_deadband": 0.0, "plain_tables": False}
    plain, recorded = table_shapes(plain_tables=True)
    assert plain == patterned - 1 and recorded["plain_tables"] is True  # the top, legs and collision shapes stay
    with pytest.raises(ValueError, match="env option plain_tables='yes' must be a bool"):
        gym.make(TASK, plain_tables="yes")


def test_dart_noise_perturbs_the_executed_actions_and_keeps_the_experts_labels(demos, tmp_path):
    """With action noise, ``actions`` (executed) differ from ``expert_actions`` (labels) on the base during NAV and
    on the active arm during MAN only; the loader trains on the labels; replaying ``actions`` from the first
    snapshot reproduces the recorded states; a folder of plain demos refuses a noisy run."""
    import gymnasium as gym

    from egr_ms.demos.dataset import load_episode

    noise = col.ActionNoise(base=0.3, arm=0.3, hold=4)
    summary = col.collect([TASK], episodes=1, seed=100, out=tmp_path, progress=False, noise=noise)
    assert summary[TASK]["kept"] == 1
    meta = tj.read_meta(tmp_path / TASK / "traj_100.json")["episodes"][0]
    assert meta["action_noise"] == dict(base=0.3, arm=0.3, hold=4)
    with h5py.File(tmp_path / TASK / "traj_100.h5") as f:
        g = f["traj_100"]
        executed, labels, seg = g["actions"][:], g["expert_actions"][:], g["segment"][:-1]
        qpos = g["obs/agent/qpos"][:]
        first_state = tj.read_tree(g["env_states"], 0)
    diff = np.abs(executed - labels) > 1e-6
    nav = seg == 0  # PushBlock: 0 drive_to_table (NAV), 1 push (MAN)
    assert diff[nav][:, layout.BASE].mean() > 0.5 and not diff[nav][:, 3:].any()
    assert not diff[~nav][:, layout.BASE].any() and diff[~nav].any()
    assert np.array_equal(load_episode(TASK, 100, tmp_path / TASK / "traj_100.json").actions, labels)
    env = gym.make(TASK, obs_mode="state_dict", control_mode=col.CONTROL_MODE)
    try:
        u = env.unwrapped
        from egr_ms.envs import fresh_reset, state_tensors

        fresh_reset(u, 100)
        u.set_state_dict(state_tensors(first_state))
        for a in executed[:40]:
            u.step(torch.as_tensor(a)[None])
        assert np.allclose(u.agent.get_proprioception()["qpos"][0].numpy(), qpos[40], atol=1e-3)
    finally:
        env.close()
    with pytest.raises(tj.TrajectoryError, match="action noise"):
        col.collect([TASK], episodes=2, seed=100, out=demos[0], progress=False, noise=noise)


def test_dagger_lets_the_policy_drive_its_share_and_keeps_the_experts_labels(demos, tmp_path):
    """With DAgger the policy executes what the coin gives it, in the skills asked for only, and the expert labels
    every step; the episode is deterministic given its seed and records its driver; beta 1 is the plain demo; a
    folder collected with another mixture refuses the run."""
    from egr_ms.demos.dagger import DAgger
    from egr_ms.demos.dataset import load_episode
    from egr_ms.eval.policies import untrained_checkpoint
    from egr_ms.train.base import load_base

    instruction = tj.read_meta(demos[0] / TASK / "traj_100.json")["episodes"][0]["instruction"]
    ckpt = untrained_checkpoint(tmp_path / "policy.pt", [instruction], perturb=0.05)
    dagger = DAgger(str(ckpt), beta=0.5, hold=4, skills=("NAV",))
    runs = []
    for out in (tmp_path / "a", tmp_path / "b"):
        assert col.collect([TASK], episodes=1, seed=100, out=out, progress=False, dagger=dagger)[TASK]["kept"] == 1
        with h5py.File(out / TASK / "traj_100.h5") as f:
            g = f["traj_100"]
            runs.append((g["actions"][:], g["expert_actions"][:], g["segment"][:-1]))
    (executed, labels, seg), (executed_b, labels_b, _) = runs
    assert np.array_equal(executed, executed_b) and np.array_equal(labels, labels_b)
    meta = tj.read_meta(tmp_path / "a" / TASK / "traj_100.json")["episodes"][0]
    drove = np.abs(executed - labels).max(1) > 1e-6
    assert meta["dagger"] == dict(policy_weights=load_base(ckpt)["weights_id"], beta=0.5, hold=4, skills=["NAV"],
                                  policy_steps=int(drove.sum()))
    assert 0 < drove.sum() < (seg == 0).sum() and not drove[seg != 0].any()  # PushBlock: 0 is its NAV segment
    assert np.array_equal(load_episode(TASK, 100, tmp_path / "a" / TASK / "traj_100.json").actions, labels)
    with pytest.raises(tj.TrajectoryError, match="DAgger"):
        col.collect([TASK], episodes=2, seed=100, out=tmp_path / "a", progress=False,
                    dagger=DAgger(str(ckpt), beta=0.25, hold=4, skills=("NAV",)))
    col.collect([TASK], episodes=1, seed=100, out=tmp_path / "expert", progress=False,
                dagger=DAgger(str(ckpt), beta=1.0))
    with h5py.File(tmp_path / "expert" / TASK / "traj_100.h5") as f, h5py.File(demos[0] / TASK / "traj_100.h5") as d:
        assert np.array_equal(f["traj_100/actions"][:], d["traj_100/actions"][:])
    with pytest.raises(ValueError, match="beta"):
        DAgger(str(ckpt), beta=1.5)


def test_touch_demos_show_the_stop_they_end_with(tmp_path, monkeypatch):
    """A touch demo keeps SETTLE_STEPS frames of the expert holding on the feature after its success, counted to
    the slide: the dataset then has stopped slide frames on the feature; a folder of demos recorded with another
    SETTLE_STEPS refuses to be extended."""
    from egr_ms.demos.dataset import load_episode
    from egr_ms.envs.touch_task import SlideToFeatureTask

    task = "EGR-RodCode-v0"
    settle = SlideToFeatureTask.SETTLE_STEPS
    assert settle > 0 and col.settle_steps("EGR-PushBlock-v0") == 0
    col.collect([task], episodes=1, seed=0, out=tmp_path, progress=False)
    meta = tj.read_meta(tmp_path / task / "traj_0.json")["episodes"][0]
    assert meta["settle_steps"] == settle
    ep = load_episode(task, 0, tmp_path / task / "traj_0.json")
    slide = ep.segments[-1]
    assert slide["end"] == ep.steps and (ep.segment[slide["start"]: -1] == len(ep.segments) - 1).all()
    assert ep.segment[-1] == len(ep.segments)  # the final frame is past the last segment, as without settling
    with h5py.File(tmp_path / task / "traj_0.h5") as f:
        success = f["traj_0/success"][:]
    assert success[-settle:].all() and not success[: -settle - 1].any()  # the first success, then the hold
    slide_speed = ep.actions[slide["start"] + 5, layout.RIGHT_ARM][1]
    held = ep.actions[-settle + 2:, layout.RIGHT_ARM][:, 1]  # two frames in: the stop has settled
    assert slide_speed > 0.03 and (np.abs(held) < 0.2 * slide_speed).all()
    assert (ep.evidence[-settle:, layout.SENSORS.index(layout.TACTILE)] > 0.9).all()  # the pad is on the code
    on = ep.pad_on_task[slide["start"]: slide["end"]]  # what EGR's contact gate ablation opens on
    assert not ep.pad_on_task[0] and on.mean() >= 0.8, on.mean()  # T1: the pad is on the rod through the slide
    last = DemoDataset(tmp_path)[len(DemoDataset(tmp_path)) - 1]  # every frame's segment is one of the episode's
    assert last["pad_on_task"].dtype == torch.bool and bool(last["pad_on_task"])
    from egr_ms.demos.dataset import find_episodes, load_actions

    (read,) = [load_actions(*e) for e in find_episodes(tmp_path)]  # Suite 1's constant baseline reads it
    assert read.task == task
    monkeypatch.setattr(SlideToFeatureTask, "SETTLE_STEPS", 0)
    with pytest.raises(tj.TrajectoryError, match="settle frames"):
        col.collect([task], episodes=2, seed=0, out=tmp_path, progress=False)
