"""Node and edge precision/recall of a scene graph against ground truth, as the paper reports them (Table I).

Matching rule (one-to-one, geometric, volume-aware): a predicted node and a ground-truth object are *eligible* for
each other when their axis-aligned boxes overlap with 3D IoU >= ``min_iou`` or the node's centre lies inside the
object's box grown by ``margin_m``. The score of an eligible pair is its 3D IoU; a pair eligible only through the
centre rule whose IoU is below ``CENTRE_ONLY_SCORE`` (e.g. 0: the boxes do not touch) scores ``CENTRE_ONLY_SCORE``,
so that it can still match when nothing better exists. The assignment (Hungarian algorithm) maximises the total
score over eligible pairs; there is no bonus for the number of matches. Because IoU divides by the union, a node
much larger than an object scores about the object's share of the node's volume with it: a whole-shelf node whose
centre lies in a stapler's grown box does not claim the stapler while the shelf is there for it. Each object is
claimed by at most one node, and a duplicate node stays unmatched.

- A predicted node is **correct** when it is matched and its most likely label (argmax of its belief) equals the
  object's label. Node precision = correct / predicted nodes; node recall = correct / ground-truth objects.
- A predicted edge is **correct** (the paper's edge metric) when both ends are matched and the ground truth holds
  that relation between the two objects (``next_to`` in either direction), whatever the end nodes' labels.
  Edge precision = correct / predicted edges; edge recall = ground-truth relations found by a correct edge /
  ground-truth relations. Reported overall and per relation type.
- **Strict** edge metric: as above, and both end nodes must also be correct nodes (matched and correctly labelled).
  ``edges_strict`` / ``edges_strict_by_relation``; never above the paper's numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from common.messages import RELATIONS, GroundTruth, SceneGraph

# Score of a pair eligible only because the node's centre lies in the object's grown box, with no (or negligible)
# overlap: positive so that such a pair still matches when nothing else claims either side, and far below any IoU
# that counts as overlap, so it never outweighs a real one.
CENTRE_ONLY_SCORE = 1e-6


@dataclass(frozen=True, kw_only=True)
class MatchRule:
    """When a node and an object are eligible for each other (see the module docstring)."""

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
        """Correct predictions / predictions (0 without predictions)."""
        return self.correct_pred / self.n_pred if self.n_pred else 0.0

    @property
    def recall(self) -> float:
        """Ground-truth items found / ground-truth items (0 without ground truth)."""
        return self.correct_gt / self.n_gt if self.n_gt else 0.0

    @property
    def f1(self) -> float:
        """Harmonic mean of precision and recall (0 when both are 0)."""
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0

    def as_dict(self) -> dict[str, float | int]:
        """Ratios rounded to 4 digits, and the counts."""
        return {"precision": round(self.precision, 4), "recall": round(self.recall, 4), "f1": round(self.f1, 4),
                "correct_pred": self.correct_pred, "n_pred": self.n_pred, "correct_gt": self.correct_gt,
                "n_gt": self.n_gt}


@dataclass(kw_only=True)
class GraphScore:
    """Node, paper-edge and strict-edge scores, overall and per relation, and the matching behind them."""

    nodes: PR
    edges: PR
    edges_by_relation: dict[str, PR]
    edges_strict: PR
    edges_strict_by_relation: dict[str, PR]
    node_to_object: dict[int, int] = field(default_factory=dict)
    mislabelled: list[tuple[int, str, str]] = field(default_factory=list)  # (node, predicted label, true label)

    def as_dict(self) -> dict[str, object]:
        """Plain JSON (``metrics.json``'s ``final``)."""
        return {"nodes": self.nodes.as_dict(), "edges": self.edges.as_dict(),
                "edges_by_relation": {k: v.as_dict() for k, v in self.edges_by_relation.items()},
                "edges_strict": self.edges_strict.as_dict(),
                "edges_strict_by_relation": {k: v.as_dict() for k, v in self.edges_strict_by_relation.items()},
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
    """One-to-one geometric matching maximising total overlap (module docstring): {node_id: object_id}."""
    nodes, objects = graph.nodes, truth.objects
    if not nodes or not objects:
        return {}
    score = np.zeros((len(nodes), len(objects)))  # 0: not eligible
    for i, n in enumerate(nodes):
        for j, o in enumerate(objects):
            iou = box_iou_3d(n.box_min, n.box_max, o.box_min, o.box_max)
            lo, hi = o.box_min - rule.margin_m, o.box_max + rule.margin_m
            inside = bool(np.all(n.center >= lo) and np.all(n.center <= hi))
            if iou >= rule.min_iou or inside:
                score[i, j] = max(iou, CENTRE_ONLY_SCORE)
    # A full assignment that maximises the summed score also maximises it over eligible pairs only: ineligible
    # pairs add 0 and are dropped below, so no pair is taken for the sake of the match count.
    rows, cols = linear_sum_assignment(score, maximize=True)
    return {nodes[i].node_id: objects[j].object_id for i, j in zip(rows, cols, strict=True) if score[i, j] > 0}


def _edge_key(a: int, relation: str, b: int) -> tuple[int, str, int]:
    return (min(a, b), relation, max(a, b)) if relation == "next_to" else (a, relation, b)


def _edge_scores(hits: list[tuple[int, str, int]], pred_relations: list[str],
                 gt_edges: set[tuple[int, str, int]]) -> tuple[PR, dict[str, PR]]:
    """Overall and per-relation PR from the correct predicted edges (mapped to object ids, as edge keys)."""
    found = set(hits)  # a ground-truth relation predicted twice is found once
    overall = PR(correct_pred=len(hits), n_pred=len(pred_relations), correct_gt=len(found), n_gt=len(gt_edges))
    by_rel = {}
    for rel in RELATIONS:
        n_pred = sum(1 for r in pred_relations if r == rel)
        n_gt = sum(1 for _, r, _ in gt_edges if r == rel)
        if n_pred == 0 and n_gt == 0:
            continue
        by_rel[rel] = PR(correct_pred=sum(1 for _, r, _ in hits if r == rel), n_pred=n_pred,
                         correct_gt=sum(1 for _, r, _ in found if r == rel), n_gt=n_gt)
    return overall, by_rel


def score_graph(graph: SceneGraph, truth: GroundTruth, rule: MatchRule = MatchRule()) -> GraphScore:
    """The paper's node and edge precision/recall of ``graph`` against ``truth``, and the strict edge metric."""
    matched = match_nodes(graph, truth, rule)
    labels = {o.object_id: o.label for o in truth.objects}
    correct_nodes = {nid for nid, oid in matched.items() if _node_label(graph, nid) == labels[oid]}
    mislabelled = [(nid, _node_label(graph, nid), labels[oid]) for nid, oid in matched.items()
                   if nid not in correct_nodes]
    nodes = PR(correct_pred=len(correct_nodes), n_pred=len(graph.nodes), correct_gt=len(correct_nodes),
               n_gt=len(truth.objects))

    gt_edges = {_edge_key(r.subject, r.relation, r.object) for r in truth.relations}
    hits: list[tuple[int, str, int]] = []  # paper: both ends matched, relation in the ground truth
    strict_hits: list[tuple[int, str, int]] = []  # and both ends correctly labelled
    for e in graph.edges:
        s_obj, t_obj = matched.get(e.source), matched.get(e.target)
        if s_obj is None or t_obj is None:
            continue
        key = _edge_key(s_obj, e.relation, t_obj)
        if key in gt_edges:
            hits.append(key)
            if e.source in correct_nodes and e.target in correct_nodes:
                strict_hits.append(key)
    pred_relations = [e.relation for e in graph.edges]
    edges, by_rel = _edge_scores(hits, pred_relations, gt_edges)
    edges_strict, strict_by_rel = _edge_scores(strict_hits, pred_relations, gt_edges)
    return GraphScore(nodes=nodes, edges=edges, edges_by_relation=by_rel, edges_strict=edges_strict,
                      edges_strict_by_relation=strict_by_rel, node_to_object=matched, mislabelled=mislabelled)


def _node_label(graph: SceneGraph, node_id: int) -> str:
    node = next(n for n in graph.nodes if n.node_id == node_id)
    return graph.labels[int(np.argmax(node.belief))] if len(node.belief) else node.label
