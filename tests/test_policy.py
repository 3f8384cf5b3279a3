"""The compact pi0.5-style policy: masks, adaptive norm, prefix cache, flow maths, a tiny training run."""

import dataclasses
import json

import pytest
import torch

from egr_ms.policy.config import PolicyConfig
from egr_ms.policy.model import (
    Block,
    FlowPolicy,
    RMSNorm,
    WordTokenizer,
    attend,
    euler_sample,
    flow_target,
    images_to_float,
    interpolate,
    make_attn_mask,
    masked_mse,
    sample_time,
    time_embedding,
)
from egr_ms.policy.normalize import QuantileNormalizer

TINY = PolicyConfig(sensors=("head", "tactile"), image_sizes=((16, 16), (8, 8)), patch=8, stem_channels=8,
                    vocab_size=8, max_lang_len=3, state_dim=3, action_dim=2, chunk=4, width=32, expert_width=32,
                    depth=2, n_heads=2, head_dim=16, mlp_ratio=2)


def make_batch(b: int, g: torch.Generator, cfg: PolicyConfig = TINY) -> dict:
    """Random images and language; actions a fixed function of the state."""
    state = torch.randn(b, cfg.state_dim, generator=g)
    h = torch.arange(float(cfg.chunk))[None, :, None]
    actions = 0.5 * state[:, None, :2] + 0.2 * h * state[:, None, 2:3]
    images = {s: torch.randint(0, 256, (b, *hw, 3), generator=g, dtype=torch.uint8)
              for s, hw in zip(cfg.sensors, cfg.image_sizes, strict=True)}
    lang = torch.randint(2, cfg.vocab_size, (b, cfg.max_lang_len), generator=g)
    lang_mask = torch.ones(b, cfg.max_lang_len, dtype=torch.bool)
    lang_mask[:, -1] = False  # one padded language token per prompt
    return {"images": images, "state": state, "lang_tokens": lang * lang_mask, "lang_mask": lang_mask,
            "actions": actions, "action_mask": torch.ones(b, cfg.chunk, dtype=torch.bool)}


def randomize_modulation(policy: FlowPolicy, std: float = 0.3) -> FlowPolicy:
    """Zero-initialised gates make the velocity ignore the prefix at init; tests of the prefix path open them."""
    g = torch.Generator().manual_seed(123)
    with torch.no_grad():
        for m in policy.modules():
            if isinstance(m, RMSNorm) and m.mod is not None:
                m.mod.weight.copy_(std * torch.randn(m.mod.weight.shape, generator=g))
                m.mod.bias.copy_(0.5 + std * torch.randn(m.mod.bias.shape, generator=g))
    return policy


def prefix_of(policy, batch, image_mask=None):
    tokens = policy.embed_sensors(images_to_float(batch["images"]))
    return policy.embed_prefix(tokens, image_mask, batch["lang_tokens"], batch["lang_mask"], batch["state"])


def test_config_validation_names_bad_values():
    with pytest.raises(ValueError, match="60"):
        PolicyConfig(image_sizes=((60, 64), (64, 64), (64, 64), (32, 32)))
    with pytest.raises(ValueError, match="patch"):
        PolicyConfig(patch=6)
    with pytest.raises(ValueError, match="one"):
        PolicyConfig(image_sizes=((64, 64),))
    with pytest.raises(ValueError, match="depth"):
        PolicyConfig(depth=0)
    assert PolicyConfig().sensors == ("head", "left_wrist", "right_wrist", "tactile")
    assert PolicyConfig(**json.loads(json.dumps(dataclasses.asdict(TINY)))) == TINY  # checkpoint round trip


def test_tokenizer_unknown_padding_truncation_and_json():
    tok = WordTokenizer.build(["Open the drawer.", "press the red-button"])
    ids, mask = tok.encode(["press the green button now please", ""], max_len=4)
    assert ids[0].tolist() == [tok.index["press"], tok.index["the"], 1, tok.index["button"]]  # green is UNK
    assert mask.tolist() == [[True] * 4, [False] * 4] and ids[1].tolist() == [0] * 4
    back = WordTokenizer.from_dict(json.loads(json.dumps(tok.to_dict())))
    assert back.encode(["open the drawer"], 4)[0].tolist() == tok.encode(["open the drawer"], 4)[0].tolist()
    with pytest.raises(ValueError):
        WordTokenizer(["a", "b"])


