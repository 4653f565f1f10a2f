"""The PSGG's state: the vocabulary (``Vocab``), an object node o_i with its fused points, embeddings, evidence and
view history (``ObjectNode``), what one integration did (``IntegrationReport``), the camera view existence needs
(``CameraView``) and the check of one observation against the vocabulary. ``core.Psgg`` holds and updates them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from common.geometry import PinholeIntrinsics
from common.messages import Observation
from services.graph import belief as bel
from services.graph import existence as ex
from services.graph.belief import FrameEvidence
from services.graph.formulas import shannon_entropy
from services.graph.params import PsggParams
from services.graph.voxels import (
    key_voxel_size,
    raw_voxel_keys,
    voxel_keys,
)


@dataclass(kw_only=True)
class Vocab:
    """The label vocabulary L with text embeddings e_c (rows, l2-normalised) from one text model."""

    vocabulary_id: str
    model_id: str
    labels: list[str]
    embeddings: np.ndarray  # (|L|, D) float64
    logit_scale: float = 0.0  # the embedder's own tau, 0 = unknown
    log_prior: np.ndarray | None = None  # (|L|,) prior adjustment b_c added to tau cos before the softmax

    @classmethod
    def create(cls, *, vocabulary_id: str, model_id: str, labels: list[str], embeddings: np.ndarray,
               logit_scale: float = 0.0, log_prior: np.ndarray | None = None) -> Vocab:
        """Build from raw embeddings (normalised here)."""
        E = np.array(embeddings, dtype=np.float64)
        if E.ndim != 2 or E.shape[0] != len(labels) or E.shape[1] == 0:
            raise ValueError(f"{E.shape} embeddings for {len(labels)} labels")
        norms = np.linalg.norm(E, axis=1)
        if np.any(norms == 0):
            raise ValueError("a label embedding is zero")
        b = None if log_prior is None else np.array(log_prior, dtype=np.float64).reshape(-1)
        if b is not None and (len(b) != len(labels) or not np.all(np.isfinite(b))):
            raise ValueError(f"label log-prior: {len(b)} finite values needed for {len(labels)} labels")
        return cls(vocabulary_id=vocabulary_id, model_id=model_id, labels=list(labels), embeddings=E / norms[:, None],
                   logit_scale=logit_scale, log_prior=b)

    @property
    def dim(self) -> int:
        return int(self.embeddings.shape[1])


@dataclass(kw_only=True)
class ObjectNode:
    """A persistent object hypothesis o_i with its fused geometry, embeddings, belief and view history."""

    node_id: int
    points: np.ndarray  # (N, 3) float32, voxel-downsampled support points
    voxel_m: float  # current downsampling size of ``points``
    f_vis: np.ndarray  # aggregated, l2-normalised
    f_text: np.ndarray
    n_detections: int
    log_belief: np.ndarray  # log p_i^t over the vocabulary (the paper's product, or log of the Dirichlet mean)
    # per-frame label evidence, oldest first (the view history H_i: camera positions), at most max_views_per_node;
    # older frames are folded into ``folded_log_q`` (sum of log q), ``folded_weighted_q`` (sum of w q),
    # ``folded_weighted_log_q`` (sum of w log q) and ``folded_weight`` (sum of w)
    evidence: list[FrameEvidence] = field(default_factory=list)
    folded_log_q: np.ndarray | None = None
    folded_weighted_q: np.ndarray | None = None
    folded_weighted_log_q: np.ndarray | None = None
    folded_weight: float = 0.0
    existence_log_odds: float = 0.0
    first_frame_id: int = -1
    last_frame_id: int = -1
    box_min: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_max: np.ndarray = field(default_factory=lambda: np.zeros(3))
    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # overlap voxels (cache)
    key_voxel_m: float = 0.0  # edge of the ``keys`` voxels (``key_voxel_size``)
    # voxel edge -> (the points array it was computed from, unique keys, points per key); see ``voxel_counts``
    _voxel_cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(
        default_factory=dict, repr=False, compare=False)

    @property
    def center(self) -> np.ndarray:
        """Centre of the refit box."""
        return (self.box_min + self.box_max) / 2.0

    @property
    def belief(self) -> np.ndarray:
        """p_i^t (probabilities over the vocabulary)."""
        return np.exp(self.log_belief)

    @property
    def entropy(self) -> float:
        """H_i^t of the belief."""
        return shannon_entropy(self.belief)

    def bearings_rad(self) -> np.ndarray:
        """View history H_i: node-centre-to-camera bearing atan2(y_cam - y_i, x_cam - x_i) for each observing
        frame (computed from the current centre, so refits do not leave stale angles)."""
        c = self.center
        return np.array([math.atan2(e.camera_y_m - c[1], e.camera_x_m - c[0]) for e in self.evidence],
                        dtype=np.float64)

    def evidence_entropy(self, pool: str = "linear") -> float:
        """Entropy of what the node's views say: their ``pool``ed q (the belief's entropy when no view carries
        weight)."""
        n = len(self.log_belief)
        wq = self.weighted_q(n, pool)
        if (self.folded_log_q is None and not self.evidence) or wq.sum() <= 0:
            return self.entropy
        return shannon_entropy(wq / wq.sum())

    @property
    def existence(self) -> float:
        """P(real) from the existence log-odds."""
        return ex.probability(self.existence_log_odds)

    def weighted_q(self, n_labels: int, pool: str = "linear") -> np.ndarray:
        """The views' evidence over every frame (kept and folded): Σ_f w_f q_f (``linear``), or
        (Σ_f w_f) · ``belief.log_pool`` (``log``)."""
        if pool == "log":
            total_log = np.zeros(n_labels) if self.folded_weighted_log_q is None else self.folded_weighted_log_q.copy()
            weight = self.folded_weight
            for e in self.evidence:
                total_log += e.weight * e.log_q
                weight += e.weight
            return weight * bel.log_pool(total_log, weight)
        total = np.zeros(n_labels) if self.folded_weighted_q is None else self.folded_weighted_q.copy()
        for e in self.evidence:
            total += e.weight * np.exp(e.log_q)
        return total

    def alpha(self, p: PsggParams) -> np.ndarray:
        """Dirichlet concentrations α_i (services/graph/belief.py)."""
        n = len(self.log_belief)
        return bel.dirichlet_alpha(n_labels=n, prior_total=p.prior_concentration,
                                   evidence_per_view=p.evidence_per_view,
                                   weighted_q=self.weighted_q(n, p.label_pool))

    def voxel_counts(self, voxel_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Sorted unique voxel keys of the support points at ``voxel_m`` and the number of points in each.

        Cached: the duplicate merge compares each node with many others every frame. Fusion replaces ``points``
        with a new array (never writes into it), so a cache entry is valid exactly while it holds that array."""
        cached = self._voxel_cache.get(voxel_m)
        if cached is not None and cached[0] is self.points:
            return cached[1], cached[2]
        keys, counts = np.unique(raw_voxel_keys(self.points, voxel_m), return_counts=True)
        self._voxel_cache[voxel_m] = (self.points, keys, counts)
        return keys, counts

    def refit(self, overlap_voxel_m: float, *, point_voxel_m: float = 0.01) -> None:
        """Refit the box and centre to the support points; refresh the S_sp voxel cache. The cache voxels are
        never finer than the node's own downsampling (a large node thinned to 4 cm points would otherwise leave
        most 2.5 cm voxels of its surface empty, and S_sp of a new view of it would collapse)."""
        pts = self.points.astype(np.float64)
        self.box_min, self.box_max = pts.min(axis=0), pts.max(axis=0)
        self.key_voxel_m = key_voxel_size(overlap_voxel_m, self.voxel_m, point_voxel_m)
        self.keys = voxel_keys(pts, self.key_voxel_m)


