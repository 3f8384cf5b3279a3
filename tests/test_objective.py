"""EGR objective: hinges, gate, the importance-sampled estimator, and the efficient training loss."""

import math

import pytest
import torch

from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.corruption import training_erasure
from egr_ms.policy.methods import trainable_names, training_loss
from egr_ms.policy.model import (
    FlowPolicy,
    RMSNorm,
    flow_target,
    images_to_float,
    interpolate,
    masked_mse,
    randn,
    sample_time,
)
from egr_ms.policy.objective import (
    AugmentConfig,
    EGRConfig,
    ModDropConfig,
    corrupted_velocity,
    full_sum,
    hinge_weights,
    importance_sampled,
    regulariser_weights,
    sample_sensor,
    sample_sensor_subset,
)

CFG = PolicyConfig(sensors=("head", "left_wrist", "tactile"), image_sizes=((16, 16), (16, 16), (8, 8)), patch=8,
                   stem_channels=8, vocab_size=8, max_lang_len=3, state_dim=3, action_dim=2, chunk=4, width=32,
                   expert_width=16, depth=2, n_heads=2, head_dim=8, mlp_ratio=2)


def make_batch(b: int, g: torch.Generator, cfg: PolicyConfig) -> dict:
    """Random images, language and state (as in test_policy.py); actions a fixed function of the state."""
    state = torch.randn(b, cfg.state_dim, generator=g)
    actions = 0.5 * state[:, None, :2] + 0.2 * torch.arange(float(cfg.chunk))[None, :, None] * state[:, None, 2:3]
    images = {s: torch.randint(0, 256, (b, *hw, 3), generator=g, dtype=torch.uint8)
              for s, hw in zip(cfg.sensors, cfg.image_sizes, strict=True)}
    lang_mask = torch.ones(b, cfg.max_lang_len, dtype=torch.bool)
    lang_mask[:, -1] = False
    lang = torch.randint(2, cfg.vocab_size, (b, cfg.max_lang_len), generator=g) * lang_mask
    return {"images": images, "state": state, "lang_tokens": lang, "lang_mask": lang_mask, "actions": actions,
            "action_mask": torch.ones(b, cfg.chunk, dtype=torch.bool)}


def egr_batch(seed: int = 0, b: int = 6) -> dict:
    g = torch.Generator().manual_seed(seed)
    batch = make_batch(b, g, CFG)
    batch["action_mask"][0, 3:] = False  # a padded chunk step
    # rows: useless tactile + strong head; ambiguous everywhere (W = 0); gated out; ...
    batch["evidence"] = torch.tensor([[1.0, 0.05, 0.0], [0.3, 0.35, 0.4], [1.0, 0.0, 0.0],
                                      [0.9, 0.6, 0.1], [0.0, 1.0, 0.15], [0.25, 0.45, 0.3]])[:b]
    batch["gate"] = torch.tensor([True, True, False, True, True, True])[:b]
    return batch


def policy() -> FlowPolicy:
    """A tiny policy whose zero-initialised adaRMS gates are opened, so the prefix reaches the velocity."""
    torch.manual_seed(0)
    pol = FlowPolicy(CFG)
    g = torch.Generator().manual_seed(123)
    with torch.no_grad():
        for m in pol.modules():
            if isinstance(m, RMSNorm) and m.mod is not None:
                m.mod.weight.copy_(0.3 * torch.randn(m.mod.weight.shape, generator=g))
                m.mod.bias.copy_(0.5 + 0.3 * torch.randn(m.mod.bias.shape, generator=g))
    return pol


@pytest.mark.parametrize("evidence, encoded", [
    ([1.0, 0.3, 0.3], [("left_wrist",), ("tactile",)]),  # suff on head: every other sensor is corrupted
    ([0.3, 0.0, 0.3], [("left_wrist",)]),  # inv on left_wrist: only it is corrupted
])
def test_passes_corrupt_the_right_sensors(evidence, encoded, monkeypatch):
    pol = policy()
    batch = egr_batch(b=1)
    batch["evidence"], batch["gate"] = torch.tensor([evidence]), torch.tensor([True])
    calls = []
    embed = pol.embed_sensors
    monkeypatch.setattr(pol, "embed_sensors", lambda images: calls.append(tuple(images)) or embed(images))
    _, m = training_loss(pol, batch, "egr", EGRConfig(), torch.Generator().manual_seed(0))
    assert calls[0] == CFG.sensors and calls[1:] == encoded  # the clean pass, then only corrupted sensors
    assert m["corrupted_passes"] == 1