def test_attn_mask_is_block_causal():
    g = torch.Generator().manual_seed(0)
    n_pre, n_suf = 7, 3
    pad = torch.cat([torch.rand(5, n_pre, generator=g) > 0.3, torch.ones(5, n_suf, dtype=torch.bool)], 1)
    ar = torch.zeros(n_pre + n_suf, dtype=torch.bool)
    ar[n_pre] = True
    m = make_attn_mask(pad, ar)
    assert m.shape == (5, 10, 10)
    assert not m[:, :n_pre, n_pre:].any()  # the prefix never sees the suffix
    assert torch.equal(m[:, n_pre:, :n_pre], pad[:, None, :n_pre].expand(-1, n_suf, -1))  # suffix sees valid prefix
    assert m[:, n_pre:, n_pre:].all()  # and all of the suffix
    assert torch.equal(m[:, :n_pre, :n_pre], pad[:, :n_pre, None] & pad[:, None, :n_pre])  # bidirectional prefix


def test_flow_maths():
    g = torch.Generator().manual_seed(0)
    t = sample_time(200_000, g)
    assert t.min() >= 0.001 and t.max() <= 1.0
    # Beta(1.5, 1) has mean 0.6 and sd 0.262: the standard error of 200k draws is 6e-4.
    assert abs(t.mean().item() - (0.6 * 0.999 + 0.001)) < 3e-3
    a, n = torch.randn(3, 4, 2, generator=g), torch.randn(3, 4, 2, generator=g)
    assert torch.allclose(interpolate(a, n, torch.ones(3)), n) and torch.allclose(interpolate(a, n, torch.zeros(3)), a)
    dt = 1e-3
    tt = torch.full((3,), 0.4)
    fd = (interpolate(a, n, tt + dt) - interpolate(a, n, tt)) / dt
    assert torch.allclose(fd, flow_target(a, n), atol=1e-2)  # u = d x_t / d t
    # Euler on the exact conditional field v = (x - a) / t follows the straight path and lands on a.
    x0 = euler_sample(lambda x, t: (x - a) / t[:, None, None], n, num_steps=10)
    assert torch.allclose(x0, a, atol=1e-5)
    # masked_mse ignores padded steps
    mask = torch.ones(3, 4, dtype=torch.bool)
    mask[:, 2:] = False
    pred = a.clone()
    pred[:, 2:] += 100.0
    assert masked_mse(pred, a, mask).item() == 0.0 and masked_mse(pred, a, torch.ones_like(mask)).item() > 1000


def test_adaptive_rmsnorm_and_blocks_start_as_identity():
    g = torch.Generator().manual_seed(0)
    x, cond = torch.randn(2, 5, 32, generator=g), torch.randn(2, 32, generator=g)
    norm = RMSNorm(32, cond_dim=32)
    y, gate = norm(x, cond)
    assert torch.allclose(y, x / x.square().mean(-1, keepdim=True).add(1e-6).sqrt(), atol=1e-6)
    assert torch.equal(gate, torch.zeros(2, 1, 32))
    blk = Block(32, TINY, cond_dim=32)
    q, k, v, gate = blk.project(x, cond)
    assert torch.equal(blk.update(x, attend(q, k, v, torch.ones(2, 5, 5, dtype=torch.bool)), gate, cond), x)
    randomize_modulation(blk)
    q, k, v, gate = blk.project(x, cond)
    assert not torch.allclose(blk.update(x, attend(q, k, v, torch.ones(2, 5, 5, dtype=torch.bool)), gate, cond), x)


