"""Geometry of the graph core: unit vectors, voxel keys and overlaps, voxel downsampling, box overlaps.

Pure numpy; the paper's S_sp (overlap ratio of support points on a voxel grid) and the box tests of the 3D
intersection check and the duplicate merge live here.
"""

from __future__ import annotations

import math

import numpy as np


def l2_normalize(v: np.ndarray) -> np.ndarray:
    """``v / ||v||`` (float64); a zero vector stays zero."""
    v = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(v))
    return v / n if n > 0 else v.copy()


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    """sim(a, b) = a.b / (|a| |b|), 0 when either is zero."""
    na, nb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
    if na == 0 or nb == 0:
        return 0.0
    return float(np.dot(np.asarray(a, np.float64), np.asarray(b, np.float64)) / (na * nb))


_KEY_OFFSET = 1 << 20  # voxel indices in [-2^20, 2^20) per axis pack into one int64


def raw_voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Unsorted int64 voxel key (edge ``voxel_m``) of every point (three 21-bit indices packed)."""
    idx = np.floor(np.asarray(points, np.float64) / voxel_m).astype(np.int64) + _KEY_OFFSET
    return (idx[:, 0] << 42) | (idx[:, 1] << 21) | idx[:, 2]


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """Sorted unique int64 keys of the voxels (edge ``voxel_m``) that hold ``points``."""
    return np.unique(raw_voxel_keys(points, voxel_m))


def boxes_intersect(min_a: np.ndarray, max_a: np.ndarray, min_b: np.ndarray, max_b: np.ndarray,
                    margin_m: float = 0.0) -> bool:
    """3D axis-aligned box intersection check, both boxes grown by ``margin_m``."""
    return bool(np.all(min_a - margin_m <= max_b + margin_m) and np.all(min_b - margin_m <= max_a + margin_m))


def spatial_overlap(points_d: np.ndarray, node_keys: np.ndarray, voxel_m: float) -> float:
    """Overlap ratio of support points: the fraction of d's points lying in a voxel that holds points of o_i
    (``node_keys`` from ``voxel_keys``). The caller applies the 3D box intersection check first (S_sp = 0 if it
    fails)."""
    if len(points_d) == 0:
        return 0.0
    keys, counts = np.unique(raw_voxel_keys(points_d, voxel_m), return_counts=True)
    return overlap_from_keys(keys, counts, node_keys)


def overlap_from_keys(obs_keys: np.ndarray, obs_counts: np.ndarray, node_keys: np.ndarray) -> float:
    """``spatial_overlap`` from d's unique voxel keys and their point counts (computed once per observation)."""
    if len(node_keys) == 0 or len(obs_keys) == 0:
        return 0.0
    pos = np.minimum(np.searchsorted(node_keys, obs_keys), len(node_keys) - 1)
    return float(obs_counts[node_keys[pos] == obs_keys].sum() / obs_counts.sum())


def key_voxel_size(overlap_voxel_m: float, voxel_m: float, point_voxel_m: float = 0.01) -> float:
    """Voxel edge for a node's S_sp cache: ``overlap_voxel_m`` while its points keep the base resolution
    (``voxel_m <= point_voxel_m``); once thinned, the smallest multiple of ``voxel_m`` not below it, so the cache grid
    is the thinning grid (a 2 cm-thinned node's centroids in 2.5 cm voxels would leave holes)."""
    if voxel_m <= point_voxel_m * (1 + 1e-9):
        return overlap_voxel_m
    return voxel_m * math.ceil(overlap_voxel_m / voxel_m - 1e-9)


def voxel_downsample(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """One point per occupied voxel (the centroid of the voxel's points), float32, in voxel-key order."""
    pts = np.asarray(points, np.float64)
    if len(pts) == 0:
        return np.zeros((0, 3), np.float32)
    uniq, inverse, counts = np.unique(raw_voxel_keys(pts, voxel_m), return_inverse=True, return_counts=True)
    out = np.empty((len(uniq), 3), np.float32)
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=pts[:, axis], minlength=len(uniq)) / counts
    return out


def bounded_downsample(points: np.ndarray, voxel_m: float, max_points: int) -> tuple[np.ndarray, float]:
    """Voxel-downsample, doubling the voxel size until at most ``max_points`` remain; returns (points, voxel_m)."""
    out = voxel_downsample(points, voxel_m)
    while len(out) > max_points:
        voxel_m *= 2.0
        out = voxel_downsample(out, voxel_m)
    return out, voxel_m


def box_iou_matrix(d_min: np.ndarray, d_max: np.ndarray, o_min: np.ndarray, o_max: np.ndarray) -> np.ndarray:
    """(J, I) box IoU of J boxes ``d`` against I boxes ``o`` (rows of (., 3) corners)."""
    inter = np.prod(np.clip(np.minimum(d_max[:, None], o_max[None]) - np.maximum(d_min[:, None], o_min[None]), 0,
                            None), axis=2)
    union = np.prod(d_max - d_min, axis=1)[:, None] + np.prod(o_max - o_min, axis=1)[None] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def box_containment(min_a: np.ndarray, max_a: np.ndarray, min_b: np.ndarray, max_b: np.ndarray) -> float:
    """vol(a & b) / min(vol(a), vol(b)) of two axis-aligned boxes: 1 when one lies inside the other."""
    inter = float(np.prod(np.clip(np.minimum(max_a, max_b) - np.maximum(min_a, min_b), 0, None)))
    small = min(float(np.prod(max_a - min_a)), float(np.prod(max_b - min_b)))
    return inter / small if small > 0 else 0.0


def thicken(bmin: np.ndarray, bmax: np.ndarray, min_extent_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Boxes grown about their centre to at least ``min_extent_m`` per axis: a flat observation (only the top of a
    mug was seen) still has a volume for containment."""
    grow = np.clip(min_extent_m - (bmax - bmin), 0.0, None) / 2.0
    return bmin - grow, bmax + grow


def box_iou(min_a: np.ndarray, max_a: np.ndarray, min_b: np.ndarray, max_b: np.ndarray) -> float:
    """vol(a & b) / vol(a | b) of two axis-aligned boxes."""
    inter = float(np.prod(np.clip(np.minimum(max_a, max_b) - np.maximum(min_a, min_b), 0, None)))
    union = float(np.prod(max_a - min_a) + np.prod(max_b - min_b)) - inter
    return inter / union if union > 0 else 0.0
