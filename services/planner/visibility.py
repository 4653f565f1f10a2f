"""Node visibility Vis(v, i) by 3D ray casting (paper: Node Visibility, eq. visibility-score).

For each candidate camera, rays R(v) go through the image plane subsampled with a fixed pixel stride (the camera
intrinsics); each ray keeps only its first intersected node box (occlusion), and Vis(v, i) is the fraction of the
|R(v)| rays whose first hit is node i. Boxes are triangle meshes in Open3D's ``RaycastingScene`` (Embree).

Exactness-preserving shortcuts, all vectorised (no per-ray Python loop):
- a (candidate, node) pair is skipped when the node's box is out of range or outside the horizontal field of view;
- of a candidate's lattice of rays, only those inside the image rectangle that bounds some surviving box's
  projected corners are cast (``union_cells``): a ray outside every such rectangle cannot hit any box. |R(v)| still
  counts the whole lattice.
- a ray's world direction is its direction at yaw 0 rotated about z (cameras differ only by yaw and position).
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
                grid_h: int, grid_w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells (group, row, column) of the union of inclusive rectangles [j0, j1] x [k0, k1] on one grid_h x grid_w grid
    per group, sorted (group, row, column). Every rectangle's cells are enumerated and marked on one boolean grid:
    cheaper than a difference array over every group's whole grid when the rectangles cover a small part of it."""
    width = k1 - k0 + 1
    area = width * (j1 - j0 + 1)
    rect = np.repeat(np.arange(len(area)), area)
    offset = np.arange(len(rect)) - (np.cumsum(area) - area)[rect]
    w = width[rect]
    flat = (group[rect] * grid_h + j0[rect] + offset // w) * grid_w + k0[rect] + offset % w
    mask = np.zeros(n_groups * grid_h * grid_w, dtype=bool)
    mask[flat] = True
    cell = np.flatnonzero(mask)
    g, rest = np.divmod(cell, grid_h * grid_w)
    row, col = np.divmod(rest, grid_w)
    return g, row, col


class _BoxScene:
    def __init__(self, box_min: np.ndarray, box_max: np.ndarray) -> None:
        n = len(box_min)
        verts = box_corners(box_min, box_max).reshape(-1, 3).astype(np.float32)
        tris = (_BOX_TRIANGLES[None, :, :] + (8 * np.arange(n, dtype=np.uint32))[:, None, None]).reshape(-1, 3)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))

    def first_hit(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(M, 6) rays -> (box index or -1, hit distance) per ray."""
        out = self.scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, dtype=np.float32)))
        t_hit = out["t_hit"].numpy()
        prim = out["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t_hit)
        box = np.where(hit, prim // 12, -1)
        return box, t_hit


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
        """(candidate, node) pairs that can possibly be seen: in range and in the horizontal field of view."""
        assert self._tree is not None
        reach = (self.max_range_m if self.max_range_m is not None else 1e6) + float(self._radius.max())
        mat = cKDTree(xy).sparse_distance_matrix(self._tree, reach, output_type="ndarray")
        c, n = mat["i"].astype(np.int64), mat["j"].astype(np.int64)
        if len(c) == 0:
            return c, n
        dxy = self.centers[n, :2] - xy[c]
        dist = np.hypot(dxy[:, 0], dxy[:, 1])
        near = dist <= self._radius[n]
        if self.max_range_m is not None:
            near_ok = dist - self._radius[n] <= self.max_range_m
        else:
            near_ok = np.ones(len(c), dtype=bool)
        ang = np.abs((np.arctan2(dxy[:, 1], dxy[:, 0]) - yaw[c] + math.pi) % (2 * math.pi) - math.pi)
        half = np.arcsin(np.clip(self._radius[n] / np.maximum(dist, 1e-9), 0.0, 1.0))
        keep = near_ok & (near | (ang <= 0.5 * self.intr.fov_x_rad + half + 1e-6))
        return c[keep], n[keep]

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
        R = camera_rotations(yaw, self.pitch_rad)  # (N, 3, 3)
        t = np.concatenate([xy, np.full((n_c, 1), self.height_m)], axis=1)  # camera centres
        # Project the 8 corners of each pair's box; the bounding rectangle bounds the box's image.
        corners = box_corners(self.box_min[pn], self.box_max[pn])  # (P, 8, 3)
        cam = np.matmul(corners - t[pc][:, None, :], R[pc])  # rows (p - t)^T R = (R^T (p - t))^T, per corner
        z = cam[..., 2]
        in_front = z > 1e-6
        any_front = in_front.any(axis=1)
        all_front = in_front.all(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.intr.fx * cam[..., 0] / z + self.intr.cx - 0.5
            v = self.intr.fy * cam[..., 1] / z + self.intr.cy - 0.5
        gw, gh = len(self.us), len(self.vs)
        umin = np.where(all_front, u.min(axis=1, initial=np.inf, where=in_front), -np.inf)
        umax = np.where(all_front, u.max(axis=1, initial=-np.inf, where=in_front), np.inf)
        vmin = np.where(all_front, v.min(axis=1, initial=np.inf, where=in_front), -np.inf)
        vmax = np.where(all_front, v.max(axis=1, initial=-np.inf, where=in_front), np.inf)
        k0 = np.clip(np.ceil((umin - self.s0) / self.stride_px), 0, gw).astype(np.int64)
        k1 = np.clip(np.floor((umax - self.s0) / self.stride_px), -1, gw - 1).astype(np.int64)
        j0 = np.clip(np.ceil((vmin - self.s0) / self.stride_px), 0, gh).astype(np.int64)
        j1 = np.clip(np.floor((vmax - self.s0) / self.stride_px), -1, gh - 1).astype(np.int64)
        ok = any_front & (k0 <= k1) & (j0 <= j1)
        pc, k0, k1, j0, j1 = pc[ok], k0[ok], k1[ok], j0[ok], j1[ok]
        if len(pc) == 0:
            return vis
        cands, local = np.unique(pc, return_inverse=True)
        ci, jj, kk = union_cells(local, k0, k1, j0, j1, n_groups=len(cands), grid_h=gh, grid_w=gw)
        counts = np.zeros(n_c * self.n_nodes, dtype=np.int64)
        cos_yaw, sin_yaw = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
        for s in range(0, len(ci), self.chunk_rays):
            c_loc = ci[s : s + self.chunk_rays]
            c_glob = cands[c_loc]
            d0 = self._ray_yaw0[jj[s : s + self.chunk_rays], kk[s : s + self.chunk_rays]]  # (M, 3), yaw 0
            cy, sy = cos_yaw[c_glob], sin_yaw[c_glob]
            rays = np.empty((len(c_glob), 6), np.float32)  # Open3D's layout: origin, direction
            rays[:, :3] = t[c_glob]
            rays[:, 3] = cy * d0[:, 0] - sy * d0[:, 1]
            rays[:, 4] = sy * d0[:, 0] + cy * d0[:, 1]
            rays[:, 5] = d0[:, 2]
            node = self._cast(rays)
            hit = node >= 0
            counts += np.bincount(c_glob[hit] * self.n_nodes + node[hit], minlength=n_c * self.n_nodes)
            self.last_rays_cast += len(rays)
        vis[:] = (counts.reshape(n_c, self.n_nodes) / self.n_rays).astype(np.float32)
        return vis

    def _cast(self, rays: np.ndarray) -> np.ndarray:
        """Node index of each ray's first hit (-1 for none), honouring range and the enclosing-box rule."""
        node = np.full(len(rays), -1, dtype=np.int64)
        if self._scene_occ is not None:
            box, t_hit = self._scene_occ.first_hit(rays)
            ok = box >= 0
            if self.max_range_m is not None:
                ok &= t_hit <= self.max_range_m
            node[ok] = self._occ_ids[box[ok]]
        if self._scene_enc is not None:
            rest = np.flatnonzero(node < 0)
            if len(rest):
                box, t_hit = self._scene_enc.first_hit(rays[rest])
                ok = box >= 0
                if self.max_range_m is not None:
                    ok &= t_hit <= self.max_range_m
                node[rest[ok]] = self._enc_ids[box[ok]]
        return node
