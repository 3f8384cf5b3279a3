"""Distractor sets: the built-in ``ood`` set is the benchmark's capsule, ring and cross, built and placed as before;
a set declared outside the package (shapes and colours of its own) is built into a task scene, rendered in its
camera's view beside the task objects, and chosen with ``python -m egr_ms.eval --distractors NAME|module:function``,
whose records name it; resuming with another set is refused."""

import colorsys
import math
import sys

import gymnasium as gym
import numpy as np
import pytest
import sapien
import torch

import egr_ms.envs  # noqa: F401  (registers the tasks)
from egr_ms.demos.benchmark import load_benchmark
from egr_ms.envs import distractors as ds
from egr_ms.envs import fresh_reset, restore, room
from egr_ms.eval import cli, regimes, suite2
from egr_ms.eval.policies import load_policies, untrained_checkpoint
from egr_ms.eval.results import read_jsonl
from egr_ms.policy.config import PolicyConfig

TASK = "EGR-RodCode-v0"
SEGMENT = "EGR-RodCode-v0_s100004_k1"  # a slide along the rod: the right wrist sees the table beside it
TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py

# ------------------------------------------------------------------ a set of one's own, as a user would write it
PINK = (1.0, 0.3, 0.65, 1.0)  # hue 330 degrees and 155 degrees: between every palette colour's hues
SPRING = (0.1, 0.9, 0.55, 1.0)


def cones() -> ds.DistractorSet:
    """A pink stepped cone (three boxes and a ball on top) and a spring-green block, two beside the task objects in
    the right wrist's view (``--distractors test_distractors:cones``)."""
    cone = ds.DistractorActor("cone", PINK, [ds.Part("box", (0.03, 0.03, 0.01), at=(0, 0, 0.01)),
                                             ds.Part("box", (0.02, 0.02, 0.012), at=(0, 0, 0.032)),
                                             ds.Part("box", (0.01, 0.01, 0.012), at=(0, 0, 0.056)),
                                             ds.Part("sphere", (0.008,), at=(0, 0, 0.074))])
    block = ds.DistractorActor("block", SPRING, [ds.Part("box", (0.03, 0.02, 0.025), at=(0, 0, 0.025))])
    return ds.DistractorSet("test_cones", [cone, block], ds.Placement("beside", "right_wrist", count=2),
                            help="a pink stepped cone and a spring-green block (tests)")


CONES = cones()

# The benchmark's placements of the built-in set, computed by the code before distractor sets existed (commit
# 47480d1), poses (x, y, z, qw, qx, qy, qz) of the capsule, ring and cross: RealDistractor's hook on SEGMENT, and
# on episode 100004's first frame "surface" (the RNG's offsets and yaws) and "camera" (head), 3 actors, seed 7
PARKED = [0.0, 0.0, -10.0, 1.0, 0.0, 0.0, 0.0]
BEFORE = {
    "real": [[0.4540373980998993, -0.1640123426914215, 0.5514731407165527, 0.0373079776763916, 0, 0,
              -0.9993038177490234],
             [0.45406389236450195, -0.3020123541355133, 0.5514803528785706, 0.8138450384140015, 0, 0,
              0.5810819268226624], PARKED],
    "surface": [[0.6119927167892456, -0.07319164276123047, 0.5879999995231628, 0.3395642936229706, 0, 0,
                 0.9405828714370728],
                [0.4087707996368408, -0.11239297688007355, 0.5879999995231628, 0.955657422542572, 0, 0,
                 0.2944808304309845],
                [0.5252484679222107, -0.2713770568370819, 0.5879999995231628, 0.8746331334114075, 0, 0,
                 0.48478543758392334]],
    "camera": [[0.735122561454773, 0.21500004827976227, 0.5515480637550354, 0.17269310355186462, 0, 0,
                -0.9849756956100464],
               [0.735122561454773, 0.008000022731721401, 0.5515480637550354, 0.007523541338741779, 0, 0,
                0.9999716877937317],
               [0.7351225018501282, -0.21500001847743988, 0.5515480637550354, 0.7372964024543762, 0, 0,
                0.6755694150924683]]}


@pytest.fixture(scope="module")
def segment():
    return next(s for s in load_benchmark() if s.id == SEGMENT)


def _make(distractors=None):
    kw = {} if distractors is None else {"distractors": distractors}
    return gym.make(TASK, obs_mode="rgb+segmentation", control_mode="pd_ee_delta_pos", **kw)


@pytest.fixture(scope="module")
def default_env():
    env = _make()
    yield env.unwrapped
    env.close()


@pytest.fixture(scope="module")
def cones_env():
    env = _make(f"{__name__}:cones")  # by reference: what a worker process can rebuild on its own
    yield env.unwrapped
    env.close()


