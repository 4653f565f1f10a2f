"""Node visibility Vis(v, i) by 3D ray casting (paper: Node Visibility, eq. visibility-score).

For each candidate camera, rays R(v) go through the image plane subsampled with a fixed pixel stride (the camera
intrinsics); each ray keeps only its first intersected node box (occlusion), and Vis(v, i) is the fraction of the
|R(v)| rays whose first hit is node i. Boxes are triangle meshes in Open3D's ``RaycastingScene`` (Embree).

Exactness-preserving shortcuts, all vectorised (no per-ray Python loop):
- a (candidate, node) pair is skipped when the node's box is out of range or outside the horizontal field of view
  (bounded by the rays' largest azimuth, which a pitched camera's corner rays push past half the horizontal FOV);
- of a candidate's lattice of rays, only those inside the image rectangle that bounds some surviving box's
  projected corners are cast (``union_runs``: the union of those rectangles as runs of cells along lattice rows): a
  ray outside every such rectangle cannot hit any box. |R(v)| still counts the whole lattice.
- a ray's world direction is its direction at yaw 0 rotated about z (cameras differ only by yaw and position),
  tabulated per distinct yaw when there are few (the lattice's headings);
- candidates in runs sharing one xy (one lattice point, several headings) share one range query;
- Vis is written only where some ray hit (sorted hit keys), not through a dense count array;
- candidates split into blocks on threads (a row of Vis depends on its candidate only).
The Vis matrix equals casting every ray of every candidate (``bench/planner.py`` checks it on its 10,920 views).
Deviation (``enclosing_boxes_occlude=False``, the default): a box that contains another node's centre (a shelf
around its objects) does not occlude; it is visible through rays that hit no other box. The paper's rule
(every box occludes) is ``enclosing_boxes_occlude=True``.
"""

from __future__ import annotations

import itertools
import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from common.geometry import PinholeIntrinsics

# Triangles of a box whose corners are indexed by bits (x: 1, y: 2, z: 4) of the corner number.
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 1], [1, 2, 3],  # z min
        [4, 5, 6], [5, 7, 6],  # z max
        [0, 1, 4], [1, 5, 4],  # y min
        [2, 6, 3], [3, 6, 7],  # y max
        [0, 4, 2], [2, 4, 6],  # x min
        [1, 3, 5], [3, 7, 5],  # x max
    ],
    dtype=np.uint32,
)
DEFAULT_THREADS = 2  # VisibilityModel's threads (see ``compute``)
_PAIR_CHUNK = 16384  # (candidate, node) pairs projected at a time
_RAY = np.dtype([("o", "<i8"), ("d", "<c16")])  # a ray's six float32: (ox, oy) | (oz, dx, dy, dz)
_CORNER_BITS = np.array([[(k >> b) & 1 for b in range(3)] for k in range(8)], dtype=bool)  # (8, 3)


def box_corners(box_min: np.ndarray, box_max: np.ndarray) -> np.ndarray:
    """(N, 8, 3) corners of axis-aligned boxes."""
    lo, hi = np.asarray(box_min, float)[:, None, :], np.asarray(box_max, float)[:, None, :]
    return np.where(_CORNER_BITS[None], hi, lo)