@dataclass
class IntegrationReport:
    """What one ``integrate`` call did: ids created and updated, duplicates merged, observations refused."""

    frame_id: int
    created: list[int] = field(default_factory=list)
    updated: list[int] = field(default_factory=list)
    merged: list[tuple[int, int]] = field(default_factory=list)  # (kept, removed)
    rejected: list[tuple[int, str]] = field(default_factory=list)  # (observation index, reason)
    missed: list[int] = field(default_factory=list)  # nodes expected in view that nothing associated with


@dataclass(frozen=True)
class CameraView:
    """What existence needs of a frame: its depth image (metres, 0 = no return), intrinsics and camera pose."""

    depth: np.ndarray
    intrinsics: PinholeIntrinsics
    T_world_cam: np.ndarray


def check_observation(obs: Observation, vocab: Vocab) -> str | None:
    """Reason why ``obs`` cannot be integrated with ``vocab``, or None when it can (the bus already refused
    NaN, empty and mis-shaped arrays)."""
    if obs.f_vis.shape[0] != vocab.dim or obs.f_text.shape[0] != vocab.dim:
        return (f"embedding sizes f_vis {obs.f_vis.shape[0]} / f_text {obs.f_text.shape[0]} do not match the "
                f"vocabulary's {vocab.dim}")
    if obs.label_scores is not None and obs.label_scores.shape[0] != len(vocab.labels):
        return f"{obs.label_scores.shape[0]} label scores for {len(vocab.labels)} labels"
    if not np.all(np.isfinite(obs.points)):
        return "support points contain NaN or infinite values"
    if np.linalg.norm(obs.f_vis) == 0 or np.linalg.norm(obs.f_text) == 0:
        return "zero embedding"
    return None
