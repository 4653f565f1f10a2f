"""The Dirichlet belief, novelty weighting, same-frame merges and existence (services/graph/belief.py, existence.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.dirichlet import entropy_split, epistemic_gain, expected_epistemic
from common.geometry import PinholeIntrinsics, camera_pose
from services.graph.belief import label_probability, log_pool, view_novelty
from services.graph.core import CameraView, Psgg, Vocab
from services.graph.params import PsggParams
from services.graph.synthetic import box_surface, observation, unit

LABELS = ["mug", "clock", "bowl"]


def vocab3() -> Vocab:
    return Vocab.create(vocabulary_id="v", model_id="t", labels=LABELS, embeddings=np.eye(3))


def test_entropy_split_on_hand_computed_values() -> None:
    # Dir(1, 1): H(p) = ln 2; aleatoric = psi(3) - psi(2) = 1/2; epistemic = ln 2 - 1/2
    total, ale, epi = entropy_split(np.array([1.0, 1.0]))
    assert total == pytest.approx(math.log(2)) and ale == pytest.approx(0.5) and epi == pytest.approx(
        math.log(2) - 0.5)
    # Dir(2, 2): aleatoric = psi(5) - psi(3) = 1/3 + 1/4
    assert entropy_split(np.array([2.0, 2.0]))[1] == pytest.approx(1 / 3 + 1 / 4)


def test_expected_epistemic_equals_the_explicit_look_ahead() -> None:
    alpha = np.array([[3.0, 0.5, 1.5], [0.2, 0.2, 7.0]])
    inc = np.array([2.0, 0.7])
    explicit = []
    for a, d in zip(alpha, inc, strict=True):
        p = a / a.sum()
        explicit.append(sum(p[c] * entropy_split(a + d * np.eye(3)[c])[2] for c in range(3)))
    np.testing.assert_allclose(expected_epistemic(alpha, inc), explicit, rtol=1e-9)
    # a zero-evidence view gains nothing; more evidence gains more
    assert epistemic_gain(alpha, np.zeros(2)) == pytest.approx(np.zeros(2), abs=1e-12)
    assert np.all(epistemic_gain(alpha, 2 * inc) > epistemic_gain(alpha, inc))


def test_novelty_is_zero_for_a_repeated_view_and_one_at_theta_star() -> None:
    kw = {"theta_star_rad": math.pi / 4, "distance_scale": math.log(2.0)}
    past_b, past_d = np.array([0.3]), np.array([1.5])
    assert view_novelty(bearing_rad=0.3, distance_m=1.5, past_bearings_rad=past_b, past_distances_m=past_d,
                        **kw) == pytest.approx(0.0)
    assert view_novelty(bearing_rad=0.3 + math.pi / 8, distance_m=1.5, past_bearings_rad=past_b,
                        past_distances_m=past_d, **kw) == pytest.approx(math.sin(math.pi / 4))
    assert view_novelty(bearing_rad=0.3 + math.pi, distance_m=1.5, past_bearings_rad=past_b, past_distances_m=past_d,
                        **kw) == pytest.approx(1.0)
    assert view_novelty(bearing_rad=0.3, distance_m=3.0, past_bearings_rad=past_b, past_distances_m=past_d,
                        **kw) == pytest.approx(1.0)  # twice the range is a new view too
    assert view_novelty(bearing_rad=1.0, distance_m=1.0, past_bearings_rad=np.zeros(0), past_distances_m=np.zeros(0),
                        **kw) == 1.0


def test_label_probability_concentrates_on_agreeing_evidence_only() -> None:
    agreeing = label_probability(np.array([30.0, 5.0, 1.0]), samples=2000, seed=0)
    split = label_probability(np.array([30.0, 30.0, 1.0]), samples=2000, seed=0)
    assert agreeing[0] > 0.99
    assert 0.4 < split[0] < 0.6 and 0.4 < split[1] < 0.6


def test_log_pool_lets_one_view_rule_a_label_out_where_the_mean_does_not() -> None:
    q1, q2 = np.array([0.9, 0.1, 1e-6]), np.array([1e-6, 0.5, 0.5])  # view 2 rules out label 0, view 1 label 2
    mean = (q1 + q2) / 2.0
    geo = log_pool(np.log(q1) + np.log(q2), 2.0)
    assert int(np.argmax(mean)) == 0  # the mean follows the confident view
    expected = np.sqrt(q1 * q2) / np.sqrt(q1 * q2).sum()  # hand-written geometric mean
    np.testing.assert_allclose(geo, expected, rtol=1e-9)
    assert int(np.argmax(geo)) == 1  # the one label no view rules out
    np.testing.assert_allclose(log_pool(3.0 * np.log(q1), 3.0), q1 / q1.sum(), rtol=1e-9)  # one view, any weight
    np.testing.assert_allclose(log_pool(np.zeros(3), 0.0), np.full(3, 1 / 3))  # no weight: uniform


def test_log_pool_counts_repeated_views_once_as_well() -> None:
    g = Psgg(PsggParams(belief="dirichlet", label_pool="log", tau=5.0), vocab3())
    once = Psgg(PsggParams(belief="dirichlet", label_pool="log", tau=5.0), vocab3())
    for k in range(6):  # the same pose every time: novelty 0 after the first view
        g.integrate([observation(MUG, WRONG, unit([1, 0, 0]))], frame_id=k, camera_xy=(0.25, -1.5))
    once.integrate([observation(MUG, WRONG, unit([1, 0, 0]))], frame_id=0, camera_xy=(0.25, -1.5))
    (node,), (single,) = g.nodes.values(), once.nodes.values()
    np.testing.assert_allclose(node.weighted_q(3, "log"), single.weighted_q(3, "log"), atol=1e-9)
    assert node.entropy > 0.5


MUG = box_surface((0.2, 0.1, 0.4), (0.3, 0.2, 0.5))
# a view that leans to "clock" (cos 0.6 to mug, 0.8 to clock): a persistent error of the detector
WRONG = unit([0.6, 0.8, 0.0])


def repeated_views(belief: str, n: int) -> Psgg:
    g = Psgg(PsggParams(belief=belief, tau=5.0), vocab3())
    for k in range(n):  # the same pose every time: the same error again
        g.integrate([observation(MUG, WRONG, unit([1, 0, 0]))], frame_id=k, camera_xy=(0.25, -1.5))
    return g


def test_repeated_views_make_the_paper_certain_of_a_wrong_label_but_not_the_dirichlet_belief() -> None:
    (paper,) = repeated_views("paper", 8).nodes.values()
    (dirichlet,) = repeated_views("dirichlet", 8).nodes.values()
    assert LABELS[int(np.argmax(paper.belief))] == "clock" and paper.entropy < 0.05  # certain, and wrong
    (once,) = repeated_views("dirichlet", 1).nodes.values()
    assert dirichlet.entropy > 0.5 and abs(dirichlet.entropy - once.entropy) < 0.02  # one view's worth: uncertain
    np.testing.assert_allclose(dirichlet.weighted_q(3), once.weighted_q(3), atol=1e-9)  # the repeats added nothing


def test_merging_two_hypotheses_of_one_frame_averages_them() -> None:
    p = PsggParams(belief="dirichlet", tau=5.0)
    g = Psgg(p, vocab3())
    left, right = box_surface((0.0, 0.0, 0.4), (0.1, 0.1, 0.5)), box_surface((0.3, 0.0, 0.4), (0.4, 0.1, 0.5))
    q_a, q_b = unit([1, 0.2, 0]), unit([0.2, 1, 0])
    g.integrate([observation(left, q_a, unit([1, 0, 0])), observation(right, q_b, unit([0, 1, 0]))], frame_id=3,
                camera_xy=(0.2, -1.5))
    a, b = g.nodes[0], g.nodes[1]
    wq = (a.weighted_q(3) + b.weighted_q(3)) / 2.0  # both views full weight: the average of the two q
    g.merge_nodes(a, b)
    (node,) = g.nodes.values()
    assert len(node.evidence) == 1 and node.evidence[0].frame_id == 3  # one frame, not two
    np.testing.assert_allclose(node.weighted_q(3), wq, atol=1e-9)


def _depth_of_empty_room(intr: PinholeIntrinsics) -> np.ndarray:
    return np.full((intr.height, intr.width), 5.0, np.float32)  # a far wall behind everything


def test_a_fragment_seen_once_and_missed_twice_leaves_the_graph() -> None:
    intr = PinholeIntrinsics.from_fov(width=640, height=480, fov_y_rad=1.0)
    T = camera_pose(x_m=0.25, y_m=-1.0, yaw_rad=math.pi / 2, height_m=0.45, pitch_rad=0.0)
    cam = CameraView(depth=_depth_of_empty_room(intr), intrinsics=intr, T_world_cam=T)
    real = box_surface((0.0, 0.1, 0.3), (0.12, 0.2, 0.45))
    fragment = box_surface((0.35, 0.1, 0.35), (0.45, 0.2, 0.5))
    g = Psgg(PsggParams(belief="dirichlet", tau=5.0), vocab3())
    g.integrate([observation(real, unit([1, 0, 0]), unit([1, 0, 0])),
                 observation(fragment, unit([0, 1, 0]), unit([0, 1, 0]))], frame_id=1, camera_xy=(0.25, -1.0),
                camera=cam)
    assert len(g.to_message(version=1, frame_id=1, stamp_s=0.0).nodes) == 2
    for k in (2, 3):  # the real object is seen again, the fragment is in view and nothing matches it
        report = g.integrate([observation(real, unit([1, 0, 0]), unit([1, 0, 0]))], frame_id=k,
                             camera_xy=(0.25, -1.0), camera=cam)
        assert report.missed == [1]
    msg = g.to_message(version=3, frame_id=3, stamp_s=0.0)
    assert [n.node_id for n in msg.nodes] == [0] and msg.n_hidden == 1
    assert 1 in g.nodes  # kept in the state with its history


def test_a_node_out_of_view_or_occluded_is_not_missed() -> None:
    intr = PinholeIntrinsics.from_fov(width=640, height=480, fov_y_rad=1.0)
    ahead = camera_pose(x_m=0.25, y_m=-1.0, yaw_rad=math.pi / 2, height_m=0.45, pitch_rad=0.0)
    away = camera_pose(x_m=0.25, y_m=-1.0, yaw_rad=-math.pi / 2, height_m=0.45, pitch_rad=0.0)
    g = Psgg(PsggParams(belief="dirichlet", tau=5.0), vocab3())
    g.integrate([observation(MUG, unit([1, 0, 0]), unit([1, 0, 0]))], frame_id=1, camera_xy=(0.25, -1.0))
    far = _depth_of_empty_room(intr)
    assert g.integrate([], frame_id=2, camera_xy=(0.25, -1.0),
                       camera=CameraView(depth=far, intrinsics=intr, T_world_cam=away)).missed == []
    near_wall = np.full_like(far, 0.5)  # something 0.5 m in front of the camera hides the mug (1.15 m away)
    assert g.integrate([], frame_id=3, camera_xy=(0.25, -1.0),
                       camera=CameraView(depth=near_wall, intrinsics=intr, T_world_cam=ahead)).missed == []
    assert g.integrate([], frame_id=4, camera_xy=(0.25, -1.0),
                       camera=CameraView(depth=far, intrinsics=intr, T_world_cam=ahead)).missed == [0]
