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
