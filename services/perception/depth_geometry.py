"""Depth geometry of the ``embedded`` segmentation (``segmentation.py``): the world point map, normals, depth
edges, support-plane heights and the wall-fragment test."""

from __future__ import annotations

import numpy as np

from .text import l2_normalize

DZ_ABS_M = 0.02
DZ_REL = 0.03
UP_NORMAL_Z = 0.85  # |n_z| above this counts as a horizontal surface
PLANE_TOL_M = 0.012
PLANE_MIN_SHARE = 0.005  # a support plane holds at least this share of the valid pixels
FLOOR_CLEAR_M = 0.03  # world z above which a pixel is not floor (the world frame is gravity-aligned, floor z = 0)


def point_map(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, T_world_cam: np.ndarray) -> np.ndarray:
    """(H, W, 3) world-frame points of every pixel (pixel centres at +0.5); invalid depth gives z_cam = 0 points."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) + 0.5 - cx) / fx
    v = (np.arange(h, dtype=np.float32) + 0.5 - cy) / fy
    z = depth.astype(np.float32)
    pc = np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)
    R = T_world_cam[:3, :3].astype(np.float32)
    t = T_world_cam[:3, 3].astype(np.float32)
    return pc @ R.T + t


def normals_from_points(P: np.ndarray) -> np.ndarray:
    """Unit surface normals (H, W, 3) from central differences of a point map (borders replicated)."""
    dx = np.zeros_like(P)
    dy = np.zeros_like(P)
    dx[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dy[1:-1] = P[2:] - P[:-2]
    n = np.cross(dx, dy)
    return l2_normalize(n, axis=-1)


def depth_edges(depth: np.ndarray) -> np.ndarray:
    """Pixels next to a depth jump |dz| > max(DZ_ABS_M, DZ_REL z) (both sides of the jump are marked)."""
    z = depth.astype(np.float32)
    edge = np.zeros(z.shape, dtype=bool)
    dzx = np.abs(z[:, 1:] - z[:, :-1])
    thr_x = np.maximum(DZ_ABS_M, DZ_REL * np.minimum(z[:, 1:], z[:, :-1]))
    jx = dzx > thr_x
    edge[:, 1:] |= jx
    edge[:, :-1] |= jx
    dzy = np.abs(z[1:] - z[:-1])
    thr_y = np.maximum(DZ_ABS_M, DZ_REL * np.minimum(z[1:], z[:-1]))
    jy = dzy > thr_y
    edge[1:] |= jy
    edge[:-1] |= jy
    return edge


def support_plane_heights(heights: np.ndarray, *, min_count: int, bin_m: float = 0.01) -> list[float]:
    """Heights (m) of horizontal support planes: 1 cm histogram bins of up-facing pixel heights holding at least
    ``min_count`` pixels (with their neighbour bin), peak-refined to the bin's mean."""
    if heights.size == 0:
        return []
    lo = float(heights.min())
    idx = np.floor((heights - lo) / bin_m).astype(np.int64)
    counts = np.bincount(idx)
    pair = counts.copy()
    pair[:-1] += counts[1:]
    out: list[float] = []
    for b in np.flatnonzero(pair >= min_count):
        # local maximum of the two-bin window only, so a plane is reported once
        if (b > 0 and pair[b - 1] > pair[b]) or (b + 1 < len(pair) and pair[b + 1] >= pair[b]):
            continue
        sel = (idx == b) | (idx == b + 1)
        out.append(float(heights[sel].mean()))
    return out


VERT_NORMAL_Z = 0.3  # |n_z| below this counts as a vertical surface
PLANAR_SHARE = 0.8  # share of a piece's pixels whose normal is within ~18 deg of its median normal: planar
COPLANAR_COS = 0.95
BEYOND_M = 0.05
BEYOND_SHARE = 0.01


