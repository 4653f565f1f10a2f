"""Uncertainty-guided Traversal (UGT), the paper's section "Uncertainty-guided Traversal", term by term.

Candidates V_t = V_sem ∪ V_geo; for each v:
    Vis(v,i)   fraction of rays R(v) whose first hit is node o_i                       (visibility.py)
    Nov(v,i)   1 if K_i = 0 else sin(t(Δθ(v,i))), peak at θ*                          (``novelty``)
    Obs(v,i) = Vis(v,i) Nov(v,i)
    ΔH(v,i)  = H_i^t (1 - exp(-α Obs(v,i)))
    S_cert(v) = Σ_i ΔH(v,i) / Σ_i H_i^t
    S_cov(v)  = |(FOV(v) ∩ T) \\ C_t| / |T|                                             (grid.CoverageModel)
    S_travel(v) = A* path length from the current pose p_t (one search for all v)      (grid.PlanningGrid)
    S_final(v) = (w_cert S_cert + w_cov S_cov) / max(S_travel, travel_floor_m)
and the best v is chosen greedily.

When the graph publishes the Dirichlet belief (``SceneGraph.belief_model == "dirichlet"``, beyond the paper), the
entropy terms become epistemic ones, so that evidence which stays ambiguous however often it is seen stops
attracting views:
    ΔI(v,i)  = I(α_i) - E_c[I(α_i + κ (1 - exp(-α Obs(v,i))) e_c)]     (common/dirichlet.py, BALD look-ahead)
    S_cert(v) = Σ_i ΔI(v,i) / Σ_i I(α_i)
with α_i the node's published ``concentration`` and κ the graph's ``evidence_per_view``; V_sem rings go
to the top-k nodes by I(α_i).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from common.dirichlet import epistemic_gain
from common.messages import OccupancyMap, RobotDescription, SceneGraph
from common.occupancy import base_fits, footprint_blocked
from services.planner.config import PlannerConfig
from services.planner.grid import CoverageModel, PlanningGrid, TravelField
from services.planner.visibility import VisibilityModel

KIND_GEO, KIND_SEM = 0, 1


# ---------------------------------------------------------------------------------------------------------------
# Score terms


def remap_t(delta_theta: np.ndarray, theta_star: float) -> np.ndarray:
    """The paper's remapping t(Δθ): linear from 0 to π/2 on [0, θ*], then from π/2 to π on (θ*, π]."""
    d = np.asarray(delta_theta, dtype=float)
    if theta_star >= math.pi:
        return 0.5 * math.pi * d / theta_star
    low = 0.5 * math.pi * d / theta_star
    high = 0.5 * math.pi + 0.5 * math.pi * (d - theta_star) / (math.pi - theta_star)
    return np.where(d <= theta_star, low, high)


def novelty(delta_theta: np.ndarray, theta_star: float = math.pi / 4) -> np.ndarray:
    """Nov = sin(t(Δθ)) for nodes with a view history: 0 at Δθ = 0, 1 at θ*, 0 again at π."""
    return np.sin(remap_t(delta_theta, theta_star))


def min_angular_separation(theta_v: np.ndarray, history: np.ndarray) -> np.ndarray:
    """Δθ = min_k arccos(cos(θ(v,i) - θ_{i,k})); ``history`` (M, K) is NaN-padded; NaN where a row is empty."""
    theta_v = np.asarray(theta_v, dtype=float).reshape(-1, 1)
    d = np.abs((theta_v - history + math.pi) % (2.0 * math.pi) - math.pi)
    with np.errstate(invalid="ignore"):
        return np.nanmin(np.where(np.isnan(history), np.nan, d), axis=1) if history.shape[1] else np.full(
            len(theta_v), np.nan)


def novelty_from_history(theta_v: np.ndarray, history: np.ndarray, theta_star: float) -> np.ndarray:
    """Nov(v,i) for M (viewpoint, node) pairs: 1 when K_i = 0 (an all-NaN history row), else sin(t(Δθ))."""
    if history.shape[1] == 0:
        return np.ones(len(np.asarray(theta_v).reshape(-1)))
    empty = np.all(np.isnan(history), axis=1)
    out = np.ones(len(empty))
    if (~empty).any():
        dt = min_angular_separation(np.asarray(theta_v).reshape(-1)[~empty], history[~empty])
        out[~empty] = novelty(dt, theta_star)
    return out


