"""The pure PSGG core: temporal instance association, 3D fusion, Bayesian semantic belief, view history, edges and
the graph-level duplicate merge (paper, section "Probabilistic Scene Graph Generator").

Notation follows the paper: observation d (``Observation``) with support points, f_vis and f_text; node o_i with
aggregated embeddings, belief p_i^t over the vocabulary L (text embeddings e_c), entropy H_i^t and view history H_i.
No bus, no files, no environment: the service binding lives in ``services/graph/node.py``. The formulas are in
``formulas.py`` and the state (vocabulary, nodes) in ``objects.py``; both are re-exported here.
"""

from __future__ import annotations

import math
import re

import numpy as np

from common.dirichlet import entropy_split
from common.messages import GraphEdge, GraphNode, Observation, QueryMatch, SceneGraph
from services.graph import belief as bel
from services.graph import edges as edge_rules
from services.graph import existence as ex
from services.graph import local_edges, merge
from services.graph.belief import FrameEvidence
from services.graph.formulas import (
    association_eligible as association_eligible,
)
from services.graph.formulas import association_score as association_score
from services.graph.formulas import bayes_update as bayes_update
from services.graph.formulas import count_weighted_embedding as count_weighted_embedding
from services.graph.formulas import greedy_one_to_one as greedy_one_to_one
from services.graph.formulas import in_frame_belief as in_frame_belief
from services.graph.formulas import log_bayes_update as log_bayes_update
from services.graph.formulas import log_in_frame_belief as log_in_frame_belief
from services.graph.formulas import shannon_entropy as shannon_entropy
from services.graph.index import BoxIndex, frustum_box
from services.graph.local_edges import EdgeSet
from services.graph.objects import CameraView as CameraView  # re-exported
from services.graph.objects import IntegrationReport as IntegrationReport
from services.graph.objects import ObjectNode as ObjectNode
from services.graph.objects import Vocab as Vocab
from services.graph.objects import check_observation as check_observation
from services.graph.params import PsggParams
from services.graph.voxels import (
    bounded_downsample,
    box_iou_matrix,
    cosine,
    l2_normalize,
    overlap_from_keys,
    raw_voxel_keys,
    thicken,
    voxel_downsample,
)

# ---------------------------------------------------------------------------------------------------------------
# The generator


