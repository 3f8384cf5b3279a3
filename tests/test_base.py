"""The pretrained base: built deterministically with its provenance, used only while that provenance holds, and
fine-tuned by every method from its weights, tokenizer and normalisers (egr_ms.train.base)."""

import shutil
from dataclasses import replace

import pytest
import torch

from egr_ms import pipeline
from egr_ms.demos.collect import collect
from egr_ms.envs import TASK_IDS
from egr_ms.policy.config import PolicyConfig
from egr_ms.profiles import PROFILES, PretrainConfig
from egr_ms.train import base, trainer
from egr_ms.train.checkpoint import CheckpointError, load_checkpoint

TINY = PolicyConfig(chunk=8, width=32, expert_width=16, depth=2, n_heads=2, head_dim=16, stem_channels=8)
BASE_RECIPE = trainer.TrainConfig(steps=6, batch_size=4, lr=1e-3, warmup_steps=2, num_workers=0, log_every=1,
                                  ckpt_every=3, policy=TINY)
# the smoke profile at toy size: one pretraining demo per task, a 6-step base, 4 fine-tuning steps
PROFILE = replace(PROFILES["smoke"], pretrain=PretrainConfig(episodes=1, seed=20_000, train=BASE_RECIPE),
                  train=replace(BASE_RECIPE, steps=4, warmup_steps=1, ckpt_every=2, lr=3e-4))

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py


@pytest.fixture(autouse=True)
def _private(monkeypatch, tmp_path):
    """One torch thread per run, a private thread registry, and no published base but the test's own."""
    from egr_ms.train import threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    monkeypatch.setattr(threads, "REGISTRY", tmp_path / "thread_registry")
    monkeypatch.setattr(base, "PUBLISHED", tmp_path / "published")


@pytest.fixture(scope="module")
def pretrain_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("pretrain") / "demos" / "pretrain"
    collect(list(TASK_IDS), episodes=1, seed=20_000, out=out, progress=False)
    return out


def _run_folder(tmp_path, name, pretrain_demos):
    out = tmp_path / name
    shutil.copytree(pretrain_demos, out / "demos" / "pretrain")  # collected once: collection resumes past them
    return out


def test_a_base_built_twice_has_identical_weights_and_records_its_provenance(tmp_path, pretrain_demos):
    ids = []
    for name in ("a", "b"):
        out = _run_folder(tmp_path, name, pretrain_demos)
        record = pipeline.base_of(pipeline.stage_pretrain(out, PROFILE).parent)
        assert record["source"] == "built" and record["steps"] == 6
        ids.append(record["weights"])
    assert ids[0] == ids[1]
    a = load_checkpoint(tmp_path / "a" / "base" / "policy.pt")
    b = load_checkpoint(tmp_path / "b" / "base" / "policy.pt")
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    prov = a["provenance"]
    assert base.provenance_diff(prov, base.provenance(PROFILE)) == []
    assert prov["data"] == dict(episodes=1, seed=20_000, noise=dict(base=0.0, arm=0.0, hold=8))
    assert prov["recipe"]["steps"] == 6 and "num_workers" not in prov["recipe"] and prov["sources"]


def test_a_base_keeps_one_thread_count_whatever_runs_beside_it(tmp_path, pretrain_demos, monkeypatch):
    """The default share of the cores rebalances as other runs come and go, and the thread count changes the sums'
    rounding (a smoke base: 1 thread af50601a, 2 threads af7f001f, rebalanced between them ecc4240d): a base's build
    takes every usable core (OMP_NUM_THREADS caps it), or ``PretrainConfig.threads``, with another run's claim in
    the registry too, and the training CLI's --pretrain does the same."""
    import os

    from egr_ms import profiles
    from egr_ms.train import __main__ as train_cli
    from egr_ms.train import threads

    class Stop(Exception):
        pass

    asked = []

    def fake_train(*args, threads=None, **kwargs):
        asked.append(threads)
        raise Stop

    monkeypatch.setattr(trainer, "train", fake_train)
    threads.REGISTRY.mkdir(parents=True, exist_ok=True)
    (threads.REGISTRY / f"{os.getppid()}.json").write_text('{"threads": 1}')  # a live run holding a core
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    out = _run_folder(tmp_path, "run", pretrain_demos)
    for cap, fixed, want in ((None, None, 4), ("3", None, 3), (None, 2, 2)):
        if cap:
            monkeypatch.setenv("OMP_NUM_THREADS", cap)
        else:
            monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
        profile = replace(PROFILE, pretrain=replace(PROFILE.pretrain, threads=fixed))
        with pytest.raises(Stop):
            pipeline.stage_pretrain(out, profile)
        assert asked[-1] == want
        assert fixed or threads.choose_threads()[0] < want  # the default share: half the cores, beside the claim
    monkeypatch.setattr(profiles, "get_profile", lambda name: PROFILE)
    with pytest.raises(Stop):
        train_cli.main(["--pretrain", "--data", str(pretrain_demos), "--out", str(tmp_path / "cli")])
    assert asked[-1] == 4


