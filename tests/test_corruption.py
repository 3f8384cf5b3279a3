"""Rectangle-erasure operators against the paper's ranges (appendix Tables 2 and 3)."""

import math

import pytest
import torch

from egr_ms.policy.corruption import (
    EVAL_SPEC,
    TRAIN_SPEC,
    RectangleSpec,
    corrupt_sensors,
    evaluation_erasure,
    rectangle_mask,
    sample_rectangles,
    training_erasure,
)

N = 4000  # rectangles' draws per check; sampling only, no images


def test_specs_hold_the_paper_values():
    assert TRAIN_SPEC.count == (2, 5) and TRAIN_SPEC.area == (0.30, 0.80) and TRAIN_SPEC.log_aspect
    assert TRAIN_SPEC.aspect == pytest.approx((math.exp(-1), math.exp(1))) and TRAIN_SPEC.placement == "uniform"
    assert EVAL_SPEC.count == (1, 3) and EVAL_SPEC.area == (0.30, 0.70) and not EVAL_SPEC.log_aspect
    assert EVAL_SPEC.aspect == (0.5, 2.0) and EVAL_SPEC.placement == "center" and EVAL_SPEC.center_sigma == 0.10
    with pytest.raises(ValueError, match="corner"):
        RectangleSpec(placement="corner")
    with pytest.raises(ValueError, match="area"):
        RectangleSpec(area=(0.5, 1.5))


@pytest.mark.parametrize("spec", [TRAIN_SPEC, EVAL_SPEC], ids=["train", "eval"])
@pytest.mark.parametrize("size", [(64, 64), (32, 32), (48, 64)])
def test_counts_aspects_and_placement_in_range(spec, size):
    h, w = size
    r = sample_rectangles(N, h, w, spec, torch.Generator().manual_seed(0))
    count = r.valid.sum(1)
    lo, hi = spec.count
    assert count.min() == lo and count.max() == hi  # both ends reached ...
    freq = torch.bincount(count - lo, minlength=hi - lo + 1).float() / N
    assert torch.allclose(freq, torch.full_like(freq, 1 / (hi - lo + 1)), atol=0.03)  # ... uniformly
    assert torch.all((r.area >= spec.area[0]) & (r.area <= spec.area[1]))
    a = r.aspect[r.valid]
    assert torch.all((a >= spec.aspect[0] - 1e-6) & (a <= spec.aspect[1] + 1e-6))
    if spec.log_aspect:  # exp(U(-1, 1)): log-aspect mean 0, sd 1 / sqrt(3)
        assert abs(a.log().mean().item()) < 0.03 and abs(a.log().std().item() - 3**-0.5) < 0.02
    else:  # U(0.5, 2): mean 1.25
        assert abs(a.mean().item() - 1.25) < 0.02
    # every rectangle lies inside the image
    v = r.valid
    assert torch.all(r.top[v] >= 0) and torch.all(r.left[v] >= 0)
    assert torch.all(r.top[v] + r.height[v] <= h) and torch.all(r.left[v] + r.width[v] <= w)
    # realised shape: unclipped rectangles of at least 8 pixels a side keep their aspect up to rounding
    big = v & (r.height >= 8) & (r.width >= 8) & (r.height < h) & (r.width < w)
    ratio = r.width[big] / r.height[big]
    assert big.sum() > N / 2 and torch.all((ratio / r.aspect[big] - 1).abs() < 0.15)


@pytest.mark.parametrize("spec", [TRAIN_SPEC, EVAL_SPEC], ids=["train", "eval"])
def test_realised_erased_fraction(spec):
    r = sample_rectangles(N, 64, 64, spec, torch.Generator().manual_seed(1))
    frac = rectangle_mask(r, 64, 64).float().mean((1, 2))
    # Overlaps only remove area; rounding a side to whole pixels adds at most about a percent.
    assert torch.all(frac <= r.area + 0.02)
    largest = (r.height * r.width * r.valid).amax(1) / 64**2
    assert torch.all(frac >= largest - 1e-6)
    # The total is split by a flat Dirichlet: the largest of k shares averages H_k / k (harmonic number H_k).
    px = (r.height * r.width * r.valid).float()
    k = r.valid.sum(1)
    expected = torch.tensor([sum(1 / j for j in range(1, int(n) + 1)) / int(n) for n in k])
    assert abs((px.amax(1) / px.sum(1)).mean().item() - expected.mean().item()) < 0.03
    # Measured means (seeded): about 0.44 for training (drawn 0.55), 0.42 for evaluation (drawn 0.50).
    mean = frac.mean().item()
    assert 0.38 < mean < (0.50 if spec is TRAIN_SPEC else 0.46)
    assert frac.min() > 0.10 and frac.max() <= spec.area[1] + 0.02