def test_hinge_weights_match_definition():
    E = torch.rand(1000, generator=torch.Generator().manual_seed(0))
    for lo, hi in ((0.2, 0.5), (0.1, 0.7)):
        w_inv, w_suff = hinge_weights(E, lo, hi)
        for e, a, b in zip(E.tolist(), w_inv.tolist(), w_suff.tolist(), strict=True):
            assert a == pytest.approx(max(0.0, (lo - e) / lo), abs=1e-6)
            assert b == pytest.approx(max(0.0, (e - hi) / (1 - hi)), abs=1e-6)
    w_inv, w_suff = hinge_weights(torch.tensor([0.0, 0.2, 0.5, 1.0]))
    assert w_inv.tolist() == [1.0, 0.0, 0.0, 0.0] and w_suff.tolist() == [0.0, 0.0, 0.0, 1.0]
    assert not ((w_inv > 0) & (w_suff > 0)).any()


def test_gate_and_uniform_gating():
    E = torch.tensor([[0.0, 1.0], [0.1, 0.8]])
    G = torch.tensor([True, False])
    w_inv, w_suff = regulariser_weights(E, G, EGRConfig())
    assert w_inv.tolist() == [[1.0, 0.0], [0.0, 0.0]]
    assert w_suff.tolist() == [[0.0, 1.0], [0.0, 0.0]]
    w_inv, w_suff = regulariser_weights(E, G, EGRConfig(gating="uniform"))
    assert w_inv.tolist() == w_suff.tolist() == [[1.0, 1.0], [0.0, 0.0]]
    w_inv, _ = regulariser_weights(E, G, EGRConfig(use_global_gate=False))
    assert w_inv[1].tolist() == pytest.approx([0.5, 0.0])
    with pytest.raises(ValueError, match="gating"):
        EGRConfig(gating="random")
    with pytest.raises(ValueError, match="tau"):
        EGRConfig(tau_low=0.6)
    assert (EGRConfig().lambda_inv, EGRConfig().lambda_suff, EGRConfig().tau_low, EGRConfig().tau_high) == (
        0.2, 0.1, 0.2, 0.5)


def test_sample_sensor_proportional_and_uniform_fallback():
    n = 40_000
    w = torch.tensor([[0.0, 1.0, 3.0], [0.0, 0.0, 0.0]]).repeat(n, 1)
    idx, W = sample_sensor(w, torch.Generator().manual_seed(0))
    assert W[:2].tolist() == [4.0, 0.0]
    freq_a = torch.bincount(idx[0::2], minlength=3) / n
    freq_b = torch.bincount(idx[1::2], minlength=3) / n
    assert freq_a[0] == 0 and abs(freq_a[2].item() - 0.75) < 0.01  # p = w / W, never a zero-weight sensor
    assert torch.allclose(freq_b, torch.full((3,), 1 / 3), atol=0.01)  # W = 0: uniform
    with pytest.raises(ValueError):
        sample_sensor(-w)


def test_importance_sampled_estimator_is_unbiased():
    g = torch.Generator().manual_seed(0)
    b, m, n = 6, 4, 50_000
    w = torch.rand(b, m, generator=g) * (torch.rand(b, m, generator=g) > 0.4)
    w[2] = 0.0  # a sample where no sensor is active
    table = torch.rand(b, m, generator=g) * 3

    def pair_loss(rows, sensors):
        return table[rows % b, sensors]

    exact = full_sum(w, pair_loss)
    assert torch.allclose(exact, (w * table).sum(1))
    assert torch.allclose(full_sum(w, pair_loss, skip_zero=False), exact)
    est = importance_sampled(w.repeat(n, 1), pair_loss, g).view(n, b)  # n independent draws per sample
    W = w.sum(1)
    p = torch.where(W[:, None] > 0, w / W.clamp_min(1e-12)[:, None], 0.0)
    var = (W**2 * (p * table**2).sum(1) - exact**2).clamp_min(0)  # variance of one draw
    se = (var / n).sqrt()
    # Tolerance: 4 standard errors of the mean of n draws (plus float slack), per sample.
    assert torch.all((est.mean(0) - exact).abs() <= 4 * se + 1e-5), (est.mean(0), exact, se)
    assert est[:, 2].abs().max() == 0  # W = 0 contributes exactly 0
    # The same check catches the estimator without its W correction (biased by the factor W).
    biased = est / W.clamp_min(1e-12)
    assert not torch.all((biased.mean(0) - exact).abs() <= 4 * se + 1e-5)


