"""LeRobot export: the dataset loads offline with LeRobot's own class and holds our frames, labels and annotations;
a missing or corrupt demo folder gives a clear error; an export is replaced only with --force."""

import numpy as np
import pytest

from egr_ms import export, layout, sensors
from egr_ms.demos import trajectory as tj
from egr_ms.demos.dataset import state_vector

pytest.importorskip("ledataset", reason="the [lerobot] extra is not installed")

TASK = "EGR-PressButton-v0"
SIZES = {s.name: s.size for s in sensors.SENSORS}  # what the export declares (the sensor registry)


def _episode(rng, steps: int, dart: bool) -> dict:
    n = steps + 1  # observations before each action and after the last
    arrays = dict(
        actions=rng.uniform(-1, 1, (steps, layout.ACTION_DIM)).astype(np.float32),
        obs=dict(agent=dict(qpos=rng.normal(size=(n, 20)).astype(np.float32),
                            gripper_width=rng.uniform(0, 0.08, (n, 2)).astype(np.float32),
                            left_tcp_pose=rng.normal(size=(n, 7)).astype(np.float32),
                            right_tcp_pose=rng.normal(size=(n, 7)).astype(np.float32)),
                 extra=dict(tactile_contact=np.zeros(n, bool), tactile_contact_id=np.full(n, -1, np.int64)),
                 sensor_data={s: dict(rgb=rng.integers(0, 256, (n, *SIZES[s], 3), dtype=np.uint8))
                              for s in layout.SENSORS}),
        evidence=rng.uniform(0, 1, (n, len(layout.SENSORS))).astype(np.float32),
        gate=rng.random(n) > 0.5, segment=np.minimum(np.arange(n) // 3, 1))
    if dart:  # collected with action noise: the labels are the expert's clean commands
        arrays["expert_actions"] = rng.uniform(-1, 1, (steps, layout.ACTION_DIM)).astype(np.float32)
    return arrays


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Two episodes written in our format (no simulator): 5 steps with DART labels, 3 without."""
    root = tmp_path_factory.mktemp("demos")
    rng = np.random.default_rng(0)
    for seed, steps, dart in ((7, 5, True), (8, 3, False)):
        segments = [dict(index=0, name="reach", skill="NAV", start=0, end=3, focal_ids=[40], interaction_ids=[]),
                    dict(index=1, name="press", skill="MAN", start=3, end=steps, focal_ids=[41], interaction_ids=[])]
        tj.write_episode(root / TASK, seed, _episode(rng, steps, dart),
                         dict(instruction=f"press the button {seed}", segments=segments), dict(env_id=TASK))
    return root


def _h5(root, seed):
    return tj.open_h5(tj.episode_paths(root / TASK, seed)[0], seed)


def test_export_loads_offline_in_lerobot_with_our_frames(demos, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    out = tmp_path / "lerobot"
    summary = export.main(["lerobot", "--data", str(demos), "--out", str(out), "--quiet"])
    assert summary["episodes"] == 2 and summary["frames"] == 5 + 3 and summary["fps"] == 20
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lerobot"]  # nothing left of the temporary folder

    ds = export.import_lerobot_dataset()(export.REPO_ID, root=out)
    assert len(ds) == 8 and ds.num_episodes == 2 and ds.fps == 20 and ds.meta.info["codebase_version"] == "v3.0"
    feats = ds.meta.features
    for s in layout.SENSORS:
        assert feats[f"observation.images.{s}"]["dtype"] == "image"
        assert tuple(feats[f"observation.images.{s}"]["shape"]) == (*SIZES[s], 3)
    assert tuple(feats["observation.state"]["shape"]) == (33,) and tuple(feats["action"]["shape"]) == (12,)
    assert feats["action"]["names"][:3] == ["base_x", "base_y", "base_yaw"]
    assert {"evidence", "gate", "segment"} <= set(feats)

    for seed, first, steps in ((7, 0, 5), (8, 5, 3)):
        g = _h5(demos, seed)
        try:
            labels = g["expert_actions" if seed == 7 else "actions"][:]
            state = state_vector(tj.read_tree(g["obs/agent"])).numpy()
            for t in (0, steps - 1):
                x = ds[first + t]
                assert int(x["episode_index"]) == (seed == 8) and int(x["frame_index"]) == t
                np.testing.assert_array_equal(x["action"].numpy(), labels[t])
                np.testing.assert_array_equal(x["observation.state"].numpy(), state[t])
                np.testing.assert_array_equal(x["evidence"].numpy(), g["evidence"][t])
                assert bool(x["gate"]) == bool(g["gate"][t]) and int(x["segment"]) == int(g["segment"][t])
                assert x["task"] == f"press the button {seed}"
                for s in layout.SENSORS:  # PNG is lossless: LeRobot's float CHW image is our uint8 HWC one
                    img = (x[f"observation.images.{s}"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                    np.testing.assert_array_equal(img, g[f"obs/sensor_data/{s}/rgb"][t])
        finally:
            g.file.close()


def test_video_export_writes_one_video_frame_per_step(demos, tmp_path):
    av = pytest.importorskip("av")  # LeRobot's video encoder (a dependency of the extra)
    out = tmp_path / "lerobot"
    export.main(["lerobot", "--data", str(demos), "--out", str(out), "--video", "--quiet"])
    for s in layout.SENSORS:
        (video,) = (out / "videos" / f"observation.images.{s}").rglob("*.mp4")
        with av.open(str(video)) as f:
            frames = [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]
        assert len(frames) == 5 + 3 and frames[0].shape == (*SIZES[s], 3)


def test_bad_data_and_existing_out_give_clear_errors(demos, tmp_path, capsys):
    out = tmp_path / "lerobot"
    with pytest.raises(SystemExit):
        export.main(["lerobot", "--data", str(tmp_path / "nope"), "--out", str(out)])
    assert "no demonstration folder" in capsys.readouterr().err
    export.main(["lerobot", "--data", str(demos), "--out", str(out), "--quiet"])
    with pytest.raises(SystemExit):
        export.main(["lerobot", "--data", str(demos), "--out", str(out), "--quiet"])
    assert "exists; pass --force" in capsys.readouterr().err

    broken = tmp_path / "broken"
    (broken / TASK).mkdir(parents=True)
    for name in ("traj_8.h5", "traj_8.json"):
        (broken / TASK / name).write_bytes((demos / TASK / name).read_bytes())
    (broken / TASK / "traj_8.h5").write_bytes(b"not an hdf5 file")
    with pytest.raises(SystemExit):
        export.main(["lerobot", "--data", str(broken), "--out", str(out), "--force", "--quiet"])
    assert "corrupt or unreadable HDF5 file" in capsys.readouterr().err
    assert export.import_lerobot_dataset()(export.REPO_ID, root=out).num_episodes == 2  # the old export is intact


def test_an_episode_missing_a_dataset_names_the_file_and_the_dataset(tmp_path):
    from egr_ms.demos.dataset import find_episodes, load_episode

    arrays = _episode(np.random.default_rng(1), 3, False)
    del arrays["obs"]["extra"]  # an episode from before the tactile contact ids were recorded
    segments = [dict(index=0, name="reach", skill="NAV", start=0, end=3, focal_ids=[40], interaction_ids=[])]
    tj.write_episode(tmp_path / TASK, 9, arrays, dict(instruction="press", segments=segments), dict(env_id=TASK))
    (found,) = find_episodes(tmp_path)
    with pytest.raises(tj.TrajectoryError, match=r"traj_9.h5 lacks /traj_9/obs/extra/tactile_contact_id \(schema"):
        load_episode(*found)


def test_lerobots_own_class_loads_the_export_in_a_fresh_interpreter(demos, tmp_path):
    """What a user types, in this environment: LeRobot's ``LeRobotDataset`` imported directly in a new Python that
    never imports egr_ms (no shim; scripts/setup.sh makes torchvision importable beside the CPU torch)."""
    import os
    import subprocess
    import sys

    out = tmp_path / "lerobot"
    export.main(["lerobot", "--data", str(demos), "--out", str(out), "--quiet"])
    code = ("import sys; from ledataset.datasets.lerobot_dataset import LeRobotDataset; "
            f"ds = LeRobotDataset({export.REPO_ID!r}, root={str(out)!r}); f = ds[0]; "
            "assert 'egr_ms' not in sys.modules; print(len(ds), tuple(f['observation.images.head'].shape))")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         env=dict(os.environ, HF_HUB_OFFLINE="1"), cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["8", "(3,", "64,", "64)"]
