"""Node and edge precision/recall of a scene graph against ground truth, as the paper reports them (Table I).

Matching rule (one-to-one, geometric): a predicted node and a ground-truth object are *eligible* for each other
when their axis-aligned boxes overlap with 3D IoU >= ``min_iou`` or the node's centre lies inside the object's box
grown by ``margin_m``. Among eligible pairs, the assignment maximises total IoU (Hungarian algorithm), so each
object is claimed by at most one node and a duplicate node stays unmatched.

- A predicted node is **correct** when it is matched and its most likely label equals the object's label.
  Node precision = correct / predicted nodes; node recall = correct / ground-truth objects.
- A predicted edge is **correct** when both ends are matched and the ground truth holds that relation between the
  two objects (``next_to`` in either direction). Edge precision = correct / predicted edges; edge recall = correct
  ground-truth relations / ground-truth relations. Reported overall and per relation type.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from common.messages import RELATIONS, GroundTruth, SceneGraph


@dataclass(frozen=True, kw_only=True)
class MatchRule:
    min_iou: float = 0.05
    margin_m: float = 0.05


@dataclass(kw_only=True)
class PR:
    """Counts and the ratios derived from them (ratios are 0 when undefined, with the counts kept)."""

    correct_pred: int
    n_pred: int
    correct_gt: int
    n_gt: int

    @property
    def precision(self) -> float:
        return self.correct_pred / self.n_pred if self.n_pred else 0.0

    @property
    def recall(self) -> float:
        return self.correct_gt / self.n_gt if self.n_gt else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def as_dict(self) -> dict[str, float | int]:
        return {"precision": round(self.precision, 4), "recall": round(self.recall, 4), "f1": round(self.f1, 4),
                "correct_pred": self.correct_pred, "n_pred": self.n_pred, "correct_gt": self.correct_gt,
                "n_gt": self.n_gt}


@dataclass(kw_only=True)
class GraphScore:
    nodes: PR
    edges: PR
    edges_by_relation: dict[str, PR]
    node_to_object: dict[int, int] = field(default_factory=dict)
    mislabelled: list[tuple[int, str, str]] = field(default_factory=list)  # (node, predicted label, true label)

    def as_dict(self) -> dict[str, object]:
        return {"nodes": self.nodes.as_dict(), "edges": self.edges.as_dict(),
                "edges_by_relation": {k: v.as_dict() for k, v in self.edges_by_relation.items()},
                "node_to_object": {str(k): v for k, v in self.node_to_object.items()},
                "mislabelled": [list(t) for t in self.mislabelled]}


def box_iou_3d(a_min: np.ndarray, a_max: np.ndarray, b_min: np.ndarray, b_max: np.ndarray) -> float:
    """Intersection over union of two axis-aligned boxes."""
    inter = np.clip(np.minimum(a_max, b_max) - np.maximum(a_min, b_min), 0.0, None).prod()
    vol_a = np.clip(a_max - a_min, 0.0, None).prod()
    vol_b = np.clip(b_max - b_min, 0.0, None).prod()
    union = vol_a + vol_b - inter
    return float(inter / union) if union > 0 else 0.0


def match_nodes(graph: SceneGraph, truth: GroundTruth, rule: MatchRule = MatchRule()) -> dict[int, int]:
    """One-to-one geometric matching: {node_id: object_id}."""
    nodes, objects = graph.nodes, truth.objects
    if not nodes or not objects:
        return {}
    score = np.full((len(nodes), len(objects)), -1.0)
    for i, n in enumerate(nodes):
        for j, o in enumerate(objects):
            iou = box_iou_3d(n.box_min, n.box_max, o.box_min, o.box_max)
            lo, hi = o.box_min - rule.margin_m, o.box_max + rule.margin_m
            inside = bool(np.all(n.center >= lo) and np.all(n.center <= hi))
            if iou >= rule.min_iou or inside:
                score[i, j] = iou
    # Eligible pairs get a bonus that dominates any IoU, so the assignment first maximises the number of matches.
    cost = -np.where(score >= 0, score + len(nodes) + 1.0, 0.0)
    rows, cols = linear_sum_assignment(cost)
    return {nodes[i].node_id: objects[j].object_id for i, j in zip(rows, cols, strict=True) if score[i, j] >= 0}


def _edge_key(a: int, relation: str, b: int) -> tuple[int, str, int]:
    return (min(a, b), relation, max(a, b)) if relation == "next_to" else (a, relation, b)


def score_graph(graph: SceneGraph, truth: GroundTruth, rule: MatchRule = MatchRule()) -> GraphScore:
    """The paper's node and edge precision/recall of ``graph`` against ``truth``."""
    matched = match_nodes(graph, truth, rule)
    labels = {o.object_id: o.label for o in truth.objects}
    correct_nodes = {nid for nid, oid in matched.items() if _node_label(graph, nid) == labels[oid]}
    mislabelled = [(nid, _node_label(graph, nid), labels[oid]) for nid, oid in matched.items()
                   if nid not in correct_nodes]
    nodes = PR(correct_pred=len(correct_nodes), n_pred=len(graph.nodes), correct_gt=len(correct_nodes),
               n_gt=len(truth.objects))

    gt_edges = {_edge_key(r.subject, r.relation, r.object) for r in truth.relations}
    pred_edges = [_edge_key(e.source, e.relation, e.target) for e in graph.edges]
    mapped = [(matched.get(s), r, matched.get(t)) for s, r, t in pred_edges]
    hits = [m for m in mapped if m[0] is not None and m[2] is not None
            and _edge_key(m[0], m[1], m[2]) in gt_edges]  # type: ignore[arg-type]
    found = {_edge_key(s, r, t) for s, r, t in hits}  # type: ignore[arg-type]
    edges = PR(correct_pred=len(hits), n_pred=len(pred_edges), correct_gt=len(found), n_gt=len(gt_edges))
    by_rel = {}
    for rel in RELATIONS:
        n_pred = sum(1 for _, r, _ in pred_edges if r == rel)
        n_gt = sum(1 for _, r, _ in gt_edges if r == rel)
        if n_pred == 0 and n_gt == 0:
            continue
        by_rel[rel] = PR(correct_pred=sum(1 for _, r, _ in hits if r == rel), n_pred=n_pred,
                         correct_gt=sum(1 for _, r, _ in found if r == rel), n_gt=n_gt)
    return GraphScore(nodes=nodes, edges=edges, edges_by_relation=by_rel, node_to_object=matched,
                      mislabelled=mislabelled)


def _node_label(graph: SceneGraph, node_id: int) -> str:
    node = next(n for n in graph.nodes if n.node_id == node_id)
    return graph.labels[int(np.argmax(node.belief))] if len(node.belief) else node.label
