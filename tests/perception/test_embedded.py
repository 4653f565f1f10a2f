"""The embedded backend's class-agnostic proposals and its ConSE embedding."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.embedded import ConSEEmbedder, DepthProposer, depth_edges, support_plane_heights
from services.perception.synthetic import Box, synthetic_frame
from services.perception.text import l2_normalize


def test_support_plane_heights_finds_piles() -> None:
    rng = np.random.default_rng(0)
    h = np.concatenate([rng.normal(0.0, 0.002, 500), rng.normal(0.40, 0.002, 300), rng.uniform(0.5, 1.5, 40)])
    planes = support_plane_heights(h, min_count=100)
    assert len(planes) == 2
    assert planes[0] == pytest.approx(0.0, abs=0.005)
    assert planes[1] == pytest.approx(0.40, abs=0.005)


def test_depth_edges_mark_both_sides_of_a_jump() -> None:
    d = np.full((4, 6), 1.0, np.float32)
    d[:, 3:] = 1.5  # 0.5 m jump between columns 2 and 3
    d[:, 5] = 1.51  # 1 cm: below max(2 cm, 3% of 1.5 m)
    e = depth_edges(d)
    assert e[:, 2].all() and e[:, 3].all()
    assert not e[:, [0, 1, 4, 5]].any()


def _best_match(mask: np.ndarray, seg: np.ndarray) -> tuple[int, float]:
    ids, counts = np.unique(seg[mask], return_counts=True)
    oid = int(ids[counts.argmax()])
    return oid, float((mask & (seg == oid)).sum() / (mask | (seg == oid)).sum())


def test_depth_proposer_finds_objects_and_the_table_but_not_floor_or_wall() -> None:
    frame, _ = synthetic_frame(width=320, height=240)
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0).detect(frame, [])
    seg = frame.segmentation
    assert seg is not None
    objects = dict(_best_match(p.mask, seg) for p in props if not p.extras.get("structure"))
    assert set(objects) == {1, 2, 3}
    assert min(objects.values()) > 0.8
    # the table top (a support plane, removed for the object proposals) comes back as one structure proposal,
    # and the wall right behind it (seg -1) is not part of it
    structures = [p for p in props if p.extras.get("structure")]
    assert len(structures) == 1
    oid, iou = _best_match(structures[0].mask, seg)
    assert oid == 10 and iou > 0.8
    assert not (structures[0].mask & (seg < 0)).any()


def test_structure_proposals_can_be_turned_off() -> None:
    frame, _ = synthetic_frame(width=320, height=240)
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0,
                          propose_structures=False).detect(frame, [])
    assert len(props) == 3 and not any(p.extras.get("structure") for p in props)


@pytest.fixture(scope="module")
def conse(encoder) -> ConSEEmbedder:  # type: ignore[no-untyped-def]
    return ConSEEmbedder(encoder=encoder, top_k=3, center=True)


def test_conse_of_a_one_hot_is_the_class_embedding(conse: ConSEEmbedder) -> None:
    p = np.zeros(len(conse.class_names), np.float32)
    idx = conse.class_names.index("analog clock")
    p[idx] = 1.0
    assert np.allclose(conse.conse(p), conse.class_emb[idx], atol=1e-5)
    # the f_vis space scores "clock" above "mug" for an analog clock
    e = conse.embed_text(["clock", "mug"])
    f = conse.to_visual(conse.class_emb[idx])
    assert float(e[0] @ f) > float(e[1] @ f)


def test_csls_coordinate_gives_cosine_minus_hubness(conse: ConSEEmbedder) -> None:
    from services.perception.embedded import CSLS_K, HUB_BETA

    f = conse.class_emb[5]
    e_aug = conse.embed_text(["lamp"])[0]
    e = conse._centred(conse.encoder.encode(["lamp"]))[0]
    r = np.sort(conse.class_emb @ e)[-CSLS_K:].mean()
    want = (float(f @ e) - r) / (np.sqrt(1 + HUB_BETA**2) * np.sqrt(1 + (r / HUB_BETA) ** 2))
    assert float(conse.to_visual(f) @ e_aug) == pytest.approx(want, abs=1e-5)
    assert e_aug.shape == (conse.encoder.dim + 1,) and np.linalg.norm(e_aug) == pytest.approx(1.0, abs=1e-5)


def test_conse_mixes_top_k_by_probability(conse: ConSEEmbedder) -> None:
    p = np.zeros(len(conse.class_names), np.float32)
    p[[10, 20, 30, 40]] = [0.4, 0.3, 0.2, 0.1]  # top-3 keeps 10, 20, 30
    want = 0.4 * conse.class_emb[10] + 0.3 * conse.class_emb[20] + 0.2 * conse.class_emb[30]
    assert np.allclose(conse.conse(p), want / np.linalg.norm(want), atol=1e-5)


def test_classifier_probabilities_form_a_distribution(conse: ConSEEmbedder) -> None:
    img = np.random.default_rng(0).integers(0, 255, (50, 70, 3), dtype=np.uint8)
    p = conse.probabilities(img)
    assert p.shape == (1000,)
    # uint8 softmax output: classes under 1/256 quantise to zero, so the mass of a noise image is below 1
    assert (p >= 0).all() and 0 < p.sum() <= 1.02


def test_a_shelf_with_side_panels_is_one_structure_and_its_objects_stay_objects() -> None:
    # two boards (z 0.2, 0.5) between side panels standing on the floor, a back panel, a wall 5 cm behind; the left
    # panel (id 11) is seen from outside and, 0.4 x 0.5 m, would pass as an object: it must join the structure
    shelf, panel = 10, 11
    boxes = [
        Box((-1.0, -3.0, -0.02), (4.0, 3.0, 0.0), -1, (120, 120, 120)),  # floor
        Box((2.45, -3.0, 0.0), (2.5, 3.0, 2.5), -1, (200, 200, 190)),  # wall
        Box((2.0, -0.62, 0.0), (2.4, -0.6, 0.5), panel, (140, 90, 50)),
        Box((2.0, 0.6, 0.0), (2.4, 0.62, 0.5), shelf, (140, 90, 50)),
        Box((2.38, -0.6, 0.0), (2.4, 0.6, 0.5), shelf, (130, 80, 40)),  # back panel
        Box((2.0, -0.6, 0.18), (2.38, 0.6, 0.2), shelf, (150, 100, 60)),  # lower board
        Box((2.0, -0.62, 0.48), (2.4, 0.62, 0.5), shelf, (150, 100, 60)),  # top board
        Box((2.1, -0.1, 0.2), (2.2, 0.1, 0.32), 1, (200, 40, 40), "mug"),
    ]
    frame, _ = synthetic_frame(boxes=boxes, width=320, height=240, x_m=0.6, y_m=-1.0, yaw_rad=np.deg2rad(30.0))
    seg = frame.segmentation
    assert seg is not None
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0).detect(frame, [])
    structures = [p for p in props if p.extras.get("structure")]
    objects = [p for p in props if not p.extras.get("structure")]
    assert len(structures) == 1 and len(objects) == 1
    m = structures[0].mask
    assert (m & (seg == shelf)).sum() > 0.8 * (seg == shelf).sum()
    assert (m & (seg == panel)).sum() > 0.8 * (seg == panel).sum()
    assert (m & (seg < 0)).sum() < 0.02 * m.sum()  # neither wall nor floor
    assert _best_match(objects[0].mask, seg)[0] == 1


def _plane_points(h: int, w: int) -> np.ndarray:
    """A point map: a wall x = 3 m spanning y -1.5..1.5 m and z 0..2 m (rows: z down, columns: y)."""
    ys = np.linspace(-1.5, 1.5, w, dtype=np.float32)
    zs = np.linspace(2.0, 0.0, h, dtype=np.float32)
    P = np.zeros((h, w, 3), np.float32)
    P[..., 0] = 3.0
    P[..., 1] = ys[None, :]
    P[..., 2] = zs[:, None]
    return P


def test_a_small_piece_of_a_big_wall_is_a_wall_fragment_but_a_small_face_is_not() -> None:
    from services.perception.embedded import normals_from_points, vertical_plane_fragment

    h, w = 60, 90
    P = _plane_points(h, w)
    piece = np.zeros((h, w), bool)
    piece[20:30, 40:50] = True  # 0.34 x 0.34 m of the 3 x 2 m wall: small, yet on a big plane
    valid = np.ones((h, w), bool)
    N = normals_from_points(P)
    cam = np.array([0.0, 0.0, 1.0])
    assert vertical_plane_fragment(P, N, valid, piece, cam_xyz=cam, max_extent_m=0.9)
    # the same patch alone in the frame (the rest of the wall not seen: invalid depth) is an object-sized face
    alone = piece.copy()
    assert not vertical_plane_fragment(P, N, alone, piece, cam_xyz=cam, max_extent_m=0.9)
    # a big panel with the room seen behind it (8 of 90 columns 1 m further: 9% of the pixels) bounds nothing
    Pb = P.copy()
    Pb[:, :8, 0] = 4.0
    assert not vertical_plane_fragment(Pb, normals_from_points(Pb), valid, piece, cam_xyz=cam, max_extent_m=0.9)
    # a horizontal surface (the wall's points rotated so that the plane is z = const) is never a wall fragment
    Ph = P[..., [1, 2, 0]].copy()
    assert not vertical_plane_fragment(Ph, normals_from_points(Ph), valid, piece, cam_xyz=cam[[1, 2, 0]],
                                       max_extent_m=0.9)


def test_wall_fragments_are_not_proposed() -> None:
    # the back wall (seg -1) seen through a 0.3 x 0.25 m window of a 0.7 m high screen and above it: the window
    # alone is object-sized, but it lies on the plane of the big wall seen above the screen
    boxes = [
        Box((-1.0, -3.0, -0.02), (4.0, 3.0, 0.0), -1, (120, 120, 120)),  # floor
        Box((3.0, -3.0, 0.0), (3.05, 3.0, 2.5), -1, (200, 200, 190)),  # back wall
        Box((2.0, -3.0, 0.0), (2.1, -0.15, 0.7), 20, (90, 90, 160)),  # screen, left of the window
        Box((2.0, 0.15, 0.0), (2.1, 3.0, 0.7), 21, (90, 160, 90)),  # right of it
        Box((2.0, -0.15, 0.0), (2.1, 0.15, 0.3), 22, (160, 90, 90)),  # below it
        Box((2.0, -0.15, 0.55), (2.1, 0.15, 0.7), 23, (160, 90, 90)),  # above it: the window is z 0.3-0.55 m
    ]
    frame, _ = synthetic_frame(boxes=boxes, width=320, height=240)
    seg = frame.segmentation
    assert seg is not None
    kw = {"min_mask_pixels": 60, "max_instance_extent_m": 0.9, "max_depth_m": 8.0, "propose_structures": False}
    before = DepthProposer(drop_wall_fragments=False, **kw).detect(frame, [])
    assert any((p.mask & (seg < 0)).sum() > 0.9 * p.mask.sum() for p in before)  # the window would be an object
    after = DepthProposer(**kw).detect(frame, [])
    assert not any((p.mask & (seg < 0)).sum() > 0.5 * p.mask.sum() for p in after)


def _prior(idx_a: int, idx_b: int) -> dict[str, np.ndarray]:
    """A visual prior of two proposals, one-hot on class a and on class b (both crops)."""
    i = np.array([[idx_a], [idx_b]], np.int16)
    p = np.ones((2, 1), np.float32)
    return {"idx_crop": i, "p_crop": p, "idx_masked": i, "p_masked": p}


def test_mean_visual_calibration_subtracts_the_prior_mean(encoder) -> None:  # type: ignore[no-untyped-def]
    e = ConSEEmbedder(encoder=encoder, top_k=3, visual_calibration="mean", visual_prior=_prior(10, 20))
    t_a, t_b = e.class_emb[10], e.class_emb[20]
    assert np.allclose(e.mu_vis, (t_a + t_b) / 2, atol=1e-5)
    p = np.zeros(1000, np.float32)
    p[10] = 1.0
    want = (t_a - t_b) / np.linalg.norm(t_a - t_b)  # normalize(t_a - (t_a + t_b) / 2)
    assert np.allclose(l2_normalize(e.fused(p, p, 0.75)), want, atol=1e-5)


def test_visual_csls_penalises_labels_near_many_proposals(encoder) -> None:  # type: ignore[no-untyped-def]
    from services.perception.embedded import CSLS_K, HUB_BETA

    e = ConSEEmbedder(encoder=encoder, top_k=3, csls_visual=True, visual_prior=_prior(10, 20))
    assert e.prior_f is not None and e.prior_f.shape == (2, encoder.dim)
    e_plain = e._centred(e._encode(["lamp"]))[0]
    r = float(np.sort(e.prior_f @ e_plain)[-CSLS_K:].mean())  # K > 2: the mean over both proposals
    assert r == pytest.approx(float((e.class_emb[10] + e.class_emb[20]) @ e_plain) / 2, abs=1e-5)
    want = np.concatenate([e_plain, [-r / HUB_BETA]])
    assert np.allclose(e.embed_text(["lamp"])[0], want / np.linalg.norm(want), atol=1e-5)


def test_prompt_templates_average_the_template_sentences(conse: ConSEEmbedder) -> None:
    import copy

    from services.perception.embedded import PROMPT_TEMPLATES

    # a shallow copy with the templates switched on (the 1000 ImageNet names need not be re-encoded for this)
    e = copy.copy(conse)
    e.templates = PROMPT_TEMPLATES
    e.csls = False
    acc = sum(conse.encoder.encode([t.format("mug")])[0] for t in PROMPT_TEMPLATES)
    want = l2_normalize(l2_normalize(acc) - e.mu)
    assert np.allclose(e.embed_text(["mug"])[0], want, atol=1e-5)
    assert not np.allclose(want, conse._centred(conse.encoder.encode(["mug"]))[0], atol=1e-3)  # differs from plain


def test_visual_calibration_is_validated() -> None:
    from services.perception.config import PerceptionConfig

    with pytest.raises(ValueError, match="visual_calibration"):
        PerceptionConfig(visual_calibration="zscore")
    assert PerceptionConfig().drop_wall_fragments and PerceptionConfig().visual_calibration == "none"
