"""Plug-ins from outside the package: corruption operators (salt-and-pepper noise, stateless; a frozen frame,
stateful) through Suite 1, Suite 2 and ``--operator module:function``, an evaluation regime (every sensor but the
head camera) through Suite 1, Suite 2 and ``python -m egr_ms.eval --import``, and a toy training method through the
registry and ``python -m egr_ms.train``'s flags."""

import sys
from dataclasses import replace
from itertools import pairwise

import pytest
import torch
from conftest import PRESS  # the press_bench fixture's segments

from egr_ms import layout
from egr_ms.demos.benchmark import load_benchmark
from egr_ms.eval import cli, regimes, suite1, suite2
from egr_ms.eval.policies import load_policies, method_name, untrained_checkpoint
from egr_ms.eval.results import read_jsonl
from egr_ms.policy import corruption, methods
from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.model import flow_target
from egr_ms.policy.objective import MethodLoss, flow_pass
from egr_ms.policy.runner import PolicyRunner
from egr_ms.train.base import weights_id
from egr_ms.train.checkpoint import load_checkpoint

TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


# ------------------------------------------------------------------ the plug-ins, as a user would write them
def salt_pepper(images: torch.Tensor, generator: torch.Generator, p: float = 0.2) -> torch.Tensor:
    """Each pixel (all its channels) becomes white (1) or black (-1) with probability p."""
    b, _, h, w = images.shape
    hit = torch.rand(b, 1, h, w, generator=generator) < p
    white = torch.rand(b, 1, h, w, generator=generator) < 0.5
    return torch.where(hit, torch.where(white, 1.0, -1.0), images).to(images.dtype)


