"""The paper's node/edge precision and recall on constructed graphs."""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import GraphEdge, GraphNode, GroundTruth, GroundTruthObject, Relation, SceneGraph
from scout.evaluation.metrics import box_iou_3d, match_nodes, score_graph

LABELS = ["shelf", "mug", "clock", "can"]
# (object_id, label, box_min, box_max): a shelf with three objects on it, side by side.
OBJECTS = [
    (0, "shelf", (0.0, 0.0, 0.0), (1.2, 0.4, 0.8)),
    (1, "mug", (0.1, 0.1, 0.8), (0.2, 0.2, 0.9)),
    (2, "clock", (0.5, 0.1, 0.8), (0.7, 0.15, 1.0)),
    (3, "can", (0.9, 0.1, 0.8), (1.0, 0.2, 0.95)),
]
RELS = [(1, "on", 0), (2, "on", 0), (3, "on", 0), (1, "next_to", 2), (2, "next_to", 3)]


def truth() -> GroundTruth:
    objs = [GroundTruthObject(object_id=i, label=lab, kind="furniture" if lab == "shelf" else "object",
                              box_min=np.array(lo, float), box_max=np.array(hi, float)) for i, lab, lo, hi in OBJECTS]
    return GroundTruth(scenario="t", objects=objs, relations=[Relation(subject=a, relation=r, object=b)
                                                                for a, r, b in RELS])


def node(node_id: int, label: str, lo: tuple, hi: tuple, *, shift: float = 0.0) -> GraphNode:
    lo_a, hi_a = np.array(lo, float) + shift, np.array(hi, float) + shift
    belief = np.full(len(LABELS), 0.02)
    belief[LABELS.index(label)] = 1.0 - 0.02 * (len(LABELS) - 1)
    return GraphNode(node_id=node_id, label=label, center=(lo_a + hi_a) / 2, box_min=lo_a, box_max=hi_a,
                     belief=belief, entropy=0.3, n_detections=3, bearings_rad=np.zeros(1))


def graph(nodes: list[GraphNode], edges: list[tuple[int, str, int]]) -> SceneGraph:
    return SceneGraph(version=1, frame_id=1, stamp_s=0.0, labels=LABELS, nodes=nodes,
                      edges=[GraphEdge(source=a, relation=r, target=b) for a, r, b in edges])


def perfect_nodes(shift: float = 0.01) -> list[GraphNode]:
    # Node ids deliberately differ from object ids: matching must be geometric.
    return [node(10 + i, lab, lo, hi, shift=shift) for i, lab, lo, hi in OBJECTS]


def perfect_edges() -> list[tuple[int, str, int]]:
    return [(10 + a, r, 10 + b) for a, r, b in RELS]


def test_iou() -> None:
    assert box_iou_3d(np.zeros(3), np.ones(3), np.zeros(3), np.ones(3)) == pytest.approx(1.0)
    # Half-overlapping unit cubes: intersection 0.5, union 1.5.
    assert box_iou_3d(np.zeros(3), np.ones(3), np.array([0.5, 0, 0]), np.array([1.5, 1, 1])) == pytest.approx(1 / 3)


def test_perfect_graph_scores_one() -> None:
    s = score_graph(graph(perfect_nodes(), perfect_edges()), truth())
    assert (s.nodes.precision, s.nodes.recall) == (1.0, 1.0)
    assert (s.edges.precision, s.edges.recall) == (1.0, 1.0)
    assert s.edges_by_relation["on"].recall == 1.0 and s.edges_by_relation["next_to"].recall == 1.0


def test_next_to_is_undirected_but_on_is_not() -> None:
    edges = perfect_edges()
    edges[3] = (12, "next_to", 11)  # reversed next_to: still correct
    edges[0] = (10, "on", 11)  # shelf on mug: wrong direction
    s = score_graph(graph(perfect_nodes(), edges), truth())
    assert s.edges_by_relation["next_to"].recall == 1.0
    assert s.edges_by_relation["on"].correct_gt == 2
    assert s.edges.precision == pytest.approx(4 / 5)


def test_duplicate_node_lowers_precision_not_recall() -> None:
    nodes = [*perfect_nodes(), node(99, "shelf", (0.6, 0.0, 0.0), (1.2, 0.4, 0.8))]  # second half of the shelf
    s = score_graph(graph(nodes, perfect_edges()), truth())
    assert s.nodes.precision == pytest.approx(4 / 5)
    assert s.nodes.recall == 1.0
    assert 99 not in s.node_to_object