def test_centre_placement_is_centre_biased():
    g = torch.Generator().manual_seed(2)
    centres = {}
    for name, spec in (("train", TRAIN_SPEC), ("eval", EVAL_SPEC)):
        r = sample_rectangles(N, 64, 64, spec, g)
        cy = (r.top + r.height / 2)[r.valid]
        centres[name] = cy
    assert abs(centres["eval"].mean().item() - 32) < 0.5
    assert centres["eval"].std() < 0.12 * 64 + 1  # sigma 0.1 H, narrowed further by clipping
    assert centres["train"].std() > 1.5 * centres["eval"].std()


def test_fill_values_and_untouched_pixels():
    g = torch.Generator().manual_seed(3)
    x = torch.rand(64, 3, 32, 32, generator=g) * 0.2 + 0.3  # values in [0.3, 0.5]
    y, m = training_erasure(x, g, return_mask=True)
    inside = y.permute(1, 0, 2, 3)[:, m]  # (3, erased pixels)
    assert torch.equal(y.permute(1, 0, 2, 3)[:, ~m], x.permute(1, 0, 2, 3)[:, ~m])
    assert inside.min() >= -1 and inside.max() <= 1
    assert abs(inside.mean().item()) < 0.02 and abs(inside.std().item() - 3**-0.5) < 0.02  # U(-1, 1) noise
    assert not torch.equal(inside[0], inside[1])  # independent per channel too
    z, mz = evaluation_erasure(x, g, return_mask=True)
    assert torch.all(z.permute(1, 0, 2, 3)[:, mz] == -1.0)  # black in [-1, 1]
    q, mq = evaluation_erasure(x, g, fill=0.25, return_mask=True)
    assert torch.all(q.permute(1, 0, 2, 3)[:, mq] == 0.25) and torch.equal(q[x != q], torch.full_like(q[x != q], 0.25))
    with pytest.raises(TypeError, match="uint8"):
        training_erasure(torch.zeros(1, 3, 8, 8, dtype=torch.uint8), g)


def test_seeded_and_independent_per_image():
    x = torch.zeros(8, 3, 32, 32)
    a = training_erasure(x, torch.Generator().manual_seed(5))
    b = training_erasure(x, torch.Generator().manual_seed(5))
    c = training_erasure(x, torch.Generator().manual_seed(6))
    assert torch.equal(a, b) and not torch.equal(a, c)
    masks = a != 0
    assert all(not torch.equal(masks[0], masks[i]) for i in range(1, 8))


def test_corrupt_sensors_touches_only_chosen_pairs():
    g = torch.Generator().manual_seed(7)
    images = {s: torch.zeros(3, 3, 16, 16) for s in ("head", "left_wrist", "tactile")}
    corrupt = torch.tensor([[True, False, False], [False, False, True], [True, True, False]])
    out = corrupt_sensors(images, corrupt, ("head", "left_wrist", "tactile"), training_erasure, g)
    for i, s in enumerate(("head", "left_wrist", "tactile")):
        changed = (out[s] != 0).flatten(1).any(1)
        assert torch.equal(changed, corrupt[:, i]), s
        assert torch.all(images[s] == 0)  # inputs untouched
    assert not torch.equal(out["head"][0] != 0, out["head"][2] != 0)  # own draw per sample
    with pytest.raises(ValueError, match="columns"):
        corrupt_sensors(images, corrupt[:, :2], ("head", "left_wrist", "tactile"), training_erasure, g)


def test_probe_operators_change_only_the_regimes_sensors_and_stay_in_range():
    from egr_ms.eval import regimes as rg

    g = torch.Generator().manual_seed(3)
    views = {s: torch.rand(2, 3, 16, 16, generator=g) * 2 - 1 for s in ("head", "left_wrist", "right_wrist", "tactile")}
    mask = torch.tensor([False, True, False, True])
    for op in ("blur", "color"):
        out = rg.corrupt_views(views, mask, list(views), torch.Generator().manual_seed(0), operator=op)
        assert torch.equal(out["head"], views["head"]) and torch.equal(out["right_wrist"], views["right_wrist"])
        assert not torch.equal(out["left_wrist"], views["left_wrist"]) and out["tactile"].abs().max() <= 1.0
    blurred = rg.corrupt_views(views, mask, list(views), torch.Generator().manual_seed(0), operator="blur")
    assert blurred["left_wrist"].std() < 0.7 * views["left_wrist"].std()  # noise is smoothed away
    with pytest.raises(ValueError, match="unknown corruption operator 'blurr' \\(did you mean 'blur'\\?\\)"):
        rg.corrupt_views(views, mask, list(views), g, operator="blurr")
