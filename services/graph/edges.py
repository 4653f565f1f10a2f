"""Edge rules of the scene graph E_t: a geometric classification of the updated axis-aligned 3D boxes (z up), with
the support points used where a box alone cannot tell (a shelf's box holds everything on its boards).

For subject a and object b (thresholds are ``PsggParams`` fields):

- ``on`` (a -> b, physical support), all of:
  area(xy_a & xy_b) / area(xy_a) >= on_min_xy_overlap; area(xy_b) >= area(xy_a) (the support is at least as wide);
  b's box reaches below a's bottom by on_min_below_m; and at least on_min_support_points of b's support points lie
  in a's xy footprint grown by on_footprint_margin_m, at a height z with
  bottom_a - on_max_gap_m - on_max_drop_m <= z <= bottom_a + on_max_gap_m (a supporting surface of b at a's
  bottom: a board of a shelf, a box top, a tray floor; the extra drop is for a subject whose lower part is
  occluded, so its seen bottom is too high). One support per subject: the narrowest qualifying b.
- ``inside`` (a -> b, containment), when a is not on anything: vol(a & b) / vol(a) >= inside_min_ratio and
  vol(a) <= inside_max_volume_ratio vol(b). One container per subject: the smallest.
- ``belong`` (a -> b, part of a whole), when a is neither on nor inside anything: vol(a) <= belong_max_volume_ratio
  vol(b), vol(a & grow(b, belong_margin_m)) / vol(a) >= inside_min_ratio (a is at b's surface) and a's bottom is
  above b's bottom by belong_margin_m (a handle, not a thing standing beside b). One whole per subject: the smallest.
- ``next_to`` (undirected, one edge per pair with source < target in node order): box-to-box distance <=
  next_to_max_gap_m; no on/inside/belong edge between the two; their height intervals overlap (when
  next_to_require_z_overlap); on the same surface (when next_to_same_support: both on / inside the same node, or
  both on / inside nothing, e.g. the floor, and bottoms within on_max_gap_m + on_max_drop_m of each other; two
  objects on different boards of one shelf are not neighbours); and no third object lies between them: the
  segment joining the two centres crosses no other box, except boxes that support, contain or own either of the
  two and boxes that hold either centre.
"""

from __future__ import annotations

import numpy as np

from services.graph.params import PsggParams

_MIN_EXTENT_M = 1e-3  # flat observations (one visible face) still get a volume


def _extent(bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    return np.maximum(bmax - bmin, _MIN_EXTENT_M)


def box_gap(bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    """(N, N) Euclidean distance between boxes (0 when they touch or overlap)."""
    d = np.maximum(bmin[None, :, :] - bmax[:, None, :], bmin[:, None, :] - bmax[None, :, :])
    return np.linalg.norm(np.clip(d, 0.0, None), axis=2)


def segments_hit_boxes(p0: np.ndarray, p1: np.ndarray, bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    """(P, N) whether segment k (p0[k] -> p1[k]) crosses box i (slab test, closed boxes)."""
    return _slab_hits(p0[:, None, :], p1[:, None, :], bmin[None, :, :], bmax[None, :, :])


def _slab_hits(p0: np.ndarray, p1: np.ndarray, bmin: np.ndarray, bmax: np.ndarray) -> np.ndarray:
    """The slab test on broadcast arrays (last axis xyz): whether each segment crosses each box."""
    d = p1 - p0
    o = p0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (bmin - o) / d
        t2 = (bmax - o) / d
    parallel = np.abs(d) < 1e-12
    inside_slab = (o >= bmin) & (o <= bmax)
    t_lo = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t1, t2))
    t_hi = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t1, t2))
    enter = np.max(t_lo, axis=-1)
    leave = np.min(t_hi, axis=-1)
    return (leave >= np.maximum(enter, 0.0)) & (enter <= 1.0)


_SEGMENT_BOX_EPS_M = 1e-9  # far above rounding at room coordinates: a box this far off a segment's box is missed