def median_normal(normals: np.ndarray) -> np.ndarray | None:
    """Unit median of (a subsample of at most ~2000 of) the normals of a piece; None when it is degenerate."""
    n = np.median(normals[:: max(1, len(normals) // 2000)], axis=0)
    norm = float(np.linalg.norm(n))
    return None if norm < 1e-6 else n / norm


def vertical_plane_fragment(P: np.ndarray, N: np.ndarray, valid: np.ndarray, piece: np.ndarray, *,
                            cam_xyz: np.ndarray, max_extent_m: float, stride: int = 2, refine: bool = False) -> bool:
    """True if the pixels ``piece`` lie on a vertical plane (median normal n with |n_z| < VERT_NORMAL_Z, >=
    PLANAR_SHARE of its normals parallel to n) that the frame shows extending beyond ``max_extent_m``: the 2-98
    percentile spread of all valid pixels with |n . x - d| < PLANE_TOL_M and a parallel normal, horizontally along
    the plane or vertically (every ``stride``-th pixel in each direction: an extent needs no full resolution),
    and that bounds the room: at most BEYOND_SHARE of the valid pixels lie more than BEYOND_M behind it, seen from
    the camera centre ``cam_xyz`` (world frame). With ``refine``, planar means >= PLANAR_SHARE of its points
    within PLANE_TOL_M of that plane, and the plane is refitted to all its pixels before the extent and
    room-boundary tests.
    Class-agnostic: it asks only whether the piece belongs to a large flat wall."""
    Np = N[piece]
    n = median_normal(Np)
    if n is None:
        return False
    if abs(n[2]) >= VERT_NORMAL_Z:
        return False
    d = float(np.median(P[piece] @ n))
    if refine:
        # Planar by distance, not by normals: a wall piece at the floor or by a corner has mixed normals along
        # that edge (central differences across it) though its points lie on the wall (issue 14: 29 of the 68
        # room-background predictions on train failed the normal test).
        if (np.abs(P[piece] @ n - d) < PLANE_TOL_M).mean() < PLANAR_SHARE:
            return False
    elif (np.abs(Np @ n) > COPLANAR_COS).mean() < PLANAR_SHARE:
        return False
    Ps, Ns = P[::stride, ::stride], N[::stride, ::stride]
    on_plane = valid[::stride, ::stride] & (np.abs(Ps @ n - d) < PLANE_TOL_M) & (np.abs(Ns @ n) > COPLANAR_COS)
    pts = Ps[on_plane]
    if len(pts) < 2:
        return False
    if refine and len(pts) >= 3:
        # The plane refitted to all its pixels in the frame (least squares): a small piece's median normal is a
        # few degrees off, and over a 3 m wall that tilt puts the room's far side "behind" the plane.
        sub = pts[:: max(1, len(pts) // 4000)].astype(np.float64)
        c = sub.mean(axis=0)
        n2 = np.linalg.svd(sub - c, full_matrices=False)[2][-1]
        if abs(float(n2 @ n)) > COPLANAR_COS and abs(n2[2]) < VERT_NORMAL_Z:
            n = (n2 * np.sign(float(n2 @ n))).astype(np.float32)
            d = float(c @ n)
            on_plane = (valid[::stride, ::stride] & (np.abs(Ps @ n - d) < PLANE_TOL_M)
                        & (np.abs(Ns @ n) > COPLANAR_COS))
            pts = Ps[on_plane]
            if len(pts) < 2:
                return False
    # room boundary: nothing is seen beyond a wall (a box face or a panel has the room behind it)
    cam_side = np.sign(float(cam_xyz @ n) - d)
    beyond = valid[::stride, ::stride] & (cam_side * (Ps @ n - d) < -BEYOND_M)
    if beyond.sum() > BEYOND_SHARE * valid[::stride, ::stride].sum():
        return False
    along = np.array([-n[1], n[0], 0.0], dtype=np.float32)  # horizontal direction in the plane
    lo, hi = np.percentile(np.stack([pts @ along, pts[:, 2]], axis=1), [2, 98], axis=0)
    return bool(np.any(hi - lo > max_extent_m))
