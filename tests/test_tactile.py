"""The GelSight rendering maths on hand-made depth maps (no simulator)."""

import torch

from egr_ms.envs import tactile

CFG = tactile.TactileConfig()
N = 32


def _depth_from_height(h: torch.Tensor) -> torch.Tensor:
    """Depth the pad camera would see for an object pressed to indentation h (0 = not touching)."""
    return torch.where(h > 0, CFG.gel_depth - h, torch.zeros_like(h))


def _flat():
    return torch.full((1, N, N), CFG.max_indent)


def _edge():
    x = torch.linspace(-1, 1, N).view(1, 1, N).expand(1, N, N)
    pix = CFG.pad_width / N
    return (CFG.max_indent - x.abs() * N / 2 * pix).clamp(min=0)  # a 90-degree wedge along y


def _bump():
    y, x = torch.meshgrid(torch.arange(N) - N / 2, torch.arange(N) - N / 2, indexing="ij")
    r = (x**2 + y**2).sqrt() * CFG.pad_width / N
    radius = 0.003
    cap = (radius**2 - r**2).clamp(min=0).sqrt() - (radius - CFG.max_indent)
    return cap.clamp(min=0)[None]


def _image(h):
    return tactile.gelsight_image(_depth_from_height(h), CFG)[0].float()


def test_no_contact_is_the_flat_background():
    img, h = tactile.gelsight_image(torch.zeros(2, N, N), CFG)
    assert float(h.abs().max()) == 0.0
    expected = (torch.tensor(CFG.background) * 255).round()
    assert torch.allclose(img.float(), expected.expand_as(img.float()), atol=1)


def test_indentation_is_clipped_to_the_gel_travel_and_ignores_empty_pixels():
    depth = torch.tensor([[[0.0, CFG.gel_depth, CFG.gel_depth - 0.001, 0.001]]])
    h = tactile.indentation(depth, CFG)
    assert torch.allclose(h, torch.tensor([[[0.0, 0.0, 0.001, CFG.max_indent]]]), atol=1e-7)


def test_flat_edge_and_bump_give_visibly_different_images():
    background = _image(torch.zeros(1, N, N))
    imgs = {"flat": _image(_flat()), "edge": _image(_edge()), "bump": _image(_bump())}
    names = list(imgs)
    for i, a in enumerate(names):
        assert (imgs[a] - background).abs().mean() > 3, a  # each differs from no contact
        for b in names[i + 1 :]:
            assert (imgs[a] - imgs[b]).abs().mean() > 3, (a, b)
    # a flat press has no shading gradient; the edge and the bump do
    assert imgs["flat"].std(dim=(1, 2)).max() < 1.0
    assert imgs["edge"].std(dim=(1, 2)).max() > 10 and imgs["bump"].std(dim=(1, 2)).max() > 10


def test_normals_of_a_tilted_plane():
    x = torch.arange(8.0).view(1, 1, 8).expand(1, 8, 8) * 0.001  # slope 1 along x
    n = tactile.normals(x.contiguous(), pixel_size=0.001)
    expected = torch.tensor([-1.0, 0.0, 1.0]) / 2**0.5
    assert torch.allclose(n[0, 4, 4], expected, atol=1e-5)


def test_contact_id_is_the_deepest_pixel_and_minus_one_without_contact():
    h = torch.zeros(2, 4, 4)
    h[0, 1, 2] = CFG.max_indent
    h[0, 3, 3] = 0.5 * CFG.max_indent
    seg = torch.zeros(2, 4, 4, dtype=torch.int16)
    seg[0, 1, 2], seg[0, 3, 3] = 7, 9
    in_contact, ids, frac = tactile.contact(h, seg, CFG)
    assert in_contact.tolist() == [True, False]
    assert ids.tolist() == [7, -1]
    assert abs(float(frac[0]) - 2 / 16) < 1e-6 and float(frac[1]) == 0.0
