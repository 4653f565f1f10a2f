"""Splitting a piece too large to be an object at the vertical planes it holds (``embedded`` segmentation).

An object standing against a shelf's back panel or a room wall touches it without a depth jump, so object and
panel are one connected piece, wider than ``max_instance_extent_m``, and the piece was dropped with the object in
it (issue 14: 206 of the 1,580 objects of the train frames, ``bench/segmentation.py``). Here such a piece loses
the pixels of its largest vertical planes (a panel or wall: many pixels with horizontal normals on one plane), up
to MAX_PLANES of them, and what stays connected and blob-like after a morphological opening (slivers along a
panel's edges do not survive it) is returned as candidate pieces. Class-agnostic: only the geometry is read. A
box seen only face-on against a panel is itself flat and stays lost (PART_MIN_EXTENT_M, ``planar_by_distance``). On
the train frames (``bench/perception.py --eval-frames``): object recall 0.627 -> 0.712 (of 1,580), precision
0.889 -> 0.877, furniture recall 0.918 either way; +7 ms per frame. Off by default (``split_panels``): it lowered
SCOUT's closed loop on the train scenes (docs/perception.md, "Objects against panels").
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .depth_geometry import (
    COPLANAR_COS,
    PLANE_TOL_M,
    VERT_NORMAL_Z,
    planar_by_distance,
    vertical_median_plane,
)

MAX_PLANES = 2
AZIMUTH_BINS = 72  # 2.5 degree bins of the normal's direction folded to [0, pi): n and -n are one plane direction
OFFSET_BIN_M = 0.01
MIN_PLANE_PX = 1500  # a plane this large is a panel or a wall, not an object's face (issue-14 train frames)
OPEN_PX = 5  # opening kernel side: pieces thinner than this are plane-edge slivers
#: a part is kept only when object-sized: 2-98 percentile extent at most this on every axis (the corner pieces of a
#: compartment, a side and a back panel together, span 0.38 m; 125 of the 129 objects recovered on the train
#: frames are within it)...
PART_MAX_EXTENT_M = 0.35
#: ... and at least this on every axis (a strip of a wall or panel is flat)
PART_MIN_EXTENT_M = 0.01


def dominant_vertical_plane(P: np.ndarray, N: np.ndarray, *,
                            min_px: int = MIN_PLANE_PX) -> tuple[np.ndarray, float] | None:
    """(unit horizontal normal n, offset d) of the plane n . x = d holding most of the (k, 3) points ``P`` whose
    normals ``N`` are vertical-surface ones: the peak of a histogram of the normals' direction, then of the offsets
    of the points with that direction (each peak with its neighbour bin, refined to their mean); None with fewer
    than ``min_px`` such points."""
    vert = np.abs(N[:, 2]) < VERT_NORMAL_Z
    if int(vert.sum()) < min_px:
        return None
    Nv, Pv = N[vert], P[vert]
    az = np.mod(np.arctan2(Nv[:, 1], Nv[:, 0]), math.pi)
    idx = np.minimum((az / math.pi * AZIMUTH_BINS).astype(np.int64), AZIMUTH_BINS - 1)
    counts = np.bincount(idx, minlength=AZIMUTH_BINS)
    pair = counts + np.roll(counts, -1)  # bins b and b + 1 (cyclic: 0 and pi are one direction)
    b = int(pair.argmax())
    sel = (idx == b) | (idx == (b + 1) % AZIMUTH_BINS)
    # fold each normal to one hemisphere so that they average (a plane's normals may point either way)
    ref = np.array([math.cos((b + 1) * math.pi / AZIMUTH_BINS), math.sin((b + 1) * math.pi / AZIMUTH_BINS), 0.0])
    folded = Nv[sel] * np.where(Nv[sel] @ ref < 0, -1.0, 1.0)[:, None]
    n = folded.mean(axis=0)
    n[2] = 0.0
    norm = float(np.linalg.norm(n))
    if norm < 1e-6:
        return None
    n /= norm
    off = Pv[sel] @ n
    lo = float(off.min())
    bins = np.floor((off - lo) / OFFSET_BIN_M).astype(np.int64)
    oc = np.bincount(bins)
    opair = oc.copy()
    opair[:-1] += oc[1:]
    k = int(opair.argmax())
    on = (bins == k) | (bins == k + 1)
    return n.astype(np.float32), float(off[on].mean())


def split_at_vertical_planes(P: np.ndarray, N: np.ndarray, piece: np.ndarray, box: tuple[int, int, int, int], *,
                             min_pixels: int) -> list[np.ndarray]:
    """Full-frame masks of the parts of ``piece`` (an (H, W) mask inside ``box`` = (x0, y0, x1, y1)) left when the
    pixels on its largest vertical planes (>= MIN_PLANE_PX each, within PLANE_TOL_M with a parallel normal) are
    removed, opened with an OPEN_PX square, 4-connected, each >= ``min_pixels``, object-sized (PART_MIN_EXTENT_M
    to PART_MAX_EXTENT_M) and not itself a vertical plane (``planar_by_distance``); [] when it holds no such plane.
    All of it runs on every 2nd pixel in each direction (a quarter of the cost; these pieces are large), and a part
    is the piece's pixels in the 2 x 2 blocks of its half-resolution pixels."""
    x0, y0, x1, y1 = box
    Pw, Nw = P[y0:y1:2, x0:x1:2], N[y0:y1:2, x0:x1:2]
    rem = piece[y0:y1:2, x0:x1:2].copy()
    removed = 0
    for _ in range(MAX_PLANES):
        sub = rem[::2, ::2]  # (the plane's direction and offset need even fewer pixels: every 4th)
        plane = dominant_vertical_plane(Pw[::2, ::2][sub], Nw[::2, ::2][sub], min_px=MIN_PLANE_PX // 16)
        if plane is None:
            break
        n, d = plane
        on = rem & (np.abs(Pw @ n - d) < PLANE_TOL_M) & (np.abs(Nw @ n) > COPLANAR_COS)
        if int(on.sum()) < MIN_PLANE_PX // 4:
            break
        rem &= ~on
        removed += 1
        if int(rem.sum()) < min_pixels // 4:
            return []  # a panel or wall alone
    if not removed:
        return []
    k = OPEN_PX // 2 + 1  # (the opening at half resolution)
    opened = cv2.morphologyEx(rem.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8)).astype(bool) & rem
    n_comp, comp, stats, _ = cv2.connectedComponentsWithStats(opened.astype(np.uint8), connectivity=4)
    out = []
    for c in range(1, n_comp):
        if stats[c, cv2.CC_STAT_AREA] < min_pixels // 4:
            continue
        part = comp == c
        pts = Pw[part]
        lo, hi = np.percentile(pts, [2, 98], axis=0)
        if np.any(hi - lo > PART_MAX_EXTENT_M) or np.any(hi - lo < PART_MIN_EXTENT_M):
            continue
        plane = vertical_median_plane(pts, Nw[part])
        if plane is not None and planar_by_distance(pts, *plane):
            continue  # one more panel piece (a side panel seen from inside the compartment), not an object
        full = np.repeat(np.repeat(part, 2, axis=0), 2, axis=1)[: y1 - y0, : x1 - x0] & piece[y0:y1, x0:x1]
        if int(full.sum()) < min_pixels:
            continue
        mask = np.zeros(piece.shape, dtype=bool)
        mask[y0:y1, x0:x1] = full
        out.append(mask)
    return out