def test_velocity_ignores_prefix_at_init_and_every_parameter_gets_a_gradient():
    torch.manual_seed(0)
    pol = FlowPolicy(TINY)
    g = torch.Generator().manual_seed(0)
    b1, b2 = make_batch(3, g), make_batch(3, g)
    x_t, t = torch.randn(3, 4, 2, generator=g), torch.rand(3, generator=g)
    assert torch.equal(pol.velocity(prefix_of(pol, b1), x_t, t), pol.velocity(prefix_of(pol, b2), x_t, t))
    randomize_modulation(pol)
    assert not torch.allclose(pol.velocity(prefix_of(pol, b1), x_t, t), pol.velocity(prefix_of(pol, b2), x_t, t))
    loss, metrics = pol(b1, g)
    loss.backward()
    assert metrics["L_flow"] == loss.item()
    missing = [n for n, p in pol.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    # the mask tokens are ModDrop's: unused by a vanilla pass
    assert missing == ["mask_token"], missing


def joint_velocity(pol, batch, x_t, t):
    """Reference: openpi's joint pass, prefix and suffix tokens through every layer together."""
    tokens = pol.embed_sensors(images_to_float(batch["images"]))
    x, pad = pol.prefix_inputs(tokens, None, batch["lang_tokens"], batch["lang_mask"], batch["state"])
    b, n, h = x.shape[0], x.shape[1], x_t.shape[1]
    s = pol.action_in(x_t) + pol.action_pos[:h]
    cond = pol.time_mlp(time_embedding(t, pol.cfg.expert_width))
    ar = torch.zeros(n + h, dtype=torch.bool)
    ar[n] = True
    mask = make_attn_mask(torch.cat([pad, torch.ones(b, h, dtype=torch.bool)], 1), ar) | torch.eye(n + h).bool()
    for pre, suf in zip(pol.backbone, pol.expert, strict=True):
        qp, kp, vp, _ = pre.project(x)
        qs, ks, vs, gate = suf.project(s, cond)
        k, v = torch.cat([kp, ks], 2), torch.cat([vp, vs], 2)
        if qp is None:  # the backbone's last layer: only the suffix queries matter
            out = attend(qs, k, v, mask[:, n:])
            s = suf.update(s, out, gate, cond)
        else:
            out = attend(torch.cat([qp, qs], 2), k, v, mask)
            x, s = pre.update(x, out[:, :, :n], None), suf.update(s, out[:, :, n:], gate, cond)
    return pol.action_out(pol.final_norm(s, cond)[0])


def test_cached_prefix_equals_joint_attention_and_subsets():
    torch.manual_seed(0)
    pol = randomize_modulation(FlowPolicy(TINY))
    g = torch.Generator().manual_seed(1)
    batch = make_batch(5, g)
    x_t, t = torch.randn(5, 4, 2, generator=g), torch.rand(5, generator=g)
    prefix = prefix_of(pol, batch)
    v = pol.velocity(prefix, x_t, t)
    assert v.shape == (5, 4, 2)
    assert torch.allclose(v, joint_velocity(pol, batch, x_t, t), atol=1e-5)
    rows = torch.tensor([3, 0])
    assert torch.allclose(pol.velocity(prefix.select(rows), x_t[rows], t[rows]), v[rows], atol=1e-5)


def test_image_mask_drops_a_sensor_from_attention():
    torch.manual_seed(0)
    pol = randomize_modulation(FlowPolicy(TINY))
    g = torch.Generator().manual_seed(2)
    batch = make_batch(2, g)
    other = {**batch, "images": {**batch["images"], "head": 255 - batch["images"]["head"]}}
    x_t, t = torch.randn(2, 4, 2, generator=g), torch.rand(2, generator=g)
    drop_head = torch.tensor([[False, True], [False, True]])
    v1 = pol.velocity(prefix_of(pol, batch, drop_head), x_t, t)
    v2 = pol.velocity(prefix_of(pol, other, drop_head), x_t, t)
    assert torch.allclose(v1, v2, atol=1e-6)
    assert not torch.allclose(pol.velocity(prefix_of(pol, batch), x_t, t), pol.velocity(prefix_of(pol, other), x_t, t))


def test_moddrop_token_replacement():
    torch.manual_seed(0)
    pol = FlowPolicy(TINY)
    tokens = pol.embed_sensors(images_to_float(make_batch(3, torch.Generator().manual_seed(0))["images"]))
    drop = torch.tensor([[True, False], [False, False], [False, True]])
    out = pol.drop_sensor_tokens(tokens, drop)
    assert torch.equal(out["head"][0], (pol.mask_token[0] + pol.pos_0).expand(4 + 1, -1))  # + the keypoint token
    assert torch.equal(out["head"][1:], tokens["head"][1:]) and torch.equal(out["tactile"][:2], tokens["tactile"][:2])
    assert torch.equal(out["tactile"][2], (pol.mask_token[1] + pol.pos_1).expand(1 + 1, -1))


def test_inputs_checked():
    pol = FlowPolicy(TINY)
    with pytest.raises(ValueError, match="head"):
        pol.embed_sensors({"head": torch.zeros(1, 3, 8, 8)})
    with pytest.raises(KeyError, match="wrist"):
        pol.embed_sensors({"wrist": torch.zeros(1, 3, 8, 8)})
    with pytest.raises(ValueError, match="uint8"):
        images_to_float({"head": torch.zeros(1, 8, 8, 3)})
    x = images_to_float({"head": torch.tensor([0, 255], dtype=torch.uint8).view(1, 1, 2, 1).expand(1, 1, 2, 3)})
    assert x["head"].shape == (1, 3, 1, 2) and x["head"][0, :, 0].tolist() == [[-1.0, 1.0]] * 3


def test_quantile_normalizer():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(2000, 4, generator=g) * torch.tensor([1.0, 10.0, 0.1, 0.0]) + 3.0  # last dim constant
    norm = QuantileNormalizer.fit(x.view(100, 20, 4))
    y = norm(x)
    inside = ((y >= -1) & (y <= 1)).float().mean(0)
    assert torch.all(inside[:3] > 0.97) and torch.all(inside[:3] < 0.99)  # the central 98%
    assert torch.allclose(norm.inverse(y), x, atol=1e-4) and torch.isfinite(y).all()
    again = QuantileNormalizer.from_state_dict(norm.state_dict())
    assert torch.equal(again(x), y)
    assert torch.allclose(norm.q01, torch.quantile(x, 0.01, dim=0), atol=1e-5)
    assert torch.allclose(norm.q99, torch.quantile(x, 0.99, dim=0), atol=1e-5)


def test_tiny_task_trains_and_sampling_recovers_actions(one_thread):
    torch.manual_seed(0)
    pol = FlowPolicy(TINY)
    opt = torch.optim.Adam(pol.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    test = make_batch(256, torch.Generator().manual_seed(1))
    before = (pol.predict_action_chunk(test, torch.Generator().manual_seed(2)) - test["actions"]).square().mean()
    losses = []
    for _ in range(250):
        loss, _ = pol(make_batch(64, g), g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert sum(losses[-20:]) / 20 < 0.25 * sum(losses[:20]) / 20
    after = (pol.predict_action_chunk(test, torch.Generator().manual_seed(2)) - test["actions"]).square().mean()
    var = test["actions"].var()
    assert before > var and after < 0.1 * var, (before.item(), after.item(), var.item())


def test_keypoint_token_follows_where_a_feature_is():
    """With keypoints, each sensor gets one more token; it is the spatial softmax's expected (x, y), so moving a
    bright square across the image changes that token and ModDrop's mask covers it too."""
    from dataclasses import replace

    torch.manual_seed(0)
    cfg = replace(TINY, keypoints=4)
    pol = FlowPolicy(cfg)
    img = torch.full((2, 16, 16, 3), 0, dtype=torch.uint8)
    img[0, 2:6, 2:6] = 255  # top left
    img[1, 10:14, 10:14] = 255  # bottom right
    tac = torch.zeros(2, 8, 8, 3, dtype=torch.uint8)
    tok = pol.embed_sensors(images_to_float({"head": img, "tactile": tac}))
    assert tok["head"].shape == (2, 4 + 1, cfg.width) and tok["tactile"].shape == (2, 1 + 1, cfg.width)
    assert not torch.allclose(tok["head"][0, -1], tok["head"][1, -1])
    out = pol.drop_sensor_tokens(tok, torch.tensor([[True, False], [False, False]]))
    assert torch.equal(out["head"][0], (pol.mask_token[0] + pol.pos_0).expand(5, -1))
    with pytest.raises(ValueError, match="keypoints"):
        replace(TINY, keypoints=-1)