def blocked_segments(p0: np.ndarray, p1: np.ndarray, bmin: np.ndarray, bmax: np.ndarray, *,
                     ignore: list[np.ndarray]) -> np.ndarray:
    """(P,) whether segment k crosses a box other than ``ignore[m][k]`` (box indices, -1 = none) and other than the
    boxes holding either end. The slab test runs only on the (segment, box) pairs whose boxes meet (the others
    cannot cross), so the cost follows the boxes near each segment rather than P x N."""
    lo = np.minimum(p0, p1) - _SEGMENT_BOX_EPS_M
    hi = np.maximum(p0, p1) + _SEGMENT_BOX_EPS_M
    near = np.all(bmin[None, :, :] <= hi[:, None, :], axis=2) & np.all(bmax[None, :, :] >= lo[:, None, :], axis=2)
    kk, bb = np.nonzero(near)
    hit = _slab_hits(p0[kk], p1[kk], bmin[bb], bmax[bb])
    for skip in ignore:
        hit &= bb != skip[kk]
    for end in (p0, p1):  # boxes that hold either end do not count as "between"
        c = end[kk]
        hit &= ~np.all((c >= bmin[bb]) & (c <= bmax[bb]), axis=1)
    blocked = np.zeros(len(p0), dtype=bool)
    blocked[kk[hit]] = True
    return blocked


def support_points(points_b: np.ndarray, a_min: np.ndarray, a_max: np.ndarray, p: PsggParams) -> int:
    """How many of b's points lie at a's bottom level inside a's xy footprint grown by on_footprint_margin_m."""
    m = p.on_footprint_margin_m
    pts = points_b
    sel = ((pts[:, 0] >= a_min[0] - m) & (pts[:, 0] <= a_max[0] + m) & (pts[:, 1] >= a_min[1] - m)
           & (pts[:, 1] <= a_max[1] + m) & (pts[:, 2] <= a_min[2] + p.on_max_gap_m)
           & (pts[:, 2] >= a_min[2] - p.on_max_gap_m - p.on_max_drop_m))
    return int(np.count_nonzero(sel))


def _same_surface(a: int, b: int, strong_target: dict[int, int], bmin: np.ndarray, p: PsggParams) -> bool:
    """Both rest on (or in) the same node, or both on nothing (the floor), with bottoms at about the same height
    (one shelf node holds two boards)."""
    if strong_target.get(a) != strong_target.get(b):
        return False
    return abs(float(bmin[a, 2] - bmin[b, 2])) <= p.on_max_gap_m + p.on_max_drop_m


def dirty_radius_m(p: PsggParams) -> float:
    """How far (box to box) a changed node can influence edges: beyond it an edge keeps its previous value."""
    return 2.0 * p.next_to_max_gap_m + max(p.on_footprint_margin_m, p.belong_margin_m, p.on_max_gap_m)


