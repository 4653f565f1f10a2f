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
