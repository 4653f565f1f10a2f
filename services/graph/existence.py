"""Existence of a node (beyond the paper): is it a real object, or a fragment, a duplicate, a false detection?

Each node carries the log-odds l_i = log(P(real) / (1 - P(real))). A frame raises it by ``hit`` when an observation
associates with the node, and lowers it by ``miss`` (a negative number) when the node should have been seen --
enough of its support points project inside the image, in front of the depth image's surface (not occluded) and
within range, over a large enough image area -- but nothing associated with it. l_i stays within ``±clamp`` so that
a long-seen object needs a few misses to fade, not hundreds. Below ``threshold`` a node stops being a planning
target and is left out of the published graph, its exports and metrics; it is kept in the graph's state with its
history, and comes back when it is associated again.
"""

from __future__ import annotations

import math

import numpy as np

from common.geometry import PinholeIntrinsics, project


def logit(p: float) -> float:
    """log(p / (1 - p))."""
    return math.log(p / (1.0 - p))


def probability(log_odds: float) -> float:
    """1 / (1 + exp(-l))."""
    return 1.0 / (1.0 + math.exp(-log_odds))


def update_log_odds(log_odds: float, *, hit: bool, hit_step: float, miss_step: float, clamp: float) -> float:
    """l + hit_step (associated) or l + miss_step (expected but missed), clamped to [-clamp, clamp]."""
    return min(clamp, max(-clamp, log_odds + (hit_step if hit else miss_step)))


def expected_visibility(points_world: np.ndarray, *, depth: np.ndarray, intrinsics: PinholeIntrinsics,
                        T_world_cam: np.ndarray, max_range_m: float, occlusion_margin_m: float,
                        ) -> tuple[float, float]:
    """(visible share, image area in pixels) of a node seen from a camera: the share of its support points that
    project into the image in front of the measured surface (depth >= point depth - margin, so neither occluded by
    something nearer nor outside the image), and the area of their projected bounding box clipped to the image."""
    pts = np.asarray(points_world, np.float64)
    if len(pts) == 0:
        return 0.0, 0.0
    uv, z = project(pts, intrinsics, T_world_cam)
    h, w = depth.shape
    ok = (z > 0.05) & (z <= max_range_m) & np.all(np.isfinite(uv), axis=1)
    ok[ok] &= (uv[ok, 0] >= 0) & (uv[ok, 0] < w) & (uv[ok, 1] >= 0) & (uv[ok, 1] < h)
    if not ok.any():
        return 0.0, 0.0
    ui, vi, zi = uv[ok, 0].astype(np.int64), uv[ok, 1].astype(np.int64), z[ok]
    d = np.asarray(depth)[vi, ui]
    # no depth return (0 or NaN: too far, no surface) does not occlude
    unoccluded = ~np.isfinite(d) | (d <= 0) | (d >= zi - occlusion_margin_m)
    area = float((ui.max() - ui.min() + 1) * (vi.max() - vi.min() + 1))
    return float(unoccluded.sum()) / len(pts), area