def test_a_base_of_other_code_or_recipe_is_refused_and_the_pipeline_rebuilds_it(tmp_path, pretrain_demos,
                                                                                 monkeypatch, capsys):
    out = _run_folder(tmp_path, "run", pretrain_demos)
    pipeline.stage_pretrain(out, PROFILE)
    built = out / "base" / "policy.pt"
    base.publish_base(built, PROFILE.name, base.PUBLISHED)
    published = base.published_path(PROFILE.name)
    assert published.exists() and (base.PUBLISHED / f"{PROFILE.name}.json").exists()
    assert "optimizer" not in load_checkpoint(published)
    # the published base matches: the pipeline uses it and builds nothing
    record = pipeline.base_of(pipeline.stage_pretrain(tmp_path / "fresh", PROFILE).parent)
    assert record["source"] == "published" and record["path"] == str(published)
    assert not (tmp_path / "fresh" / "demos" / "pretrain").exists()
    # a longer recipe: the recorded one no longer matches, with a message naming the difference
    longer = replace(PROFILE, pretrain=replace(PROFILE.pretrain, train=replace(BASE_RECIPE, steps=8)))
    with pytest.raises(CheckpointError, match=r"recipe\.steps: 6 -> 8.*--stages pretrain --force"):
        base.check_provenance(published, longer)
    # other code: the sources' hash differs; the run folder's record is stale, and the stage rebuilds
    monkeypatch.setattr(base, "source_hash", lambda *a, **k: "0123456789abcdef")
    with pytest.raises(CheckpointError, match="sources: '[0-9a-f]{16}' -> '0123456789abcdef'"):
        base.check_provenance(published, PROFILE)
    assert not pipeline._base_current(out, PROFILE)
    record = pipeline.base_of(pipeline.stage_pretrain(out, PROFILE).parent)
    assert record["source"] == "built" and "base passed over" in capsys.readouterr().out
    assert load_checkpoint(built)["provenance"]["sources"] == "0123456789abcdef"


def test_a_base_of_changed_code_is_published_again_only_with_its_attestation(tmp_path, pretrain_demos,
                                                                            monkeypatch, capsys):
    """``publish_base --attest WHY``: a base whose only difference is the source hash takes this checkout's and
    keeps the old one with the evidence; a base of another recipe is still refused."""
    from egr_ms.train import publish_base

    out = _run_folder(tmp_path, "run", pretrain_demos)
    pipeline.stage_pretrain(out, PROFILE)
    built = out / "base" / "policy.pt"
    old = load_checkpoint(built)["provenance"]["sources"]
    monkeypatch.setattr(base, "source_hash", lambda *a, **k: "0123456789abcdef")
    monkeypatch.setattr(publish_base, "get_profile", lambda name: PROFILE)
    with pytest.raises(SystemExit):  # without the attestation: refused, naming the hash
        publish_base.main([str(built)])
    assert "sources:" in capsys.readouterr().err
    publish_base.main([str(built), "--attest", "demos byte-identical"])
    published = load_checkpoint(base.published_path(PROFILE.name))
    assert published["provenance"]["sources"] == "0123456789abcdef"
    assert published["provenance"]["attested"]["built_from_sources"] == old
    assert published["provenance"]["attested"]["why"] == "demos byte-identical"
    base.check_provenance(base.published_path(PROFILE.name), PROFILE)  # now this checkout's
    assert all(torch.equal(published["model"][k], load_checkpoint(built)["model"][k]) for k in published["model"])
    longer = replace(PROFILE, pretrain=replace(PROFILE.pretrain, train=replace(BASE_RECIPE, steps=8)))
    with pytest.raises(CheckpointError, match=r"only a source hash.*recipe\.steps: 6 -> 8"):
        base.attested(load_checkpoint(built), longer, "no")