def entropy_reduction(H: np.ndarray, obs: np.ndarray, alpha: float) -> np.ndarray:
    """ΔH(v,i) = H_i (1 - exp(-α Obs(v,i))): saturates at H_i for strong observations."""
    return np.asarray(H, dtype=float) * (1.0 - np.exp(-alpha * np.asarray(obs, dtype=float)))


def epistemic_reduction(alpha: np.ndarray, obs: np.ndarray, alpha_sat: float, kappa: float) -> np.ndarray:
    """ΔI(v,i) for M (view, node) pairs: the expected epistemic drop when the view adds κ (1 - exp(-α Obs))."""
    return epistemic_gain(alpha, kappa * (1.0 - np.exp(-alpha_sat * np.asarray(obs, dtype=float))))


def final_score(s_cert: np.ndarray, s_cov: np.ndarray, s_travel: np.ndarray, *, w_cert: float, w_cov: float,
                travel_floor_m: float) -> np.ndarray:
    """S_final = (w_cert S_cert + w_cov S_cov) / max(S_travel, floor)."""
    return (w_cert * np.asarray(s_cert) + w_cov * np.asarray(s_cov)) / np.maximum(np.asarray(s_travel),
                                                                                  travel_floor_m)


# ---------------------------------------------------------------------------------------------------------------
# Graph snapshot


@dataclass(frozen=True)
class NodeSet:
    """The graph's nodes as arrays (what UGT reads from G_t)."""

    ids: np.ndarray  # (N,) int64
    centers: np.ndarray  # (N, 3)
    box_min: np.ndarray  # (N, 3)
    box_max: np.ndarray  # (N, 3)
    entropy: np.ndarray  # (N,) H_i^t
    history: np.ndarray  # (N, K) node-to-camera bearings θ_{i,k}, NaN-padded
    # Dirichlet belief (graph belief_model "dirichlet"): concentrations α_i, epistemic I(α_i)
    alpha: np.ndarray | None = None  # (N, |L|)
    epistemic: np.ndarray | None = None  # (N,)
    ambiguous: np.ndarray | None = None  # (N,) bool, the graph's "confidently ambiguous" flag
    kappa: float = 0.0  # evidence one full view adds

    @property
    def dirichlet(self) -> bool:
        """Whether planning uses the epistemic terms."""
        return self.alpha is not None

    def uncertainty(self) -> np.ndarray:
        """What S_cert reduces: I(α_i) with the Dirichlet belief, else H_i^t."""
        return self.epistemic if self.epistemic is not None else self.entropy

    @property
    def n(self) -> int:
        return len(self.ids)

    def index_of(self, node_id: int) -> int | None:
        hits = np.flatnonzero(self.ids == node_id)
        return int(hits[0]) if len(hits) else None


def nodes_from_graph(graph: SceneGraph | None) -> NodeSet:
    """Arrays of a SceneGraph's nodes (an empty set for None); bearings_rad is the view history H_i."""
    nodes = [] if graph is None else graph.nodes
    n = len(nodes)
    k = max((len(nd.bearings_rad) for nd in nodes), default=0)
    hist = np.full((n, k), np.nan)
    for i, nd in enumerate(nodes):
        hist[i, : len(nd.bearings_rad)] = nd.bearings_rad
    box_min = np.array([nd.box_min for nd in nodes], dtype=float).reshape(n, 3)
    box_max = np.array([nd.box_max for nd in nodes], dtype=float).reshape(n, 3)
    extra: dict[str, object] = {}
    if (graph is not None and graph.belief_model == "dirichlet" and graph.evidence_per_view > 0
            and all(nd.concentration is not None for nd in nodes)):
        n_labels = len(graph.labels)
        alpha = np.array([nd.concentration for nd in nodes], dtype=float).reshape(n, n_labels)
        extra = {"alpha": np.maximum(alpha, 1e-12),
                 "epistemic": np.array([max(0.0, nd.epistemic) for nd in nodes], dtype=float),
                 "ambiguous": np.array([nd.ambiguous for nd in nodes], dtype=bool),
                 "kappa": float(graph.evidence_per_view)}
    return NodeSet(
        ids=np.array([nd.node_id for nd in nodes], dtype=np.int64),
        centers=np.array([nd.center for nd in nodes], dtype=float).reshape(n, 3),
        box_min=np.minimum(box_min, box_max),
        box_max=np.maximum(box_min, box_max),
        entropy=np.array([max(0.0, nd.entropy) for nd in nodes], dtype=float),
        history=hist,
        **extra,  # type: ignore[arg-type]
    )


