"""The touch tasks (board crack, rod code): the pad feels the feature, the cameras' segmentation never sees it."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import egr_ms.envs  # noqa: F401
import egr_ms.envs.tasks.board_crack  # noqa: F401  (registers the env)
import egr_ms.envs.tasks.rod_code  # noqa: F401
from egr_ms import layout
from egr_ms.envs import tactile_refs as tr
from egr_ms.envs.scripted import servo_pad

TASKS = {"EGR-BoardCrack-v0": "board_crack", "EGR-RodCode-v0": "rod_code"}
CAMS = slice(0, len(layout.CAMERAS))  # evidence columns of the cameras
TAC = len(layout.CAMERAS)  # evidence column of the tactile pad
STEP = 0.004  # m of slide per control step (0.08 m/s)


@pytest.fixture(scope="module", params=list(TASKS))
def env(request):
    e = gym.make(request.param)
    yield e
    e.close()


def _record(u, info) -> dict:
    return dict(segment=int(info["segment"][0]), success=bool(info["success"][0]),
                evidence=info["evidence"][0].clone(), focal=info["focal_area"][0].clone(),
                d=float(u.agent.gel_centre()[0, 1] - u.feature_xyz()[0, 1]))


def _targets(u, stop_at: float, settle: int) -> list[torch.Tensor]:
    """Gel targets: down onto the surface beside the feature, a slide along y to ``stop_at`` from it, a hold."""
    press = u.feature_xyz() - torch.tensor([0.0, 0.0, tr.PRESS])
    start = press.clone()
    start[:, 1] = u.agent.gel_centre()[:, 1]  # straight down from rest
    goal = press + torch.tensor([0.0, stop_at, 0.0])
    n = int(np.ceil(float(goal[0, 1] - start[0, 1]) / STEP))
    return [start] * 6 + [start + (goal - start) * min(1.0, (k + 1) / n) for k in range(n)] + [goal] * settle


def _run(env, seed: int, stop_at: float = 0.0, settle: int = 10) -> list[dict]:
    u = env.unwrapped
    env.reset(seed=seed)
    return [_record(u, servo_pad(u, t, 1)[1]) for t in _targets(u, stop_at, settle)]


def test_reset_is_deterministic_per_seed(env):
    u = env.unwrapped
    a, info = env.reset(seed=5)
    vars_a, instr_a = {k: v.clone() for k, v in u.task_vars.items()}, u.instructions
    b, _ = env.reset(seed=5)
    assert all(torch.equal(v, u.task_vars[k]) for k, v in vars_a.items())
    assert torch.equal(a["sensor_data"]["head"]["rgb"], b["sensor_data"]["head"]["rgb"])
    assert u.instructions == instr_a and "stop on it" in instr_a[0]
    assert int(info["segment"][0]) == 0 and not bool(info["success"][0])
    feature = u.feature_xyz().clone()
    env.reset(seed=6)
    assert float((u.feature_xyz() - feature)[0, :2].abs().min()) > 1e-4, (feature, u.feature_xyz())


def test_shipped_references_are_loaded(env):
    refs, bg = env.unwrapped.tactile_references
    assert bg.shape == (32, 32, 3) and bg.dtype == torch.uint8
    assert refs.ndim == 2 and refs.shape[1] == 32 * 32 * 3 and refs.shape[0] >= 10
    assert torch.allclose(refs.norm(dim=-1), torch.ones(len(refs)), atol=1e-3)
    assert [s.touch for s in env.unwrapped.SEGMENTS] == ["sparse", "rich"]


def test_feature_is_felt_not_seen_and_stopping_on_it_succeeds(env):
    recs = _run(env, seed=0)
    sliding = [r for r in recs if r["segment"] == 1]
    assert len(sliding) > 8, [r["segment"] for r in recs]
    focal = torch.stack([r["focal"] for r in sliding])  # (T, 3)
    E = torch.stack([r["evidence"] for r in sliding])  # (T, 4)
    assert float(focal.max()) < 1e-3, focal.amax(0)  # under 0.1% of any camera's pixels
    assert float(E[:, CAMS].max()) < 0.05, E[:, CAMS].amax(0)
    off = torch.tensor([float(r["evidence"][TAC]) for r in sliding if abs(r["d"]) > tr.CLEAR])
    assert len(off) >= 3 and float(off.max()) < 0.3, off
    assert float(recs[-1]["evidence"][TAC]) > 0.7, recs[-1]
    assert recs[-1]["segment"] == 2 and recs[-1]["success"], recs[-1]
    assert abs(recs[-1]["d"]) < 0.002


def test_sliding_over_the_feature_without_stopping_on_it_fails(env):
    recs = _run(env, seed=1, stop_at=0.02, settle=6)  # passes over the feature at 8 cm/s, stops 2 cm past it
    passed = [r for r in recs if abs(r["d"]) < 0.006]
    assert passed, "the slide never crossed the feature"
    assert all(r["segment"] == 1 for r in recs[6:]), [r["segment"] for r in recs]
    assert not any(r["success"] for r in recs)
    assert float(recs[-1]["evidence"][TAC]) < 0.3


def test_snapshot_restores_the_segment(env):
    u = env.unwrapped
    env.reset(seed=2)
    targets = _targets(u, 0.0, 10)
    for t in targets[:6]:  # down onto the surface: touch_down is done
        servo_pad(u, t, 1)
    assert int(u.segment[0]) == 1
    state = u.get_state_dict()
    saved, gel = {k: v.clone() for k, v in u._task_state().items()}, u.agent.gel_centre().clone()
    env.reset(seed=3)  # another episode: other colour, feature place, segment 0
    assert int(u.segment[0]) == 0 and not torch.equal(u.task_vars["color"], saved["var/color"])
    u.set_state_dict(state)
    assert int(u.segment[0]) == 1
    assert all(torch.equal(v, u._task_state()[k]) for k, v in saved.items()), saved
    assert torch.allclose(u.agent.gel_centre(), gel, atol=1e-4)
    records = [_record(u, servo_pad(u, t, 1)[1]) for t in targets[6:]]  # the restored episode goes on
    assert records[0]["segment"] == 1 and records[-1]["segment"] == 2 and records[-1]["success"]


def test_reference_builder_writes_files_that_separate_on_from_off(tmp_path):
    report = tr.main(["--tasks", "board_crack", "--seeds", "0", "--check-seeds", "100", "--out", str(tmp_path)])
    refs, bg = tr.load("board_crack", tmp_path)
    assert refs.shape == (len(tr.REF_DY) * len(tr.REF_DX["board_crack"]), 32 * 32 * 3) and bg.shape == (32, 32, 3)
    shipped, unpressed = (report["board_crack"][k] for k in ("plain-contact background", "unpressed background"))
    assert shipped["on_min"] > 0.7 and shipped["near_mean"] > 0.7 and shipped["off_max"] < 0.3, shipped
    assert unpressed["off_max"] > 0.3, unpressed  # why the signatures are taken relative to the plain contact


def test_distractors_beside_a_touch_feature_are_refused_with_the_reason(env):
    u = env.unwrapped
    env.reset(seed=0)
    u.segment[:] = [k for k, s in enumerate(u.SEGMENTS) if s.name != "approach"][-1]  # the slide
    with pytest.raises(ValueError, match="no collision mesh; use where='camera'"):
        u.place_distractors("surface", seed=0)
    u.place_distractors("beside", camera="right_wrist", seed=0)  # the placement the benchmark's RealDistractor uses
    # beside the slide: RodCode's right wrist sees the table beside the rod; BoardCrack's sees nothing but its board,
    # so the actors go into the head's view there (on the board they stopped the expert's slide)
    from egr_ms.demos.benchmark import load_benchmark
    from egr_ms.envs import restore

    restore(u, next(sg for sg in load_benchmark() if sg.task == u.spec.id and sg.kind == "touch"))  # a slide's start
    u.place_distractors("beside", camera="right_wrist", seed=0)
    ids = {int(a.per_scene_id[0]) for a in u.distractors.actors[:2]}
    obs = u.get_obs()
    seen = {c: set(np.unique(obs["sensor_data"][c]["segmentation"].numpy()).tolist()) for c in ("head", "right_wrist")}
    task_ids = torch.cat([u._current(u._focal_ids), u._current(u._inter_ids)], -1)
    _, avoided = u._camera_surface_points("right_wrist", torch.tensor([0.1, 0.9]), exclude=task_ids)
    if u.spec.id == "EGR-RodCode-v0":
        assert bool(avoided[0]) and seen["right_wrist"] & ids
    else:
        assert not bool(avoided[0]) and seen["head"] & ids and not seen["right_wrist"] & ids