def camera_rotations(yaw_rad: np.ndarray, pitch_rad: float) -> np.ndarray:
    """(N, 3, 3) camera-to-world rotations, vectorised ``common.geometry.camera_pose`` (OpenCV camera axes)."""
    yaw = np.asarray(yaw_rad, float).reshape(-1)
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    z = np.stack([cy * cp, sy * cp, np.full_like(cy, -sp)], axis=1)
    x = np.stack([sy, -cy, np.zeros_like(cy)], axis=1)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def enclosing_mask(box_min: np.ndarray, box_max: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Boxes that contain the centre of another node (furniture around objects)."""
    n = len(centers)
    if n < 2:
        return np.zeros(n, dtype=bool)
    inside = np.all((centers[None, :, :] > box_min[:, None, :]) & (centers[None, :, :] < box_max[:, None, :]), axis=2)
    np.fill_diagonal(inside, False)
    return inside.any(axis=1)


def union_runs(group: np.ndarray, k0: np.ndarray, k1: np.ndarray, j0: np.ndarray, j1: np.ndarray, *, grid_h: int,
               grid_w: int) -> tuple[np.ndarray, np.ndarray]:
    """The union of inclusive rectangles [j0, j1] x [k0, k1] (rows j, columns k) on one grid_h x grid_w grid per
    group, as sorted disjoint runs of cells within a row: run i covers the flat cells start[i] ... start[i] +
    length[i] - 1, flat cell (group * grid_h + row) * grid_w + column. Each rectangle is cut into its row segments;
    the segments, sorted by their first cell, are merged where they overlap (a running maximum of their last cells),
    so the work is per row segment (a few per rectangle), not per cell."""
    it = np.int32 if (int(group.max()) + 1 if len(group) else 0) * grid_h * grid_w < 2**31 else np.int64
    height = (j1 - j0 + 1).astype(np.int64)
    before = np.cumsum(height) - height  # segments of the rectangles before this one
    # Segment q of a rectangle starts at cell (group * grid_h + j0 + q) * grid_w + k0 and spans k1 - k0 more cells.
    # Packed as first cell << bits | span in one int64 (one sort, no argsort), segment s = before + q of them all:
    # a per-rectangle term, repeated, plus s * grid_w << bits.
    bits = int(grid_w).bit_length()
    base = (group.astype(np.int64) * grid_h + j0) * grid_w + k0 - before * grid_w
    packed = np.repeat((base << bits) + (k1 - k0), height) + (np.arange(int(height.sum()), dtype=np.int64) * grid_w
                                                              << bits)
    packed.sort()
    first = (packed >> bits).astype(it)
    last = first + (packed & ((1 << bits) - 1)).astype(it)
    reach = np.maximum.accumulate(last)  # the furthest cell covered by this segment or any before it
    new = np.empty(len(first), dtype=bool)
    new[:1] = True
    # A gap before this segment starts a new run; rows never merge (a row's segments end before the next row's
    # first cell), so a run stays in one row of one group.
    new[1:] = first[1:] > reach[:-1]
    starts = np.flatnonzero(new)
    run_last = reach[np.append(starts[1:] - 1, len(first) - 1)] if len(starts) else reach[:0]
    return first[starts], run_last - first[starts] + 1


def expand_runs(value: np.ndarray, length: np.ndarray) -> np.ndarray:
    """value[i], value[i] + 1, ..., value[i] + length[i] - 1 for each run i, concatenated (a run's cells)."""
    before = np.cumsum(length, dtype=value.dtype) - length
    total = int(before[-1] + length[-1]) if len(length) else 0
    return np.arange(total, dtype=value.dtype) + np.repeat(value - before, length)


class _BoxScene:
    """Boxes as one triangle mesh in an Open3D ``RaycastingScene``; ``ids`` are their node indices."""

    def __init__(self, box_min: np.ndarray, box_max: np.ndarray, ids: np.ndarray, max_range_m: float | None) -> None:
        n = len(box_min)
        verts = box_corners(box_min, box_max).reshape(-1, 3).astype(np.float32)
        tris = (_BOX_TRIANGLES[None, :, :] + (8 * np.arange(n, dtype=np.uint32))[:, None, None]).reshape(-1, 3)
        self.scene = o3d.t.geometry.RaycastingScene()
        # Tensor(...) copies: the scene must not keep pointers into these temporaries.
        self.scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))  # type: ignore[call-overload]
        # Node of each triangle (12 a box), and -1 in a last slot for a miss or a hit out of range.
        self._node_of = np.append(np.repeat(np.asarray(ids, np.int32), len(_BOX_TRIANGLES)), np.int32(-1))
        # t_hit is inf for a miss: compare with the largest float32 when there is no range limit.
        self._max_range = max_range_m if max_range_m is not None else float(np.finfo(np.float32).max)

    def first_node(self, rays: np.ndarray) -> np.ndarray:
        """(M, 6) float32 rays -> node index of each ray's first hit within range, -1 for none (int32)."""
        out = self.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32)))
        prim = out["primitive_ids"].numpy()
        return self._node_of[np.where(out["t_hit"].numpy() <= self._max_range, prim, len(self._node_of) - 1)]


