"""Parameters of the PSGG core and of the TSDF map (zenoh-free, so the core and benches can use them alone).

The paper fixes the form of every formula but gives no numbers for lambda, tau or the association threshold; the
defaults below are our choices, documented in docs/graph.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


def _check_range(obj: object, names: tuple[str, ...], lo: float, hi: float) -> None:
    for name in names:
        value = getattr(obj, name)
        if not lo <= value <= hi:
            raise ValueError(f"{name} must be in [{lo}, {hi}], got {value}")


def _check_positive(obj: object, names: tuple[str, ...], *, strict: bool = True) -> None:
    for name in names:
        value = getattr(obj, name)
        if (strict and not value > 0) or (not strict and value < 0):
            raise ValueError(f"{name} must be {'> 0' if strict else '>= 0'}, got {value}")


@dataclass(kw_only=True)
class PsggParams:
    """Association, fusion, belief, edge and merge parameters (paper symbols in comments)."""

    # association A(d, o) = l_sp S_sp + l_vis S_vis + l_text S_text, l_sp + l_vis + l_text = 1
    lambda_sp: float = 0.4
    lambda_vis: float = 0.3
    lambda_text: float = 0.3
    association_threshold: float = 0.65  # best A above this merges, else a new node
    overlap_voxel_m: float = 0.025  # S_sp: fraction of d's points whose voxel (this size) holds points of o
    box_margin_m: float = 0.02  # S_sp's 3D box intersection check grows both boxes by this much

    # fusion
    point_voxel_m: float = 0.01  # support points are kept voxel-downsampled at this size
    max_points_per_node: int = 4000  # above it the node's voxel size doubles until it fits (bounded memory)
    max_views_per_node: int = 256  # view history H_i is bounded (oldest dropped)

    # belief: q = softmax(tau * cos(f, e_c)); p_t = p_{t-1} q / sum
    tau: float = 100.0  # CLIP's logit scale; used when the vocabulary carries none (or tau_from_vocabulary is off)
    tau_from_vocabulary: bool = True  # use the perception embedder's published logit_scale

    # edges, on axis-aligned boxes (z up); see services/graph/edges.py
    on_min_xy_overlap: float = 0.5  # area(xy_a & xy_b) / area(xy_a)
    on_max_gap_m: float = 0.03  # support points of b within this height of a's bottom
    on_min_below_m: float = 0.005  # b's box must reach this far below a's bottom
    on_footprint_margin_m: float = 0.03  # support points are looked for in a's footprint grown by this
    on_min_support_points: int = 5
    inside_min_ratio: float = 0.85  # vol(a & b) / vol(a)
    inside_max_volume_ratio: float = 0.5  # vol(a) / vol(b)
    belong_margin_m: float = 0.03  # a part lies within b's box grown by this much
    belong_max_volume_ratio: float = 0.1  # vol(part) / vol(whole)
    next_to_max_gap_m: float = 0.15  # box-to-box distance (the paper's proximity threshold)
    next_to_require_z_overlap: bool = True  # side by side: the boxes' height intervals overlap

    # graph-level duplicate merge (beyond the paper)
    merge_enabled: bool = True
    merge_min_iou: float = 0.15  # vol(a & b) / vol(a | b) of the boxes
    merge_min_vis_cos: float = 0.8
    merge_min_text_cos: float = 0.9

    # graph/query: score = w * belief(matching labels) + (1 - w) * cos(query embedding, node text embedding)
    query_belief_weight: float = 0.5

    def __post_init__(self) -> None:
        _check_positive(self, ("lambda_sp", "lambda_vis", "lambda_text"), strict=False)
        total = self.lambda_sp + self.lambda_vis + self.lambda_text
        if not math.isclose(total, 1.0, abs_tol=1e-6):
            raise ValueError(f"lambda_sp + lambda_vis + lambda_text must be 1 (the paper's constraint), got {total}")
        _check_positive(self, ("overlap_voxel_m", "point_voxel_m", "tau", "on_max_gap_m"))
        _check_positive(self, ("box_margin_m", "on_min_below_m", "on_footprint_margin_m", "belong_margin_m",
                               "next_to_max_gap_m"), strict=False)
        _check_range(self, ("on_min_xy_overlap", "inside_min_ratio", "inside_max_volume_ratio",
                            "belong_max_volume_ratio", "merge_min_iou", "query_belief_weight"), 0.0, 1.0)
        _check_range(self, ("association_threshold", "merge_min_vis_cos", "merge_min_text_cos"), -1.0, 1.0)
        for name in ("max_points_per_node", "max_views_per_node", "on_min_support_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclass(kw_only=True)
class TsdfParams:
    """The fixed-bounds TSDF (Open3D VoxelBlockGrid). ``enabled: false`` skips it (geometry then comes only from
    the observations' support points)."""

    enabled: bool = True
    voxel_m: float = 0.02
    trunc_voxels: float = 4.0  # truncation distance, in voxels
    block_resolution: int = 8  # voxels per block edge
    block_count: int = 20000  # hard cap on allocated blocks (memory bound: 8 bytes per voxel)
    depth_max_m: float = 4.0
    bounds_min: list[float] = field(default_factory=lambda: [-10.0, -10.0, -0.5])
    bounds_max: list[float] = field(default_factory=lambda: [10.0, 10.0, 3.0])

    def __post_init__(self) -> None:
        _check_positive(self, ("voxel_m", "trunc_voxels", "depth_max_m"))
        for name in ("block_resolution", "block_count"):
            if getattr(self, name) < 1:
                raise ValueError(f"tsdf.{name} must be >= 1, got {getattr(self, name)}")
        if len(self.bounds_min) != 3 or len(self.bounds_max) != 3:
            raise ValueError("tsdf.bounds_min and tsdf.bounds_max need 3 values (x, y, z in metres)")
        if any(lo >= hi for lo, hi in zip(self.bounds_min, self.bounds_max, strict=True)):
            raise ValueError(f"tsdf.bounds_min {self.bounds_min} must be below bounds_max {self.bounds_max}")