class FrozenFrame:
    """A camera whose stream froze: every frame of a sequence shows the sequence's first frame."""

    made = 0  # instances made by fresh(): one per (sequence, sensor)

    def __init__(self):
        self.first: torch.Tensor | None = None

    def fresh(self) -> "FrozenFrame":
        FrozenFrame.made += 1
        return FrozenFrame()

    def __call__(self, images: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        if self.first is None:
            self.first = images[:1].clone()
        return self.first.expand_as(images).clone()


frozen_frame = FrozenFrame()  # what ``--operator test_plugins:frozen_frame`` would name


def all_but_head(seg) -> list[str]:
    """HeadOnly: the policy keeps only its head camera (a segment's stored labels are not needed for that)."""
    return [s for s in layout.SENSORS if s != "head"]


HEAD_ONLY = regimes.Regime("HeadOnly", regimes.KINDS, all_but_head, help="every sensor but the head camera")


def toy_loss(policy, batch, cfg, generator, **_) -> MethodLoss:
    """Flow matching plus 0.1 x the velocity's mean absolute error."""
    f = flow_pass(policy, batch, generator)
    l1 = (f.v - flow_target(batch["actions"], f.noise)).abs()[batch["action_mask"]].mean()
    return MethodLoss(f, [0.1 * l1], {"L_l1": l1.item()})


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    segs = load_benchmark()
    path = untrained_checkpoint(tmp_path_factory.mktemp("ckpt") / "policy.pt", [s.instruction for s in segs],
                                policy_config=TINY, perturb=0.05)
    return load_policies([str(path)])


@pytest.fixture(scope="module")
def segments(press_bench):
    segs = {s.id: s for s in load_benchmark(press_bench)}
    return [segs[i] for i in PRESS]


@pytest.fixture
def spy(monkeypatch):
    """Every batch of views a suite's policy calls receive: [{sensor: (B, 3, H, W)}]."""
    calls = []

    def wrap(module):
        real = module.predict_rows

        def recording(runner, images, *args, **kw):
            calls.append({s: v.clone() for s, v in images.items()})
            return real(runner, images, *args, **kw)

        monkeypatch.setattr(module, "predict_rows", recording)

    wrap(suite1)
    wrap(suite2)
    return calls


# ------------------------------------------------------------------ operators
def test_operator_references_resolve_or_say_what_is_wrong():
    assert corruption.get_operator(f"{__name__}:salt_pepper") is salt_pepper
    assert corruption.operator_id(salt_pepper) == corruption.operator_id(f"{__name__}:salt_pepper") \
        == f"{__name__}:salt_pepper"
    assert corruption.operator_id("egr_ms.policy.corruption:gaussian_blur") == "blur"  # a registered one keeps its name
    for ref, message in (("no_such_module_xyz:f", "no module named 'no_such_module_xyz'"),
                         ("egr_ms.policy.corruption:nothing", "has no attribute 'nothing'"),
                         ("egr_ms.policy.corruption:TRAIN_SPEC", "is a RectangleSpec, not a callable"),
                         ("blurr", "did you mean 'blur'")):
        with pytest.raises(ValueError, match=message):
            corruption.get_operator(ref)
    with pytest.raises(ValueError, match="did you mean 'erase'"):
        suite2.Suite2Config(operator="erse")  # before any env starts


def test_registered_operator_and_stateful_state_per_call():
    corruption.register_operator("salt_pepper", salt_pepper)
    try:
        views = {"head": torch.zeros(3, 3, 8, 8), "tactile": torch.zeros(3, 3, 4, 4)}
        out = corruption.OPERATORS["salt_pepper"](views["head"], torch.Generator().manual_seed(0))
        assert set(out.unique().tolist()) == {-1.0, 0.0, 1.0}
        assert corruption.operator_id(salt_pepper) == "salt_pepper"
        with pytest.raises(ValueError, match="registered already"):
            corruption.register_operator("salt_pepper", salt_pepper)
    finally:
        del corruption.OPERATORS["salt_pepper"]
    from egr_ms.eval import regimes

    frames = torch.arange(3.0)[:, None, None, None].expand(3, 3, 8, 8) / 3  # three distinct frames
    mask = torch.tensor([True, False])
    out = regimes.corrupt_views({"head": frames, "tactile": frames[:, :, :4, :4]}, mask, ["head", "tactile"],
                                torch.Generator(), operator=frozen_frame)
    assert all(torch.equal(out["head"][t], frames[0]) for t in range(3)) and torch.equal(out["tactile"],
                                                                                           frames[:, :, :4, :4])


def test_salt_pepper_from_the_cli_and_the_api_writes_the_same_suite1_records(policies, press_bench, segments,
                                                                            tmp_path, spy, capsys):
    base = ["--ckpt", policies[0].path, "--benchmark", str(press_bench), "--regime", "UsefulOnly", "--suite", "1",
            "--segments", "1", "--no-report", "--quiet"]
    for ref, message in (("no_such_module_xyz:salt", "no module named 'no_such_module_xyz'"),
                         (f"{__name__}:nothing", "has no attribute 'nothing'"),
                         (f"{__name__}:TINY", "not a callable")):
        with pytest.raises(SystemExit) as e:
            cli.main([*base, "--out", str(tmp_path / "bad"), "--operator", ref])
        assert e.value.code == 2 and message in capsys.readouterr().err
    cli.main([*base, "--out", str(tmp_path / "cli"), "--operator", f"{__name__}:salt_pepper"])
    (rec,) = read_jsonl(tmp_path / "cli" / "suite1.jsonl")
    seg = next(s for s in segments if s.id == rec["segment"])
    spy.clear()
    api = suite1.run_suite1(policies, [(seg, "UsefulOnly")], tmp_path / "api", progress=False, operator=salt_pepper)
    assert api == [rec] and rec["operator"] == f"{__name__}:salt_pepper"  # the same identity and numbers either way
    assert rec["mse_corrupt"] != rec["mse_full"]
    full, corrupted = spy  # the full pass, then the corrupted one: the segment's frames in one call each
    for s in rec["corrupted"]:  # about a fifth of the pixels black or white, the others untouched
        hit = (corrupted[s] != full[s]).any(1)
        assert 0.1 < hit.float().mean() < 0.3
        assert set(corrupted[s].permute(0, 2, 3, 1)[hit].unique().tolist()) <= {-1.0, 1.0}
    with pytest.raises(ValueError, match="other settings"):  # resuming with another operator
        suite1.run_suite1(policies, [(seg, "UsefulOnly")], tmp_path / "cli", progress=False, operator="erase")


def test_frozen_frame_in_suite1_shows_the_segments_first_frame(policies, segments, tmp_path, spy):
    seg = segments[0]
    (rec,) = suite1.run_suite1(policies, [(seg, "UsefulOnly")], tmp_path, progress=False, operator=frozen_frame)
    assert rec["operator"] == f"{__name__}:FrozenFrame" and rec["mse_corrupt"] != rec["mse_full"]
    full, corrupted = spy
    for s in rec["corrupted"]:
        assert all(torch.equal(corrupted[s][t], full[s][0]) for t in range(seg.length)), s
    assert any(not torch.equal(full[s][t], full[s][0]) for s in rec["corrupted"] for t in range(seg.length))


def test_frozen_frame_in_suite2_freezes_each_trial_on_its_own_first_frame(policies, segments, tmp_path, spy):
    made = FrozenFrame.made
    cfg = suite2.Suite2Config(trials=1, num_envs=1, vector="sync", operator=frozen_frame)
    recs = suite2.run_suite2(policies, [(s, "UsefulOnly") for s in segments], cfg, tmp_path, progress=False)
    assert len(recs) == 2 and {r["operator"] for r in recs} == {f"{__name__}:FrozenFrame"}
    assert FrozenFrame.made - made == 2 * 4  # a fresh operator per trial and sensor
    assert len(spy) > 2  # several policy calls per trial, one trial after the other
    changes = {s: sum(not torch.equal(a[s], b[s]) for a, b in pairwise(spy)) for s in recs[0]["corrupted"]}
    assert max(changes.values()) == 1, changes  # frozen within each trial; the second trial froze its own frame
    with pytest.raises(ValueError, match="other settings"):
        suite2.run_suite2(policies, [(segments[0], "UsefulOnly")], suite2.Suite2Config(trials=1, num_envs=1),
                          tmp_path, progress=False)


def test_salt_pepper_suite2_is_deterministic_given_the_seed(policies, segments, tmp_path):
    cfg = suite2.Suite2Config(trials=1, stride=8, num_envs=1, vector="sync", operator=salt_pepper)
    runs = [suite2.run_suite2(policies, [(segments[1], "UsefulOnly")], cfg, tmp_path / str(k), progress=False)
            for k in range(2)]
    assert runs[0] == runs[1] and runs[0][0]["operator"] == f"{__name__}:salt_pepper"


# ------------------------------------------------------------------ a regime
@pytest.fixture
def head_only_module(tmp_path, monkeypatch):
    """The name of a module on the path that registers HEAD_ONLY when imported (what ``--import`` names)."""
    (tmp_path / "my_regimes.py").write_text(f"from egr_ms.eval.regimes import register_regime\n"
                                            f"from {__name__} import HEAD_ONLY\n\nregister_regime(HEAD_ONLY)\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "my_regimes"
    sys.modules.pop("my_regimes", None)
    if "HeadOnly" in regimes.REGIMES:
        regimes.unregister_regime("HeadOnly")


def test_a_regime_registered_outside_the_package_runs_on_the_shipped_benchmark_from_the_api_and_the_cli(
        policies, head_only_module, tmp_path, spy, capsys):
    (seg,) = cli.first_per_kind(load_benchmark(kinds=("MAN",)), 1)  # the one the CLI picks below
    assert "HeadOnly" not in seg.regimes  # curated before the regime existed, and not curated again
    regimes.register_regime(HEAD_ONLY)
    s1 = suite1.run_suite1(policies, [(seg, "HeadOnly")], tmp_path / "api", progress=False)
    cfg = suite2.Suite2Config(trials=1, num_envs=1, vector="sync")
    s2 = suite2.run_suite2(policies, [(seg, "HeadOnly")], cfg, tmp_path / "api", progress=False)
    others = ["left_wrist", "right_wrist", "tactile"]
    assert s1[0]["corrupted"] == s2[0]["corrupted"] == others and s1[0]["mse_corrupt"] != s1[0]["mse_full"]
    full, corrupted = spy[:2]  # Suite 1: the full pass, then the corrupted one
    assert torch.equal(corrupted["head"], full["head"]) and not any(torch.equal(corrupted[s], full[s]) for s in others)
    first = spy[2]  # Suite 2's first policy call: the segment's first frame again, restored in a rebuilt scene
    assert torch.equal(first["head"][0], full["head"][0]) and not any(torch.equal(first[s][0], full[s][0])
                                                                      for s in others)
    regimes.unregister_regime("HeadOnly")
    base = ["--ckpt", policies[0].path, "--regime", "HeadOnly", "--kinds", "MAN", "--segments", "1", "--trials", "1",
            "--num-envs", "1", "--vector", "sync", "--quiet"]
    with pytest.raises(SystemExit) as e:  # not registered in this process: a did-you-mean error, no env started
        cli.main([*base, "--out", str(tmp_path / "unknown")])
    assert e.value.code == 2 and "unknown regime 'HeadOnly'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="--import no_such_module_xyz: No module named 'no_such_module_xyz'"):
        cli.main([*base, "--out", str(tmp_path / "unknown"), "--import", "no_such_module_xyz"])
    summary = cli.main([*base, "--out", str(tmp_path / "cli"), "--import", head_only_module])
    assert summary["pairs"] == 1 and regimes.get_regime("HeadOnly") is HEAD_ONLY
    assert read_jsonl(tmp_path / "cli" / "suite1.jsonl") == s1 and read_jsonl(tmp_path / "cli" / "suite2.jsonl") == s2
    assert "| MAN / HeadOnly" in (tmp_path / "cli" / "report.md").read_text()  # the report has its panels


# ------------------------------------------------------------------ a method
def test_every_registered_method_resolves_and_its_flags_train_it_under_its_name():
    from egr_ms.profiles import PROFILES, RUNNABLE_METHODS, STUDY_METHODS
    from egr_ms.train.__main__ import parse_config

    assert list(STUDY_METHODS) == ["vanilla", "moddrop", "egr", "augment", "egr_uniform", "egr_contact"]  # the runs
    assert list(RUNNABLE_METHODS) == [*STUDY_METHODS, "egr_x10"]  # on request only
    assert methods.method_order(STUDY_METHODS) == ["vanilla", "moddrop", "augment", "egr_uniform", "egr_contact",
                                                   "egr"]
    assert methods.step_cost("egr_contact") == methods.step_cost("egr") > methods.step_cost("vanilla") == 1.0
    assert replace(PROFILES["quick"], methods=("egr_x10",), train=replace(
        PROFILES["quick"].train, seed=3)).runs == {"egr_x10_seed3": "egr_x10"}
    with pytest.raises(ValueError, match="unknown method 'egr_x100'"):
        replace(PROFILES["quick"], methods=("egr_x100",))
    for name, flags in RUNNABLE_METHODS.items():
        m = methods.get_method(name)
        assert callable(methods.get_method(m.trains or name).resolve_loss())
        _, cfg, _, out = parse_config([*flags, "--profile", "smoke"])
        assert cfg.method == (m.trains or name) and out == f"runs/smoke/train/{name}"
        # the ablations train what their names say, written out here rather than read back from the registry
        config = {"vanilla": "NoneType", "moddrop": "ModDropConfig", "augment": "AugmentConfig"}.get(name, "EGRConfig")
        assert type(cfg.method_config).__name__ == config, name  # each method its own settings
        if config == "EGRConfig":
            gating, gate = dict(egr_uniform=("uniform", "evidence"), egr_contact=("evidence", "contact")).get(
                name, ("evidence", "evidence"))
            assert (cfg.method_config.gating, cfg.method_config.gate) == (gating, gate), name
            lambdas = (2.0, 1.0) if name == "egr_x10" else (0.2, 0.1)  # the paper's, or ten times them
            assert (cfg.method_config.lambda_inv, cfg.method_config.lambda_suff) == lambdas, name


@pytest.fixture
def toy_method():
    m = methods.register_method(methods.Method("toy_l1", toy_loss, "toy L1", ("--toy-l1",),
                                               help="flow matching + 0.1 L1"))
    yield m
    methods.unregister_method(m.name)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from egr_ms.demos.collect import collect

    out = tmp_path_factory.mktemp("plugin_demos")
    collect(["EGR-PressButton-v0"], episodes=1, seed=400, out=out, progress=False)
    return out


# the README's "a method" example, as a user's module would hold it
L1_MODULE = '''
from dataclasses import dataclass

from egr_ms.choices import param
from egr_ms.policy.methods import Method, register_method
from egr_ms.policy.objective import MethodLoss, flow_pass
from egr_ms.policy.model import flow_target


@dataclass(frozen=True)
class L1Config:
    weight: float = param(0.1, "weight of the L1 term")


def l1_loss(policy, batch, cfg, generator, **_):
    f = flow_pass(policy, batch, generator)
    l1 = (f.v - flow_target(batch["actions"], f.noise)).abs()[batch["action_mask"]].mean()
    return MethodLoss(f, terms=[cfg.weight * l1], metrics={"L_l1": l1.item()})


register_method(Method("l1", l1_loss, display="L1 flow", flags=("--l1",), config=L1Config))
'''


def test_a_method_registered_outside_the_package_trains_from_the_cli(toy_method, demos, tmp_path, monkeypatch):
    """A user's module registers a method with its own config: ``--import`` it, its flag selects it, its field is a
    flag of its own, the checkpoint stores the setting, its metric is a column of metrics.csv and a panel of the
    training curves."""
    import csv

    from PIL import Image

    from egr_ms.analysis.tables import training_curves
    from egr_ms.train import threads
    from egr_ms.train.__main__ import main
    from egr_ms.train.trainer import TrainConfig

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setattr(threads, "REGISTRY", tmp_path / "thread_registry")
    (tmp_path / "user_methods_l1.py").write_text(L1_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    small = ["--profile", "smoke", "--steps", "2", "--batch-size", "4", "--num-workers", "0", "--data", str(demos)]
    base = main(["--pretrain", *small, "--out", str(tmp_path / "base")])
    try:
        l1 = main(["--import", "user_methods_l1", "--l1", "--l1.weight", "0.3", *small, "--out", str(tmp_path / "l1"),
                   "--init", base["policy"]])
        assert l1["method"] == "l1" and l1["loss"] == pytest.approx(l1["L_flow"] + 0.3 * l1["L_l1"], rel=1e-5)
        assert load_checkpoint(l1["policy"])["train_config"]["method_config"] == {"weight": 0.3}
        with open(tmp_path / "l1" / "metrics.csv", newline="") as f:
            header = next(csv.reader(f))
        assert header[:4] == ["step", "loss", "L_flow", "L_l1"] and "L_inv" not in header
        png = training_curves(tmp_path / "curves.png", {"l1": tmp_path / "l1" / "metrics.csv"})
        assert Image.open(png).size[0] == round(3 * 3.2 * 120)  # panels L_flow, L_l1, lr
    finally:
        methods.METHODS.pop("l1", None)
    summary = main(["--toy-l1", *small, "--out", str(tmp_path / "run"), "--init", base["policy"]])
    assert summary["method"] == "toy_l1" and summary["steps"] == 2
    assert summary["base"] == weights_id(load_checkpoint(base["policy"])["model"])  # fine-tuned from the base
    assert summary["loss"] == pytest.approx(summary["L_flow"] + 0.1 * summary["L_l1"], rel=1e-5)
    assert "L_inv" not in summary  # a method logs only the terms it has
    runner = PolicyRunner.load(summary["policy"])
    assert runner.method == "toy_l1" and method_name(runner) == "toy_l1"
    assert methods.method_order(["egr", "toy_l1", "vanilla", "other"]) == ["vanilla", "toy_l1", "other", "egr"]
    with pytest.raises(ValueError, match="flag --toy-l1 of method again already selects toy_l1"):
        methods.register_method(methods.Method("again", toy_loss, "again", ("--toy-l1",)))
    methods.unregister_method("toy_l1")
    with pytest.raises(ValueError, match="unknown method 'toy_l1'"):
        TrainConfig(method="toy_l1")
    methods.register_method(toy_method)  # for the fixture's teardown


def test_train_cli_import_errors_name_the_module(capsys):
    from egr_ms.train.__main__ import main

    with pytest.raises(SystemExit, match="--import no_such_module_xyz: No module named 'no_such_module_xyz'"):
        main(["--import", "no_such_module_xyz", "--egr"])
