"""A learned map from the embedded backend's classifier outputs into the label text space (issue 14).

ConSE places a crop at the probability-weighted mean of its top ImageNet class names' embeddings; on rendered
objects those classes are systematically off (a can reads as "oil filter", a book as "analog clock"), so the
fixed map sends them to the wrong labels. DeViSE (Frome et al., NeurIPS 2013) instead learns the map from visual
features to the text embedding of the true label. Here it is a ridge regression from x = [top-T renormalised
ImageNet probabilities of the box crop, of the masked crop, SSD COCO class scores] to the centred MiniLM embedding
e_y of the true label, shrunk towards ConSE's own map W0 (so that with little data it stays ConSE):

    W = argmin_W ||X W - E_y||^2 + lam ||W - W0||^2 = W0 + (X^T X + lam I)^-1 X^T (E_y - X W0).

A map fitted on a set of labels prefers them (the "seen bias" of generalised zero-shot learning), so f is the
log-linear fusion of the two experts, the learned one and the zero-shot ConSE one:

    f = normalize(X W) + beta normalize(f_ConSE),

f_vis = normalize(f) stays a unit vector of the text space, so the graph's q = softmax(tau cos(f_vis, e_c) + b_c)
is unchanged and any free-text label still works. lam and beta are chosen on the training scenes by the harmonic
mean of top-1 on labels left out of the fit and on labels in it (``bench/perception.py --fit-embedded``).

Size (``size_scale`` > 0): the classifiers see a crop without scale, so look-alike cylinders (can, canister, mug)
absorb each other's views. The support points give each proposal's metric extent, so x also holds one-hot
log-size bins of its height and its smaller and larger horizontal extent (5-95% of the denoised points per world
axis), times ``size_scale`` (chosen with lam and beta by the same criterion; W0 is 0 on those rows, so the size
rows only carry what the fit learnt). A size row learnt for fitted labels can pull objects of unseen labels
towards them: the left-out-label half of the criterion is what measures that.

Shape (``shape_rows``): objects of one kind come in many sizes, so a kind's size bins spread out, while its
proportions stay (a clock is a flat disc at any size, a can a stout cylinder). With shape rows x also holds one-hot
log-ratio bins of height / larger horizontal extent and smaller / larger horizontal extent, at the same scale. From
one view the extent along the line of sight is the visible surface's depth, so the ratios are the view's, not the
object's; the fit learns them as they are seen.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .recipe_store import read_entries, write_entries

ASSETS = Path(__file__).resolve().parent / "assets"
PROJECTION_PATH = ASSETS / "embedded_projection.npz"


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def top_k_renormalised(p: np.ndarray, k: int) -> np.ndarray:
    """Each row's k largest probabilities renormalised to sum 1, the rest 0 (ConSE's weights, Norouzi et al.)."""
    p = np.atleast_2d(np.asarray(p, dtype=np.float32))
    out = np.zeros_like(p)
    idx = np.argpartition(-p, min(k, p.shape[1]) - 1, axis=1)[:, :k]
    rows = np.arange(len(p))[:, None]
    out[rows, idx] = p[rows, idx]
    s = out.sum(axis=1, keepdims=True)
    return out / np.where(s > 0, s, 1.0)


#: Bin edges of log extent (metres): shelf objects span ~3 cm to ~0.7 m (10 bins per size).
SIZE_EDGES_M = (0.03, 0.05, 0.07, 0.1, 0.14, 0.2, 0.3, 0.45, 0.7)
SIZE_FEATURES = 3 * (len(SIZE_EDGES_M) + 1)
#: Bin edges of the shape ratios (height / larger horizontal, smaller / larger horizontal extent)
SHAPE_EDGES = (0.15, 0.25, 0.4, 0.6, 0.8, 1.0, 1.25, 1.7, 2.5, 4.0)
SHAPE_FEATURES = 2 * (len(SHAPE_EDGES) + 1)


def support_extent(points_world: np.ndarray) -> np.ndarray:
    """(3,) extent in metres of a proposal's support points per world axis (x, y, z), 5-95% (a stray point does
    not count); at least 1 mm."""
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("no support points to measure")
    lo, hi = np.percentile(pts, [5.0, 95.0], axis=0)
    return np.maximum(hi - lo, 1e-3).astype(np.float32)


def _log_extents(extent_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log height, log horizontal extents sorted ascending) of (n, 3) extents in metres."""
    e = np.log(np.maximum(np.atleast_2d(np.asarray(extent_m, dtype=np.float64)), 1e-3))
    if e.shape[1] != 3:
        raise ValueError(f"extents must be (n, 3) metres per world axis, got shape {e.shape}")
    return e[:, 2], np.sort(e[:, :2], axis=1)