class Psgg:
    """Probabilistic scene graph generator: G_{t-1} + D_t -> G_t.

    With ``spatial_index`` (the default) each frame's steps look only at the nodes near the frame, found through a
    ``BoxIndex`` of the node boxes; without it they scan every node (the reference: the results are the same)."""

    def __init__(self, params: PsggParams, vocab: Vocab | None = None, *, spatial_index: bool = True) -> None:
        self.p = params
        self.vocab = vocab
        self.nodes: dict[int, ObjectNode] = {}  # ids ascend in insertion order (new ids grow; persist loads sorted)
        self.next_node_id = 0
        self.frames_integrated = 0
        self.last_frame_id = -1
        self.integrated_frame_ids: set[int] = set()
        self._edge_node_ids: set[int] = set()  # the nodes the current edges were computed over
        self.index: BoxIndex | None = BoxIndex() if spatial_index else None
        self._dropped: list[int] = []  # nodes merged away since the last edge refresh
        self._edges = EdgeSet()

    # -- edges and the index ------------------------------------------------------------------------------------
    @property
    def edges(self) -> list[tuple[int, int, str]]:
        """E_t as (source, target, relation), sorted by relation then ids."""
        return self._edges.sorted()

    @edges.setter
    def edges(self, value: list[tuple[int, int, str]]) -> None:
        self._edges.replace(value)

    def _index_ready(self) -> BoxIndex | None:
        """The index (None without one), rebuilt when nodes were added around it (``persist.load_state`` fills
        ``nodes`` directly)."""
        if self.index is not None and len(self.index) != len(self.nodes):
            self.index.clear()
            for n in self.nodes.values():
                self.index.put(n.node_id, n.box_min, n.box_max)
        return self.index

    def _refit(self, node: ObjectNode) -> None:
        node.refit(self.p.overlap_voxel_m, point_voxel_m=self.p.point_voxel_m)
        if self.index is not None:
            self.index.put(node.node_id, node.box_min, node.box_max)

    def _in_order(self, ids: set[int]) -> list[ObjectNode]:
        """The nodes ``ids`` in ``self.nodes`` order (ascending ids)."""
        return [self.nodes[i] for i in sorted(ids) if i in self.nodes]

    # -- vocabulary ---------------------------------------------------------------------------------------------
    def tau_for(self, vocab: Vocab) -> float:
        """The temperature tau of q(c): the embedder's logit scale when it publishes one (and tau_from_vocabulary
        is on), else the configured tau."""
        return vocab.logit_scale if self.p.tau_from_vocabulary and vocab.logit_scale > 0 else self.p.tau

    def set_vocabulary(self, vocab: Vocab) -> None:
        """Switch to ``vocab``. Beliefs keep the mass of labels present in both; labels new to the graph start at
        the mean of the kept probabilities (uniform when none are kept), then each belief is renormalised."""
        old = self.vocab
        self.vocab = vocab
        if old is None or old.labels == vocab.labels:
            return
        index = {c: i for i, c in enumerate(old.labels)}

        def remap(prob: np.ndarray) -> np.ndarray:
            kept = [prob[index[c]] for c in vocab.labels if c in index]
            fill = float(np.mean(kept)) if kept and sum(kept) > 0 else 1.0
            out = np.array([prob[index[c]] if c in index else fill for c in vocab.labels], dtype=np.float64)
            return out if out.sum() > 0 else np.ones(len(vocab.labels))

        with np.errstate(divide="ignore"):
            for node in self.nodes.values():
                for e in node.evidence:
                    q = remap(np.exp(e.log_q))
                    e.log_q = np.log(q / q.sum())
                # folded sums cannot be remapped label by label exactly: they restart (recent frames are kept)
                node.folded_log_q = node.folded_weighted_q = None
                p_new = remap(node.belief)
                node.log_belief = np.log(p_new / p_new.sum())
                if node.evidence:
                    self.refresh_belief(node)
        if old.dim != vocab.dim:
            # Embeddings from another model live in another space: the aggregates restart from the next detection.
            for node in self.nodes.values():
                node.f_vis = np.zeros(vocab.dim)
                node.f_text = np.zeros(vocab.dim)

    # -- one frame ----------------------------------------------------------------------------------------------
    def integrate(self, observations: list[Observation], *, frame_id: int, camera_xy: tuple[float, float],
                  camera: CameraView | None = None) -> IntegrationReport:
        """Integrate the frame's observations D_t: associate (one-to-one), fuse, update beliefs, record the view,
        merge duplicates and refresh the edges. ``camera_xy`` is the camera position for the view history;
        ``camera`` (the frame's depth image and pose) lets existence count the nodes it should have seen."""
        if self.vocab is None:
            raise RuntimeError("no vocabulary: call set_vocabulary first")
        vocab = self.vocab
        report = IntegrationReport(frame_id=frame_id)
        valid: list[Observation] = []
        for j, obs in enumerate(observations):
            reason = check_observation(obs, vocab)
            if reason is None:
                valid.append(obs)
            else:
                report.rejected.append((j, reason))

        # d's support points are voxel-downsampled once (as they will be stored): S_sp and fusion use these
        down = [voxel_downsample(o.points, self.p.point_voxel_m) for o in valid]
        node_ids = self.association_candidates(down)  # the columns: every node whose S_sp can be above 0
        s_sp = self.spatial_matrix(valid, points=down, node_ids=node_ids)
        scores = self.association_matrix(valid, points=down, s_sp=s_sp, node_ids=node_ids)
        assignment = greedy_one_to_one(scores, 1.01, eligible=association_eligible(
            s_sp, scores, self._box_iou_to_nodes(down, node_ids), self.p))
        frame_obs: dict[int, list[Observation]] = {}  # D_i^t
        for j, obs in enumerate(valid):
            if j in assignment:
                node = self.nodes[node_ids[assignment[j]]]
                self._fuse(node, obs, down[j])
                report.updated.append(node.node_id)
            else:
                node = self._new_node(obs, down[j], vocab, frame_id=frame_id)
                report.created.append(node.node_id)
            frame_obs.setdefault(node.node_id, []).append(obs)

        for node_id, obs_list in frame_obs.items():
            node = self.nodes[node_id]
            # f_i^t = mean f_vis over D_i^t; q_i^t from it; the belief update is the configured model's
            f_t = np.mean([np.asarray(o.f_vis, np.float64) for o in obs_list], axis=0)
            q_log = log_in_frame_belief(f_t, vocab.embeddings, self.tau_for(vocab), vocab.log_prior)
            quality = float(np.mean([o.view_quality for o in obs_list]))
            self._add_evidence(node, frame_id=frame_id, camera_xy=camera_xy, log_q=q_log, quality=quality)
            node.last_frame_id = frame_id
            if self.dirichlet:
                node.existence_log_odds = self._existence_step(node.existence_log_odds, hit=True)
        if self.dirichlet and camera is not None:
            report.missed = self._record_misses(set(frame_obs), camera)

        if self.p.merge_enabled:
            report.merged = self.merge_duplicates(list(frame_obs))
        # a merge grew the kept node's box: it is touched too (the removed one's box lies inside it); a node that
        # fell below the existence threshold may have stood between two others anywhere: then all edges are redone
        # (only nodes whose existence changed this frame can have been hidden by it)
        changed = self._edge_node_ids if self.index is None else set(frame_obs) | set(report.missed)
        hidden_now = any(i in self._edge_node_ids and i in self.nodes and not self.is_visible(self.nodes[i])
                         for i in changed)
        self.refresh_edges(None if hidden_now else list(frame_obs) + [keep for keep, _ in report.merged])
        self.frames_integrated += 1
        self.last_frame_id = frame_id
        self.integrated_frame_ids.add(frame_id)
        return report

    @property
    def dirichlet(self) -> bool:
        """Whether the Dirichlet belief (and existence) is in use, rather than the paper's update."""
        return self.p.belief == "dirichlet"

    def _existence_step(self, log_odds: float, *, hit: bool) -> float:
        p = self.p
        return ex.update_log_odds(log_odds, hit=hit, hit_step=p.existence_hit, miss_step=p.existence_miss,
                                  clamp=p.existence_clamp)

    def _add_evidence(self, node: ObjectNode, *, frame_id: int, camera_xy: tuple[float, float], log_q: np.ndarray,
                      quality: float) -> None:
        """Append one frame's evidence, weighted by its novelty against the node's earlier views and its quality."""
        c = node.center
        cx, cy = float(camera_xy[0]), float(camera_xy[1])
        past = node.evidence
        past_b = np.array([math.atan2(e.camera_y_m - c[1], e.camera_x_m - c[0]) for e in past])
        past_d = np.array([math.hypot(e.camera_x_m - c[0], e.camera_y_m - c[1]) for e in past])
        nov = bel.view_novelty(bearing_rad=math.atan2(cy - c[1], cx - c[0]),
                               distance_m=math.hypot(cx - c[0], cy - c[1]), past_bearings_rad=past_b,
                               past_distances_m=past_d, theta_star_rad=self.p.novelty_theta_star_rad,
                               distance_scale=self.p.novelty_distance_scale)
        node.evidence.append(FrameEvidence(frame_id=frame_id, camera_x_m=cx, camera_y_m=cy,
                                           weight=nov * min(1.0, max(0.0, quality)), log_q=np.asarray(log_q)))
        self._fold_and_refresh(node)

    def _fold_and_refresh(self, node: ObjectNode) -> None:
        """Fold evidence beyond max_views_per_node into the node's sums, then recompute its belief."""
        extra = len(node.evidence) - self.p.max_views_per_node
        if extra > 0:
            n = len(node.log_belief)
            old, node.evidence = node.evidence[:extra], node.evidence[extra:]
            node.folded_log_q = (np.zeros(n) if node.folded_log_q is None else node.folded_log_q) + np.sum(
                [e.log_q for e in old], axis=0)
            node.folded_weighted_q = (np.zeros(n) if node.folded_weighted_q is None else node.folded_weighted_q) + \
                np.sum([e.weight * np.exp(e.log_q) for e in old], axis=0)
            node.folded_weighted_log_q = (np.zeros(n) if node.folded_weighted_log_q is None
                                          else node.folded_weighted_log_q) + np.sum([e.weight * e.log_q for e in old],
                                                                                    axis=0)
            node.folded_weight += float(sum(e.weight for e in old))
        self.refresh_belief(node)

    def refresh_belief(self, node: ObjectNode) -> None:
        """Recompute log p_i from the node's evidence with the configured model."""
        n = len(node.log_belief)
        if self.dirichlet:
            node.log_belief = np.log(bel.label_probability(node.alpha(self.p), samples=self.p.label_samples,
                                                           seed=node.node_id))
        else:
            logs = [e.log_q for e in node.evidence]
            if node.folded_log_q is not None:
                logs.append(node.folded_log_q)
            node.log_belief = bel.paper_log_belief(logs, n)

    def _record_misses(self, seen: set[int], camera: CameraView) -> list[int]:
        """Lower the existence of nodes the frame should have shown (``expected_visibility``) that nothing
        associated with; returns their ids."""
        p = self.p
        missed = []
        index = self._index_ready()
        if index is None:
            candidates = list(self.nodes.values())
        else:  # a node outside the frustum's box has no point in view
            candidates = self._in_order(index.query(*frustum_box(camera.intrinsics, camera.T_world_cam,
                                                                 p.existence_max_range_m)))
        for node in candidates:
            if node.node_id in seen:
                continue
            pts = node.points[:: max(1, len(node.points) // 64)]  # a strided sample is enough for a share
            share, area = ex.expected_visibility(pts, depth=camera.depth, intrinsics=camera.intrinsics,
                                                 T_world_cam=camera.T_world_cam, max_range_m=p.existence_max_range_m,
                                                 occlusion_margin_m=p.existence_occlusion_margin_m)
            if share >= p.existence_min_visible and area >= p.existence_min_area_px:
                node.existence_log_odds = self._existence_step(node.existence_log_odds, hit=False)
                missed.append(node.node_id)
        return missed

    def is_visible(self, node: ObjectNode) -> bool:
        """Whether the node is published (existence at least the threshold; always with the paper's belief)."""
        return not self.dirichlet or node.existence >= self.p.existence_threshold

    def association_candidates(self, points: list[np.ndarray]) -> list[int]:
        """Ids (in ``self.nodes`` order) of the nodes whose box, grown by box_margin_m, meets the box of one of the
        point sets grown likewise (S_sp's intersection check): every node S_sp can score above 0. All nodes
        without the index."""
        index = self._index_ready()
        if index is None:
            return list(self.nodes)
        near: set[int] = set()
        for q in points:
            pts = np.asarray(q, np.float64)
            if len(pts):
                near |= index.query_grown(pts.min(axis=0), pts.max(axis=0), 2.0 * self.p.box_margin_m)
        return sorted(near)

    def _columns(self, node_ids: list[int] | None) -> list[ObjectNode]:
        return list(self.nodes.values()) if node_ids is None else [self.nodes[i] for i in node_ids]

    def association_matrix(self, observations: list[Observation], *, points: list[np.ndarray] | None = None,
                           s_sp: np.ndarray | None = None, node_ids: list[int] | None = None) -> np.ndarray:
        """A(d_j, o_i) for every observation (rows) and node (columns, in ``self.nodes`` order, or the nodes
        ``node_ids``); ``points`` replaces each observation's support points (the downsampled ones ``integrate``
        uses); ``s_sp`` is ``spatial_matrix``'s result when the caller already has it."""
        nodes = self._columns(node_ids)
        A = np.zeros((len(observations), len(nodes)))
        if not observations or not nodes:
            return A
        S_sp = self.spatial_matrix(observations, points=points, node_ids=node_ids) if s_sp is None else s_sp
        F_vis = np.stack([n.f_vis for n in nodes])
        F_text = np.stack([n.f_text for n in nodes])
        D_vis = np.stack([l2_normalize(o.f_vis) for o in observations])
        D_text = np.stack([l2_normalize(o.f_text) for o in observations])
        # Node aggregates are unit (or zero) vectors: dot = cosine. einsum, not BLAS: OpenBLAS's thread wake-up
        # costs ~15 ms per call on a busy 2-core machine, far more than these small products.
        S_vis = np.einsum("jd,id->ji", D_vis, F_vis)
        S_text = np.einsum("jd,id->ji", D_text, F_text)
        return self.p.lambda_sp * S_sp + self.p.lambda_vis * S_vis + self.p.lambda_text * S_text

    def _box_iou_to_nodes(self, points: list[np.ndarray], node_ids: list[int] | None = None) -> np.ndarray:
        """Box IoU of each point set against every node, or the nodes ``node_ids`` (boxes thickened to
        point_voxel_m)."""
        nodes = self._columns(node_ids)
        if not points or not nodes:
            return np.zeros((len(points), len(nodes)))
        v = self.p.point_voxel_m
        d_min, d_max = thicken(np.stack([np.min(q, axis=0) for q in points]).astype(np.float64),
                              np.stack([np.max(q, axis=0) for q in points]).astype(np.float64), v)
        o_min, o_max = thicken(np.stack([n.box_min for n in nodes]), np.stack([n.box_max for n in nodes]), v)
        return box_iou_matrix(d_min, d_max, o_min, o_max)

    def spatial_matrix(self, observations: list[Observation], *, points: list[np.ndarray] | None = None,
                       node_ids: list[int] | None = None) -> np.ndarray:
        """S_sp(d_j, o_i): 0 unless the boxes (grown by box_margin_m) intersect, else the share of d's points in
        voxels of o_i (at o_i's ``key_voxel_m``); columns as in ``association_matrix``."""
        nodes = self._columns(node_ids)
        S_sp = np.zeros((len(observations), len(nodes)))
        if not observations or not nodes:
            return S_sp
        bmin = np.stack([n.box_min for n in nodes]) - self.p.box_margin_m
        bmax = np.stack([n.box_max for n in nodes]) + self.p.box_margin_m
        for j, obs in enumerate(observations):
            pts = np.asarray(obs.points if points is None else points[j], np.float64)
            omin, omax = pts.min(axis=0) - self.p.box_margin_m, pts.max(axis=0) + self.p.box_margin_m
            hits = np.nonzero(np.all(omin <= bmax, axis=1) & np.all(bmin <= omax, axis=1))[0]
            by_size: dict[float, tuple[np.ndarray, np.ndarray]] = {}
            for i in hits:
                size = nodes[i].key_voxel_m or self.p.overlap_voxel_m
                if size not in by_size:
                    by_size[size] = np.unique(raw_voxel_keys(pts, size), return_counts=True)
                keys, counts = by_size[size]
                S_sp[j, i] = overlap_from_keys(keys, counts, nodes[i].keys)
        return S_sp

    def _new_node(self, obs: Observation, points: np.ndarray, vocab: Vocab, *, frame_id: int) -> ObjectNode:
        points, voxel_m = bounded_downsample(points, self.p.point_voxel_m, self.p.max_points_per_node)
        node = ObjectNode(
            node_id=self.next_node_id,
            points=points,
            voxel_m=voxel_m,
            f_vis=l2_normalize(obs.f_vis),
            f_text=l2_normalize(obs.f_text),
            n_detections=1,
            log_belief=np.full(len(vocab.labels), -math.log(len(vocab.labels))),  # uniform prior p^0
        )
        node.first_frame_id = frame_id
        self.nodes[node.node_id] = node
        self._refit(node)
        self.next_node_id += 1
        return node

    def _fuse(self, node: ObjectNode, obs: Observation, points: np.ndarray) -> None:
        node.points, node.voxel_m = bounded_downsample(
            np.concatenate([node.points, np.asarray(points, np.float32)]), node.voxel_m,
            self.p.max_points_per_node)
        node.f_vis = count_weighted_embedding(node.f_vis, node.n_detections, obs.f_vis)
        node.f_text = count_weighted_embedding(node.f_text, node.n_detections, obs.f_text)
        node.n_detections += 1
        self._refit(node)

    # -- duplicate merge (beyond the paper) ---------------------------------------------------------------------
    def point_overlap(self, a: ObjectNode, b: ObjectNode) -> float:
        """``merge.point_overlap`` with this graph's parameters."""
        return merge.point_overlap(a, b, self.p)

    def is_duplicate(self, a: ObjectNode, b: ObjectNode) -> bool:
        """Geometry and embeddings say a and b are one object (``merge.is_duplicate``)."""
        return merge.is_duplicate(a, b, self.p)

    def merge_duplicates(self, touched: list[int]) -> list[tuple[int, int]]:
        """Merge nodes touched this frame with any node they duplicate (``merge.duplicate_of``: the box tests run
        for all nodes at once, the point test on the few candidates), until none is left; returns (kept id,
        removed id) pairs. The older (smaller) id is kept."""
        merged: list[tuple[int, int]] = []
        queue = [i for i in touched if i in self.nodes]
        while queue:
            a_id = queue.pop()
            if a_id not in self.nodes:
                continue
            b = merge.duplicate_of(self.nodes[a_id], self._merge_pool(self.nodes[a_id]), self.p)
            if b is None:
                continue
            a = self.nodes[a_id]
            keep, drop = (a, b) if a_id < b.node_id else (b, a)
            self.merge_nodes(keep, drop)
            merged.append((keep.node_id, drop.node_id))
            queue.append(keep.node_id)
        return merged

    def _merge_pool(self, a: ObjectNode) -> list[ObjectNode]:
        """The nodes a may duplicate: both merge routes need boxes that meet once thickened to point_voxel_m
        (when merge_min_iou and merge_min_containment are positive; else every node)."""
        index = self._index_ready()
        if index is None or self.p.merge_min_iou <= 0 or self.p.merge_min_containment <= 0:
            return list(self.nodes.values())
        return self._in_order(index.query_grown(a.box_min, a.box_max, self.p.point_voxel_m))

    def merge_nodes(self, keep: ObjectNode, drop: ObjectNode) -> None:
        """Fold ``drop`` into ``keep``: points united, embeddings count-weighted, per-frame evidence united
        (``belief.merge_histories``) and the belief recomputed from it, the higher existence kept."""
        keep.points, keep.voxel_m = bounded_downsample(
            np.concatenate([keep.points, drop.points]), max(keep.voxel_m, drop.voxel_m), self.p.max_points_per_node)
        keep.f_vis = count_weighted_embedding(keep.f_vis, keep.n_detections, drop.f_vis, drop.n_detections)
        keep.f_text = count_weighted_embedding(keep.f_text, keep.n_detections, drop.f_text, drop.n_detections)
        keep.n_detections += drop.n_detections
        # one history of frames: a frame both nodes hold (two hypotheses from one image) is averaged, not counted twice
        keep.evidence = bel.merge_histories(keep.evidence, drop.evidence)
        for name in ("folded_log_q", "folded_weighted_q", "folded_weighted_log_q"):
            a, b = getattr(keep, name), getattr(drop, name)
            setattr(keep, name, b if a is None else a if b is None else a + b)
        keep.folded_weight += drop.folded_weight
        keep.existence_log_odds = max(keep.existence_log_odds, drop.existence_log_odds)
        self._fold_and_refresh(keep)
        keep.last_frame_id = max(keep.last_frame_id, drop.last_frame_id)
        self._refit(keep)
        del self.nodes[drop.node_id]
        if self.index is not None:
            self.index.remove(drop.node_id)
        self._dropped.append(drop.node_id)

    # -- edges --------------------------------------------------------------------------------------------------
    def refresh_edges(self, touched: list[int] | None = None) -> None:
        """Recompute E_t from the updated boxes (rules in ``services/graph/edges.py``) of the published nodes (a node
        below the existence threshold neither has edges nor blocks them). With ``touched`` (node ids changed this
        frame), only edges within ``dirty_radius_m`` of them are recomputed; None recomputes all. With the index the
        recomputation runs on the nodes near ``touched`` only (``local_edges.refresh_near``)."""
        index = self._index_ready()
        if touched is not None and index is not None and local_edges.applies(self.p):
            remove, add = local_edges.refresh_near(touched=touched, dropped=self._dropped, nodes=self.nodes,
                                                   visible=self.is_visible, index=index, edges_of=self._edges.of,
                                                   p=self.p)
            self._edges.change(remove, add)
            self._edge_node_ids.difference_update(self._dropped)
            for i in touched:
                if i in self.nodes and self.is_visible(self.nodes[i]):
                    self._edge_node_ids.add(i)
                else:
                    self._edge_node_ids.discard(i)
            self._dropped = []
            return
        self._dropped = []
        nodes = [n for n in self.nodes.values() if self.is_visible(n)]
        self._edge_node_ids = {n.node_id for n in nodes}
        if not nodes:
            self.edges = []
            return
        bmin = np.array([n.box_min for n in nodes]).reshape(-1, 3)
        bmax = np.array([n.box_max for n in nodes]).reshape(-1, 3)
        index = {n.node_id: k for k, n in enumerate(nodes)}
        dirty = previous = None
        if touched is not None:
            t_idx = [index[i] for i in touched if i in index]
            previous = [(index[s], index[t], r) for s, t, r in self.edges if s in index and t in index]
            dirty = np.zeros(len(nodes), dtype=bool)
            if t_idx:
                gap = np.maximum(bmin[None, :, :] - bmax[t_idx][:, None, :], bmin[t_idx][:, None, :] - bmax[None, :, :])
                dist = np.linalg.norm(np.clip(gap, 0.0, None), axis=2)
                dirty = np.any(dist <= edge_rules.dirty_radius_m(self.p), axis=0)
        found = edge_rules.compute_edges(bmin, bmax, [n.points for n in nodes], self.p, dirty=dirty,
                                         previous=previous)
        out = []
        for i, j, rel in found:
            s, t = nodes[i].node_id, nodes[j].node_id
            out.append((min(s, t), max(s, t), rel) if rel == "next_to" else (s, t, rel))
        self.edges = sorted(out, key=lambda e: (e[2], e[0], e[1]))

    # -- outputs ------------------------------------------------------------------------------------------------
    def to_message(self, *, version: int, frame_id: int, stamp_s: float) -> SceneGraph:
        """The graph as a ``SceneGraph`` message (labels = vocabulary order, belief in that order)."""
        labels = list(self.vocab.labels) if self.vocab is not None else []
        nodes = []
        shown = {n.node_id for n in self.nodes.values() if self.is_visible(n)}
        for n in sorted(self.nodes.values(), key=lambda n: n.node_id):
            if n.node_id not in shown:
                continue
            belief = n.belief
            h_label = shannon_entropy(belief)
            concentration = None
            aleatoric = epistemic = 0.0
            ambiguous = False
            if self.dirichlet and labels:
                concentration = n.alpha(self.p)
                _, aleatoric, epistemic = entropy_split(concentration)
                ambiguous = (epistemic < self.p.ambiguous_epistemic_nats
                             and h_label >= self.p.certain_entropy_nats)
            nodes.append(GraphNode(
                node_id=n.node_id,
                label=labels[int(np.argmax(belief))] if labels else "",
                center=n.center.astype(np.float64),
                box_min=n.box_min.astype(np.float64),
                box_max=n.box_max.astype(np.float64),
                belief=belief,
                entropy=h_label,
                n_detections=n.n_detections,
                bearings_rad=n.bearings_rad(),
                last_frame_id=n.last_frame_id,
                n_points=len(n.points),
                existence=n.existence if self.dirichlet else 1.0,
                concentration=concentration, epistemic=epistemic, aleatoric=aleatoric, ambiguous=ambiguous,
            ))
        edges = [GraphEdge(source=s, target=t, relation=r) for s, t, r in self.edges if s in shown and t in shown]
        # (edges are computed over the published nodes only; the filter covers a node hidden since)
        return SceneGraph(version=version, frame_id=frame_id, stamp_s=stamp_s, labels=labels, nodes=nodes,
                          edges=edges, frames_integrated=self.frames_integrated, belief_model=self.p.belief,
                          evidence_per_view=self.p.evidence_per_view if self.dirichlet else 0.0,
                          n_hidden=len(self.nodes) - len(shown))

    def query(self, text: str, *, top_k: int, embedding: np.ndarray | None = None) -> list[QueryMatch]:
        """Nodes that best match a free-text query, best first. Score: the belief mass on vocabulary labels named in
        ``text`` (whole words, case-insensitive); with an ``embedding`` of the text (same space as the vocabulary),
        w * that mass + (1 - w) * cos(embedding, node text embedding), w = query_belief_weight. Nodes scoring <= 0
        are left out."""
        if self.vocab is None or not self.nodes:
            return []
        lowered = text.lower()
        matched = [i for i, c in enumerate(self.vocab.labels)
                   if re.search(r"(?<!\w)" + re.escape(c.lower()) + r"(?!\w)", lowered)]
        if embedding is not None and embedding.shape[0] != self.vocab.dim:
            raise ValueError(f"query embedding has {embedding.shape[0]} values, the vocabulary {self.vocab.dim}")
        scored = []
        for n in self.nodes.values():
            mass = float(n.belief[matched].sum()) if matched else 0.0
            if embedding is None:
                score = mass
            else:
                w = self.p.query_belief_weight
                score = w * mass + (1 - w) * cosine(embedding, n.f_text)
            if score > 0:
                scored.append((score, n))
        scored.sort(key=lambda s: (-s[0], s[1].node_id))
        labels = self.vocab.labels
        return [QueryMatch(node_id=n.node_id, label=labels[int(np.argmax(n.log_belief))], score=float(s),
                           center=n.center.astype(np.float64)) for s, n in scored[:top_k]]
