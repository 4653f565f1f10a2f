"""The PSGG core on constructed scenes: association, fusion, belief over frames, view history, duplicate merge."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.graph.core import Psgg, Vocab, in_frame_belief
from services.graph.params import PsggParams
from services.graph.synthetic import box_surface, observation, unit

LABELS = ["mug", "clock"]


def vocab2() -> Vocab:
    return Vocab.create(vocabulary_id="v1", model_id="test", labels=LABELS, embeddings=np.eye(2))


def test_reobservation_fuses_embeddings_belief_and_views() -> None:
    g = Psgg(PsggParams(belief="paper", tau=2.0, point_voxel_m=0.001), vocab2())
    pts = box_surface((0.2, 0.1, 0.4), (0.3, 0.2, 0.5))
    g.integrate([observation(pts, unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0.25, -1.85))
    g.integrate([observation(pts, unit([0.6, 0.8]), unit([1, 0]))], frame_id=2, camera_xy=(2.25, 0.15))
    assert len(g.nodes) == 1
    node = next(iter(g.nodes.values()))
    assert node.n_detections == 2
    # count-weighted: (1 * (1, 0) + 1 * (0.6, 0.8)) / 2 = (0.8, 0.4) -> normalised (2, 1) / sqrt(5)
    np.testing.assert_allclose(node.f_vis, np.array([2.0, 1.0]) / math.sqrt(5), atol=1e-6)
    np.testing.assert_allclose(node.box_min, [0.2, 0.1, 0.4], atol=1e-6)
    np.testing.assert_allclose(node.box_max, [0.3, 0.2, 0.5], atol=1e-6)
    # uniform prior; q1 ∝ (e^2, e^0), q2 ∝ (e^1.2, e^1.6) -> posterior ∝ (e^3.2, e^1.6)
    p_mug = 1.0 / (1.0 + math.exp(-1.6))
    np.testing.assert_allclose(node.belief, [p_mug, 1 - p_mug], atol=1e-9)
    assert node.entropy == pytest.approx(-(p_mug * math.log(p_mug) + (1 - p_mug) * math.log(1 - p_mug)))
    # node centre (0.25, 0.15): camera straight "south" then "east"
    np.testing.assert_allclose(node.bearings_rad(), [-math.pi / 2, 0.0], atol=1e-6)
    msg = g.to_message(version=2, frame_id=2, stamp_s=0.0)
    assert msg.labels == LABELS and msg.nodes[0].label == "mug" and msg.nodes[0].n_detections == 2


def test_association_matrix_by_hand() -> None:
    p = PsggParams(belief="paper", lambda_sp=0.5, lambda_vis=0.25, lambda_text=0.25, overlap_voxel_m=0.1,
                   box_margin_m=0.0)
    g = Psgg(p, vocab2())
    node_pts = np.array([[0.05, 0.05, 0.05], [0.15, 0.05, 0.05]])
    g.integrate([observation(node_pts, unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0, -1))
    # half of d's points in the node's voxels; vis cos = 0.6, text cos = 1
    d = observation(np.array([[0.06, 0.02, 0.02], [0.19, 0.09, 0.09], [0.19, 0.15, 0.09], [0.19, 0.19, 0.09]]),
                    unit([0.6, 0.8]), unit([1, 0]))
    A = g.association_matrix([d])
    assert A.shape == (1, 1)
    # box check: d's box [0.06..0.19] x [0.02..0.19] meets the node's [0.05..0.15] x [0.05..0.05]
    assert A[0, 0] == pytest.approx(0.5 * 0.5 + 0.25 * 0.6 + 0.25 * 1.0)
    far = observation(node_pts + 5.0, unit([1, 0]), unit([1, 0]))
    assert g.association_matrix([far])[0, 0] == pytest.approx(0.25 + 0.25)  # S_sp = 0 after the box check


def test_two_identical_objects_in_one_frame_stay_two_nodes() -> None:
    g = Psgg(PsggParams(belief="paper", tau=2.0), vocab2())
    mug_a = box_surface((0.20, 0.1, 0.4), (0.28, 0.18, 0.5))
    mug_b = box_surface((0.30, 0.1, 0.4), (0.38, 0.18, 0.5))  # 2 cm gap, same look
    frame = [observation(mug_a, unit([1, 0.1]), unit([1, 0])), observation(mug_b, unit([1, 0.1]), unit([1, 0]))]
    g.integrate(frame, frame_id=1, camera_xy=(0.3, -1.5))
    assert len(g.nodes) == 2
    g.integrate(frame, frame_id=2, camera_xy=(0.8, -1.5))
    assert len(g.nodes) == 2
    assert sorted(n.n_detections for n in g.nodes.values()) == [2, 2]
    centres = sorted(float(n.center[0]) for n in g.nodes.values())
    assert centres[0] == pytest.approx(0.24, abs=0.01) and centres[1] == pytest.approx(0.34, abs=0.01)


def test_one_frame_never_puts_two_observations_into_one_node() -> None:
    pts = box_surface((0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    for merge in (False, True):
        g = Psgg(PsggParams(belief="paper", merge_enabled=merge), vocab2())
        g.integrate([observation(pts, unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0, -1))
        # two detections of the same object in frame 2: only one may join node 0 by association
        report = g.integrate([observation(pts, unit([1, 0]), unit([1, 0])),
                              observation(pts, unit([1, 0]), unit([1, 0]))], frame_id=2, camera_xy=(0, -1))
        assert len(report.updated) == 1 and len(report.created) == 1
        if merge:  # ...and the graph-level merge then folds the duplicate in explicitly
            assert len(g.nodes) == 1 and next(iter(g.nodes.values())).n_detections == 3
            assert report.merged == [(0, 1)]
        else:
            assert len(g.nodes) == 2


def test_support_points_stay_bounded() -> None:
    g = Psgg(PsggParams(belief="paper", max_points_per_node=300), vocab2())
    pts = box_surface((0.0, 0.0, 0.0), (0.5, 0.5, 0.5))  # ~13k points
    rng = np.random.default_rng(0)
    for f in range(5):
        jitter = rng.normal(0, 0.002, pts.shape)
        g.integrate([observation(pts + jitter, unit([1, 0]), unit([1, 0]))], frame_id=f, camera_xy=(0, -2))
    (node,) = g.nodes.values()
    assert 0 < len(node.points) <= 300 and node.n_detections == 5
    np.testing.assert_allclose(node.box_min, [0, 0, 0], atol=0.1)
    np.testing.assert_allclose(node.box_max, [0.5, 0.5, 0.5], atol=0.1)


def shelf(x0: float, x1: float, dy: float = 0.0) -> np.ndarray:
    """Front-visible parts of a 0.4 m deep, 0.9 m high shelf between x0 and x1 (boards at 0.4 and 0.8)."""
    parts = [box_surface((x0, dy, 0.0), (x1, 0.4 + dy, 0.9), faces=("y+", "z+"), step_m=0.02),
             box_surface((x0, dy, 0.39), (x1, 0.4 + dy, 0.4), faces=("z+",), step_m=0.02),
             box_surface((x0, dy, 0.79), (x1, 0.4 + dy, 0.8), faces=("z+",), step_m=0.02)]
    return np.concatenate(parts)


def test_two_partial_views_of_a_shelf_end_as_one_node() -> None:
    labels = ["shelf", "mug"]
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=labels, embeddings=np.eye(2))
    # With the defaults the association itself now succeeds (A = 0.74: S_sp is measured on the thinned shelf's own
    # 4 cm grid); a stricter threshold stands for a view that overlaps less, where only the merge can help.
    p = PsggParams(belief="paper", tau=2.0, association_threshold=0.8)
    left = observation(shelf(0.0, 0.8), unit([1.0, 0.1]), unit([1, 0]), label="shelf")
    # the right half, seen from elsewhere with a 4 cm pose error and a different appearance
    right = observation(shelf(0.5, 1.3, dy=0.04), unit([0.85, 0.53]), unit([1, 0]), label="shelf")

    no_merge = Psgg(PsggParams(belief="paper", tau=2.0, association_threshold=0.8, merge_enabled=False), vocab)
    no_merge.integrate([left], frame_id=1, camera_xy=(0.4, -1.5))
    assert no_merge.association_matrix([right])[0, 0] < p.association_threshold  # the paper's failure
    no_merge.integrate([right], frame_id=2, camera_xy=(1.0, -1.5))
    assert len(no_merge.nodes) == 2

    g = Psgg(p, vocab)
    g.integrate([left], frame_id=1, camera_xy=(0.4, -1.5))
    report = g.integrate([right], frame_id=2, camera_xy=(1.0, -1.5))
    assert report.created == [1] and report.merged == [(0, 1)]
    (node,) = g.nodes.values()
    assert node.node_id == 0 and node.n_detections == 2 and len(node.evidence) == 2
    np.testing.assert_allclose(node.box_min[:2], [0.0, 0.0], atol=0.02)
    np.testing.assert_allclose(node.box_max[:2], [1.3, 0.44], atol=0.02)
    # evidence of both views multiplies: p ∝ q(left) q(right)
    q1 = in_frame_belief(left.f_vis, vocab.embeddings, 2.0)
    q2 = in_frame_belief(right.f_vis, vocab.embeddings, 2.0)
    np.testing.assert_allclose(node.belief, q1 * q2 / np.sum(q1 * q2), atol=1e-9)


def test_similar_neighbours_are_not_merged_as_duplicates() -> None:
    g = Psgg(PsggParams(belief="paper"), vocab2())
    a = observation(box_surface((0.0, 0, 0), (0.08, 0.08, 0.1)), unit([1, 0.05]), unit([1, 0]))
    b = observation(box_surface((0.085, 0, 0), (0.165, 0.08, 0.1)), unit([1, 0.05]), unit([1, 0]))  # 5 mm apart
    g.integrate([a, b], frame_id=1, camera_xy=(0, -1))
    g.integrate([a, b], frame_id=2, camera_xy=(0.5, -1))
    assert len(g.nodes) == 2


def test_bad_observations_are_rejected_not_integrated() -> None:
    g = Psgg(PsggParams(belief="paper"), vocab2())
    pts = box_surface((0, 0, 0), (0.1, 0.1, 0.1))
    good = observation(pts, unit([1, 0]), unit([1, 0]))
    wrong_dim = observation(pts, unit([1, 0, 0]), unit([1, 0, 0]))
    report = g.integrate([wrong_dim, good], frame_id=3, camera_xy=(0, -1))
    assert [j for j, _ in report.rejected] == [0] and "do not match" in report.rejected[0][1]
    assert len(g.nodes) == 1 and g.frames_integrated == 1 and 3 in g.integrated_frame_ids


def test_query_ranks_by_belief_and_embedding() -> None:
    g = Psgg(PsggParams(belief="paper", tau=3.0), vocab2())
    mug = observation(box_surface((0, 0, 0), (0.1, 0.1, 0.1)), unit([1, 0.2]), unit([1, 0]))
    clock = observation(box_surface((1, 0, 0), (1.1, 0.1, 0.1)), unit([0.3, 1]), unit([0, 1]))
    g.integrate([mug, clock], frame_id=1, camera_xy=(0.5, -1))
    res = g.query("Where is the MUG?", top_k=5)
    assert [m.node_id for m in res] == [0, 1] and res[0].label == "mug"
    assert res[0].score == pytest.approx(float(g.nodes[0].belief[0]))
    assert g.query("where is the mu", top_k=5) == []  # whole words only
    # with an embedding: 0.5 * belief(clock) + 0.5 * cos(e_q, f_text)
    res2 = g.query("the round thing", top_k=1, embedding=np.array([0.0, 1.0], np.float32))
    assert [m.node_id for m in res2] == [1] and res2[0].score == pytest.approx(0.5 * 0 + 0.5 * 1.0)
    with pytest.raises(ValueError, match="embedding"):
        g.query("mug", top_k=1, embedding=np.ones(3, np.float32))


def test_vocabulary_switch_keeps_shared_labels() -> None:
    g = Psgg(PsggParams(belief="paper", tau=2.0), vocab2())
    g.integrate([observation(box_surface((0, 0, 0), (0.1, 0.1, 0.1)), unit([1, 0]), unit([1, 0]))],
                frame_id=1, camera_xy=(0, -1))
    p_mug, p_clock = g.nodes[0].belief
    g.set_vocabulary(Vocab.create(vocabulary_id="v2", model_id="test", labels=["clock", "mug", "can"],
                                  embeddings=np.eye(3)[:, :2] + np.array([0, 0, 1e-3])[:, None]))
    fill = (p_mug + p_clock) / 2  # the new label starts at the mean of the kept ones
    np.testing.assert_allclose(g.nodes[0].belief, np.array([p_clock, p_mug, fill]) / (1 + fill), atol=1e-9)


def test_incremental_edges_equal_a_full_recompute() -> None:
    labels = [f"c{i}" for i in range(4)]
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=labels, embeddings=np.eye(4))
    g = Psgg(PsggParams(belief="paper", tau=2.0), vocab)
    shelf_obs = observation(shelf(0.0, 2.0), unit([1, 0, 0, 0]), unit([1, 0, 0, 0]))
    objs = []
    for k in range(12):  # a row on each board, 15 cm apart; then frames that see three at a time
        x, z = 0.05 + 0.15 * (k % 6), (0.4 if k < 6 else 0.8)
        e = unit([0, 1, 0, 0]) if k % 2 else unit([0, 0, 1, 0])
        objs.append(observation(box_surface((x, 0.1, z), (x + 0.1, 0.2, z + 0.1)), e, e))
    g.integrate([shelf_obs, *objs[:6]], frame_id=0, camera_xy=(0.5, -1.5))
    for f, start in enumerate((6, 9, 2, 7, 0)):
        g.integrate(objs[start:start + 3], frame_id=f + 1, camera_xy=(0.5, -1.5))
        incremental = sorted(g.edges)
        g.refresh_edges()
        assert sorted(g.edges) == incremental
    rels = [e[2] for e in g.edges]
    assert rels.count("on") == 12 and rels.count("next_to") == 10  # 5 neighbour pairs per board


# -- association and merge rules that real missions needed (each fails with the rule switched off) -------------


def test_label_disagreement_at_the_same_place_is_evidence_not_a_veto() -> None:
    pts = box_surface((0.2, 0.1, 0.4), (0.32, 0.18, 0.5))
    as_mug = observation(pts, unit([1, 0]), unit([1, 0]), label="mug")
    as_clock = observation(pts, unit([0, 1]), unit([0, 1]), label="clock")  # a confused second view
    # A = 0.4 * 1 + 0.3 * 0 + 0.3 * 0 = 0.4 < 0.65: by A alone a second node
    vetoed = Psgg(PsggParams(belief="paper", tau=2.0, association_overlap_override=1.01, merge_enabled=False), vocab2())
    vetoed.integrate([as_mug], frame_id=1, camera_xy=(0, -1))
    assert vetoed.association_matrix([as_clock])[0, 0] == pytest.approx(0.4)
    vetoed.integrate([as_clock], frame_id=2, camera_xy=(0, -1))
    assert len(vetoed.nodes) == 2
    # S_sp = 1 and box IoU = 1: the same space, so one node; q1 ∝ (e^2, 1), q2 ∝ (1, e^2) -> posterior (1/2, 1/2)
    g = Psgg(PsggParams(belief="paper", tau=2.0), vocab2())
    g.integrate([as_mug], frame_id=1, camera_xy=(0, -1))
    g.integrate([as_clock], frame_id=2, camera_xy=(0, -1))
    (node,) = g.nodes.values()
    assert node.n_detections == 2
    np.testing.assert_allclose(node.belief, [0.5, 0.5], atol=1e-9)


def test_geometry_gates_the_association() -> None:
    # embeddings weighted so that identical ones alone pass: A = 0.2 * 0 + 0.4 * 1 + 0.4 * 1 = 0.8 > 0.65
    g = Psgg(PsggParams(belief="paper", lambda_sp=0.2, lambda_vis=0.4, lambda_text=0.4), vocab2())
    a = observation(box_surface((0, 0, 0), (0.1, 0.1, 0.1)), unit([1, 0]), unit([1, 0]))
    b = observation(box_surface((1, 0, 0), (1.1, 0.1, 0.1)), unit([1, 0]), unit([1, 0]))  # a second mug, 0.9 m off
    g.integrate([a], frame_id=1, camera_xy=(0, -1))
    assert g.association_matrix([b])[0, 0] == pytest.approx(0.8)
    g.integrate([b], frame_id=2, camera_xy=(0, -1))
    assert len(g.nodes) == 2  # S_sp = 0: never the same object, whatever the embeddings say


def test_a_thing_on_a_board_is_not_absorbed_by_the_shelf() -> None:
    labels = ["shelf", "mug"]
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=labels, embeddings=np.eye(2))
    g = Psgg(PsggParams(belief="paper", tau=2.0), vocab)
    g.integrate([observation(shelf(0.0, 1.3), unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0.6, -1.5))
    # a flat thing (2 cm high) lying on the lower board: all its points share 2.5 cm voxels with the board
    flat = observation(box_surface((0.2, 0.1, 0.40), (0.3, 0.2, 0.42), step_m=0.01), unit([0, 1]), unit([0, 1]))
    assert g.spatial_matrix([flat])[0, 0] >= g.p.association_overlap_override  # S_sp alone says "same space" ...
    g.integrate([flat], frame_id=2, camera_xy=(0.6, -1.5))
    assert len(g.nodes) == 2  # ... but its box is a sliver of the shelf's (IoU < association_override_min_iou)
    g2 = Psgg(PsggParams(belief="paper", tau=2.0, association_override_min_iou=0.0), vocab)
    g2.integrate([observation(shelf(0.0, 1.3), unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0.6, -1.5))
    g2.integrate([flat], frame_id=2, camera_xy=(0.6, -1.5))
    assert len(g2.nodes) == 1  # without the box test it would be


def test_a_coarsely_stored_node_keeps_its_spatial_overlap() -> None:
    # a 1 m x 1 m plane at 1 cm: 10201 points, thinned to <= 200 (voxel 1 cm -> 8 cm: 13 x 13 = 169 points)
    plane = box_surface((0, 0, 0), (1, 1, 0), faces=("z+",), step_m=0.01)
    g = Psgg(PsggParams(belief="paper", max_points_per_node=200), vocab2())
    g.integrate([observation(plane, unit([1, 0]), unit([1, 0]))], frame_id=1, camera_xy=(0.5, -1))
    (node,) = g.nodes.values()
    assert node.voxel_m == pytest.approx(0.08) and len(node.points) == 169 and node.key_voxel_m == pytest.approx(0.08)
    again = observation(plane + np.array([0.005, 0.005, 0.0]), unit([1, 0]), unit([1, 0]))
    # every point of the new view lies in an 8 cm voxel of the node; with 2.5 cm voxels only ~169/1600 would
    assert g.spatial_matrix([again])[0, 0] == pytest.approx(1.0)


def test_a_fragment_inside_the_whole_merges() -> None:
    labels = ["shelf", "mug"]
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=labels, embeddings=np.eye(2))
    whole = observation(shelf(0.0, 1.3), unit([1.0, 0.1]), unit([1, 0]), label="shelf")
    # the bottom right corner (x 1.1-1.3, z 0-0.4), seen from the side with another appearance (cos f_vis 0.68)
    corner = np.concatenate([box_surface((1.1, 0.0, 0.0), (1.3, 0.4, 0.4), faces=("x+", "y+"), step_m=0.02),
                             box_surface((1.1, 0.0, 0.39), (1.3, 0.4, 0.4), faces=("z+",), step_m=0.02)])
    frag = observation(corner, unit([0.6, 0.8]), unit([1, 0]), label="shelf")
    # association refused (a stricter threshold stands for a view whose A falls short)
    for min_point_overlap, n_nodes in ((1.0, 2), (0.3, 1)):  # 1.0: the containment route off
        g = Psgg(PsggParams(belief="paper", tau=2.0, association_threshold=0.8,
                            merge_min_point_overlap=min_point_overlap), vocab)
        g.integrate([whole], frame_id=1, camera_xy=(0.6, -1.5))
        report = g.integrate([frag], frame_id=2, camera_xy=(1.8, 0.2))
        assert report.created == [1]
        # IoU = (0.2 * 0.4 * 0.4) / (1.3 * 0.4 * 0.9) = 0.068 < merge_min_iou: the old rule never merged it
        assert len(g.nodes) == n_nodes
    assert report.merged == [(0, 1)]
    (node,) = g.nodes.values()
    np.testing.assert_allclose(node.box_max, [1.3, 0.4, 0.9], atol=0.011)


def test_two_label_hypotheses_of_one_object_in_one_frame_merge() -> None:
    pts = box_surface((0.2, 0.1, 0.4), (0.32, 0.18, 0.5))
    dets = [observation(pts, unit([1, 0.2]), unit([1, 0]), label="mug"),
            observation(pts + 0.002, unit([0.2, 1]), unit([0, 1]), label="clock")]  # one object, two detections
    for strong, n_nodes in ((1.01, 2), (0.6, 1)):
        g = Psgg(PsggParams(belief="paper", tau=2.0, merge_strong_point_overlap=strong), vocab2())
        g.integrate(dets, frame_id=1, camera_xy=(0, -1))
        assert len(g.nodes) == n_nodes
    (node,) = g.nodes.values()
    q1 = in_frame_belief(dets[0].f_vis, g.vocab.embeddings, 2.0)
    q2 = in_frame_belief(dets[1].f_vis, g.vocab.embeddings, 2.0)
    np.testing.assert_allclose(node.belief, q1 * q2 / np.sum(q1 * q2), atol=1e-9)  # = (1/2, 1/2) by symmetry


def test_an_uncertain_fragment_on_a_node_merges_a_confident_one_does_not() -> None:
    labels = ["shelf", "mug", "clock"]
    vocab = Vocab.create(vocabulary_id="v", model_id="t", labels=labels, embeddings=np.eye(3))
    # the shelf's back board, seen once and poorly: flat evidence that leans to "clock"
    back = box_surface((0.0, 0.38, 0.4), (1.3, 0.4, 0.6), faces=("y-",), step_m=0.02)
    whole = np.concatenate([shelf(0.0, 1.3), back])
    poor = observation(back, unit([0.05, 0.0, 0.1]) + unit([1, 1, 1]), unit([0, 0, 1]), label="clock")
    good = observation(back, unit([0, 0, 1]), unit([0, 0, 1]), label="clock")
    for obs, tau, n_nodes in ((poor, 2.0, 1), (good, 10.0, 2)):
        g = Psgg(PsggParams(belief="paper", tau=tau), vocab)
        g.integrate([observation(whole, unit([1, 0, 0]), unit([1, 0, 0]))], frame_id=1, camera_xy=(0.6, -1.5))
        g.integrate([obs], frame_id=2, camera_xy=(0.6, -1.0))
        frag = g.nodes.get(1)
        # poor: q = softmax(2 cos) is nearly flat, H ~ ln 3 = 1.10 >= 1.0; good: q ∝ (1, 1, e^10), H ~ 0.001
        assert len(g.nodes) == n_nodes, frag.entropy if frag is not None else None
    # the route off (H <= ln 3 < 2)
    g = Psgg(PsggParams(belief="paper", tau=2.0, merge_fragment_min_entropy=2.0), vocab)
    g.integrate([observation(whole, unit([1, 0, 0]), unit([1, 0, 0]))], frame_id=1, camera_xy=(0.6, -1.5))
    g.integrate([poor], frame_id=2, camera_xy=(0.6, -1.0))
    assert len(g.nodes) == 2