def _one_hot_bins(parts: tuple[np.ndarray, ...], edges: np.ndarray, *, width: int, scale: float) -> np.ndarray:
    """(n, width): for each part, ``scale`` in the bin of ``edges`` its value falls in (len(edges) + 1 bins each)."""
    out = np.zeros((len(parts[0]), width), np.float32)
    for part, v in enumerate(parts):
        out[np.arange(len(v)), part * (len(edges) + 1) + np.digitize(v, edges)] = scale
    return out


def size_features(extent_m: np.ndarray, *, scale: float) -> np.ndarray:
    """(n, SIZE_FEATURES): one-hot log-size bins of (height, smaller, larger horizontal extent), times ``scale``
    (the horizontal pair sorted, so a turned object keeps its features)."""
    height, horizontal = _log_extents(extent_m)
    return _one_hot_bins((height, horizontal[:, 0], horizontal[:, 1]), np.log(np.array(SIZE_EDGES_M)),
                         width=SIZE_FEATURES, scale=scale)


def shape_features(extent_m: np.ndarray, *, scale: float) -> np.ndarray:
    """(n, SHAPE_FEATURES): one-hot log-ratio bins of height / larger and smaller / larger horizontal extent,
    times ``scale``; unchanged when the object is scaled or turned."""
    height, horizontal = _log_extents(extent_m)
    # (rounded so that a ratio on a bin edge falls in one bin whatever the object's scale)
    ratios = (np.round(height - horizontal[:, 1], 9), np.round(horizontal[:, 0] - horizontal[:, 1], 9))
    return _one_hot_bins(ratios, np.log(np.array(SHAPE_EDGES)), width=SHAPE_FEATURES, scale=scale)


def size_rows(extent_m: np.ndarray, *, scale: float, shape_rows: bool) -> np.ndarray:
    """The size part of x: size bins, then shape bins when ``shape_rows``, all times ``scale``."""
    parts = [size_features(extent_m, scale=scale)]
    if shape_rows:
        parts.append(shape_features(extent_m, scale=scale))
    return np.concatenate(parts, axis=1)


def projection_inputs(p_crop: np.ndarray | None, p_masked: np.ndarray | None, ssd_scores: np.ndarray | None, *,
                      top_k: int, extent_m: np.ndarray | None = None, size_scale: float = 0.0,
                      shape_rows: bool = False) -> np.ndarray:
    """x per proposal: [top-k renormalised probabilities of the box crop, of the masked crop, SSD class scores,
    size bins, shape bins], each part only when the recipe computes it (None: left out; size bins when
    ``size_scale`` > 0, from ``extent_m``, (n, 3) as ``support_extent`` gives it; shape bins also with
    ``shape_rows``)."""
    parts = [top_k_renormalised(p, top_k) for p in (p_crop, p_masked) if p is not None]
    if ssd_scores is not None:
        parts.append(np.atleast_2d(np.asarray(ssd_scores, dtype=np.float32)))
    if not parts:
        raise ValueError("a projection needs at least one input")
    if size_scale > 0:
        if extent_m is None:
            raise ValueError("this projection takes the proposals' size: pass their support points' extents")
        parts.append(size_rows(extent_m, scale=size_scale, shape_rows=shape_rows))
    return np.concatenate(parts, axis=1)


def conse_prior_map(class_emb: np.ndarray, coco_emb: np.ndarray | None, *, weight_crop: float,
                    ssd_weight: float) -> np.ndarray:
    """W0: ConSE's own linear map of x (box crop and masked crop through the ImageNet names with the fusion
    weights, SSD scores through the COCO names), the ridge fit's prior; the parts as ``projection_inputs`` has
    them (box crop when weight_crop > 0, masked crop when < 1, SSD when its weight is > 0)."""
    parts = []
    if weight_crop > 0:
        parts.append(weight_crop * class_emb)
    if weight_crop < 1:
        parts.append((1.0 - weight_crop) * class_emb)
    if ssd_weight > 0 and coco_emb is not None:
        parts.append(ssd_weight * coco_emb)
    return np.concatenate(parts).astype(np.float32)