def _hue(rgb) -> float:
    return colorsys.rgb_to_hsv(*(float(c) for c in rgb[:3]))[0] * 360


def _hue_gap(a: float, b: float) -> float:
    return min(abs(a - b), 360 - abs(a - b))


def _poses(u) -> list[list[float]]:
    return [a.pose.raw_pose[0].tolist() for a in u.distractors.actors]


# ------------------------------------------------------------------ the built-in set
def test_the_built_in_set_declares_the_benchmarks_capsule_ring_and_cross():
    """The shapes, sizes, colours and placement the scenes built before distractor sets existed, written out."""
    ood = ds.get_distractor_set("ood")
    assert ood is ds.OOD and ds.DEFAULT == "ood" and ds.distractor_set_names()[0] == "ood"
    assert [(a.name, a.color) for a in ood.actors] == [
        ("capsule", (1.0, 0.0, 1.0, 1.0)), ("ring", (0.0, 1.0, 1.0, 1.0)), ("cross", (0.6, 1.0, 0.0, 1.0))]
    up = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)
    assert ood.actors[0].parts == (ds.Part("capsule", (0.025, 0.03), (0.0, 0.0, 0.025), up),)
    ring = [ds.Part("box", (0.008, 0.02, 0.012), (0.045 * math.cos(a), 0.045 * math.sin(a), 0.012),
                    (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))) for a in (2 * math.pi * k / 8 for k in range(8))]
    assert list(ood.actors[1].parts) == ring
    assert ood.actors[2].parts == (ds.Part("box", (0.05, 0.012, 0.03), (0.0, 0.0, 0.03)),
                                   ds.Part("box", (0.012, 0.05, 0.03), (0.0, 0.0, 0.03)))
    assert ood.placement == ds.Placement("beside", "right_wrist", 2)
    # RealDistractor places the env's set as the set declares; the other built-in regimes place none
    assert regimes.get_regime("RealDistractor").scene == regimes.DistractorConfig(None, None, None)
    assert [n for n in regimes.regime_names() if regimes.places_distractors(n)] == ["RealDistractor"]


def test_the_built_in_set_is_built_and_placed_exactly_as_before(default_env, segment):
    u = default_env
    assert u.distractor_set is ds.OOD
    assert [a.name for a in u.distractors.actors] == ["distractor_capsule", "distractor_ring", "distractor_cross"]
    for actor, spec in zip(u.distractors.actors, ds.OOD.actors, strict=True):
        body = actor._objs[0].find_component_by_type(sapien.render.RenderBodyComponent)
        assert len(body.render_shapes) == len(spec.parts)
        assert all(np.allclose(s.material.base_color, spec.color) for s in body.render_shapes)
    restore(u, segment)
    regimes.get_regime("RealDistractor").scene(u, regimes.scene_seed(segment.id))
    np.testing.assert_allclose(_poses(u), BEFORE["real"], atol=1e-5)
    fresh_reset(u, 100004)
    assert _poses(u) == [PARKED] * 3  # a reset parks them
    u.place_distractors("surface", count=3, seed=7)
    np.testing.assert_allclose(_poses(u), BEFORE["surface"], atol=1e-5)
    u.place_distractors("camera", camera="head", count=3, seed=7)
    np.testing.assert_allclose(_poses(u), BEFORE["camera"], atol=1e-5)


# ------------------------------------------------------------------ a set of one's own
def test_declaring_a_set_checks_what_it_declares():
    box = ds.Part("box", (0.01, 0.01, 0.01))
    for make, message in ((lambda: ds.Part("cone", (0.01,)), "unknown distractor part shape 'cone'"),
                          (lambda: ds.Part("box", (0.01, 0.01)), "a box part takes 3 positive size numbers"),
                          (lambda: ds.Part("sphere", (-0.01,)), "a sphere part takes 1 positive"),
                          (lambda: ds.DistractorActor("a b", PINK, [box]), "only letters"),
                          (lambda: ds.DistractorActor("a", (2.0, 0, 0), [box]), "rgb or rgba in \\[0, 1\\]"),
                          (lambda: ds.DistractorActor("a", PINK, []), "give its parts"),
                          (lambda: ds.Placement("ceiling"), "unknown distractor placement 'ceiling'"),
                          (lambda: ds.Placement("beside", "right_wirst"), "did you mean 'right_wrist'"),
                          (lambda: ds.DistractorSet("s", [CONES.actors[0]] * 2), "actor names must differ"),
                          (lambda: ds.DistractorSet("s", CONES.actors, ds.Placement(count=3)),
                           "puts 3 actors, it has 2")):
        with pytest.raises(ValueError, match=message):
            make()
    assert ds.DistractorActor("a", (0.1, 0.2, 0.3), [box]).color == (0.1, 0.2, 0.3, 1.0)
    assert ds.Placement("surface", None).camera is None  # no camera needed on the focal object's support
    assert ds.get_distractor_set(f"{__name__}:cones") == CONES == ds.get_distractor_set(cones)
    assert ds.distractor_set_id(f"{__name__}:cones") == f"{__name__}:cones" == ds.distractor_set_id(cones)
    for ref, message in ((f"{__name__}:nothing", "has no attribute 'nothing'"),
                         (f"{__name__}:PINK", "is a tuple, not a DistractorSet"), ("od", "did you mean 'ood'")):
        with pytest.raises(ValueError, match=message):
            ds.get_distractor_set(ref)
    with pytest.raises(ValueError, match="registered already"):
        ds.register_distractor_set(ds.OOD)
    with pytest.raises(ValueError, match="stays registered"):
        ds.unregister_distractor_set("ood")


