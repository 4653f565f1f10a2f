"""Node visibility Vis(v, i) by 3D ray casting (paper: Node Visibility, eq. visibility-score).

For each candidate camera, rays R(v) go through the image plane subsampled with a fixed pixel stride (the camera
intrinsics); each ray keeps only its first intersected node box (occlusion), and Vis(v, i) is the fraction of the
|R(v)| rays whose first hit is node i. Boxes are triangle meshes in Open3D's ``RaycastingScene`` (Embree).

Exactness-preserving shortcuts, all vectorised (no per-ray Python loop):
- a (candidate, node) pair is skipped when the node's box is out of range or outside the horizontal field of view;
- of a candidate's lattice of rays, only those inside the image rectangle that bounds some surviving box's
  projected corners are cast (``union_cells``): a ray outside every such rectangle cannot hit any box. |R(v)| still
  counts the whole lattice.
- a ray's world direction is its direction at yaw 0 rotated about z (cameras differ only by yaw and position),
  tabulated per distinct yaw when there are few (the lattice's headings);
- candidates in runs sharing one xy (one lattice point, several headings) share one range query;
- Vis is written only where some ray hit (sorted hit keys), not through a dense count array.
Deviation (``enclosing_boxes_occlude=False``, the default): a box that contains another node's centre (a shelf
around its objects) does not occlude; it is visible through rays that hit no other box. The paper's rule
(every box occludes) is ``enclosing_boxes_occlude=True``.
"""

from __future__ import annotations

import math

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
_V12 = np.dtype((np.void, 12))  # three float32 as one item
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


def union_cells(group: np.ndarray, k0: np.ndarray, k1: np.ndarray, j0: np.ndarray, j1: np.ndarray, *, n_groups: int,
                grid_h: int, grid_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Cells (group, row * grid_w + column) of the union of inclusive rectangles [j0, j1] x [k0, k1] on one
    grid_h x grid_w grid per group, sorted (group, cell). Every rectangle's cells are enumerated and marked on one
    boolean grid: cheaper than a difference array over every group's whole grid when the rectangles cover a small
    part of it. int32 indices while the grids fit."""
    n_cells = grid_h * grid_w
    it = np.int32 if n_groups * n_cells < 2**31 else np.int64
    k0, j0 = k0.astype(it), j0.astype(it)
    width = k1.astype(it) - k0 + 1
    area = width * (j1.astype(it) - j0 + 1)
    end = np.cumsum(area, dtype=np.int64)
    ot = it if (int(end[-1]) if len(end) else 0) < 2**31 else np.int64  # enumerated cells
    rect = np.repeat(np.arange(len(area), dtype=it), area)
    offset = np.arange(len(rect), dtype=ot) - (end - area).astype(ot)[rect]
    base = (group.astype(it) * grid_h + j0) * grid_w + k0  # each rectangle's first cell
    row, col = np.divmod(offset, width[rect])
    flat = base[rect] + row * it(grid_w) + col
    mask = np.zeros(n_groups * n_cells, dtype=bool)
    mask[flat] = True
    cell = np.flatnonzero(mask).astype(it)
    g, rest = np.divmod(cell, it(n_cells))
    return g, rest


class _BoxScene:
    def __init__(self, box_min: np.ndarray, box_max: np.ndarray) -> None:
        n = len(box_min)
        verts = box_corners(box_min, box_max).reshape(-1, 3).astype(np.float32)
        tris = (_BOX_TRIANGLES[None, :, :] + (8 * np.arange(n, dtype=np.uint32))[:, None, None]).reshape(-1, 3)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))

    def first_hit(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) rays -> (box index, hit distance: inf where the ray hits nothing, its box index then invalid)."""
        out = self.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32)))
        return out["primitive_ids"].numpy() // 12, out["t_hit"].numpy()