def fit_ridge(X: np.ndarray, Y: np.ndarray, *, lam: float, W0: np.ndarray) -> np.ndarray:
    """W = W0 + (X^T X + lam I)^-1 X^T (Y - X W0): least squares towards the targets Y, shrunk towards W0."""
    if lam <= 0:
        raise ValueError(f"lam must be positive, got {lam}")
    X = np.asarray(X, dtype=np.float64)
    A = X.T @ X + lam * np.eye(X.shape[1])
    return (W0 + np.linalg.solve(A, X.T @ (np.asarray(Y, np.float64) - X @ W0))).astype(np.float32)


@dataclass(frozen=True)
class TextProjection:
    """A fitted map: f = normalize(x W) + blend normalize(f_ConSE); made for one ConSE recipe (``base_recipe``)."""

    W: np.ndarray
    blend: float
    lam: float
    base_recipe: str
    command: str = ""
    #: weight of the size bins in x (0: no size rows; see the module doc)
    size_scale: float = 0.0
    #: x also holds shape bins (at ``size_scale``; see the module doc)
    shape_rows: bool = False

    def __post_init__(self) -> None:
        if self.W.ndim != 2 or not np.all(np.isfinite(self.W)):
            raise ValueError(f"W must be a finite 2-D array, got shape {self.W.shape}")
        if self.blend < 0:
            raise ValueError(f"blend must be >= 0, got {self.blend}")
        if self.size_scale < 0:
            raise ValueError(f"size_scale must be >= 0, got {self.size_scale}")
        if self.shape_rows and self.size_scale <= 0:
            raise ValueError("shape rows are weighted by size_scale: it must be > 0 with shape_rows")

    @property
    def key(self) -> str:
        """First 8 hex digits of sha256 over W, the blend, the size scale and the shape rows: part of the recipe,
        so a refit invalidates b."""
        h = hashlib.sha256(np.ascontiguousarray(self.W, dtype=np.float32).tobytes())
        h.update(f"{self.blend:.6g}".encode())
        if self.size_scale > 0:  # (projections without size rows keep the keys they were stored under)
            h.update(f"size{self.size_scale:.6g}".encode())
        if self.shape_rows:
            h.update(b"shape")
        return h.hexdigest()[:8]

    def apply(self, X: np.ndarray, f_conse: np.ndarray) -> np.ndarray:
        """The fused (unnormalised) vector of each row: normalize(x W) + blend normalize(f_ConSE)."""
        X = np.atleast_2d(X)
        if X.shape[1] != self.W.shape[0]:
            raise ValueError(f"inputs have {X.shape[1]} features, the projection expects {self.W.shape[0]}")
        # x holds at most 2 top_k + 80 non-zeros: gather those rows of W. A dense X @ W goes to multithreaded
        # OpenBLAS, which spins for ~50 ms per frame when the cores are busy (0.4 ms when they are idle).
        xw = np.zeros((len(X), self.W.shape[1]), dtype=np.float32)
        for i, x in enumerate(X):
            nz = np.flatnonzero(x)
            xw[i] = np.einsum("k,kd->d", x[nz].astype(np.float32), self.W[nz])
        return (_unit(xw) + self.blend * _unit(np.atleast_2d(f_conse))).astype(np.float32)


def load_projections(path: Path = PROJECTION_PATH) -> dict[str, TextProjection]:
    """base recipe -> its stored projection (one entry per recipe ``--fit-embedded`` was run for); {} when none."""
    return {r: TextProjection(W=e["W"].astype(np.float32), blend=float(e["blend"]), lam=float(e["lam"]), base_recipe=r,
                              command=str(e["command"]), size_scale=float(e.get("size_scale", 0.0)),
                              shape_rows=bool(e.get("shape_rows", False)))
            for r, e in read_entries(path, "base_recipe").items()}


def save_projection(proj: TextProjection, path: Path = PROJECTION_PATH) -> None:
    """Store (or replace) the projection of ``proj.base_recipe``, keeping the other recipes' (float32, no pickle)."""
    entries = read_entries(path, "base_recipe")
    entries[proj.base_recipe] = {"W": proj.W.astype(np.float32), "blend": np.array(proj.blend, np.float64),
                                 "lam": np.array(proj.lam, np.float64), "command": np.array(proj.command),
                                 "size_scale": np.array(proj.size_scale, np.float64),
                                 "shape_rows": np.array(proj.shape_rows)}
    write_entries(path, "base_recipe", entries)
