"""The embedded backend's class-agnostic proposals and its ConSE embedding."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.embedded import ConSEEmbedder, DepthProposer, depth_edges, support_plane_heights
from services.perception.synthetic import Box, synthetic_frame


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