def test_duplicate_with_its_own_edges_lowers_edge_precision() -> None:
    nodes = [*perfect_nodes(), node(99, "shelf", (0.6, 0.0, 0.0), (1.2, 0.4, 0.8))]
    edges = [*perfect_edges(), (12, "on", 99), (13, "on", 99)]  # the paper's failure: on-edges to a duplicate shelf
    s = score_graph(graph(nodes, edges), truth())
    assert s.edges.precision == pytest.approx(5 / 7)
    assert s.edges.recall == 1.0


def test_missing_edge_lowers_recall() -> None:
    s = score_graph(graph(perfect_nodes(), perfect_edges()[:-1]), truth())
    assert s.edges.recall == pytest.approx(4 / 5)
    assert s.edges.precision == 1.0


def test_wrong_label_is_matched_but_not_correct() -> None:
    nodes = perfect_nodes()
    nodes[2] = node(12, "can", OBJECTS[2][2], OBJECTS[2][3])  # the clock believed to be a can
    s = score_graph(graph(nodes, perfect_edges()), truth())
    assert s.nodes.precision == pytest.approx(3 / 4) and s.nodes.recall == pytest.approx(3 / 4)
    assert s.mislabelled == [(12, "can", "clock")]
    assert s.edges.recall == 1.0  # edges only need geometric matches


def test_far_away_node_matches_nothing() -> None:
    nodes = [*perfect_nodes()[:3], node(13, "can", (3.0, 3.0, 0.0), (3.1, 3.1, 0.1))]
    assert 13 not in match_nodes(graph(nodes, []), truth())
    s = score_graph(graph(nodes, []), truth())
    assert s.nodes.recall == pytest.approx(3 / 4)


def test_empty_graph() -> None:
    s = score_graph(graph([], []), truth())
    assert (s.nodes.precision, s.nodes.recall, s.edges.recall) == (0.0, 0.0, 0.0)


# A two-board shelf (board at z 0.40) with a stapler on the lower board and a mug on top: the stapler's box grown by
# 5 cm holds the centre of a whole-shelf node.
SHELF_SCENE = [
    (0, "shelf", (0.0, 0.0, 0.0), (1.2, 0.4, 0.8)),
    (1, "stapler", (0.55, 0.12, 0.40), (0.70, 0.20, 0.45)),
    (2, "mug", (0.1, 0.1, 0.8), (0.2, 0.2, 0.9)),
]
SHELF_RELS = [(1, "on", 0), (2, "on", 0)]
LABELS_SHELF = ["shelf", "stapler", "mug"]


def shelf_truth() -> GroundTruth:
    objs = [GroundTruthObject(object_id=i, label=lab, kind="furniture" if lab == "shelf" else "object",
                              box_min=np.array(lo, float), box_max=np.array(hi, float))
            for i, lab, lo, hi in SHELF_SCENE]
    return GroundTruth(scenario="shelf", objects=objs,
                       relations=[Relation(subject=a, relation=r, object=b) for a, r, b in SHELF_RELS])


def shelf_node(node_id: int, label: str, lo: tuple, hi: tuple) -> GraphNode:
    lo_a, hi_a = np.array(lo, float) + 0.01, np.array(hi, float) + 0.01
    belief = np.full(len(LABELS_SHELF), 0.05)
    belief[LABELS_SHELF.index(label)] = 0.9
    return GraphNode(node_id=node_id, label=label, center=(lo_a + hi_a) / 2, box_min=lo_a, box_max=hi_a,
                     belief=belief, entropy=0.3, n_detections=3, bearings_rad=np.zeros(1))


def shelf_graph(nodes: list[GraphNode], edges: list[tuple[int, str, int]]) -> SceneGraph:
    return SceneGraph(version=1, frame_id=1, stamp_s=0.0, labels=LABELS_SHELF, nodes=nodes,
                      edges=[GraphEdge(source=a, relation=r, target=b) for a, r, b in edges])


def in_grown_box(point: np.ndarray, lo: tuple, hi: tuple, *, margin_m: float) -> bool:
    """Whether ``point`` lies in the box [lo, hi] grown by ``margin_m``."""
    return bool(np.all(point >= np.array(lo) - margin_m) and np.all(point <= np.array(hi) + margin_m))