def test_a_set_from_outside_is_rendered_in_its_cameras_view_out_of_the_task_objects_way(cones_env, segment):
    u = cones_env
    assert u.distractor_set == CONES
    names = [a.name for a in u.distractors.actors]
    assert names == ["distractor_cone", "distractor_block"]
    scene_actors = set(u.get_state_dict()["actors"])
    assert set(names) <= scene_actors and not any(n.startswith("distractor_capsule") for n in scene_actors)
    obs = restore(u, segment)  # a snapshot saved with the built-in set's actors restores without them
    own = [_hue(c) for c in (PINK, SPRING)]

    def near_own(rgb: torch.Tensor) -> list[int]:
        """Pixels of each of the set's colours in an (H, W, 3) picture: its hue, clearly saturated."""
        hsv = np.array([colorsys.rgb_to_hsv(*p) for p in (rgb.reshape(-1, 3).float() / 255).tolist()])
        return [int(((np.minimum(abs(hsv[:, 0] * 360 - h), 360 - abs(hsv[:, 0] * 360 - h)) < 12)
                     & (hsv[:, 1] > 0.25) & (hsv[:, 2] > 0.2)).sum()) for h in own]

    camera = CONES.placement.camera
    assert near_own(obs["sensor_data"][camera]["rgb"][0]) == [0, 0]  # parked: no such colour in the scene
    regimes.DISTRACTORS(u, regimes.scene_seed(segment.id))  # RealDistractor's hook, placing the env's set
    obs = u.get_obs()
    rgb, seg = obs["sensor_data"][camera]["rgb"][0], obs["sensor_data"][camera]["segmentation"][0, ..., 0]
    assert min(near_own(rgb)) > 30, near_own(rgb)  # both colours, in the chosen camera's picture
    palette = {**room.TRAIN_PALETTE, **room.OOD_PALETTE, "pink": PINK, "spring": SPRING}
    task = [getattr(u, n) for n in (*u.SEGMENTS[segment.index].focal, *u.SEGMENTS[segment.index].interaction)]
    task_boxes = [m.bounds for a in task for m in a.get_collision_meshes(to_world_frame=True)]
    assert task_boxes  # the rod (the code on it is visual only)
    for actor, spec in zip(u.distractors.actors, CONES.actors, strict=True):
        mask = seg == int(actor.per_scene_id[0])
        assert int(mask.sum()) > 30, f"{spec.name} is not in {camera}'s view"
        mean = rgb[mask].float().mean(0) / 255
        nearest = min(palette, key=lambda n: _hue_gap(_hue(palette[n]), _hue(mean)))
        assert palette[nearest] == spec.color, (spec.name, mean, nearest)  # rendered in its own colour
        (lo, hi), = (m.bounds for m in actor.get_collision_meshes(to_world_frame=True))
        assert abs(lo[2] - 0.55) < 0.005, lo  # standing on the table top (0.55 m), not on the rod
        for t_lo, t_hi in task_boxes:  # beside the task objects: their footprints do not overlap
            apart = hi[0] < t_lo[0] or t_hi[0] < lo[0] or hi[1] < t_lo[1] or t_hi[1] < lo[1]
            assert apart, (spec.name, (lo, hi), (t_lo, t_hi))
        code = u.code.pose.p[0]
        assert not (lo[0] <= code[0] <= hi[0] and lo[1] <= code[1] <= hi[1])


