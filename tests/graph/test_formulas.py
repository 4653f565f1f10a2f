"""Each PSGG formula on hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.graph.core import (
    association_score,
    bayes_update,
    count_weighted_embedding,
    greedy_one_to_one,
    in_frame_belief,
    log_bayes_update,
    shannon_entropy,
)
from services.graph.params import PsggParams
from services.graph.voxels import bounded_downsample, box_iou, spatial_overlap, voxel_downsample, voxel_keys


def test_association_is_the_weighted_sum() -> None:
    p = PsggParams(lambda_sp=0.4, lambda_vis=0.3, lambda_text=0.3)
    # 0.4 * 0.5 + 0.3 * 0.8 + 0.3 * 1.0 = 0.2 + 0.24 + 0.3
    assert association_score(0.5, 0.8, 1.0, p) == pytest.approx(0.74)
    p2 = PsggParams(lambda_sp=1.0, lambda_vis=0.0, lambda_text=0.0)
    assert association_score(0.25, 0.9, 0.9, p2) == pytest.approx(0.25)


def test_lambdas_must_sum_to_one() -> None:
    with pytest.raises(ValueError, match="must be 1"):
        PsggParams(lambda_sp=0.5, lambda_vis=0.3, lambda_text=0.3)


def test_spatial_overlap_is_the_fraction_of_points_in_node_voxels() -> None:
    node = np.array([[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]])
    keys = voxel_keys(node, 1.0)
    obs = np.array([[0.2, 0.2, 0.2],  # voxel (0,0,0): node has it
                    [1.9, 0.1, 0.9],  # voxel (1,0,0): node has it
                    [2.5, 0.5, 0.5],  # voxel (2,0,0): no
                    [-0.5, 0.5, 0.5]])  # voxel (-1,0,0): no
    assert spatial_overlap(obs, keys, 1.0) == pytest.approx(0.5)
    assert spatial_overlap(obs[:2], keys, 1.0) == pytest.approx(1.0)
    assert spatial_overlap(obs[2:], keys, 1.0) == 0.0


def test_count_weighted_embedding_then_l2() -> None:
    # (3 * (1, 0) + 1 * (0, 1)) / 4 = (0.75, 0.25), normalised = (3, 1) / sqrt(10)
    out = count_weighted_embedding(np.array([1.0, 0.0]), 3, np.array([0.0, 1.0]))
    np.testing.assert_allclose(out, np.array([3.0, 1.0]) / math.sqrt(10))
    # two nodes of 1 and 1 detections: the bisector
    out2 = count_weighted_embedding(np.array([1.0, 0.0]), 1, np.array([0.0, 1.0]), 1)
    np.testing.assert_allclose(out2, np.array([1.0, 1.0]) / math.sqrt(2))


def test_in_frame_belief_is_the_temperature_softmax_of_cosine() -> None:
    E = np.array([[1.0, 0.0], [0.0, 2.0]])  # e_c need not be unit: cosine normalises
    q = in_frame_belief(np.array([3.0, 0.0]), E, tau=2.0)  # sims 1 and 0
    np.testing.assert_allclose(q, [math.e**2 / (math.e**2 + 1), 1 / (math.e**2 + 1)])
    q2 = in_frame_belief(np.array([0.6, 0.8]), E, tau=1.0)  # sims 0.6, 0.8
    np.testing.assert_allclose(q2, [math.exp(0.6) / (math.exp(0.6) + math.exp(0.8)),
                                    math.exp(0.8) / (math.exp(0.6) + math.exp(0.8))])


def test_bayes_update_is_the_normalised_product() -> None:
    post = bayes_update(np.array([0.5, 0.3, 0.2]), np.array([0.2, 0.5, 0.3]))
    # products 0.10, 0.15, 0.06; sum 0.31
    np.testing.assert_allclose(post, [0.10 / 0.31, 0.15 / 0.31, 0.06 / 0.31])
    # a zero prior stays zero
    np.testing.assert_allclose(bayes_update(np.array([0.0, 1.0]), np.array([0.9, 0.1])), [0.0, 1.0])


def test_log_space_update_survives_extreme_confidence() -> None:
    # p = (1 - 1e-300, 1e-300) style evidence repeated: probabilities alone would underflow to 0/0
    log_p = np.log(np.array([0.5, 0.5]))
    log_q = np.array([0.0, -800.0])
    for _ in range(3):
        log_p = log_bayes_update(log_p, log_q)
    assert np.all(np.isfinite(log_p[:1])) and log_p[0] == pytest.approx(0.0)
    assert log_p[1] == pytest.approx(-2400.0)


def test_entropy_natural_log() -> None:
    assert shannon_entropy(np.array([0.5, 0.25, 0.25])) == pytest.approx(1.5 * math.log(2))
    assert shannon_entropy(np.full(4, 0.25)) == pytest.approx(math.log(4))
    assert shannon_entropy(np.array([1.0, 0.0, 0.0])) == 0.0


def test_greedy_assignment_is_one_to_one() -> None:
    # both observations prefer node 0; the stronger (row 1, 0.95) gets it, row 0 falls back to node 1 (0.7)
    got = greedy_one_to_one(np.array([[0.9, 0.7], [0.95, 0.6]]), threshold=0.5)
    assert got == {1: 0, 0: 1}
    # row 1's only alternative is below threshold: it is left unassigned (a new node)
    assert greedy_one_to_one(np.array([[0.9, 0.8], [0.85, 0.1]]), threshold=0.5) == {0: 0}
    assert greedy_one_to_one(np.zeros((0, 3)), threshold=0.5) == {}


def test_voxel_downsample_keeps_centroids_and_bound() -> None:
    pts = np.array([[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [1.5, 0.5, 0.5]])
    out = voxel_downsample(pts, 1.0)
    np.testing.assert_allclose(sorted(out.tolist()), [[0.2, 0.2, 0.2], [1.5, 0.5, 0.5]], atol=1e-6)
    grid = np.stack(np.meshgrid(*[np.arange(0, 1, 0.01)] * 3), axis=-1).reshape(-1, 3)  # 1e6 points
    bounded, voxel_m = bounded_downsample(grid, 0.01, 5000)
    assert len(bounded) <= 5000 and voxel_m == pytest.approx(0.08)  # 0.01 -> 0.02 -> 0.04 -> 0.08 (12.5^3 cells)


def test_box_iou() -> None:
    a = (np.zeros(3), np.ones(3))
    b = (np.array([0.5, 0.0, 0.0]), np.array([1.5, 1.0, 1.0]))
    assert box_iou(*a, *b) == pytest.approx(0.5 / 1.5)
    assert box_iou(*a, np.array([2.0, 0, 0]), np.array([3.0, 1, 1])) == 0.0