def test_moddrop_never_drops_every_sensor():
    g = torch.Generator().manual_seed(0)
    for p in (0.25, 0.9):
        drop = sample_sensor_subset(20_000, 4, p, g)
        assert not drop.all(1).any()
        assert abs(drop.float().mean().item() - (p - p**4 / 4)) < 0.01
    assert not sample_sensor_subset(100, 4, 0.0, g).any()
    with pytest.raises(ValueError):
        ModDropConfig(p=1.0)


@pytest.mark.parametrize("pattern", [[[True, False, False], [False, True, True]], [[False, False, True]] * 2])
def test_reencoding_only_corrupted_sensors_matches_reencoding_all(pattern):
    pol = policy()
    batch = egr_batch()
    g = torch.Generator().manual_seed(3)
    images = images_to_float(batch["images"])
    corrupted = {s: -x for s, x in images.items()}
    tokens = pol.embed_sensors(images)
    x_t, t = torch.randn(6, 4, 2, generator=g), torch.rand(6, generator=g)
    rows, pattern = torch.tensor([4, 1]), torch.tensor(pattern)
    fast = corrupted_velocity(pol, batch, tokens, corrupted, pattern, rows, x_t, t)
    ref = corrupted_velocity(pol, batch, tokens, corrupted, pattern, rows, x_t, t, reencode_all=True, clean=images)
    assert torch.allclose(fast, ref, atol=1e-5)
    clean_v = pol.velocity(pol.embed_prefix(tokens, None, batch["lang_tokens"], batch["lang_mask"], batch["state"]),
                           x_t, t)[rows]
    assert not torch.allclose(fast, clean_v, atol=1e-3)  # the corruption did reach the velocity


@pytest.mark.parametrize("estimator", ["is", "full"])
def test_skipping_zero_weight_rows_and_reencoding_change_nothing(estimator):
    cfg = EGRConfig(estimator=estimator)
    pol = policy()
    batch = egr_batch()
    runs = {}
    for skip, reencode_all in ((True, False), (False, False), (True, True)):
        loss, metrics = training_loss(pol, batch, "egr", cfg, torch.Generator().manual_seed(7), skip_zero=skip,
                                      reencode_all=reencode_all)
        grads = torch.autograd.grad(loss, [pol.encoder.features[0].weight, pol.expert[0].kv.weight])
        runs[skip, reencode_all] = (loss, metrics, grads)
    (l1, m1, g1), (l2, m2, g2), (l3, _, g3) = runs.values()
    assert m1["L_inv"] > 0 and m1["L_suff"] > 0
    assert torch.allclose(l1, l2, atol=1e-6) and torch.allclose(l1, l3, atol=1e-6)
    for a, b, c in zip(g1, g2, g3, strict=True):
        assert torch.allclose(a, b, atol=1e-6) and torch.allclose(a, c, atol=1e-6)
    assert m1["corrupted_rows"] < m2["corrupted_rows"]  # rows were skipped ...
    assert m2["corrupted_rows"] == (12 if estimator == "is" else 36)  # ... the unskipped run did all of them


def test_training_loss_metrics_and_methods():
    pol = policy()
    batch = egr_batch()
    for method in trainable_names():  # each with its own config's defaults
        loss, metrics = training_loss(pol, batch, method, None, torch.Generator().manual_seed(0))
        assert torch.isfinite(loss) and metrics["loss"] == pytest.approx(loss.item())
        if method == "egr":
            assert {"L_flow", "L_inv", "L_suff", "corrupted_passes", "corrupted_rows"} <= set(metrics)
        else:  # a method logs the metrics it has, no zero columns for EGR's
            assert set(metrics) == {"L_flow", "loss"}, method
    loss, m = training_loss(pol, batch, "egr", EGRConfig(), torch.Generator().manual_seed(0))
    E, G = batch["evidence"], batch["gate"]
    assert m["corrupted_passes"] == 1  # both terms' rows in one pass
    assert m["inv_active"] == pytest.approx(((E < 0.2) & G[:, None]).float().mean().item())
    assert m["suff_active"] == pytest.approx(((E > 0.5) & G[:, None]).float().mean().item())
    assert m["loss"] == pytest.approx(m["L_flow"] + 0.2 * m["L_inv"] + 0.1 * m["L_suff"], rel=1e-5)
    # rows with W > 0 after the gate: inv rows 0, 3, 4; suff rows 0, 3, 4
    assert m["corrupted_rows"] == 6
    # same seed, same flow loss across methods that share the clean pass
    _, v = training_loss(pol, batch, "vanilla", None, torch.Generator().manual_seed(0))
    assert v["L_flow"] == pytest.approx(m["L_flow"])
    with pytest.raises(ValueError, match="vanilla"):
        training_loss(pol, batch, "dropout")
    with pytest.raises(ValueError, match="method moddrop takes a ModDropConfig, got EGRConfig"):
        training_loss(pol, batch, "moddrop", EGRConfig())