def compute_edges(bmin: np.ndarray, bmax: np.ndarray, points: list[np.ndarray], p: PsggParams, *,
                  dirty: np.ndarray | None = None, previous: list[tuple[int, int, str]] | None = None
                  ) -> list[tuple[int, int, str]]:
    """Edges (subject index, object index, relation) among N boxes ``bmin``/``bmax`` (N, 3) with their support
    points, by the rules in this module's docstring. Indices refer to the input order.

    Incremental use: ``dirty`` (bool N) marks the nodes within ``dirty_radius_m`` of what changed; only their
    directed edges and the next_to pairs touching them are recomputed (against all nodes), the rest is taken from
    ``previous`` (same indexing). Cost is then linear in N for a bounded number of dirty nodes."""
    n = len(bmin)
    if n < 2:
        return []
    bmin = np.asarray(bmin, np.float64)
    bmax = np.asarray(bmax, np.float64)
    if dirty is None or previous is None:
        dirty = np.ones(n, dtype=bool)
        previous = []
    subj = np.nonzero(dirty)[0]
    ext = _extent(bmin, bmax)
    vol = np.prod(ext, axis=1)
    area_xy = ext[:, 0] * ext[:, 1]
    # rows: dirty subjects, columns: every node
    lo = np.maximum(bmin[subj, None, :], bmin[None, :, :])
    hi = np.minimum(bmax[subj, None, :], bmax[None, :, :])
    inter = np.clip(hi - lo, 0.0, None)
    inter_xy = inter[:, :, 0] * inter[:, :, 1]
    inter_vol = np.prod(inter, axis=2)
    not_self = np.ones((len(subj), n), dtype=bool)
    not_self[np.arange(len(subj)), subj] = False
    s_min, s_max, s_vol, s_area = bmin[subj], bmax[subj], vol[subj], area_xy[subj]

    edges: list[tuple[int, int, str]] = []
    strong_target: dict[int, int] = {}  # subject -> its supporter / container / whole
    for a, b, rel in previous:
        if rel != "next_to" and not dirty[a]:
            edges.append((a, b, rel))
            strong_target[a] = b

    on_geo = (not_self & (inter_xy / s_area[:, None] >= p.on_min_xy_overlap)
              & (area_xy[None, :] >= s_area[:, None])
              & (bmin[None, :, 2] < s_min[:, None, 2] - p.on_min_below_m)
              & (bmax[None, :, 2] >= s_min[:, None, 2] - p.on_max_gap_m - p.on_max_drop_m))
    for r, a in enumerate(subj):
        cands = [b for b in np.nonzero(on_geo[r])[0]
                 if support_points(points[b], bmin[a], bmax[a], p) >= p.on_min_support_points]
        if cands:
            b = int(min(cands, key=lambda k: (area_xy[k], k)))
            edges.append((int(a), b, "on"))
            strong_target[int(a)] = b

    inside = (not_self & (inter_vol / s_vol[:, None] >= p.inside_min_ratio)
              & (s_vol[:, None] <= p.inside_max_volume_ratio * vol[None, :]))
    for r, a in enumerate(subj):
        if int(a) in strong_target:
            continue
        cands = np.nonzero(inside[r])[0]
        if len(cands):
            b = int(min(cands, key=lambda k: (vol[k], k)))
            edges.append((int(a), b, "inside"))
            strong_target[int(a)] = b

    g = p.belong_margin_m
    belong_lo = np.maximum(s_min[:, None, :], bmin[None, :, :] - g)
    belong_hi = np.minimum(s_max[:, None, :], bmax[None, :, :] + g)
    inter_grown = np.prod(np.clip(belong_hi - belong_lo, 0.0, None), axis=2)
    belong = (not_self & (s_vol[:, None] <= p.belong_max_volume_ratio * vol[None, :])
              & (inter_grown / s_vol[:, None] >= p.inside_min_ratio)
              & (s_min[:, None, 2] > bmin[None, :, 2] + g))
    for r, a in enumerate(subj):
        if int(a) in strong_target:
            continue
        cands = np.nonzero(belong[r])[0]
        if len(cands):
            b = int(min(cands, key=lambda k: (vol[k], k)))
            edges.append((int(a), b, "belong"))
            strong_target[int(a)] = b

    # next_to: keep clean pairs, recompute pairs with a dirty end
    for a, b, rel in previous:
        if rel == "next_to" and not dirty[a] and not dirty[b]:
            edges.append((a, b, rel))
    d = np.maximum(bmin[None, :, :] - s_max[:, None, :], s_min[:, None, :] - bmax[None, :, :])
    gap = np.linalg.norm(np.clip(d, 0.0, None), axis=2)
    near = (gap <= p.next_to_max_gap_m) & not_self
    # each unordered pair once: (dirty a, b) with b > a, or b clean (then (b, a) is not visited as a row)
    col = np.arange(n)[None, :]
    near &= (col > subj[:, None]) | ~dirty[None, :]
    if p.next_to_require_z_overlap:
        near &= inter[:, :, 2] > 0
    for r, a in enumerate(subj):
        for b in np.nonzero(near[r])[0]:
            stronger = strong_target.get(int(a)) == b or strong_target.get(int(b)) == a
            if stronger or (p.next_to_same_support and not _same_surface(int(a), int(b), strong_target, bmin, p)):
                near[r, b] = False
    rr, jj = np.nonzero(near)
    if len(rr):
        ii = subj[rr]
        centers = (bmin + bmax) / 2.0
        support_i = np.array([strong_target.get(int(a), -1) for a in ii], dtype=np.int64)
        support_j = np.array([strong_target.get(int(b), -1) for b in jj], dtype=np.int64)
        blocked = blocked_segments(centers[ii], centers[jj], bmin, bmax, ignore=[ii, jj, support_i, support_j])
        for k in np.nonzero(~blocked)[0]:
            a, b = int(ii[k]), int(jj[k])
            edges.append((min(a, b), max(a, b), "next_to"))
    return edges