class VisibilityModel:
    """Vis(v, i) for many candidate views against the current node boxes (rebuild when the graph changes)."""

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
    ) -> None:
        self.box_min = np.asarray(box_min, float).reshape(-1, 3)
        self.box_max = np.asarray(box_max, float).reshape(-1, 3)
        self.n_nodes = len(self.box_min)
        self.intr = intrinsics
        self.height_m = camera_height_m
        self.pitch_rad = camera_pitch_rad
        self.max_range_m = max_range_m
        self.chunk_rays = chunk_rays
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
        self._ray_yaw0 = (self.ray_cam @ camera_rotations(np.zeros(1), camera_pitch_rad)[0].T).astype(np.float32)
        self.centers = (0.5 * (self.box_min + self.box_max)) if centers is None else np.asarray(centers, float)
        if self.n_nodes and not enclosing_boxes_occlude:
            self.enclosing = enclosing_mask(self.box_min, self.box_max, self.centers)
        else:
            self.enclosing = np.zeros(self.n_nodes, dtype=bool)
        self._occ_ids = np.flatnonzero(~self.enclosing)
        self._enc_ids = np.flatnonzero(self.enclosing)
        self._scene_occ = _BoxScene(self.box_min[self._occ_ids], self.box_max[self._occ_ids]) if len(
            self._occ_ids) else None
        self._scene_enc = _BoxScene(self.box_min[self._enc_ids], self.box_max[self._enc_ids]) if len(
            self._enc_ids) else None
        self._radius = 0.5 * np.linalg.norm(self.box_max - self.box_min, axis=1)
        self._tree = cKDTree(self.centers[:, :2]) if self.n_nodes else None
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
        dxy = self.centers[n, :2] - xy[start[r]]
        dist = np.hypot(dxy[:, 0], dxy[:, 1])
        rad = self._radius[n]
        near = dist <= rad
        keep = dist - rad <= self.max_range_m if self.max_range_m is not None else np.ones(len(r), dtype=bool)
        r, n, dxy, dist, rad, near = r[keep], n[keep], dxy[keep], dist[keep], rad[keep], near[keep]
        # In the field of view: the angle between the heading and the bearing to the centre is at most half the FOV
        # plus the box's angular radius, i.e. cos(bearing - yaw) >= cos(width) (a width of pi or more: always).
        half = np.arcsin(np.clip(rad / np.maximum(dist, 1e-9), 0.0, 1.0))
        width = 0.5 * self.intr.fov_x_rad + half + 1e-6
        inv = 1.0 / np.maximum(dist, 1e-300)
        ux, uy = dxy[:, 0] * inv, dxy[:, 1] * inv
        cos_w = np.where(near | (width >= math.pi), -2.0, np.cos(np.minimum(width, math.pi)) - 1e-12)
        # Expand every (run, node) pair to the run's candidates.
        rep = run_len[r]
        idx = np.repeat(np.arange(len(r)), rep)
        first = np.cumsum(rep) - rep
        c = start[r][idx] + (np.arange(len(idx)) - first[idx])
        ok = ux[idx] * np.cos(yaw)[c] + uy[idx] * np.sin(yaw)[c] >= cos_w[idx]
        return c[ok], n[idx[ok]]

    def compute(self, xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """Vis matrix (N_candidates, N_nodes) float32 for cameras at base poses (xy (N, 2), yaw (N,))."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        yaw = np.asarray(yaw, float).reshape(-1)
        n_c = len(xy)
        vis = np.zeros((n_c, self.n_nodes), dtype=np.float32)
        self.last_rays_cast = 0
        if n_c == 0 or self.n_nodes == 0:
            return vis
        pc, pn = self._pairs(xy, yaw)
        if len(pc) == 0:
            return vis
        # Project the 8 corners of each pair's box; the bounding rectangle bounds the box's image. Camera frame of a
        # point p: R0^T Rz(-yaw) (p - t), R0 the yaw-0 rotation (x0 = (0, -1, 0), y0 = (-sp, 0, -cp),
        # z0 = (cp, 0, -sp)); corner k takes hi on axis b where bit b of k is set (``box_corners``).
        cos_c, sin_c = np.cos(yaw)[pc], np.sin(yaw)[pc]
        cp, sp = math.cos(self.pitch_rad), math.sin(self.pitch_rad)
        lo, hi = self.box_min[pn], self.box_max[pn]
        dx = np.stack([lo[:, 0] - xy[pc, 0], hi[:, 0] - xy[pc, 0]])  # (2, P)
        dy = np.stack([lo[:, 1] - xy[pc, 1], hi[:, 1] - xy[pc, 1]])
        dz = np.stack([lo[:, 2] - self.height_m, hi[:, 2] - self.height_m])
        xr = (cos_c * dx[:, None] + sin_c * dy[None, :]).reshape(4, 1, -1)  # (x bit, y bit) -> (4, 1, P)
        yr = (cos_c * dy[None, :] - sin_c * dx[:, None]).reshape(4, 1, -1)
        z = cp * xr - sp * dz[None]  # (4, 2, P): cam z
        cam_y = -sp * xr - cp * dz[None]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = 1.0 / z
            u = (self.intr.fx * -yr) * inv_z
            v = (self.intr.fy * cam_y) * inv_z
        z, u, v = z.reshape(8, -1), u.reshape(8, -1), v.reshape(8, -1)
        zmin, zmax = z.min(axis=0), z.max(axis=0)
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
        ok = any_front & (k0 <= k1) & (j0 <= j1)
        pc, k0, k1, j0, j1 = pc[ok], k0[ok], k1[ok], j0[ok], j1[ok]
        if len(pc) == 0:
            return vis
        has = np.zeros(n_c, dtype=bool)
        has[pc] = True
        cands = np.flatnonzero(has)
        local = (np.cumsum(has) - 1)[pc]
        ci, cell = union_cells(local, k0, k1, j0, j1, n_groups=len(cands), grid_h=gh, grid_w=gw)
        # Rays in (candidate, cell) order. World directions: the yaw-0 direction rotated about z, computed once per
        # (distinct yaw, cell) when that is fewer than the rays (float32 products either way, as cast). Rows of three
        # float32 are moved as one 12-byte item (``_V12``): much faster than fancy-indexing (n, 3) rows.
        n_cells = gh * gw
        uyaw, yaw_idx = np.unique(yaw[cands], return_inverse=True)
        yaw_idx = yaw_idx.astype(ci.dtype)
        cos_yaw, sin_yaw = np.cos(uyaw).astype(np.float32), np.sin(uyaw).astype(np.float32)
        d0 = self._ray_yaw0.reshape(-1, 3)
        origins = np.concatenate([xy[cands], np.full((len(cands), 1), self.height_m)], axis=1).astype(np.float32)
        origins_v = origins.view(_V12).reshape(-1)
        table_v = None
        if len(uyaw) * n_cells <= len(ci):
            table = np.empty((len(uyaw), n_cells, 3), np.float32)
            table[..., 0] = cos_yaw[:, None] * d0[:, 0] - sin_yaw[:, None] * d0[:, 1]
            table[..., 1] = sin_yaw[:, None] * d0[:, 0] + cos_yaw[:, None] * d0[:, 1]
            table[..., 2] = d0[:, 2]
            table_v = table.reshape(-1, 3).view(_V12).reshape(-1)
        keys = []
        key_type = np.int32 if n_c * self.n_nodes < 2**31 else np.int64
        for s in range(0, len(ci), self.chunk_rays):
            c_loc, cell_s = ci[s : s + self.chunk_rays], cell[s : s + self.chunk_rays]
            rays = np.empty((len(c_loc), 6), np.float32)  # Open3D's layout: origin, direction
            rays_v = rays.view(_V12)  # (M, 2): origin, direction
            group_start = np.flatnonzero(np.concatenate([[True], c_loc[1:] != c_loc[:-1]]))
            run = np.diff(np.append(group_start, len(c_loc)))
            rays_v[:, 0] = np.repeat(origins_v[c_loc[group_start]], run)  # c_loc is sorted
            yi = yaw_idx[c_loc]
            if table_v is not None:
                rays_v[:, 1] = np.take(table_v, yi * n_cells + cell_s)
            else:
                d = d0[cell_s]
                cy, sy = cos_yaw[yi], sin_yaw[yi]
                rays[:, 3] = cy * d[:, 0] - sy * d[:, 1]
                rays[:, 4] = sy * d[:, 0] + cy * d[:, 1]
                rays[:, 5] = d[:, 2]
            node = self._cast(rays)
            hit = np.flatnonzero(node >= 0)
            keys.append((cands[c_loc[hit]] * self.n_nodes + node[hit]).astype(key_type))
            self.last_rays_cast += len(rays)
        # Vis = hits per (candidate, node) / |R(v)|, written only where there are hits (sorted keys, run lengths).
        key = np.sort(np.concatenate(keys))
        if len(key):
            first = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
            n_hits = np.diff(np.append(first, len(key)))
            vis.reshape(-1)[key[first]] = n_hits / self.n_rays
        return vis

    def _cast(self, rays: np.ndarray) -> np.ndarray:
        """Node index of each ray's first hit (-1 for none), honouring range and the enclosing-box rule."""
        node = np.full(len(rays), -1, dtype=np.int64)
        # t_hit is inf for a miss: compare with the largest float32 when there is no range limit.
        max_range = self.max_range_m if self.max_range_m is not None else float(np.finfo(np.float32).max)
        if self._scene_occ is not None:
            box, t_hit = self._scene_occ.first_hit(rays)
            hit = np.flatnonzero(t_hit <= max_range)
            node[hit] = self._occ_ids[box[hit]]
        if self._scene_enc is not None:
            rest = np.flatnonzero(node < 0)
            if len(rest):
                box, t_hit = self._scene_enc.first_hit(rays[rest])
                hit = np.flatnonzero(t_hit <= max_range)
                node[rest[hit]] = self._enc_ids[box[hit]]
        return node