def test_gate_off_runs_no_corrupted_pass():
    pol = policy()
    batch = egr_batch()
    batch["gate"] = torch.zeros(6, dtype=torch.bool)
    loss, m = training_loss(pol, batch, "egr", EGRConfig(), torch.Generator().manual_seed(0))
    assert m["corrupted_passes"] == 0 and m["L_inv"] == m["L_suff"] == 0.0 and loss.item() == m["L_flow"]


def test_contact_gate_opens_the_regularisers_where_the_pad_touches_a_task_object():
    pol = policy()
    batch = egr_batch()
    batch["gate"] = torch.zeros(6, dtype=torch.bool)
    batch["pad_on_task"] = torch.tensor([True, False, True, False, False, False])
    cfg = EGRConfig(gate="contact")
    _, m = training_loss(pol, batch, "egr", cfg, torch.Generator().manual_seed(0))
    assert m["gate_frac"] == pytest.approx(2 / 6) and m["corrupted_passes"] == 1 and m["L_inv"] > 0
    _, m = training_loss(pol, batch, "egr", EGRConfig(), torch.Generator().manual_seed(0))  # the paper's gate
    assert m["gate_frac"] == 0 and m["corrupted_passes"] == 0
    del batch["pad_on_task"]
    with pytest.raises(ValueError, match="needs the batch's pad_on_task"):
        training_loss(pol, batch, "egr", cfg, torch.Generator().manual_seed(0))
    with pytest.raises(ValueError, match="unknown gate 'touch'"):
        EGRConfig(gate="touch")


def test_detach_clean_changes_gradient_not_value():
    pol = policy()
    batch = egr_batch()
    out = {}
    for detach in (True, False):
        cfg = EGRConfig(detach_clean=detach, lambda_inv=5.0, lambda_suff=5.0)
        loss, _ = training_loss(pol, batch, "egr", cfg, torch.Generator().manual_seed(1))
        out[detach] = (loss, torch.autograd.grad(loss, pol.action_out.weight)[0])
    assert torch.allclose(out[True][0], out[False][0])
    assert not torch.allclose(out[True][1], out[False][1])


def test_moddrop_and_augment_change_the_clean_pass():
    pol = policy()
    batch = egr_batch()
    base = training_loss(pol, batch, "vanilla", None, torch.Generator().manual_seed(0))[1]["L_flow"]
    for method, cfg in (("moddrop", ModDropConfig(p=0.9)), ("augment", AugmentConfig(p=0.9))):
        other = training_loss(pol, batch, method, cfg, torch.Generator().manual_seed(0))[1]["L_flow"]
        assert not math.isclose(base, other, rel_tol=1e-4), method


def test_the_training_operator_is_a_config_field():
    """EGR's C_m is ``EGRConfig.operator``: the default is the registered training erasure, another operator changes
    the regularisers (not L_flow), and an unknown name is refused by name."""
    pol, batch = policy(), egr_batch()
    _, paper = training_loss(pol, batch, "egr", EGRConfig(), torch.Generator().manual_seed(0))
    _, same = training_loss(pol, batch, "egr", EGRConfig(operator="egr_ms.policy.corruption:training_erasure"),
                            torch.Generator().manual_seed(0))
    _, black = training_loss(pol, batch, "egr", EGRConfig(operator="erase"), torch.Generator().manual_seed(0))
    assert same["L_inv"] == paper["L_inv"] and black["L_flow"] == paper["L_flow"]
    assert not math.isclose(black["L_inv"], paper["L_inv"], rel_tol=1e-4)
    with pytest.raises(ValueError, match="unknown corruption operator 'nois_rect'"):
        EGRConfig(operator="nois_rect")


