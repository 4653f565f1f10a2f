"""The graph-level duplicate merge (beyond the paper): when are two nodes one object?

Pure functions of two nodes (``core.ObjectNode``) and the parameters; ``core.Psgg.merge_nodes`` does the folding.
The routes (``duplicate_rule``):

1. boxes overlap (IoU >= merge_min_iou) and the embeddings agree (cos f_vis >= merge_min_vis_cos, cos f_text >=
   merge_min_text_cos);
2. one box lies inside the other (containment >= merge_min_containment: a fragment of a large object, whose IoU with
   the whole is small) and ``point_overlap`` >= merge_min_point_overlap (it lies on the whole's surface; a thing
   standing on a shelf lies inside the shelf's box but not on its points) and the embeddings agree;
3. boxes overlap (IoU >= merge_min_iou) and ``point_overlap`` >= merge_strong_point_overlap, whatever the
   embeddings: two label hypotheses of one object (their evidence is then united, so the labels are evidence);
4. containment as in 2, ``point_overlap`` >= merge_fragment_point_overlap and the fragment's (the smaller box's)
   ``fragment_entropy`` >= merge_fragment_min_entropy, whatever the embeddings: a poor partial view. With the
   paper's belief only (unless merge_fragment_with_existence): with the Dirichlet belief existence removes
   fragments instead.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from services.graph.params import PsggParams
from services.graph.voxels import box_containment, box_iou, cosine, l2_normalize, overlap_from_keys, thicken

if TYPE_CHECKING:
    from services.graph.objects import ObjectNode


def fragment(a: ObjectNode, b: ObjectNode) -> ObjectNode:
    """The node with the smaller box (the candidate fragment of the other)."""
    return a if float(np.prod(a.box_max - a.box_min)) <= float(np.prod(b.box_max - b.box_min)) else b


def fragment_entropy(node: ObjectNode, p: PsggParams) -> float:
    """How little a node's own evidence names a label: its belief's entropy with the paper's belief; with the
    Dirichlet belief the entropy of what its views say (``ObjectNode.evidence_entropy``), since the published label
    probability stays flat until several views agree (a test on it would call every new node a fragment)."""
    return node.entropy if p.belief == "paper" else node.evidence_entropy(p.label_pool)


def point_overlap(a: ObjectNode, b: ObjectNode, p: PsggParams) -> float:
    """max(share of a's points in b's voxels, share of b's points in a's voxels), at the coarser of the two
    ``key_voxel_m`` (so a fragment lying on the surface of a whole scores high whichever holds more points)."""
    size = max(a.key_voxel_m, b.key_voxel_m, p.overlap_voxel_m)
    keys_a, counts_a = a.voxel_counts(size)
    keys_b, counts_b = b.voxel_counts(size)
    return max(overlap_from_keys(keys_a, counts_a, keys_b), overlap_from_keys(keys_b, counts_b, keys_a))


def duplicate_rule(*, iou: float, contain: float, agree: bool, overlap: Callable[[], float],
                   fragment_entropy: Callable[[], float], p: PsggParams) -> bool:
    """The four routes of the module docstring; ``overlap`` and ``fragment_entropy`` are called only when needed
    (the point test is the costly part)."""
    if iou >= p.merge_min_iou and agree:
        return True
    if iou < p.merge_min_iou and contain < p.merge_min_containment:
        return False
    ov = overlap()
    if iou >= p.merge_min_iou and ov >= p.merge_strong_point_overlap:
        return True
    if contain < p.merge_min_containment:
        return False
    if agree and ov >= p.merge_min_point_overlap:
        return True
    if p.belief != "paper" and not p.merge_fragment_with_existence:
        return False  # existence removes fragments (PsggParams.merge_fragment_with_existence)
    return ov >= p.merge_fragment_point_overlap and fragment_entropy() >= p.merge_fragment_min_entropy


def is_duplicate(a: ObjectNode, b: ObjectNode, p: PsggParams) -> bool:
    """Geometry and embeddings say a and b are one object (``duplicate_rule`` on their boxes and embeddings)."""
    iou = box_iou(a.box_min, a.box_max, b.box_min, b.box_max)
    contain = box_containment(*thicken(a.box_min, a.box_max, p.point_voxel_m),
                              *thicken(b.box_min, b.box_max, p.point_voxel_m))
    agree = (cosine(a.f_vis, b.f_vis) >= p.merge_min_vis_cos and cosine(a.f_text, b.f_text) >= p.merge_min_text_cos)
    return duplicate_rule(iou=iou, contain=contain, agree=agree, overlap=lambda: point_overlap(a, b, p),
                          fragment_entropy=lambda: fragment_entropy(fragment(a, b), p), p=p)


def duplicate_of(a: ObjectNode, nodes: Sequence[ObjectNode], p: PsggParams) -> ObjectNode | None:
    """The first node of ``nodes`` (other than a) that a duplicates, or None; the box and embedding tests run for
    all nodes at once, the point test only on the candidates they leave."""
    others = [n for n in nodes if n.node_id != a.node_id]
    if not others:
        return None
    bmin = np.stack([n.box_min for n in others])
    bmax = np.stack([n.box_max for n in others])
    inter = np.prod(np.clip(np.minimum(bmax, a.box_max) - np.maximum(bmin, a.box_min), 0, None), axis=1)
    union = np.prod(bmax - bmin, axis=1) + float(np.prod(a.box_max - a.box_min)) - inter
    # containment on boxes thickened to the point resolution (flat partial views have no volume)
    tmin, tmax = thicken(bmin, bmax, p.point_voxel_m)
    amin, amax = thicken(a.box_min, a.box_max, p.point_voxel_m)
    t_inter = np.prod(np.clip(np.minimum(tmax, amax) - np.maximum(tmin, amin), 0, None), axis=1)
    small = np.minimum(np.prod(tmax - tmin, axis=1), float(np.prod(amax - amin)))
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
        contain = np.where(small > 0, t_inter / small, 0.0)
    geo = (iou >= p.merge_min_iou) | (contain >= p.merge_min_containment)
    if not geo.any():
        return None
    # aggregates are unit (or zero) vectors: dot products are the cosines
    cos_vis = np.einsum("id,d->i", np.stack([n.f_vis for n in others]), l2_normalize(a.f_vis))
    cos_text = np.einsum("id,d->i", np.stack([n.f_text for n in others]), l2_normalize(a.f_text))
    agree = (cos_vis >= p.merge_min_vis_cos) & (cos_text >= p.merge_min_text_cos)
    for k in np.nonzero(geo)[0]:
        b = others[int(k)]
        if duplicate_rule(iou=float(iou[k]), contain=float(contain[k]), agree=bool(agree[k]),
                          overlap=lambda b=b: point_overlap(a, b, p),
                          fragment_entropy=lambda b=b: fragment_entropy(fragment(a, b), p), p=p):
            return b
    return None
