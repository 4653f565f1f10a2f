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


def test_prompt_templates_average_the_template_sentences(conse: ConSEEmbedder) -> None:
    import copy

    from services.perception.embedded import PROMPT_TEMPLATES

    # a shallow copy with the templates switched on (the 1000 ImageNet names need not be re-encoded for this)
    e = copy.copy(conse)
    e.templates = PROMPT_TEMPLATES
    acc = sum(conse.encoder.encode([t.format("mug")])[0] for t in PROMPT_TEMPLATES)
    want = l2_normalize(l2_normalize(acc) - e.mu)
    assert np.allclose(e.embed_text(["mug"])[0], want, atol=1e-5)
    assert not np.allclose(want, conse._centred(conse.encoder.encode(["mug"]))[0], atol=1e-3)  # differs from plain


def test_visual_calibration_is_validated() -> None:
    from services.perception.config import PerceptionConfig

    with pytest.raises(ValueError, match="visual_calibration"):
        PerceptionConfig(visual_calibration="zscore")
    assert PerceptionConfig().drop_wall_fragments and PerceptionConfig().visual_calibration == "none"


def test_f_vis_and_label_embeddings_are_plain_unit_vectors_of_the_text_space(conse: ConSEEmbedder) -> None:
    # no extra (hubness) coordinate: cos(f_vis, e_c) is the ConSE cosine itself, the same for every label
    f = conse.class_emb[5]
    e = conse.embed_text(["lamp", "canister"])
    plain = conse._centred(conse.encoder.encode(["lamp", "canister"]))
    assert e.shape == (2, conse.encoder.dim) and conse.dim == conse.encoder.dim
    assert np.allclose(conse.to_visual(f) @ e.T, f @ plain.T, atol=1e-5)


def test_stored_tables_match_the_default_recipe(encoder) -> None:  # type: ignore[no-untyped-def]
    """The shipped ImageNet-name table and label prior are the default embedder's (a recipe change without
    refitting, bench/perception.py --fit-embedded, fails here)."""
    from services.perception.backends import build_perceiver
    from services.perception.config import PerceptionConfig
    from services.perception.embedded import NAMES_CACHE_PATH, cached_text_embeddings, models_dir

    lines = [ln.strip() for ln in (models_dir() / "efficientnet_labels.txt").read_text().splitlines() if ln.strip()]
    p = build_perceiver(PerceptionConfig(), encoder=encoder)
    e = p.embedder
    assert isinstance(e, ConSEEmbedder)
    table = cached_text_embeddings(e._names_key(lines), NAMES_CACHE_PATH)
    assert table is not None and table.shape == (1000, encoder.dim)
    assert np.allclose(table[[0, 409, 999]], encoder.encode([lines[0], lines[409], lines[999]]), atol=2e-3)
    assert e.prior_f is not None and len(e.prior_f) > 500
    assert e.projection is not None and "-proj" in e.recipe  # the default recipe ships its learned projection
    b = p.vocabulary().label_log_prior
    assert b is not None and b.shape == (len(p.labels),) and np.abs(b).max() > 0.1


def test_no_label_is_a_sink_on_uninformative_inputs(encoder) -> None:  # type: ignore[no-untyped-def]
    """No label of the default vocabulary may win more than MAX_SHARE (20 labels: 5% each if even):
    - of uninformative inputs, random ImageNet distributions (Dirichlet(0.1) over the 1000 classes) through the
      ConSE scoring itself (b = 0): the former CSLS coordinate, a per-label temperature, made canister win 19.5%
      and stapler 18% of them;
    - of the stored unlabelled training proposals with the fitted prior adjustment b (mean belief uniform there
      does not by itself bound any label's argmax share).
    With b, random inputs unlike any rendered crop favour the labels rare on rendered crops (toy ~28%): b is a
    correction for the proposal distribution, not for arbitrary inputs (docs/perception.md)."""
    from services.perception.backends import build_perceiver
    from services.perception.config import PerceptionConfig
    from services.perception.core import in_frame_belief

    max_share = 0.15
    p = build_perceiver(PerceptionConfig(), encoder=encoder)
    e = p.embedder
    assert isinstance(e, ConSEEmbedder) and e.prior_f is not None
    rng = np.random.default_rng(0)
    probs = rng.dirichlet(np.full(1000, 0.1), size=400).astype(np.float32)
    f = np.stack([e.to_visual(e.conse(pr)) for pr in probs])
    for name, x, b in (("random ImageNet distributions", f, None),
                       ("training proposals", e.prior_f, p.label_log_prior)):
        q = in_frame_belief(x, p.label_embeddings, p.params.tau, b)
        share = np.bincount(q.argmax(axis=1), minlength=len(p.labels)) / len(q)
        worst = int(share.argmax())
        assert share[worst] <= max_share, f"{p.labels[worst]} wins {share[worst]:.1%} of the {name}"