def one_pass_per_term(pol: FlowPolicy, batch: dict, cfg: EGRConfig, g: torch.Generator) -> tuple[torch.Tensor, dict]:
    """EGR's loss as it was before the terms were stacked: one corrupted pass for L_inv, another for L_suff (the
    same random draws in the same order)."""
    sensors, actions, amask = CFG.sensors, batch["actions"], batch["action_mask"]
    noise = randn(actions.shape, g)
    t = sample_time(actions.shape[0], g)
    x_t = interpolate(actions, noise, t)
    images = images_to_float(batch["images"])
    tokens = pol.embed_sensors(images)
    v_clean = pol.velocity(pol.embed_prefix(tokens, None, batch["lang_tokens"], batch["lang_mask"], batch["state"]),
                           x_t, t)
    loss = masked_mse(v_clean, flow_target(actions, noise), amask)
    out = {}
    for name, w, lam in zip(("inv", "suff"), regulariser_weights(batch["evidence"], batch["gate"], cfg),
                            (cfg.lambda_inv, cfg.lambda_suff), strict=True):
        corrupted = {s: training_erasure(images[s], g) for s in sensors}

        def pair_loss(rows, m, name=name, corrupted=corrupted):
            pattern = torch.nn.functional.one_hot(m, len(sensors)).bool()
            pattern = ~pattern if name == "suff" else pattern
            v = corrupted_velocity(pol, batch, tokens, corrupted, pattern, rows, x_t, t)
            return masked_mse(v, v_clean.detach()[rows], amask[rows], per_sample=True)

        per = importance_sampled(w, pair_loss, g) if cfg.estimator == "is" else full_sum(w, pair_loss)
        out[name] = per.mean()
        loss = loss + lam * out[name]
    return loss, out


@pytest.mark.parametrize("estimator", ["is", "full"])
@pytest.mark.parametrize("seed", [0, 1])
def test_one_stacked_corrupted_pass_equals_a_pass_per_term(estimator, seed, monkeypatch):
    cfg = EGRConfig(estimator=estimator)
    pol = policy()
    batch = egr_batch(seed)
    params = [pol.encoder.features[0].weight, pol.expert[0].kv.weight, pol.backbone[0].q.weight]
    ref, terms = one_pass_per_term(pol, batch, cfg, torch.Generator().manual_seed(9))
    ref_grads = torch.autograd.grad(ref, params)
    calls = []
    velocity = pol.velocity
    monkeypatch.setattr(pol, "velocity", lambda prefix, x, t: calls.append(len(x)) or velocity(prefix, x, t))
    loss, m = training_loss(pol, batch, "egr", cfg, torch.Generator().manual_seed(9))
    assert terms["inv"] > 0 and terms["suff"] > 0  # both terms have rows ...
    assert len(calls) == 2 and calls[1] == m["corrupted_rows"]  # ... and run in one pass after the clean one
    assert torch.allclose(loss, ref, rtol=1e-6, atol=1e-7)
    assert m["L_inv"] == pytest.approx(terms["inv"].item(), rel=1e-6, abs=1e-8)
    assert m["L_suff"] == pytest.approx(terms["suff"].item(), rel=1e-6, abs=1e-8)
    for a, b in zip(torch.autograd.grad(loss, params), ref_grads, strict=True):
        assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)


def test_more_flow_samples_estimate_the_same_loss_with_less_variance():
    """K (noise, time) draws per sample against one prefix: K = 1 is the plain loss, draw for draw; K = 4 has the
    same expectation (means over 200 seeds agree within their standard errors) and about a quarter the variance."""
    torch.manual_seed(0)
    pol = FlowPolicy(CFG)
    batch = egr_batch()
    with torch.no_grad():
        one = [training_loss(pol, batch, "vanilla", generator=torch.Generator().manual_seed(s))[1]["L_flow"]
               for s in range(200)]
        same = [training_loss(pol, batch, "vanilla", generator=torch.Generator().manual_seed(s),
                              flow_samples=1)[1]["L_flow"] for s in range(5)]
        four = [training_loss(pol, batch, "vanilla", generator=torch.Generator().manual_seed(s),
                              flow_samples=4)[1]["L_flow"] for s in range(200)]
    assert same == one[:5]
    one, four = torch.tensor(one), torch.tensor(four)
    se = (one.var() / 200 + four.var() / 200).sqrt()
    assert abs(one.mean() - four.mean()) < 3 * se
    assert 0.15 < four.var() / one.var() < 0.45
    with pytest.raises(ValueError, match="flow_samples"):
        from egr_ms.train.trainer import TrainConfig

        TrainConfig(flow_samples=0)
