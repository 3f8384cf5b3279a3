"""Evidence maths against hand-computed segmentation masks (no simulator)."""

import torch

from egr_ms import evidence as ev

FOCAL, INTER, OTHER = 7, 3, 9


def _masks():
    """Three 10x10 cameras: head sees focal (10 px) + interaction (40 px); left wrist sees only the
    interaction object (50 px); right wrist sees focal (30 px) and interaction (20 px)."""
    seg = torch.zeros(1, 3, 10, 10, dtype=torch.long)
    seg[0, 0].view(-1)[:10] = FOCAL
    seg[0, 0].view(-1)[10:50] = INTER
    seg[0, 1].view(-1)[:50] = INTER
    seg[0, 1].view(-1)[50:60] = OTHER
    seg[0, 2].view(-1)[:30] = FOCAL
    seg[0, 2].view(-1)[30:50] = INTER
    return seg


def test_area_fractions():
    seg = _masks()
    assert torch.allclose(ev.area_fraction(seg, torch.tensor([[FOCAL]])), torch.tensor([[0.10, 0.0, 0.30]]))
    assert torch.allclose(ev.area_fraction(seg, torch.tensor([[INTER]])), torch.tensor([[0.40, 0.50, 0.20]]))
    # several objects add up; -1 pads match nothing
    both = ev.area_fraction(seg, torch.tensor([[FOCAL, INTER, -1]]))
    assert torch.allclose(both, torch.tensor([[0.50, 0.50, 0.50]]))


def test_interaction_gate_and_cross_camera_normalisation():
    seg = _masks()
    a_f = ev.area_fraction(seg, torch.tensor([[FOCAL]]))
    a_i = ev.area_fraction(seg, torch.tensor([[INTER]]))
    E, G, s = ev.vision_evidence(a_f, a_i)
    # s = a_focal + 0.3 * g * a_inter; the left wrist's gate is closed (no focal pixels)
    expected_s = torch.tensor([[0.10 + 0.3 * 0.40, 0.0, 0.30 + 0.3 * 0.20]])
    assert torch.allclose(s, expected_s)
    assert torch.allclose(E, expected_s / (0.36 + 1e-8))
    assert float(E.max()) == 1.0 or abs(float(E.max()) - 1.0) < 1e-6
    assert G.tolist() == [True]


def test_all_zero_frame_has_zero_evidence_and_closed_gate():
    seg = torch.full((2, 3, 8, 8), OTHER)
    a_f = ev.area_fraction(seg, torch.tensor([[FOCAL], [FOCAL]]))
    E, G, s = ev.vision_evidence(a_f, ev.area_fraction(seg, torch.tensor([[INTER], [INTER]])))
    assert torch.equal(E, torch.zeros(2, 3)) and G.tolist() == [False, False]


def test_gate_thresholds_are_strict():
    cfg = ev.EvidenceConfig()
    a_f = torch.tensor([[cfg.eps_focal, 0.0]])  # exactly eps: gate closed, G closed
    E, G, s = ev.vision_evidence(a_f, torch.tensor([[1.0, 1.0]]), cfg)
    assert torch.allclose(s, a_f) and G.tolist() == [False]
    a_f = torch.tensor([[2 * cfg.eps_focal, 0.0]])
    E, G, s = ev.vision_evidence(a_f, torch.tensor([[1.0, 1.0]]), cfg)
    assert torch.allclose(s, torch.tensor([[2 * cfg.eps_focal + 0.3, 0.0]])) and G.tolist() == [True]


def test_sparse_tactile_evidence_counts_only_task_objects():
    task = torch.tensor([[FOCAL, INTER], [FOCAL, -1], [FOCAL, -1]])
    contact = torch.tensor([INTER, OTHER, -1])
    assert ev.sparse_tactile_evidence(contact, task).tolist() == [1.0, 0.0, 0.0]


def test_rich_tactile_evidence_matches_reference_signatures():
    bg = torch.full((8, 8, 3), 100.0)
    crack = bg.clone()
    crack[:, 3:5] = 160.0  # a vertical line
    other = bg.clone()
    other[3:5, :] = 160.0  # a horizontal line
    refs = ev.tactile_signature(crack[None], bg)
    phi = ev.rich_tactile_evidence(torch.stack([crack, other, bg]), refs, bg)
    assert abs(float(phi[0]) - 1.0) < 1e-5
    assert 0.0 <= float(phi[1]) < 0.5
    assert float(phi[2]) == 0.0  # nothing pressed


def test_combine_gates_on_any_sensor():
    E_cam = torch.zeros(2, 3)
    s_cam = torch.zeros(2, 3)
    E, G = ev.combine(E_cam, s_cam, torch.tensor([0.8, 0.0]))
    assert E.shape == (2, 4) and E[0, 3] == 0.8
    assert G.tolist() == [True, False]


def test_camera_evidence_is_zero_when_no_camera_passes_the_vision_gate():
    # one stray focal pixel in a 64x64 head camera: below eps_global, so not evidence, even though the
    # normalisation alone would give E = 1 and the tactile score keeps the gate open
    a_f = torch.tensor([[1 / 4096, 0.0, 0.0]])
    E_cam, G_cam, s = ev.vision_evidence(a_f, torch.zeros_like(a_f))
    assert float(E_cam[0, 0]) > 0.99 and not bool(G_cam[0])
    E, G = ev.combine(E_cam, s, torch.tensor([0.9]))
    assert E[0].tolist() == [0.0, 0.0, 0.0, 0.9] or torch.allclose(E[0], torch.tensor([0.0, 0.0, 0.0, 0.9]))
    assert G.tolist() == [True]
