"""Per-frame open-vocabulary observation extraction (paper, "Per-frame Open-Vocabulary Observation Extraction").

For a posed RGB-D frame I_t the pipeline is detector -> segmenter -> embedder, and each kept instance becomes an
observation d_j^t of D_t = {d_j^t} with
- a 2D mask (cropped to its box),
- depth-lifted 3D support points in the world frame, denoised by DBSCAN (largest cluster kept),
- f_vis = normalize(w * f(crop) + (1 - w) * f(masked crop)), the paper's weighted-sum fusion,
- f_text, the text embedding of its label,
- label scores q(c) = softmax_c(tau * cos(f_vis, e_c) + b_c) over the vocabulary L (the paper's in-frame belief;
  b_c is the backend's prior adjustment, published as ``Vocabulary.label_log_prior``, zeros when it has none),
- view quality (``view_quality``: mask cut by the image border, mask area, depth-edge occlusion), every backend.

Backends supply the three stages (see ``Detector``, ``Segmenter``, ``Embedder``); this module has no bus and no I/O.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from common.geometry import backproject
from common.messages import Frame, Observation, Observations, Vocabulary

from .text import l2_normalize

# view_quality lives in view_quality.py; its names stay importable from this module
from .view_quality import VIEW_AREA_PX, VIEW_OCCLUSION_ABS_M, VIEW_OCCLUSION_REL, view_quality  # noqa: F401

# ---------------------------------------------------------------------------------------------------------------
# Stage interfaces


@dataclass
class Proposal:
    """One instance hypothesis inside a frame.

    ``box_xyxy`` is (x0, y0, x1, y1) in pixels, x1/y1 exclusive; ``mask`` is a full-frame (H, W) bool mask once
    the segmenter has run. ``label`` is set by class-conditioned detectors (Grounding DINO); ``object_id`` by the
    simulated backend (privileged segmentation id).
    """

    box_xyxy: tuple[int, int, int, int]
    score: float = 1.0
    mask: np.ndarray | None = None
    label: str | None = None
    object_id: int = -1
    extras: dict[str, float] = field(default_factory=dict)


class Detector(Protocol):
    """Proposes instance boxes (and possibly masks) in a frame."""

    def detect(self, frame: Frame, labels: Sequence[str]) -> list[Proposal]:
        """Instance proposals of ``frame``; class-conditioned detectors use ``labels`` as prompts."""
        ...


class Segmenter(Protocol):
    """Gives each proposal a full-frame mask."""

    def segment(self, frame: Frame, proposals: list[Proposal]) -> list[Proposal]:
        """The proposals with ``mask`` filled in (proposals it cannot segment may be dropped)."""
        ...


class Embedder(Protocol):
    """Maps images and texts into one D-dim space (CLIP in the paper)."""

    model_id: str
    dim: int

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """(len(texts), D) unit text embeddings."""
        ...

    def embed_instances(
        self, frame: Frame, proposals: list[Proposal], *, fusion_weight_crop: float, labels: Sequence[str]
    ) -> np.ndarray:
        """(len(proposals), D) unit visual embeddings f_vis of the proposals."""
        ...


# ---------------------------------------------------------------------------------------------------------------
# Pure helpers


def validate_frame(frame: Frame, *, max_depth_m: float = np.inf) -> str | None:
    """Why ``frame`` cannot be processed (empty, no valid depth, NaN, wrong shapes), or None when it can."""
    h, w = frame.intrinsics.height, frame.intrinsics.width
    if frame.rgb.size == 0 or frame.depth.size == 0:
        return "empty image"
    if frame.rgb.ndim != 3 or frame.rgb.shape != (h, w, 3):
        return f"rgb shape {frame.rgb.shape} does not match intrinsics {h}x{w}x3"
    if frame.depth.shape != (h, w):
        return f"depth shape {frame.depth.shape} does not match intrinsics {h}x{w}"
    if frame.segmentation is not None and frame.segmentation.shape != (h, w):
        return f"segmentation shape {frame.segmentation.shape} does not match {h}x{w}"
    if not np.isfinite(frame.depth).all():
        return "depth contains NaN or infinite values"
    if not np.isfinite(frame.T_world_cam).all():
        return "T_world_cam is not finite"
    valid = (frame.depth > 0) & (frame.depth <= max_depth_m)
    if not valid.any():
        return "depth has no valid return"
    return None


def vocabulary_id(model_id: str, labels: Sequence[str]) -> str:
    """Stable id of a vocabulary: the first 16 hex digits of sha256(model_id, labels in order)."""
    h = hashlib.sha256(model_id.encode())
    for label in labels:
        h.update(b"\x00" + label.encode())
    return h.hexdigest()[:16]


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Tight (x0, y0, x1, y1) box of a bool mask, x1/y1 exclusive; None for an empty mask."""
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point (the first) per ``voxel_m`` cube; ``voxel_m <= 0`` returns the points unchanged."""
    if voxel_m <= 0 or len(points) == 0:
        return points
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    span = keys.max(axis=0) + 1
    # one int64 per voxel (row-major over the span): a 1-D unique is far faster than unique(axis=0)
    flat = (keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2]
    _, first = np.unique(flat, return_index=True)
    return points[np.sort(first)]


def dbscan_labels(points: np.ndarray, *, eps_m: float, min_points: int) -> np.ndarray:
    """DBSCAN (Ester et al. 1996) cluster index per point, -1 for noise.

    A point is a core point when at least ``min_points`` points (itself included) lie within ``eps_m``; core
    points within ``eps_m`` of each other share a cluster; other points join the cluster of a core neighbour.
    """
    n = len(points)
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    tree = cKDTree(points)
    pairs = tree.query_pairs(eps_m, output_type="ndarray")
    degree = np.bincount(pairs.ravel(), minlength=n) + 1
    core = degree >= min_points
    both_core = core[pairs[:, 0]] & core[pairs[:, 1]] if len(pairs) else np.zeros(0, bool)
    cp = pairs[both_core]
    graph = coo_matrix((np.ones(len(cp)), (cp[:, 0], cp[:, 1])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    core_ids = np.flatnonzero(core)
    _, dense = np.unique(comp[core_ids], return_inverse=True)
    labels[core_ids] = dense
    # Border points: attach to the cluster of their first core neighbour (in pair order), vectorised.
    if len(pairs):
        bp = pairs[core[pairs[:, 0]] ^ core[pairs[:, 1]]]
        a_core = core[bp[:, 0]]
        c = np.where(a_core, bp[:, 0], bp[:, 1])
        o = np.where(a_core, bp[:, 1], bp[:, 0])
        _, first = np.unique(o, return_index=True)
        labels[o[first]] = labels[c[first]]
    return labels


def denoise_points(points: np.ndarray, *, eps_m: float, min_points: int, voxel_m: float,
                   max_points: int | None = None) -> np.ndarray:
    """Voxel-downsample, DBSCAN, and keep the largest cluster (the object's support; the rest is noise).

    With ``max_points``, a cloud that keeps more voxels than that (furniture) is re-voxelised coarser, by
    sqrt(n / max_points) (surfaces: count ~ 1 / voxel^2), and DBSCAN's eps grows by the same factor.
    """
    pts = voxel_downsample(points, voxel_m)
    if max_points is not None and voxel_m > 0 and len(pts) > max_points:
        k = float(np.sqrt(len(pts) / max_points))
        pts = voxel_downsample(pts, voxel_m * k)
        eps_m *= k
    labels = dbscan_labels(pts, eps_m=eps_m, min_points=min_points)
    if (labels >= 0).sum() == 0:
        return pts[:0]
    biggest = np.bincount(labels[labels >= 0]).argmax()
    return pts[labels == biggest]


def fuse_visual(f_crop: np.ndarray, f_masked: np.ndarray, weight_crop: float) -> np.ndarray:
    """Paper's weighted-sum fusion f_vis = normalize(w f_crop + (1 - w) f_masked) (rows are instances)."""
    return l2_normalize(weight_crop * l2_normalize(f_crop) + (1.0 - weight_crop) * l2_normalize(f_masked))


def in_frame_belief(f_vis: np.ndarray, label_embeddings: np.ndarray, tau: float,
                    bias: np.ndarray | None = None) -> np.ndarray:
    """q(c) = exp(tau sim(f, e_c) + b_c) / sum_c' exp(tau sim(f, e_c') + b_c'), rows of ``f_vis`` against rows of
    e_c; ``bias`` b (one per label, the prior adjustment ``Vocabulary.label_log_prior``) None = zeros."""
    sims = l2_normalize(np.atleast_2d(f_vis)) @ l2_normalize(label_embeddings).T
    z = tau * sims
    if bias is not None:
        z = z + np.asarray(bias, dtype=np.float32)[None, :]
    z -= z.max(axis=1, keepdims=True)
    q = np.exp(z)
    return (q / q.sum(axis=1, keepdims=True)).astype(np.float32)


def crop_pair(rgb: np.ndarray, mask: np.ndarray, box_xyxy: tuple[int, int, int, int], *,
              margin: float = 0.0, fill: str = "zero") -> tuple[np.ndarray, np.ndarray]:
    """(box crop with ``margin`` context, masked crop cut to the mask's box with non-mask pixels filled).

    ``fill``: "zero" (black) or "mean", the mean colour of the box crop (without margin), so that the classifier
    sees the object on a neutral background of its own colours rather than on black.
    """
    h, w = mask.shape
    x0, y0, x1, y1 = box_xyxy
    mx, my = round((x1 - x0) * margin), round((y1 - y0) * margin)
    crop = rgb[max(0, y0 - my): min(h, y1 + my), max(0, x0 - mx): min(w, x1 + mx)]
    mb = mask_bbox(mask) or box_xyxy
    mx0, my0, mx1, my1 = mb
    sub = mask[my0:my1, mx0:mx1]
    region = rgb[my0:my1, mx0:mx1]
    if fill == "mean":
        bg = region.reshape(-1, 3).mean(axis=0).round().astype(np.uint8) if region.size else np.zeros(3, np.uint8)
    elif fill == "zero":
        bg = np.zeros(3, np.uint8)
    else:
        raise ValueError(f"fill must be zero or mean, got {fill!r}")
    masked = np.where(sub[:, :, None], region, bg[None, None, :]).astype(np.uint8)
    return np.ascontiguousarray(crop), masked


def square_pad(img: np.ndarray, fill: np.ndarray | Sequence[int] | None = None) -> np.ndarray:
    """Pad an (h, w, 3) image to a centred square (keeps the aspect ratio for the classifier); the padding is
    ``fill`` (an RGB colour), black when None."""
    h, w = img.shape[:2]
    s = max(h, w, 1)
    out = np.zeros((s, s, 3), dtype=img.dtype)
    if fill is not None:
        out[:] = np.asarray(fill, dtype=img.dtype)
    y, x = (s - h) // 2, (s - w) // 2
    out[y: y + h, x: x + w] = img
    return out


# ---------------------------------------------------------------------------------------------------------------
# The pipeline


@dataclass(kw_only=True)
class PipelineParams:
    """Numbers the pipeline needs from ``PerceptionConfig`` (kept separate so the core takes no bus config)."""

    fusion_weight_crop: float = 0.5
    tau: float = 30.0
    dbscan_eps_m: float = 0.03
    dbscan_min_points: int = 8
    voxel_m: float = 0.01
    min_mask_pixels: int = 120
    min_points: int = 15
    min_confidence: float = 0.0
    max_depth_m: float = 8.0
    #: Support points kept per instance at most (bigger clouds, i.e. furniture, are voxelised coarser).
    max_support_points: int = 8000


class Perceiver:
    """detector -> segmenter -> embedder, turning a Frame into Observations (D_t) in the vocabulary's space."""

    def __init__(self, *, backend: str, labels: Sequence[str], detector: Detector, segmenter: Segmenter,
                 embedder: Embedder, params: PipelineParams) -> None:
        self.backend = backend
        self.labels = list(labels)
        self.detector, self.segmenter, self.embedder = detector, segmenter, embedder
        self.params = params
        self.label_embeddings = l2_normalize(embedder.embed_text(self.labels))  # e_c
        self.vocabulary_id = vocabulary_id(embedder.model_id, self.labels)
        # prior adjustment b_c (Saerens et al. 2002) where the embedder has one fitted for this tau, else None
        fit = getattr(embedder, "label_log_prior", None)
        bias = fit(self.labels, self.label_embeddings, float(params.tau)) if callable(fit) else None
        self.label_log_prior: np.ndarray | None = None if bias is None else np.asarray(bias, np.float32)

    def warm_up(self) -> None:
        """Run the embedder's models once (where it has ``warm_up``), so the first frame costs what any frame does."""
        warm = getattr(self.embedder, "warm_up", None)
        if callable(warm):
            warm()

    def vocabulary(self) -> Vocabulary:
        """The label set and its embeddings e_c (what the graph uses for q(c))."""
        return Vocabulary(vocabulary_id=self.vocabulary_id, model_id=self.embedder.model_id, labels=self.labels,
                          embeddings=self.label_embeddings.astype(np.float32), logit_scale=float(self.params.tau),
                          label_log_prior=self.label_log_prior)

    def support_points(self, frame: Frame, mask: np.ndarray, *,
                       box: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """(n, 3) float32 denoised support points in the world frame of an instance's mask (``box``: the mask's
        bounding box, when known): what its Observation carries."""
        p = self.params
        pts = backproject(frame.depth, frame.intrinsics, T_world_cam=frame.T_world_cam, mask=mask,
                          box=box if box is not None else mask_bbox(mask))
        return denoise_points(pts, eps_m=p.dbscan_eps_m, min_points=p.dbscan_min_points, voxel_m=p.voxel_m,
                              max_points=p.max_support_points).astype(np.float32)

    def process(self, frame: Frame) -> Observations:
        """All observations d_j^t of one valid frame (call ``validate_frame`` first); may be empty."""
        t0 = time.perf_counter()
        p = self.params
        proposals = self.detector.detect(frame, self.labels)
        proposals = self.segmenter.segment(frame, proposals) if proposals else []
        depth_ok = (frame.depth > 0) & (frame.depth <= p.max_depth_m)
        candidates: list[Proposal] = []
        for prop in proposals:
            if prop.mask is None or prop.score < p.min_confidence:
                continue
            mask = prop.mask.astype(bool) & depth_ok
            if int(mask.sum()) < p.min_mask_pixels:
                continue
            prop.mask = mask
            candidates.append(prop)
        # An embedder with ``start_instances`` classifies on worker threads while the support points are denoised
        # here (that needs the GIL, the models do not); it is told afterwards which proposals were kept.
        start = getattr(self.embedder, "start_instances", None)
        pending = start(frame, candidates, fusion_weight_crop=p.fusion_weight_crop, labels=self.labels) \
            if callable(start) and candidates else None
        kept: list[tuple[int, Proposal, np.ndarray, tuple[int, int, int, int]]] = []
        for ci, prop in enumerate(candidates):
            assert prop.mask is not None
            box = mask_bbox(prop.mask)
            assert box is not None
            pts = self.support_points(frame, prop.mask, box=box)
            if len(pts) < p.min_points:
                continue
            kept.append((ci, prop, pts, box))
        observations: list[Observation] = []
        if pending is not None and not kept:
            pending.finish([])  # waits for the workers (no frame's work may run on into the next)
        if kept:
            quality = [view_quality(k[1].mask, frame.depth) for k in kept]
            if pending is not None:
                f_vis = l2_normalize(pending.finish([k[0] for k in kept], points=[k[2] for k in kept]))
            else:
                f_vis = l2_normalize(self.embedder.embed_instances(
                    frame, [k[1] for k in kept], fusion_weight_crop=p.fusion_weight_crop, labels=self.labels))
            q = in_frame_belief(f_vis, self.label_embeddings, p.tau, self.label_log_prior)
            for i, (_, prop, pts, box) in enumerate(kept):
                if prop.label is not None:  # class-conditioned detector: its label and score (Grounding DINO)
                    label, confidence = prop.label, float(prop.score)
                else:
                    best = int(q[i].argmax())
                    label, confidence = self.labels[best], float(q[i, best])
                f_text = self.embedder.embed_text([label])[0]
                x0, y0, x1, y1 = box
                observations.append(Observation(
                    bbox_xyxy=np.array(box, dtype=np.int32),
                    mask=np.ascontiguousarray(prop.mask[y0:y1, x0:x1]),
                    points=pts,
                    f_vis=f_vis[i].astype(np.float32),
                    f_text=l2_normalize(f_text).astype(np.float32),
                    label=label,
                    confidence=confidence,
                    label_scores=q[i].astype(np.float32),
                    view_quality=quality[i],
                ))
        return Observations(frame_id=frame.frame_id, stamp_s=frame.stamp_s, backend=self.backend,
                            vocabulary_id=self.vocabulary_id, T_world_cam=np.asarray(frame.T_world_cam, np.float64),
                            observations=observations, processing_s=time.perf_counter() - t0)
