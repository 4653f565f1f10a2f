"""Depth geometry of the ``embedded`` segmentation (``segmentation.py``): the world point map, normals, depth
edges, support-plane heights and the wall-fragment test."""

from __future__ import annotations

import numpy as np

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
    """Unit surface normals (H, W, 3) float32 from central differences of a point map: normalize(dx x dy), dx
    and dy zero on the border columns and rows (so the normal is 0 there)."""
    # Per component on (H, W) planes rather than np.cross and a norm over the strided last axis of (H, W, 3):
    # half the time, and the same float32 operations in the same order (the same bits: (x^2 + y^2) + z^2).
    h, w = P.shape[:2]
    dx = np.zeros((3, h, w), P.dtype)  # the cross product in P's dtype, then float32 (as l2_normalize did)
    dy = np.zeros((3, h, w), P.dtype)
    for i in range(3):
        np.subtract(P[:, 2:, i], P[:, :-2, i], out=dx[i, :, 1:-1])
        np.subtract(P[2:, :, i], P[:-2, :, i], out=dy[i, 1:-1])
    (ax, ay, az), (bx, by, bz) = dx, dy
    n0 = ay * bz
    n0 -= az * by
    n1 = az * bx
    n1 -= ax * bz
    n2 = ax * by
    n2 -= ay * bx
    n0, n1, n2 = (c.astype(np.float32, copy=False) for c in (n0, n1, n2))
    norm = n0 * n0
    norm += n1 * n1
    norm += n2 * n2
    np.sqrt(norm, out=norm)
    ok = norm > 0
    out = np.zeros((h, w, 3), np.float32)
    for i, c in enumerate((n0, n1, n2)):
        np.divide(c, norm, out=c, where=ok)
        out[..., i] = np.where(ok, c, 0.0)
    return out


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


def vertical_median_plane(P: np.ndarray, N: np.ndarray) -> tuple[np.ndarray, float] | None:
    """(n, d) of a piece's points ``P`` and normals ``N``: their median normal n when it is a vertical surface's
    (|n_z| < VERT_NORMAL_Z) and the median offset d of n . x; None when it is degenerate or not vertical."""
    n = median_normal(N)
    if n is None or abs(n[2]) >= VERT_NORMAL_Z:
        return None
    return n, float(np.median(P @ n))


def planar_by_distance(P: np.ndarray, n: np.ndarray, d: float) -> bool:
    """Whether >= PLANAR_SHARE of the points ``P`` lie within PLANE_TOL_M of the plane n . x = d."""
    return bool((np.abs(P @ n - d) < PLANE_TOL_M).mean() >= PLANAR_SHARE)


def piece_rows(A: np.ndarray, piece: np.ndarray, box: tuple[int, int, int, int] | None) -> np.ndarray:
    """``A[piece]`` for an (H, W, ...) array and an (H, W) mask, indexing only the window ``box`` (x0, y0, x1, y1)
    when given (it must hold every pixel of ``piece``): the same rows in the same order."""
    if box is None:
        return A[piece]
    x0, y0, x1, y1 = box
    return A[y0:y1, x0:x1][piece[y0:y1, x0:x1]]


def vertical_plane_fragment(P: np.ndarray, N: np.ndarray, valid: np.ndarray, piece: np.ndarray, *,
                            cam_xyz: np.ndarray, max_extent_m: float, stride: int = 2, refine: bool = False,
                            box: tuple[int, int, int, int] | None = None) -> bool:
    """True if the pixels ``piece`` lie on a vertical plane (median normal n with |n_z| < VERT_NORMAL_Z, >=
    PLANAR_SHARE of its normals parallel to n) that the frame shows extending beyond ``max_extent_m``: the 2-98
    percentile spread of all valid pixels with |n . x - d| < PLANE_TOL_M and a parallel normal, horizontally along
    the plane or vertically (every ``stride``-th pixel in each direction: an extent needs no full resolution),
    and that bounds the room: at most BEYOND_SHARE of the valid pixels lie more than BEYOND_M behind it, seen from
    the camera centre ``cam_xyz`` (world frame). With ``refine``, planar means >= PLANAR_SHARE of its points
    within PLANE_TOL_M of that plane, and the plane is refitted to all its pixels before the extent and
    room-boundary tests. ``box`` (x0, y0, x1, y1), when given, holds every pixel of ``piece``: only that window
    is indexed for the piece's own points (the same points in the same order, without a pass over the frame).
    Class-agnostic: it asks only whether the piece belongs to a large flat wall."""
    Np, Pp = piece_rows(N, piece, box), piece_rows(P, piece, box)
    plane = vertical_median_plane(Pp, Np)
    if plane is None:
        return False
    n, d = plane
    if refine:
        # Planar by distance, not by normals: a wall piece at the floor or by a corner has mixed normals along
        # that edge (central differences across it) though its points lie on the wall (issue 14: 29 of the 68
        # room-background predictions on train failed the normal test).
        if not planar_by_distance(Pp, n, d):
            return False
    elif (np.abs(Np @ n) > COPLANAR_COS).mean() < PLANAR_SHARE:
        return False
    Ps, Ns = P[::stride, ::stride], N[::stride, ::stride]
    dist = Ps @ n  # kept for the room-boundary test while n stays (the matmul over the frame is the costly part)
    on_plane = valid[::stride, ::stride] & (np.abs(dist - d) < PLANE_TOL_M) & (np.abs(Ns @ n) > COPLANAR_COS)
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
            dist = Ps @ n
            on_plane = (valid[::stride, ::stride] & (np.abs(dist - d) < PLANE_TOL_M)
                        & (np.abs(Ns @ n) > COPLANAR_COS))
            pts = Ps[on_plane]
            if len(pts) < 2:
                return False
    # room boundary: nothing is seen beyond a wall (a box face or a panel has the room behind it)
    cam_side = np.sign(float(cam_xyz @ n) - d)
    beyond = valid[::stride, ::stride] & (cam_side * (dist - d) < -BEYOND_M)
    if beyond.sum() > BEYOND_SHARE * valid[::stride, ::stride].sum():
        return False
    along = np.array([-n[1], n[0], 0.0], dtype=np.float32)  # horizontal direction in the plane
    lo, hi = np.percentile(np.stack([pts @ along, pts[:, 2]], axis=1), [2, 98], axis=0)
    return bool(np.any(hi - lo > max_extent_m))