def test_fine_tuning_starts_from_the_base_and_resume_refuses_another(tmp_path, pretrain_demos):
    ft_data, press = tmp_path / "ft_data", tmp_path / "press"  # one task each (the base's own demos, for speed)
    shutil.copytree(pretrain_demos / "EGR-PushBlock-v0", ft_data / "EGR-PushBlock-v0")
    shutil.copytree(pretrain_demos / "EGR-PressButton-v0", press / "EGR-PressButton-v0")
    base_dir = tmp_path / "base"
    trainer.train(BASE_RECIPE, pretrain_demos, base_dir, progress=False)
    other_dir = tmp_path / "other_base"  # a base of PushBlock alone
    trainer.train(replace(BASE_RECIPE, seed=1), ft_data, other_dir, progress=False)
    b = load_checkpoint(base_dir / "policy.pt")
    cfg = replace(PROFILE.train, method="egr")
    summary = trainer.train(cfg, ft_data, tmp_path / "ft", progress=False, init=base_dir / "policy.pt")
    ft = load_checkpoint(tmp_path / "ft" / "policy.pt")
    assert summary["base"] == ft["base"]["weights"] == base.weights_id(b["model"])
    assert ft["tokenizer"] == b["tokenizer"]  # the base's tokenizer and normalisers, not refitted
    for norm in ("state_norm", "action_norm"):
        assert all(torch.equal(ft[norm][k], b[norm][k]) for k in b[norm])
    # at lr 0 the fine-tune leaves the base's weights as they were: it starts from them
    frozen = trainer.train(replace(cfg, lr=0.0, end_lr=0.0), ft_data, tmp_path / "lr0", progress=False,
                           init=base_dir / "policy.pt")
    w = load_checkpoint(frozen["policy"])["model"]
    assert all(torch.equal(w[k], b["model"][k]) for k in w)
    # a checkpoint fine-tuned from one base cannot resume from another, nor from random weights
    (tmp_path / "ft" / "policy.pt").unlink()
    for init, match in ((other_dir / "policy.pt", "fine-tuned from base [0-9a-f]{16}, this run starts from"),
                        (None, r"this run starts from \(none: random weights\)")):
        with pytest.raises(CheckpointError, match=match):
            trainer.train(cfg, ft_data, tmp_path / "ft", resume=True, progress=False, init=init)
    # a base of another policy config is refused by name
    with pytest.raises(CheckpointError, match="another policy config.*'width': \\(32, 48\\)"):
        trainer.train(replace(cfg, policy=replace(TINY, width=48)), ft_data, tmp_path / "wide",
                      progress=False, init=base_dir / "policy.pt")
    # every colour and arm of a task is in the vocabulary of a base trained on it, drawn or not
    vocab = set(b["tokenizer"]["vocab"])
    assert {"red", "green", "left", "right", "button", "crack"} <= vocab
    # instructions with words the base never read: a base of PushBlock alone cannot fine-tune on PressButton
    with pytest.raises(CheckpointError, match=r"words the base .* never saw: \['button', 'press'\]"):
        trainer.train(cfg, press, tmp_path / "new_words", progress=False, init=other_dir / "policy.pt")


def test_the_cli_finds_the_profiles_base_or_says_how_to_build_one(tmp_path, monkeypatch, capsys):
    from egr_ms.train.__main__ import main

    monkeypatch.chdir(tmp_path)  # no runs/smoke/base here
    with pytest.raises(SystemExit):
        main(["--profile", "smoke", "--egr"])
    err = capsys.readouterr().err
    assert "no base for profile 'smoke'" in err and "--stages pretrain" in err and "--scratch" in err
    with pytest.raises(SystemExit):
        main(["--pretrain", "--moddrop"])
    assert "--pretrain trains the base with the flow loss alone (vanilla), not moddrop" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--profile", "smoke", "--init", str(tmp_path / "nothing.pt")])
    assert "no checkpoint at" in capsys.readouterr().err


def test_the_code_hash_ignores_comments_and_docstrings_only(tmp_path):
    (tmp_path / "m.py").write_text('"""Doc."""\nX = 1  # one\n\n\ndef f():\n    """Doc."""\n    return X\n')
    h = base.source_hash(tmp_path, ("m.py",))
    (tmp_path / "m.py").write_text('"""Other doc."""\n# a comment\nX = 1\n\n\ndef f():\n    return X\n')
    assert base.source_hash(tmp_path, ("m.py",)) == h
    (tmp_path / "m.py").write_text('X = 2\n\n\ndef f():\n    return X\n')
    assert base.source_hash(tmp_path, ("m.py",)) != h


def test_pretraining_seeds_must_stay_apart_from_fine_tuning_and_evaluation():
    with pytest.raises(ValueError, match="pretraining seeds 0..11 overlap the fine-tuning seeds"):
        replace(PROFILE, pretrain=replace(PROFILE.pretrain, seed=0))
    with pytest.raises(ValueError, match="reach the evaluation seeds"):
        replace(PROFILE, pretrain=replace(PROFILE.pretrain, seed=99_995))
    with pytest.raises(ValueError, match="flow loss alone"):
        PretrainConfig(train=replace(BASE_RECIPE, method="egr"))