def test_batched_probabilities_equal_one_at_a_time(conse: ConSEEmbedder) -> None:
    rng = np.random.default_rng(1)
    imgs = [rng.integers(0, 255, (30 + 7 * i, 50, 3), dtype=np.uint8) for i in range(3)]
    fills = [None, np.array([10, 200, 30], np.uint8), None]
    batch = conse.probabilities_batch(imgs, fills)
    assert batch.shape == (3, 1000)
    for i in range(3):
        assert np.allclose(batch[i], conse.probabilities(imgs[i], fills[i]))
    # the fill reaches the classifier (padding of a 37 x 50 crop)
    assert not np.allclose(conse.probabilities(imgs[1], fills[1]), conse.probabilities(imgs[1]))


def test_ssd_expert_names_an_upscaled_rendered_mug_a_cup(encoder) -> None:  # type: ignore[no-untyped-def]
    """A 72 x 59 crop of a rendered mug (train scene train-02, view 0): upscaled to a 150 x 150 mosaic cell of
    SSD's 300 x 300 input the COCO detector calls it a cup; the same mug at its size in a 640 x 480 frame shrunk to
    300 x 300 is not found. The expert's vector then scores a cup-like label of the default vocabulary highest."""
    from pathlib import Path

    import cv2

    from services.perception.config import DEFAULT_VOCABULARY
    from services.perception.core import square_pad
    from services.perception.embedded import SSDExpert

    crop = cv2.cvtColor(cv2.imread(str(Path(__file__).parent / "data" / "mug_crop.png")), cv2.COLOR_BGR2RGB)
    assert crop.shape[:2] == (59, 72)
    ssd = SSDExpert()
    fill = crop.reshape(-1, 3).mean(axis=0).round().astype(np.uint8)
    s = ssd.scores([square_pad(crop, fill)])[0]
    assert ssd.names[int(s.argmax())] == "cup" and s.max() > 0.5
    frame = np.empty((480, 640, 3), np.uint8)
    frame[:] = fill
    frame[200:259, 300:372] = crop
    assert ssd.scores([cv2.resize(frame, (300, 300))])[0][ssd.names.index("cup")] < 0.3
    e = ConSEEmbedder(encoder=encoder, ssd=ssd, ssd_weight=0.5, prior_adjust=False)
    labels = list(DEFAULT_VOCABULARY)
    best = labels[int(np.argmax(e.embed_text(labels) @ l2_normalize(e.ssd_conse(s))))]
    assert best in ("cup", "mug")


def test_label_priors_are_stored_per_recipe(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from services.perception.embedded import load_label_prior, load_label_priors, save_label_prior

    path = tmp_path / "prior.npz"
    a, b = np.ones((3, 4), np.float32), np.full((2, 4), 0.5, np.float32)
    save_label_prior(a, "recipe-a", "cmd a", path)
    save_label_prior(b, "recipe-b", "cmd b", path)
    save_label_prior(2 * a, "recipe-a", "cmd a2", path)  # replaces a, keeps b
    assert set(load_label_priors(path)) == {"recipe-a", "recipe-b"}
    got = load_label_prior("recipe-a", path)
    assert got is not None and np.allclose(got[0], 2.0) and got[1] == "recipe-a"
    assert load_label_priors(path)["recipe-b"][1] == "cmd b"
    assert load_label_prior("recipe-c", path) is None


def test_a_learned_projection_is_used_only_for_the_recipe_it_was_fitted_for(encoder) -> None:  # type: ignore[no-untyped-def]
    from services.perception.embedded import SSDExpert
    from services.perception.projection import TextProjection

    ssd = SSDExpert()
    base = ConSEEmbedder(encoder=encoder, ssd=ssd, ssd_weight=0.5, prior_adjust=False)
    lamp = base.embed_text(["lamp"])[0]
    # every input maps to "lamp": what ConSE says about these crops no longer matters at blend 0
    W = np.tile(lamp, (2 * len(base.class_names) + len(ssd.names), 1))
    proj = TextProjection(W=W, blend=0.0, lam=1.0, base_recipe=base.base_recipe)
    e = ConSEEmbedder(encoder=encoder, ssd=ssd, ssd_weight=0.5, prior_adjust=False,
                      projections={base.base_recipe: proj})
    assert e.projection is proj and f"-proj{proj.key}" in e.recipe and e.base_recipe == base.recipe
    frame, _ = synthetic_frame(width=320, height=240)
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0,
                          propose_structures=False).detect(frame, [])
    f = e.embed_instances(frame, props, fusion_weight_crop=0.75, labels=["lamp", "mug"])
    assert len(f) == 3 and np.allclose(f @ lamp, 1.0, atol=1e-5)
    assert not np.allclose(e.last_conse, e.last_inputs)  # the ConSE vectors are kept for the fit
    # a crop-only recipe without the SSD expert is another recipe: this projection is not used for it
    e2 = ConSEEmbedder(encoder=encoder, ssd=None, ssd_weight=0.0, prior_adjust=False, fusion_weight_crop=1.0,
                       projections={base.base_recipe: proj})
    assert e2.projection is None and "-proj" not in e2.recipe
    # its own projection (crop probabilities only) is
    W1 = np.tile(lamp, (len(base.class_names), 1))
    p1 = TextProjection(W=W1, blend=0.0, lam=1.0, base_recipe=e2.base_recipe)
    e3 = ConSEEmbedder(encoder=encoder, ssd=None, ssd_weight=0.0, prior_adjust=False, fusion_weight_crop=1.0,
                       projections={e2.base_recipe: p1, base.base_recipe: proj})
    assert e3.projection is p1
    f3 = e3.embed_instances(frame, props, fusion_weight_crop=1.0, labels=["lamp", "mug"])
    assert np.allclose(f3 @ lamp, 1.0, atol=1e-5)