def test_the_other_regimes_see_the_same_scene_whatever_the_set(default_env, cones_env, segment):
    """Parked under the floor, another set's actors change nothing the cameras see or the physics does."""
    frames = []
    for u in (default_env, cones_env):
        obs = restore(u, segment)
        for a in segment.actions[:3]:
            obs, *_ = u.step(torch.as_tensor(a)[None])
        frames.append(({c: obs["sensor_data"][c]["rgb"].clone() for c in ("head", "left_wrist", "right_wrist")},
                       u.agent.robot.get_qpos().clone(), u.rod.pose.raw_pose.clone()))
    (a_rgb, a_q, a_rod), (b_rgb, b_q, b_rod) = frames
    assert all(torch.equal(a_rgb[c], b_rgb[c]) for c in a_rgb)
    assert torch.equal(a_q, b_q) and torch.equal(a_rod, b_rod)


# ------------------------------------------------------------------ the eval CLI
@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    return untrained_checkpoint(path, [s.instruction for s in load_benchmark()], policy_config=TINY, perturb=0.05,
                                seed=3)


@pytest.fixture
def cones_module(tmp_path, monkeypatch):
    """The name of a module on the path that registers CONES when imported (what ``--import`` names)."""
    (tmp_path / "my_sets.py").write_text(f"from egr_ms.envs.distractors import register_distractor_set\n"
                                         f"from {__name__} import CONES\n\nregister_distractor_set(CONES)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "my_sets"
    sys.modules.pop("my_sets", None)
    if CONES.name in ds.DISTRACTOR_SETS:
        ds.unregister_distractor_set(CONES.name)


def test_the_cli_places_the_chosen_set_names_it_in_the_records_and_refuses_to_resume_with_another(
        ckpt, benchmark_of, cones_module, tmp_path, capsys):
    bench = benchmark_of([SEGMENT])
    base = ["--ckpt", str(ckpt), "--benchmark", str(bench), "--trials", "1", "--num-envs", "1", "--quiet",
            "--no-report"]

    def err(*args) -> str:
        with pytest.raises(SystemExit) as e:
            cli.main([*base, *args])
        assert e.value.code == 2
        return capsys.readouterr().err

    bad = str(tmp_path / "bad")
    assert "unknown distractor set 'odd' (did you mean 'ood'?); choose from ood" in err(
        "--out", bad, "--distractors", "odd")
    assert f"module {__name__} has no attribute 'nothing'" in err("--out", bad, "--distractors", f"{__name__}:nothing")
    assert "is a tuple, not a DistractorSet" in err("--out", bad, "--distractors", f"{__name__}:PINK")
    assert not (tmp_path / "bad").exists()

    # registered by a module the worker processes never import: Suite 2 sends them the set itself
    out = tmp_path / "cones"
    real = ["--regime", "RealDistractor"]
    summary = cli.main([*base, *real, "--out", str(out), "--import", cones_module, "--distractors", CONES.name,
                        "--vector", "async"])
    assert summary["pairs"] == 1 and summary["suite1_written"] == 1 and summary["suite2_written"] == 1
    s1, s2 = read_jsonl(out / "suite1.jsonl"), read_jsonl(out / "suite2.jsonl")
    assert [r["distractors"] for r in s1 + s2] == [CONES.name] * 2  # the set's identity in the records
    assert "test_cones: a pink stepped cone" in cli.build_parser().format_help()  # --help lists the registered sets

    for suite in ("1", "2"):  # resuming with another set: refused, naming both
        msg = err(*real, "--out", str(out), "--import", cones_module, "--suite", suite)
        assert "holds RealDistractor records made with distractor set 'test_cones', this run places 'ood'" in msg
        assert "resume with --distractors test_cones" in msg
    pol = load_policies([str(ckpt)])
    seg = next(s for s in load_benchmark(bench))
    with pytest.raises(ValueError, match="made with distractor set 'test_cones', this run places 'ood'"):
        suite2.run_suite2(pol, [(seg, "RealDistractor")], suite2.Suite2Config(trials=2, num_envs=1), out,
                          progress=False)
    # a regime that places no distractors resumes with any set (its records cannot mix sets) and names none
    assert cli.main([*base, "--out", str(out), "--regime", "Clean", "--suite", "1"])["suite1_written"] == 1
    clean = next(r for r in read_jsonl(out / "suite1.jsonl") if r["regime"] == "Clean")
    assert "distractors" not in clean

    # the same set by module:function reference: the same numbers, the reference as its identity
    ref = f"{__name__}:cones"
    ds.unregister_distractor_set(CONES.name)
    summary = cli.main([*base, "--out", str(tmp_path / "ref"), "--distractors", ref, "--regime", "RealDistractor",
                        "--suite", "1"])
    (rec,) = read_jsonl(tmp_path / "ref" / "suite1.jsonl")
    assert rec["distractors"] == ref and {k: v for k, v in rec.items() if k != "distractors"} == {
        k: v for k, v in s1[0].items() if k != "distractors"}
    assert rec["mse_full"] == clean["mse_full"] and rec["mse_corrupt"] != rec["mse_full"]  # the actors are seen
