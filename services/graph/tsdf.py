"""The fixed-bounds voxelised scene representation: a TSDF in Open3D's ``VoxelBlockGrid`` (paper: "we first
integrate the depth observation into a fixed-bounds voxelized scene representation").

Kept behind this small class so the service can run without it (``tsdf.enabled: false``) and benches can time it
on its own. Blocks outside ``bounds_min``/``bounds_max`` are never allocated, and at most ``block_count`` blocks
exist (new blocks past the cap are skipped and counted), so memory stays bounded.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from common.geometry import PinholeIntrinsics, invert_pose
from services.graph.params import TsdfParams


class TsdfMap:
    """TSDF + weight per voxel over fixed world bounds."""

    def __init__(self, params: TsdfParams) -> None:
        self.p = params
        self.grid = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight"),
            attr_dtypes=(o3c.float32, o3c.float32),
            attr_channels=((1), (1)),
            voxel_size=params.voxel_m,
            block_resolution=params.block_resolution,
            block_count=params.block_count,
        )
        self.block_m = params.voxel_m * params.block_resolution
        self._lo = np.asarray(params.bounds_min, np.float64)
        self._hi = np.asarray(params.bounds_max, np.float64)
        self.frames = 0
        self.blocks_skipped = 0

    @property
    def n_blocks(self) -> int:
        """Allocated voxel blocks."""
        return int(self.grid.hashmap().size())

    def integrate(self, depth_m: np.ndarray, intrinsics: PinholeIntrinsics, T_world_cam: np.ndarray) -> int:
        """Fuse one metric depth image (0 = no return) taken at ``T_world_cam``; returns the blocks touched."""
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth_m, dtype=np.float32)))
        K = o3c.Tensor(intrinsics.K.astype(np.float64))
        extrinsic = o3c.Tensor(invert_pose(np.asarray(T_world_cam, np.float64)))  # world -> camera
        trunc_m = self.p.trunc_voxels * self.p.voxel_m
        coords = self.grid.compute_unique_block_coordinates(depth, K, extrinsic, 1.0, self.p.depth_max_m, trunc_m)
        blocks = coords.numpy()
        lo = blocks * self.block_m
        keep = np.all(lo + self.block_m >= self._lo, axis=1) & np.all(lo <= self._hi, axis=1)
        blocks = blocks[keep]
        free = self.p.block_count - self.n_blocks
        if len(blocks) > free:
            _, found = self.grid.hashmap().find(o3c.Tensor(blocks.astype(np.int32)))
            present = found.numpy().astype(bool)
            new_idx = np.nonzero(~present)[0]
            allowed = np.zeros(len(blocks), dtype=bool)
            allowed[present] = True
            allowed[new_idx[: max(free, 0)]] = True
            self.blocks_skipped += int(len(blocks) - allowed.sum())
            blocks = blocks[allowed]
        if len(blocks):
            self.grid.integrate(o3c.Tensor(blocks.astype(np.int32)), depth, K, extrinsic, 1.0, self.p.depth_max_m,
                                trunc_m)
        self.frames += 1
        return len(blocks)

    def surface_points(self, *, weight_threshold: float = 1.0) -> np.ndarray:
        """Zero-crossing surface points of the TSDF (N, 3) float32 (empty when nothing is fused yet)."""
        if self.n_blocks == 0:
            return np.zeros((0, 3), np.float32)
        try:
            pcd = self.grid.extract_point_cloud(weight_threshold=weight_threshold)
        except RuntimeError:  # Open3D raises on a grid with no surface crossing yet
            return np.zeros((0, 3), np.float32)
        return pcd.point.positions.numpy().astype(np.float32)