def test_a_projection_with_size_rows_names_objects_by_their_support_points(encoder) -> None:  # type: ignore[no-untyped-def]
    """Size rows only (image rows 0, blend 0): a proposal is named by the size bin of its height, so two
    instances that differ only in height get different labels, and without support points it refuses."""
    from services.perception.projection import SIZE_EDGES_M, TextProjection, size_features

    base = ConSEEmbedder(encoder=encoder, ssd=None, ssd_weight=0.0, prior_adjust=False, fusion_weight_crop=1.0)
    lamp, mug = base.embed_text(["lamp", "mug"])
    W = np.zeros((len(base.class_names) + 30, base.dim), np.float32)
    W[len(base.class_names):] = mug  # every size bin says mug ...
    W[len(base.class_names) + len(SIZE_EDGES_M) + 1 - 4:len(base.class_names) + len(SIZE_EDGES_M) + 1] = 5 * lamp
    proj = TextProjection(W=W, blend=0.0, lam=1.0, base_recipe=base.base_recipe, size_scale=0.5)  # ... tall: lamp
    e = ConSEEmbedder(encoder=encoder, ssd=None, ssd_weight=0.0, prior_adjust=False, fusion_weight_crop=1.0,
                      projections={base.base_recipe: proj})
    assert e.projection is proj and f"-proj{proj.key}" in e.recipe
    frame, _ = synthetic_frame(width=320, height=240)
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0,
                          propose_structures=False).detect(frame, [])[:2]
    short = np.random.default_rng(0).uniform([0, 0, 0], [0.06, 0.06, 0.1], size=(200, 3))
    tall = short * [1.0, 1.0, 5.0]  # 0.5 m tall: among the 4 largest height bins
    assert size_features(np.array([[0.06, 0.06, 0.45]]), scale=1.0)[0, 6:10].sum() == 1.0
    f = e.embed_instances(frame, props, fusion_weight_crop=1.0, labels=["lamp", "mug"], points=[short, tall])
    E = np.stack([lamp, mug])
    assert np.argmax(f @ E.T, axis=1).tolist() == [1, 0]
    with pytest.raises(ValueError, match="size"):
        e.embed_instances(frame, props, fusion_weight_crop=1.0, labels=["lamp", "mug"])


def test_worker_threads_give_the_serial_paths_f_vis_bit_for_bit(encoder) -> None:  # type: ignore[no-untyped-def]
    """Two worker threads (one single-threaded interpreter each, the SSD pass on one of them, workers.py) give
    exactly the serial path's crop probabilities, SSD scores and f_vis, also when the core drops a proposal after
    the crops were started (the SSD mosaics are then regrouped, as the serial path groups the kept ones)."""
    from services.perception.embedded import SSDExpert

    serial = ConSEEmbedder(encoder=encoder, ssd=SSDExpert(), ssd_weight=0.5, prior_adjust=False, num_threads=2)
    threaded = ConSEEmbedder(encoder=encoder, ssd=SSDExpert(threads=1), ssd_weight=0.5, prior_adjust=False,
                             num_threads=1, workers=2)
    assert len(threaded.workers.models) == 2 and threaded.workers.models[0] is not threaded.workers.models[1]
    frame, _ = synthetic_frame(width=320, height=240)
    props = DepthProposer(min_mask_pixels=60, max_instance_extent_m=0.9, max_depth_m=8.0,
                          propose_structures=False).detect(frame, [])
    props = props * 2  # 6 proposals: two SSD mosaics
    for w in (0.75, 1.0):
        f_serial = serial.embed_instances(frame, props, fusion_weight_crop=w, labels=["lamp", "mug"])
        p_serial, ssd_serial = serial.last_probs[0].copy(), serial.last_ssd
        f_threaded = threaded.embed_instances(frame, props, fusion_weight_crop=w, labels=["lamp", "mug"])
        assert f_serial.shape == (6, threaded.dim) and np.array_equal(f_serial, f_threaded)
        assert np.array_equal(p_serial, threaded.last_probs[0]) and np.array_equal(ssd_serial, threaded.last_ssd)
        keep = [0, 2, 3, 5]
        pending = threaded.start_instances(frame, props, fusion_weight_crop=w, labels=["lamp", "mug"])
        f_kept = pending.finish(keep)
        want = serial.embed_instances(frame, [props[i] for i in keep], fusion_weight_crop=w, labels=["lamp", "mug"])
        assert np.array_equal(f_kept, want) and np.array_equal(threaded.last_ssd, serial.last_ssd)
    # the kept subset regroups the mosaics: its SSD scores are not a row subset of all six's
    assert not np.array_equal(ssd_serial[keep], serial.last_ssd)