# ---------------------------------------------------------------------------------------------------------------
# Candidates


@dataclass
class Candidates:
    """Candidate viewpoints: base positions, headings, their set (V_geo / V_sem) and the node a ring targets."""

    xy: np.ndarray
    yaw: np.ndarray
    kind: np.ndarray
    target: np.ndarray  # node index for V_sem, -1 for V_geo

    @staticmethod
    def empty() -> Candidates:
        return Candidates(np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.int8), np.zeros(0, np.int64))

    def __len__(self) -> int:
        return len(self.yaw)

    def select(self, mask: np.ndarray) -> Candidates:
        return Candidates(self.xy[mask], self.yaw[mask], self.kind[mask], self.target[mask])

    @staticmethod
    def concat(parts: list[Candidates]) -> Candidates:
        parts = [p for p in parts if len(p)]
        if not parts:
            return Candidates.empty()
        return Candidates(np.concatenate([p.xy for p in parts]), np.concatenate([p.yaw for p in parts]),
                          np.concatenate([p.kind for p in parts]), np.concatenate([p.target for p in parts]))


def lattice_positions(grid: PlanningGrid, spacing_m: float) -> np.ndarray:
    """Traversable points of a regular lattice over the map (the dense grid of V_geo), (P, 2) world xy."""
    step = max(1, round(spacing_m / grid.resolution_m))
    rows = np.arange(step // 2, grid.shape[0], step)
    cols = np.arange(step // 2, grid.shape[1], step)
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    rc = np.stack([rr.ravel(), cc.ravel()], axis=1)
    rc = rc[grid.traversable[rc[:, 0], rc[:, 1]]]
    return grid.center_of(rc)


def geometric_candidates(positions_xy: np.ndarray, headings: int) -> Candidates:
    """V_geo: every lattice point with ``headings`` headings evenly over [0, 2π)."""
    p = len(positions_xy)
    yaws = np.arange(headings) * (2.0 * math.pi / headings)
    xy = np.repeat(positions_xy, headings, axis=0)
    yaw = np.tile(yaws, p)
    return Candidates(xy, yaw, np.full(p * headings, KIND_GEO, np.int8), np.full(p * headings, -1, np.int64))


def ring_radius(box_min: np.ndarray, box_max: np.ndarray, cfg: PlannerConfig) -> np.ndarray:
    """Ring radius proportional to the 3D box diagonal (comparable view scale), clamped to the configured range."""
    diag = np.linalg.norm(np.asarray(box_max) - np.asarray(box_min), axis=-1)
    return np.clip(cfg.ring_radius_scale * diag, cfg.ring_radius_min_m, cfg.ring_radius_max_m)


def semantic_candidates(nodes: NodeSet, node_idx: np.ndarray, cfg: PlannerConfig, *,
                        widened: set[int] | None = None) -> Candidates:
    """V_sem: ``ring_views`` viewpoints evenly on a ring around each chosen node, facing its centre.

    Nodes in ``widened`` (stubborn targets, beyond the paper) get twice the views on three rings
    (0.7x, 1x and 1.4x the radius) so that the next view can differ more from the failed ones.
    """
    parts = []
    for i in node_idx:
        r0 = float(ring_radius(nodes.box_min[i], nodes.box_max[i], cfg))
        if widened and int(i) in widened:
            radii, views = [0.7 * r0, r0, 1.4 * r0], 2 * cfg.ring_views
        else:
            radii, views = [r0], cfg.ring_views
        ang = np.arange(views) * (2.0 * math.pi / views)
        c = nodes.centers[i, :2]
        for r in radii:
            xy = c[None, :] + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)
            yaw = np.arctan2(c[1] - xy[:, 1], c[0] - xy[:, 0])
            parts.append(Candidates(xy, yaw, np.full(views, KIND_SEM, np.int8), np.full(views, int(i), np.int64)))
    return Candidates.concat(parts)


# ---------------------------------------------------------------------------------------------------------------
# Decision


@dataclass
class PlannerMemory:
    """What the planner carries between decisions beyond the graph (all empty = the paper's planner)."""

    failed_bearings: dict[int, list[float]] = field(default_factory=dict)  # node id -> achieved bearings
    stubborn: set[int] = field(default_factory=set)  # node ids: widen the ring, exclude failed bearings
    given_up: set[int] = field(default_factory=set)  # node ids: dropped from V_sem and S_cert
    unreachable_xy: list[tuple[float, float]] = field(default_factory=list)  # goals the sim could not reach
    # where the robot already looked (achieved poses and the goals asked for): (x, y, yaw), kept by location
    looked_from: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class Decision:
    """The chosen viewpoint, its score terms and how long each stage took."""

    x_m: float
    y_m: float
    yaw_rad: float
    kind: str  # semantic | geometric
    scores: dict[str, float]
    target_node_id: int | None  # the node whose ring produced a semantic candidate
    focus_node_id: int | None  # the node with the largest ΔH at the chosen view
    focus_dH: float
    focus_vis: float
    n_candidates: int
    timings_s: dict[str, float]


@dataclass
class Scores:
    """Per-candidate score terms (and the ΔH matrix behind S_cert)."""

    s_cert: np.ndarray
    s_cov: np.ndarray
    s_final: np.ndarray
    dH: np.ndarray


class UGTPlanner:
    """Scores V_t against the graph, the map and the coverage state, and picks the best viewpoint."""

    def __init__(self, cfg: PlannerConfig, grid: PlanningGrid, coverage: CoverageModel,
                 robot: RobotDescription, occupancy: OccupancyMap | None = None) -> None:
        self.cfg = cfg
        self.grid = grid
        # the simulator's own goal test at the map's resolution (the planning grid is coarser)
        self.occupancy = occupancy if cfg.check_sim_clearance else None
        self._blocked = None if self.occupancy is None else footprint_blocked(self.occupancy, robot.footprint_radius_m)
        self.coverage = coverage
        self.robot = robot
        self.lattice_xy = lattice_positions(grid, cfg.geo_spacing_m)
        self._vis_key: tuple[bytes, bytes] | None = None
        self._vis_model: VisibilityModel | None = None

    def visibility_model(self, nodes: NodeSet) -> VisibilityModel:
        """The ray-casting scene for the current boxes (rebuilt only when the boxes change)."""
        key = (nodes.box_min.tobytes(), nodes.box_max.tobytes())
        if self._vis_model is None or key != self._vis_key:
            self._vis_model = VisibilityModel(
                nodes.box_min, nodes.box_max, intrinsics=self.robot.intrinsics,
                camera_height_m=self.robot.camera_height_m, camera_pitch_rad=self.robot.camera_pitch_rad,
                stride_px=self.cfg.ray_stride_px, max_range_m=self.robot.max_range_m if self.cfg.vis_max_range
                else None, enclosing_boxes_occlude=self.cfg.enclosing_boxes_occlude, centers=nodes.centers)
            self._vis_key = key
        return self._vis_model

    def generate(self, nodes: NodeSet, travel: TravelField, memory: PlannerMemory) -> tuple[Candidates, np.ndarray]:
        """V_t = V_sem ∪ V_geo, filtered to traversable, reachable, not known-unreachable; and S_travel of each."""
        geo = geometric_candidates(self.lattice_xy, self.cfg.geo_headings)
        H = self._planning_uncertainty(nodes, memory)
        sem = Candidates.empty()
        if nodes.n:
            order = np.argsort(-H, kind="stable")
            top = [int(i) for i in order[: self.cfg.top_k] if H[i] > 0]
            widened = {i for i in range(nodes.n) if int(nodes.ids[i]) in memory.stubborn}
            sem = semantic_candidates(nodes, np.array(top, dtype=np.int64), self.cfg, widened=widened)
        cands = Candidates.concat([sem, geo])
        if not len(cands):
            return cands, np.zeros(0)
        ok = self.grid.is_traversable_xy(cands.xy)  # candidates violating M_free (with the footprint) are dropped
        if memory.unreachable_xy and self.cfg.unreachable_radius_m > 0:
            bad = np.asarray(memory.unreachable_xy, dtype=float)
            d = np.linalg.norm(cands.xy[:, None, :] - bad[None, :, :], axis=2).min(axis=1)
            ok &= d > self.cfg.unreachable_radius_m
        ok &= self.base_fits(cands.xy)
        if memory.looked_from and self.cfg.avoid_repeated_poses:
            ok &= ~self.repeats_a_pose(cands, memory.looked_from)
        cands = cands.select(ok)
        s_travel = travel.at(self.grid, cands.xy)
        reach = np.isfinite(s_travel)
        return cands.select(reach), s_travel[reach]

    def base_fits(self, xy: np.ndarray) -> np.ndarray:
        """Whether the simulator's footprint test accepts a base at world points (…, 2) (all True when the check is
        off or no map was given)."""
        if self.occupancy is None or self._blocked is None:
            return np.ones(np.asarray(xy).shape[:-1], dtype=bool)
        return base_fits(self.occupancy, self._blocked, xy)

    def repeats_a_pose(self, cands: Candidates, poses: list[tuple[float, float, float]]) -> np.ndarray:
        """Candidates within the repeat tolerance (position and heading) of a pose the robot already looked from:
        the same view again adds no evidence under the Dirichlet belief and no coverage."""
        looked = np.asarray(poses, dtype=float)
        d_xy = np.linalg.norm(cands.xy[:, None, :] - looked[None, :, :2], axis=2)
        d_yaw = np.abs((cands.yaw[:, None] - looked[None, :, 2] + math.pi) % (2.0 * math.pi) - math.pi)
        return np.any((d_xy <= self.cfg.repeat_tolerance_xy_m) & (d_yaw <= self.cfg.repeat_tolerance_yaw_rad), axis=1)

    def _planning_uncertainty(self, nodes: NodeSet, memory: PlannerMemory) -> np.ndarray:
        H = nodes.uncertainty().copy()
        if memory.given_up and nodes.n:
            H[np.isin(nodes.ids, list(memory.given_up))] = 0.0
        return H

    def certainty(self, nodes: NodeSet, cands: Candidates, vis: np.ndarray, memory: PlannerMemory
                  ) -> tuple[np.ndarray, np.ndarray]:
        """S_cert per candidate and the ΔH matrix (N_c, N_n) (ΔI with the Dirichlet belief)."""
        H = self._planning_uncertainty(nodes, memory)
        dH = np.zeros_like(vis, dtype=float)
        total_H = float(H.sum())
        if total_H <= 0 or not vis.size:
            return np.zeros(len(cands)), dH
        c, i = np.nonzero(vis > 0)
        if len(c):
            theta_v = np.arctan2(cands.xy[c, 1] - nodes.centers[i, 1], cands.xy[c, 0] - nodes.centers[i, 0])
            nov = novelty_from_history(theta_v, nodes.history[i], self.cfg.theta_star_rad)
            if memory.stubborn:
                # Beyond the paper: around the bearings of views that failed to resolve a stubborn node, count
                # nothing, so that the next try differs by more than the navigation tolerance.
                for node_id in memory.stubborn:
                    idx = nodes.index_of(node_id)
                    tried = memory.failed_bearings.get(node_id, [])
                    if idx is None or not tried:
                        continue
                    sel = i == idx
                    d = np.abs((theta_v[sel, None] - np.asarray(tried)[None, :] + math.pi) % (2 * math.pi) - math.pi)
                    nov[sel] = np.where(d.min(axis=1) < self.cfg.stall_exclusion_rad, 0.0, nov[sel])
            obs = vis[c, i] * nov  # Obs = Vis * Nov
            if nodes.dirichlet and nodes.alpha is not None:
                dH[c, i] = np.where(H[i] > 0, epistemic_reduction(nodes.alpha[i], obs, self.cfg.alpha, nodes.kappa),
                                    0.0)
            else:
                dH[c, i] = entropy_reduction(H[i], obs, self.cfg.alpha)
        return dH.sum(axis=1) / total_H, dH

    def score(self, nodes: NodeSet, cands: Candidates, vis: np.ndarray, s_travel: np.ndarray,
              memory: PlannerMemory | None = None) -> Scores:
        """S_cert, S_cov and S_final of every candidate given its Vis row and S_travel."""
        memory = memory or PlannerMemory()
        s_cert, dH = self.certainty(nodes, cands, vis, memory)
        n_t = self.coverage.n_targets
        s_cov = self.coverage.new_cells(cands.xy, cands.yaw) / n_t if n_t else np.zeros(len(cands))
        s_final = final_score(s_cert, s_cov, s_travel, w_cert=self.cfg.w_cert, w_cov=self.cfg.w_cov,
                              travel_floor_m=self.cfg.travel_floor_m)
        return Scores(s_cert=s_cert, s_cov=s_cov, s_final=s_final, dH=dH)

    def decide(self, nodes: NodeSet, pose_xy: tuple[float, float], memory: PlannerMemory | None = None
               ) -> tuple[Decision | None, str]:
        """Choose the next viewpoint from the robot at ``pose_xy``; (None, reason) when there is no candidate."""
        memory = memory or PlannerMemory()
        t0 = time.perf_counter()
        travel = self.grid.travel_field(pose_xy)
        t1 = time.perf_counter()
        if travel is None:
            return None, "map has no traversable cell for the robot footprint"
        cands, s_travel = self.generate(nodes, travel, memory)
        t2 = time.perf_counter()
        if not len(cands):
            return None, "no reachable candidate viewpoint"
        vis = self.visibility_model(nodes).compute(cands.xy, cands.yaw) if nodes.n else np.zeros((len(cands), 0),
                                                                                                   np.float32)
        t3 = time.perf_counter()
        sc = self.score(nodes, cands, vis, s_travel, memory)
        s_cert, s_cov, s_final, dH = sc.s_cert, sc.s_cov, sc.s_final, sc.dH
        # Ties (e.g. nothing left to gain anywhere) go to the shortest travel.
        best = int(np.lexsort((s_travel, -s_final))[0])
        t4 = time.perf_counter()
        focus = int(np.argmax(dH[best])) if dH.shape[1] and dH[best].max() > 0 else None
        target = int(cands.target[best])
        scores = {
            "S_cert": float(s_cert[best]), "S_cov": float(s_cov[best]), "S_travel": float(s_travel[best]),
            "S_final": float(s_final[best]), "n_candidates": float(len(cands)),
            "n_semantic": float((cands.kind == KIND_SEM).sum()),
        }
        if focus is not None:
            scores["focus_node"] = float(nodes.ids[focus])
            scores["focus_dH"] = float(dH[best, focus])
            scores["focus_vis"] = float(vis[best, focus])
        timings = {"travel": t1 - t0, "candidates": t2 - t1, "visibility": t3 - t2, "scoring": t4 - t3,
                   "total": t4 - t0}
        return Decision(
            x_m=float(cands.xy[best, 0]), y_m=float(cands.xy[best, 1]), yaw_rad=float(cands.yaw[best]),
            kind="semantic" if cands.kind[best] == KIND_SEM else "geometric", scores=scores,
            target_node_id=int(nodes.ids[target]) if target >= 0 else None,
            focus_node_id=int(nodes.ids[focus]) if focus is not None else None,
            focus_dH=float(dH[best, focus]) if focus is not None else 0.0,
            focus_vis=float(vis[best, focus]) if focus is not None else 0.0,
            n_candidates=len(cands), timings_s=timings,
        ), "ok"

    def predicted_vis(self, nodes: NodeSet, node_id: int, x_m: float, y_m: float, yaw_rad: float) -> float:
        """Vis of one node from one base pose (used to check what an achieved pose could see)."""
        idx = nodes.index_of(node_id)
        if idx is None:
            return 0.0
        vis = self.visibility_model(nodes).compute(np.array([[x_m, y_m]]), np.array([yaw_rad]))
        return float(vis[0, idx])
