"""Unit tests of the pure pipeline helpers, with hand-computed expectations."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.config import ConfigError, load_config
from services.perception.config import PerceptionConfig
from services.perception.core import (
    crop_pair,
    dbscan_labels,
    denoise_points,
    fuse_visual,
    in_frame_belief,
    mask_bbox,
    validate_frame,
    vocabulary_id,
    voxel_downsample,
)
from services.perception.synthetic import synthetic_frame


def test_vocabulary_id_is_stable_and_depends_on_model_and_labels() -> None:
    a = vocabulary_id("m", ["mug", "clock"])
    assert a == vocabulary_id("m", ["mug", "clock"])
    assert len(a) == 16
    assert a != vocabulary_id("m", ["clock", "mug"])
    assert a != vocabulary_id("m2", ["mug", "clock"])
    assert vocabulary_id("m", ["ab", "c"]) != vocabulary_id("m", ["a", "bc"])


def test_mask_bbox_is_exclusive_max() -> None:
    mask = np.zeros((10, 12), bool)
    mask[2:5, 3:9] = True
    assert mask_bbox(mask) == (3, 2, 9, 5)
    assert mask_bbox(np.zeros((4, 4), bool)) is None


def test_dbscan_two_clusters_and_noise() -> None:
    line_a = np.array([[0.01 * i, 0, 0] for i in range(10)])
    line_b = np.array([[1 + 0.01 * i, 0, 0] for i in range(5)])
    outlier = np.array([[5.0, 5.0, 5.0]])
    labels = dbscan_labels(np.vstack([line_a, line_b, outlier]), eps_m=0.015, min_points=3)
    # every inner point of a 1 cm line has 2 neighbours within 1.5 cm (+ itself = 3): core; ends are border points
    assert len(set(labels[:10])) == 1 and labels[0] >= 0
    assert len(set(labels[10:15])) == 1 and labels[10] >= 0
    assert labels[0] != labels[10]
    assert labels[15] == -1


def test_dbscan_min_points_makes_sparse_points_noise() -> None:
    pts = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.2, 0, 0]])
    assert (dbscan_labels(pts, eps_m=0.05, min_points=2) == -1).all()


def test_denoise_keeps_largest_cluster() -> None:
    big = np.random.default_rng(0).uniform(0, 0.1, (300, 3))
    small = np.random.default_rng(1).uniform(1.0, 1.03, (30, 3))
    out = denoise_points(np.vstack([big, small]), eps_m=0.03, min_points=5, voxel_m=0.0)
    assert len(out) == 300
    assert out.max() <= 0.1


def test_voxel_downsample_one_point_per_voxel() -> None:
    pts = np.array([[0.001, 0.001, 0.001], [0.002, 0.002, 0.002], [0.015, 0.0, 0.0]])
    assert len(voxel_downsample(pts, 0.01)) == 2
    assert len(voxel_downsample(pts, 0.0)) == 3


def test_fuse_visual_weighted_sum() -> None:
    f = fuse_visual(np.array([[2.0, 0.0]]), np.array([[0.0, 1.0]]), 0.5)
    assert np.allclose(f, [[math.sqrt(0.5), math.sqrt(0.5)]])
    # w = 0.75: (0.75, 0.25) normalised
    f = fuse_visual(np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]), 0.75)
    assert np.allclose(f, [[0.75 / math.hypot(0.75, 0.25), 0.25 / math.hypot(0.75, 0.25)]])


def test_in_frame_belief_is_tempered_softmax_of_cosine() -> None:
    q = in_frame_belief(np.array([3.0, 0.0]), np.array([[1.0, 0.0], [0.0, 1.0]]), tau=2.0)
    # cos = (1, 0): q = (e^2, 1) / (e^2 + 1)
    assert q.shape == (1, 2)
    assert q[0, 0] == pytest.approx(math.e**2 / (math.e**2 + 1), rel=1e-5)
    assert q.sum() == pytest.approx(1.0)


def test_crop_pair_zero_pads_outside_mask() -> None:
    rgb = np.full((6, 8, 3), 200, np.uint8)
    mask = np.zeros((6, 8), bool)
    mask[1:4, 2:5] = True
    mask[1, 2] = False
    crop, masked = crop_pair(rgb, mask, (2, 1, 5, 4))
    assert crop.shape == (3, 3, 3) and masked.shape == (3, 3, 3)
    assert masked[0, 0].tolist() == [0, 0, 0]
    assert masked[1, 1].tolist() == [200, 200, 200]
    crop_m, _ = crop_pair(rgb, mask, (2, 1, 5, 4), margin=1.0)
    assert crop_m.shape == (6, 8, 3)  # 3 px of margin each side, clipped to the image


def test_validate_frame_accepts_good_and_names_bad() -> None:
    frame, _ = synthetic_frame(width=64, height=48)
    assert validate_frame(frame) is None
    zero = dataclasses.replace(frame, depth=np.zeros_like(frame.depth))
    assert "no valid return" in (validate_frame(zero) or "")
    nan = frame.depth.copy()
    nan[3, 3] = np.nan
    assert "NaN" in (validate_frame(dataclasses.replace(frame, depth=nan)) or "")
    wrong = dataclasses.replace(frame, rgb=frame.rgb[:, :10])
    assert "rgb shape" in (validate_frame(wrong) or "")
    empty = dataclasses.replace(frame, rgb=np.zeros((0, 0, 3), np.uint8))
    assert validate_frame(empty) == "empty image"
    far = dataclasses.replace(frame, depth=np.full_like(frame.depth, 50.0))
    assert validate_frame(far, max_depth_m=8.0) is not None


def test_config_vocabulary_from_env_and_validation() -> None:
    env = {"SCOUT_VOCABULARY": "mug, cereal box ,clock", "SCOUT_BACKEND": "simulated"}
    cfg = load_config(PerceptionConfig, env=env)
    assert cfg.vocabulary == ["mug", "cereal box", "clock"]
    assert cfg.backend == "simulated"
    with pytest.raises(ConfigError):
        load_config(PerceptionConfig, env={"SCOUT_BACKEND": "yolo"})
    with pytest.raises(ConfigError):
        load_config(PerceptionConfig, env={"SCOUT_VOCABULARY": "mug,mug"})
    with pytest.raises(ValueError):
        PerceptionConfig(fusion_weight_crop=1.5)


def test_dbscan_border_points_join_a_core_neighbours_cluster() -> None:
    # a chain of 5 points 1 cm apart (min_points 3: the three inner ones are core, the two ends are border
    # points) and a far pair (noise); eps 1.5 cm
    chain = np.array([[0.01 * i, 0.0, 0.0] for i in range(5)])
    far = np.array([[1.0, 0.0, 0.0], [1.01, 0.0, 0.0]])
    labels = dbscan_labels(np.vstack([chain, far]), eps_m=0.015, min_points=3)
    assert (labels[:5] == labels[0]).all() and labels[0] >= 0
    assert (labels[5:] == -1).all()


def test_crop_pair_fills_with_the_box_mean_colour() -> None:
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[1:4, 2:5] = [90, 30, 60]
    rgb[1, 2] = [0, 0, 0]  # outside the mask, inside the box
    mask = np.zeros((6, 8), bool)
    mask[1:4, 2:5] = True
    mask[1, 2] = False
    _, masked = crop_pair(rgb, mask, (2, 1, 5, 4), fill="mean")
    want = np.round(np.array([90, 30, 60]) * 8 / 9).astype(int).tolist()  # 8 of 9 box pixels coloured
    assert masked[0, 0].tolist() == want and masked[1, 1].tolist() == [90, 30, 60]
    with pytest.raises(ValueError, match="fill"):
        crop_pair(rgb, mask, (2, 1, 5, 4), fill="blue")


def test_square_pad_uses_the_fill_colour() -> None:
    from services.perception.core import square_pad

    out = square_pad(np.full((2, 4, 3), 7, np.uint8), fill=[1, 2, 3])
    assert out.shape == (4, 4, 3) and out[0, 0].tolist() == [1, 2, 3] and out[1, 0].tolist() == [7, 7, 7]


def test_in_frame_belief_adds_the_label_bias() -> None:
    q = in_frame_belief(np.array([1.0, 0.0]), np.array([[1.0, 0.0], [0.0, 1.0]]), tau=2.0, bias=np.array([0.0, 2.0]))
    assert q[0, 0] == pytest.approx(0.5, abs=1e-6)  # 2 * 1 + 0 against 2 * 0 + 2


def _square(h: int, w: int, y0: int, x0: int, n: int) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[y0: y0 + n, x0: x0 + n] = True
    return m


def test_view_quality_border_area_and_occlusion() -> None:
    from services.perception.core import view_quality

    g_area = 1.0 - math.exp(-1600 / 800)  # a 40 x 40 mask
    depth = np.full((100, 120), 2.0, np.float32)
    # fully inside, background at the same depth (no depth edge): only the area factor
    assert view_quality(_square(100, 120, 30, 40, 40), depth) == pytest.approx(g_area, abs=1e-6)
    # cut by the left image border: 40 of its 156 contour pixels lie on the border
    assert view_quality(_square(100, 120, 30, 0, 40), depth) == pytest.approx((1 - 40 / 156) * g_area, abs=1e-6)
    # something nearer (1.5 m) right of it: its right column (40 of 156 contour pixels) is occluded
    near = depth.copy()
    near[:, 80:] = 1.5
    assert view_quality(_square(100, 120, 30, 40, 40), near) == pytest.approx((1 - 40 / 156) * g_area, abs=1e-6)
    # the background behind (3 m) does not occlude; no depth (0) is no evidence either
    far = depth.copy()
    far[:, 80:] = 3.0
    far[:, :40] = 0.0
    assert view_quality(_square(100, 120, 30, 40, 40), far) == pytest.approx(g_area, abs=1e-6)
    # a smaller mask scores lower, an empty one 0, and the value stays in [0, 1]
    assert view_quality(_square(100, 120, 30, 40, 10), depth) < 0.2
    assert view_quality(np.zeros((100, 120), bool), depth) == 0.0
    whole = np.ones((100, 120), bool)
    assert 0.0 <= view_quality(whole, depth) <= 1.0 and view_quality(whole, depth) == pytest.approx(0.0)


class _BiasedEmbedder:
    """Every instance embeds to e_0 (label 0's text embedding); the prior adjustment favours label 1 by 3 nats."""

    model_id = "stub"
    dim = 2

    def embed_text(self, texts):  # type: ignore[no-untyped-def]
        return np.eye(2, dtype=np.float32)[: len(texts)] if len(texts) > 1 else np.array([[1.0, 0.0]], np.float32)

    def embed_instances(self, frame, proposals, *, fusion_weight_crop, labels):  # type: ignore[no-untyped-def]
        return np.tile(np.array([1.0, 0.0], np.float32), (len(proposals), 1))

    def label_log_prior(self, labels, label_embeddings, tau):  # type: ignore[no-untyped-def]
        return np.array([0.0, 3.0], np.float32)


def test_perceiver_publishes_and_applies_the_label_prior() -> None:
    from services.perception.core import Perceiver, PipelineParams
    from services.perception.embedded import DepthProposer

    prop = DepthProposer(min_mask_pixels=40, max_instance_extent_m=0.9, max_depth_m=8.0)
    p = Perceiver(backend="embedded", labels=["a", "b"], detector=prop, segmenter=prop, embedder=_BiasedEmbedder(),
                  params=PipelineParams(tau=2.0, min_mask_pixels=40, min_points=5))
    voc = p.vocabulary()
    assert voc.label_log_prior is not None and voc.label_log_prior.tolist() == [0.0, 3.0]
    frame, _ = synthetic_frame(width=160, height=120)
    obs = p.process(frame).observations
    assert obs
    want = math.exp(3.0) / (math.exp(2.0) + math.exp(3.0))  # softmax(2 * [1, 0] + [0, 3])
    for o in obs:
        assert o.label == "b" and float(o.label_scores[1]) == pytest.approx(want, rel=1e-5)
        assert 0.0 < o.view_quality <= 1.0


class _StartingEmbedder(_BiasedEmbedder):
    """Records what the core starts and which of those it keeps (``start_instances`` / ``finish``)."""

    def __init__(self) -> None:
        self.started: list = []
        self.kept: list[int] = []
        self.points: list = []

    def start_instances(self, frame, proposals, *, fusion_weight_crop, labels):  # type: ignore[no-untyped-def]
        self.started = list(proposals)
        outer = self

        class _Pending:
            def finish(self, keep, *, points):  # type: ignore[no-untyped-def]
                outer.kept = list(keep)
                outer.points = list(points)
                return outer.embed_instances(frame, [outer.started[i] for i in outer.kept],
                                             fusion_weight_crop=fusion_weight_crop, labels=labels)

        return _Pending()


def test_perceiver_starts_the_embedder_before_denoising_and_keeps_only_denoised_proposals() -> None:
    from services.perception.core import Perceiver, PipelineParams
    from services.perception.embedded import DepthProposer

    prop = DepthProposer(min_mask_pixels=40, max_instance_extent_m=0.9, max_depth_m=8.0)
    frame, _ = synthetic_frame(width=160, height=120)
    emb = _StartingEmbedder()
    params = PipelineParams(tau=2.0, min_mask_pixels=40, min_points=5)
    obs = Perceiver(backend="embedded", labels=["a", "b"], detector=prop, segmenter=prop, embedder=emb,
                    params=params).process(frame).observations
    assert obs and len(emb.started) == len(obs) and emb.kept == list(range(len(obs)))
    # the denoised support points reach finish (a projection with size rows measures them), one set per kept one
    assert len(emb.points) == len(obs)
    assert all(np.array_equal(p, o.points) for p, o in zip(emb.points, obs, strict=True))
    # a support-point minimum only the largest instance meets: all are started, one is kept and observed
    sizes = [int(p.mask.sum()) for p in emb.started]
    big = int(np.argmax(sizes))
    emb2 = _StartingEmbedder()
    few = Perceiver(backend="embedded", labels=["a", "b"], detector=prop, segmenter=prop, embedder=emb2,
                    params=PipelineParams(tau=2.0, min_mask_pixels=40, min_points=len(obs[big].points)))
    out = few.process(frame).observations
    assert len(emb2.started) == len(obs) and emb2.kept == [big] and len(out) == 1
    assert np.array_equal(out[0].mask, obs[big].mask)