class VisibilityModel:
    """Vis(v, i) for many candidate views against the current node boxes (rebuild when the graph changes)."""

    min_block_candidates = 1024  # fewer candidates a thread would cost more in thread start-up than they save

    def __init__(
        self,
        box_min: np.ndarray,
        box_max: np.ndarray,
        *,
        intrinsics: PinholeIntrinsics,
        camera_height_m: float,
        camera_pitch_rad: float,
        stride_px: int,
        max_range_m: float | None,
        enclosing_boxes_occlude: bool = False,
        centers: np.ndarray | None = None,
        chunk_rays: int = 1_000_000,
        threads: int = DEFAULT_THREADS,
    ) -> None:
        self.box_min = np.asarray(box_min, float).reshape(-1, 3)
        self.box_max = np.asarray(box_max, float).reshape(-1, 3)
        self.n_nodes = len(self.box_min)
        self.intr = intrinsics
        self.height_m = camera_height_m
        self.pitch_rad = camera_pitch_rad
        self.max_range_m = max_range_m
        self.chunk_rays = chunk_rays
        self.threads = max(1, threads)
        s0 = stride_px // 2
        self.us = np.arange(s0, intrinsics.width, stride_px, dtype=float)
        self.vs = np.arange(s0, intrinsics.height, stride_px, dtype=float)
        self.stride_px, self.s0 = stride_px, s0
        self.n_rays = len(self.us) * len(self.vs)  # |R(v)|
        uu, vv = np.meshgrid(self.us, self.vs)  # (gh, gw)
        d = np.stack([(uu + 0.5 - intrinsics.cx) / intrinsics.fx, (vv + 0.5 - intrinsics.cy) / intrinsics.fy,
                      np.ones_like(uu)], axis=-1)
        self.ray_cam = d / np.linalg.norm(d, axis=-1, keepdims=True)  # unit directions, camera frame
        # camera_rotations(yaw) = Rz(yaw) · camera_rotations(0): the ray directions at yaw 0, in world axes, need only
        # a rotation about z per candidate (two products a ray instead of a 3x3 product).
        ray_yaw0 = self.ray_cam @ camera_rotations(np.zeros(1), camera_pitch_rad)[0].T
        self._ray_yaw0 = ray_yaw0.astype(np.float32)
        # The largest azimuth of a ray from the camera's heading. Not half the horizontal FOV: with the camera
        # pitched, the rays at the image's lower (or upper) corners point further sideways than its edge rows.
        self._half_azimuth = float(np.abs(np.arctan2(ray_yaw0[..., 1], ray_yaw0[..., 0])).max())
        self.centers = (0.5 * (self.box_min + self.box_max)) if centers is None else np.asarray(centers, float)
        if self.n_nodes and not enclosing_boxes_occlude:
            self.enclosing = enclosing_mask(self.box_min, self.box_max, self.centers)
        else:
            self.enclosing = np.zeros(self.n_nodes, dtype=bool)
        self._occ_ids = np.flatnonzero(~self.enclosing)
        self._enc_ids = np.flatnonzero(self.enclosing)
        self._scene_occ = _BoxScene(self.box_min[self._occ_ids], self.box_max[self._occ_ids], self._occ_ids,
                                    max_range_m) if len(self._occ_ids) else None
        self._scene_enc = _BoxScene(self.box_min[self._enc_ids], self.box_max[self._enc_ids], self._enc_ids,
                                    max_range_m) if len(self._enc_ids) else None
        self._radius = 0.5 * np.linalg.norm(self.box_max - self.box_min, axis=1)
        self._bounds = np.ascontiguousarray(np.stack([self.box_min.T, self.box_max.T]))  # (lo, hi) x (x, y, z) x N
        self._tree = cKDTree(self.centers[:, :2]) if self.n_nodes else None
        self._centers_xy = np.ascontiguousarray(self.centers[:, :2].T)  # (2, N)
        self.last_rays_cast = 0

    def _pairs(self, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(candidate, node) pairs that can possibly be seen: in range and in the horizontal field of view.
        Candidates come in runs sharing one xy (several headings): the range test runs once per run."""
        assert self._tree is not None
        n_c = len(xy)
        start = np.flatnonzero(np.concatenate([[True], np.any(xy[1:] != xy[:-1], axis=1)]))
        run_len = np.diff(np.append(start, n_c))
        reach = (self.max_range_m if self.max_range_m is not None else 1e6) + float(self._radius.max())
        mat = cKDTree(xy[start]).sparse_distance_matrix(self._tree, reach, output_type="ndarray")
        r, n = mat["i"].astype(np.int64), mat["j"].astype(np.int64)
        if len(r) == 0:
            return r, n
        # (x, y) rows gathered with np.take (much cheaper than fancy-indexing (P, 2) rows or a last axis).
        dxy = np.take(self._centers_xy, n, axis=1) - np.take(np.ascontiguousarray(xy[start].T), r, axis=1)
        dist = np.hypot(dxy[0], dxy[1])
        rad = self._radius[n]
        if self.max_range_m is not None:
            keep = np.flatnonzero(dist - rad <= self.max_range_m)
            r, n, dxy, dist, rad = r[keep], n[keep], np.take(dxy, keep, axis=1), dist[keep], rad[keep]
        # In the field of view: the angle between the heading and the bearing to the centre is at most the rays'
        # largest azimuth plus the box's angular radius, i.e. cos(bearing - yaw) >= cos(width) (a width of pi or
        # more: always).
        half = np.arcsin(np.clip(rad / np.maximum(dist, 1e-9), 0.0, 1.0))
        width = self._half_azimuth + half + 1e-6
        inv = 1.0 / np.maximum(dist, 1e-300)
        cos_w = np.where((dist <= rad) | (width >= math.pi), -2.0, np.cos(np.minimum(width, math.pi)) - 1e-12)
        # Each (run, node) pair against its run's candidates start, start + 1, ..., as a (pair, L) array, L the
        # longest run (the lattice's headings): per-run tables of cos/sin(yaw), padded and masked, gathered by row.
        L = int(run_len.max())
        j = np.arange(L)
        slot = np.minimum(start[:, None] + j, n_c - 1)  # (run, L) candidate, clamped in the padding
        cos_tab, sin_tab, valid = np.cos(yaw)[slot], np.sin(yaw)[slot], j < run_len[:, None]
        ok = ((dxy[0] * inv)[:, None] * np.take(cos_tab, r, axis=0) + (dxy[1] * inv)[:, None] * np.take(
            sin_tab, r, axis=0) >= cos_w[:, None]) & np.take(valid, r, axis=0)
        idx = np.flatnonzero(ok)
        pair, k = np.divmod(idx, L)
        return start[r[pair]] + k, n[pair]

    def _rectangles(self, xy: np.ndarray, yaw: np.ndarray, pc: np.ndarray, pn: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per (candidate, node) pair, the inclusive lattice rectangle [k0, k1] x [j0, j1] (columns, rows) that
        bounds the box's projected corners; pairs whose box is behind the camera or off the image are dropped.
        Returns (pair index, k0, k1, j0, j1). In chunks of pairs whose 8 x chunk temporaries stay in cache (a
        third faster than one pass over all pairs)."""
        starts = range(0, max(len(pc), 1), _PAIR_CHUNK)
        parts = [self._project(xy, yaw, pc[s : s + _PAIR_CHUNK], pn[s : s + _PAIR_CHUNK]) for s in starts]
        for s, part in zip(starts, parts, strict=True):
            part[0] += s
        return tuple(np.concatenate(col) for col in zip(*parts, strict=True))

    def _project(self, xy: np.ndarray, yaw: np.ndarray, pc: np.ndarray, pn: np.ndarray) -> list[np.ndarray]:
        """``_rectangles`` for one chunk of pairs: [pair index, k0, k1, j0, j1]."""
        # Camera frame of a point p: R0^T Rz(-yaw) (p - t), R0 the yaw-0 rotation (x0 = (0, -1, 0),
        # y0 = (-sp, 0, -cp), z0 = (cp, 0, -sp)); corner k takes hi on axis b where bit b of k is set (``box_corners``).
        cos_c, sin_c = np.cos(yaw)[pc], np.sin(yaw)[pc]
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        # Box bounds minus the camera position, (lo, hi) x (x, y, z) x P: one np.take along the last axis of the
        # (2, 3, N) bounds (contiguous per axis; much cheaper than gathering (P, 3) rows).
        cam = np.take(np.stack([xy[:, 0], xy[:, 1], np.full(len(xy), self.height_m)]), pc, axis=1)
        d = np.take(self._bounds, pn, axis=2) - cam
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]  # (2, P) each
        xr = (cos_c * dx[:, None] + sin_c * dy[None, :]).reshape(4, 1, -1)  # (x bit, y bit) -> (4, 1, P)
        yr = (cos_c * dy[None, :] - sin_c * dx[:, None]).reshape(4, 1, -1)
        z = cp * xr - sp * dz[None]  # (4, 2, P): cam z
        zmin, zmax = z.reshape(8, -1).min(axis=0), z.reshape(8, -1).max(axis=0)
        v = -sp * xr - cp * dz[None]  # cam y
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.divide(1.0, z, out=z)  # in place (as v below): fewer 8 x P temporaries
            u = np.multiply(self.intr.fx * -yr, inv_z).reshape(8, -1)
            v *= self.intr.fy
            v *= inv_z
        v = v.reshape(8, -1)
        all_front, any_front = zmin > 1e-6, zmax > 1e-6
        gw, gh = len(self.us), len(self.vs)
        # Rectangles widened by a hair (more rays cast, never fewer: an extra ray only costs time).
        eps = 1e-6
        off_u, off_v = self.intr.cx - 0.5 - self.s0 - eps, self.intr.cy - 0.5 - self.s0 - eps
        big = float(max(gw, gh) + 1) * self.stride_px
        umin = np.where(all_front, u.min(axis=0) + off_u, -big)
        vmin = np.where(all_front, v.min(axis=0) + off_v, -big)
        umax = np.where(all_front, u.max(axis=0) + off_u + 2 * eps, big)
        vmax = np.where(all_front, v.max(axis=0) + off_v + 2 * eps, big)
        inv_s = 1.0 / self.stride_px
        k0 = np.ceil(np.clip(umin * inv_s, 0.0, gw)).astype(np.int32)
        k1 = np.floor(np.clip(umax * inv_s, -1.0, gw - 1)).astype(np.int32)
        j0 = np.ceil(np.clip(vmin * inv_s, 0.0, gh)).astype(np.int32)
        j1 = np.floor(np.clip(vmax * inv_s, -1.0, gh - 1)).astype(np.int32)
        ok = np.flatnonzero(any_front & (k0 <= k1) & (j0 <= j1))
        return [ok, k0[ok], k1[ok], j0[ok], j1[ok]]

    def compute(self, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Vis matrix (N_candidates, N_nodes) float32 for cameras at base poses (xy (N, 2), yaw (N,))."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        yaw = np.asarray(yaw, float).reshape(-1)
        n_c = len(xy)
        vis = np.zeros((n_c, self.n_nodes), dtype=np.float32)
        self.last_rays_cast = 0
        if n_c == 0 or self.n_nodes == 0:
            return vis
        # Candidates in blocks (whole runs of one xy), one a thread: a candidate's row of Vis depends on nothing
        # else. numpy releases the GIL in its array loops, so the blocks' numpy work runs on both cores; Open3D's
        # cast holds the GIL (the casts take turns, each on all cores). Two threads: 10% faster with both cores
        # free, 5% slower with both busy with other jobs (docs/planner.md). Small sets stay on one thread.
        run_start = np.flatnonzero(np.concatenate([[True], np.any(xy[1:] != xy[:-1], axis=1)]))
        n_blocks = max(1, min(self.threads, len(run_start), n_c // self.min_block_candidates))
        cut = run_start[np.minimum(np.searchsorted(run_start, np.arange(1, n_blocks) * n_c / n_blocks),
                                   len(run_start) - 1)]
        edges = np.unique(np.concatenate([[0], cut, [n_c]])).astype(int)
        blocks = [(xy[a:b], yaw[a:b], vis[a:b]) for a, b in itertools.pairwise(edges)]
        if len(blocks) == 1:
            self.last_rays_cast = self._compute_block(*blocks[0])
        else:
            with ThreadPoolExecutor(len(blocks)) as pool:
                self.last_rays_cast = sum(pool.map(lambda blk: self._compute_block(*blk), blocks))
        return vis

    def _compute_block(self, xy: np.ndarray, yaw: np.ndarray, vis: np.ndarray) -> int:
        """Fill the rows ``vis`` (zeros on entry) for the candidates xy, yaw; returns the number of rays cast."""
        n_c = len(xy)
        n_cast = 0
        pc, pn = self._pairs(xy, yaw)
        ok, k0, k1, j0, j1 = self._rectangles(xy, yaw, pc, pn)
        if len(ok) == 0:
            return 0
        pc = pc[ok]
        # Candidates with some rectangle, numbered 0, 1, ... (their "group"); cells of the union of each one's
        # rectangles as runs along lattice rows, sorted (group, cell).
        has = np.zeros(n_c, dtype=bool)
        has[pc] = True
        cands = np.flatnonzero(has)
        gw, gh = len(self.us), len(self.vs)
        n_cells = gh * gw
        run_start, run_len = union_runs((np.cumsum(has) - 1)[pc], k0, k1, j0, j1, grid_h=gh, grid_w=gw)
        run_group = run_start // n_cells
        run_cell = run_start - run_group * n_cells
        # A ray's world direction: its yaw-0 direction rotated about z, looked up per (distinct yaw, cell) when that
        # table is smaller than the rays (float32 products either way, as cast). A ray's six float32 are written as
        # two native items (``_RAY``: ox oy as one int64, oz dx dy dz as one complex128): numpy's 8- and 16-byte
        # gathers are several times faster than moving 12- or 24-byte rows.
        uyaw, yaw_idx = np.unique(yaw[cands], return_inverse=True)
        yaw_idx = yaw_idx.astype(run_start.dtype)
        cos_yaw, sin_yaw = np.cos(uyaw).astype(np.float32), np.sin(uyaw).astype(np.float32)
        d0 = self._ray_yaw0.reshape(-1, 3)
        oxy = np.ascontiguousarray(xy[cands], dtype=np.float32).view(np.int64).reshape(-1)  # (ox, oy) per group
        oz = np.float32(self.height_m)
        n_total = int(run_len.sum())
        table = None  # (oz, dx, dy, dz) per (yaw, cell), as complex128
        if len(uyaw) * n_cells <= n_total:
            t32 = np.empty((len(uyaw), n_cells, 4), np.float32)
            t32[..., 0] = oz
            t32[..., 1] = cos_yaw[:, None] * d0[:, 0] - sin_yaw[:, None] * d0[:, 1]
            t32[..., 2] = sin_yaw[:, None] * d0[:, 0] + cos_yaw[:, None] * d0[:, 1]
            t32[..., 3] = d0[:, 2]
            table = t32.view(np.complex128).reshape(-1)
        # A ray's key: candidate * (N_nodes + 1) + 1 + node, a miss (node -1) in its candidate's slot 0: every ray
        # keeps its key (no filtering pass); the misses' slots are dropped after counting.
        stride = self.n_nodes + 1
        key_type = np.int32 if n_c * stride < 2**31 else np.int64
        run_key = cands[run_group].astype(key_type) * key_type(stride) + key_type(1)
        # Chunks of whole runs, about chunk_rays rays each (memory).
        cut = np.searchsorted(np.cumsum(run_len), np.arange(self.chunk_rays, n_total, self.chunk_rays))
        bounds = np.unique(np.concatenate([[0], cut, [len(run_len)]]))
        keys = []
        for a, b in itertools.pairwise(bounds):
            length, group = run_len[a:b], run_group[a:b]
            rays = np.empty((int(length.sum()), 6), np.float32)  # Open3D's layout: origin, direction
            ray = rays.view(_RAY).reshape(-1)
            ray["o"] = np.repeat(oxy[group], length)
            if table is not None:
                ray["d"] = np.take(table, expand_runs(yaw_idx[group] * n_cells + run_cell[a:b], length))
            else:
                d = d0[expand_runs(run_cell[a:b], length)]
                yi = np.repeat(yaw_idx[group], length)
                cy, sy = cos_yaw[yi], sin_yaw[yi]
                rays[:, 2] = oz
                rays[:, 3] = cy * d[:, 0] - sy * d[:, 1]
                rays[:, 4] = sy * d[:, 0] + cy * d[:, 1]
                rays[:, 5] = d[:, 2]
            node = self._cast(rays)
            keys.append(np.repeat(run_key[a:b], length) + node.astype(key_type, copy=False))
            n_cast += len(rays)
        # Vis = hits per (candidate, node) / |R(v)|, written only where there are hits (sorted keys, run lengths).
        key = np.sort(np.concatenate(keys))
        first = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
        n_hits = np.diff(np.append(first, len(key)))
        cand, slot = np.divmod(key[first], key_type(stride))
        hit = slot > 0
        vis.reshape(-1)[cand[hit] * self.n_nodes + (slot[hit] - 1)] = n_hits[hit] / self.n_rays
        return n_cast

    def _cast(self, rays: np.ndarray) -> np.ndarray:
        """Node index of each ray's first hit (-1 for none), honouring range and the enclosing-box rule."""
        node = np.full(len(rays), -1, dtype=np.int32)
        if self._scene_occ is not None:
            node = self._scene_occ.first_node(rays)
        if self._scene_enc is not None:
            rest = np.flatnonzero(node < 0)
            if len(rest):
                # Rows gathered as native items (``_RAY``), not as 24-byte rows.
                node[rest] = self._scene_enc.first_node(np.take(rays.view(_RAY).reshape(-1), rest).view(
                    np.float32).reshape(-1, 6))
        return node