def test_shelf_node_matches_the_shelf_and_stapler_node_the_stapler() -> None:
    whole = shelf_node(20, "shelf", *SHELF_SCENE[0][2:])
    stapler = shelf_node(21, "stapler", *SHELF_SCENE[1][2:])
    # The trap: the whole-shelf node's centre lies in the stapler's box grown by 5 cm.
    assert in_grown_box(whole.center, *SHELF_SCENE[1][2:], margin_m=0.05)
    g = shelf_graph([whole, stapler], [(21, "on", 20)])
    assert match_nodes(g, shelf_truth()) == {20: 0, 21: 1}
    s = score_graph(g, shelf_truth())
    assert s.edges.precision == 1.0 and s.edges_strict.precision == 1.0


def test_whole_shelf_node_does_not_claim_an_undetected_stapler_to_make_room_for_a_duplicate() -> None:
    # The stapler is not detected; a second node covers the right half of the shelf (eligible only for the shelf).
    # Maximising the number of matches would give whole -> stapler, half -> shelf; total IoU gives whole -> shelf.
    whole = shelf_node(20, "shelf", *SHELF_SCENE[0][2:])
    half = shelf_node(22, "shelf", (0.6, 0.0, 0.0), (1.2, 0.4, 0.8))
    mug = shelf_node(23, "mug", *SHELF_SCENE[2][2:])
    g = shelf_graph([whole, half, mug], [(23, "on", 20)])
    assert match_nodes(g, shelf_truth()) == {20: 0, 23: 2}
    s = score_graph(g, shelf_truth())
    assert s.edges.precision == 1.0 and s.edges.recall == pytest.approx(1 / 2)
    assert s.nodes.precision == pytest.approx(2 / 3) and s.nodes.recall == pytest.approx(2 / 3)


def test_centre_only_pair_still_matches_when_nothing_better_exists() -> None:
    # A node beside the stapler, not touching its box but with its centre within the 5 cm margin.
    beside = shelf_node(30, "stapler", (0.715, 0.12, 0.40), (0.73, 0.20, 0.45))
    g = shelf_graph([beside], [])
    assert box_iou_3d(beside.box_min, beside.box_max, np.array(SHELF_SCENE[1][2]), np.array(SHELF_SCENE[1][3])) == 0
    assert match_nodes(g, shelf_truth())[30] in (0, 1)  # eligible for the stapler (centre) and the shelf (centre)


def test_strict_edges_need_both_ends_correctly_labelled() -> None:
    # Every node geometrically right but labelled wrong: node P/R 0, paper edges all correct, strict edges none.
    wrong = {"shelf": "mug", "mug": "clock", "clock": "can", "can": "shelf"}
    nodes = [node(10 + i, wrong[lab], lo, hi, shift=0.01) for i, lab, lo, hi in OBJECTS]
    s = score_graph(graph(nodes, perfect_edges()), truth())
    assert (s.nodes.precision, s.nodes.recall) == (0.0, 0.0)
    assert s.edges.precision == 1.0 and s.edges.recall == 1.0
    assert (s.edges_strict.precision, s.edges_strict.recall, s.edges_strict.correct_pred) == (0.0, 0.0, 0)
    assert s.edges_strict_by_relation["on"].n_gt == 3 and s.edges_strict_by_relation["on"].correct_gt == 0


def test_strict_edges_drop_only_the_edges_of_a_mislabelled_node() -> None:
    nodes = perfect_nodes()
    nodes[2] = node(12, "can", OBJECTS[2][2], OBJECTS[2][3])  # the clock believed to be a can
    s = score_graph(graph(nodes, perfect_edges()), truth())
    assert s.edges.correct_pred == 5
    # 12 is an end of (12 on 10), (11 next_to 12), (12 next_to 13): two edges stay strictly correct.
    assert s.edges_strict.correct_pred == 2 and s.edges_strict.precision == pytest.approx(2 / 5)
    assert s.edges_strict_by_relation["on"].correct_pred == 2
    assert s.edges_strict_by_relation["next_to"].correct_pred == 0
    d = s.as_dict()
    assert d["edges_strict"]["precision"] == 0.4 and "next_to" in d["edges_strict_by_relation"]
