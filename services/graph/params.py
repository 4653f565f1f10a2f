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
    # geometry gates the association: no overlap of support points (S_sp <= this) -> never the same object
    association_min_overlap: float = 0.0
    # S_sp at least this much: d occupies o_i's space, so it associates even when A <= threshold (a label that
    # disagrees is evidence for the belief update, not a veto); 1.01 turns the override off
    association_overlap_override: float = 0.5
    # ... and their boxes (thickened to point_voxel_m) overlap at least this much (IoU): a thing standing on a shelf
    # board shares voxels with the board, but its box is a sliver of the shelf's
    association_override_min_iou: float = 0.25

    # fusion
    point_voxel_m: float = 0.01  # support points are kept voxel-downsampled at this size
    max_points_per_node: int = 4000  # above it the node's voxel size doubles until it fits (bounded memory)
    max_views_per_node: int = 256  # view history H_i is bounded (oldest dropped)

    # belief: q = softmax(tau * cos(f, e_c)); p_t = p_{t-1} q / sum
    tau: float = 100.0  # CLIP's logit scale; used when the vocabulary carries none (or tau_from_vocabulary is off)
    tau_from_vocabulary: bool = True  # use the perception embedder's published logit_scale

    # belief model (services/graph/belief.py): "paper" = p <- p q normalised (the paper-reproduction table);
    # "dirichlet" = novelty-weighted Dirichlet evidence, with existence (services/graph/existence.py)
    belief: str = "dirichlet"
    prior_concentration: float = 1.0  # a_0: the symmetric prior's total concentration
    # kappa: concentration one new, full-quality view adds; fitted on the train suite (bench/fit_sensor.py: minimum
    # NLL of the true label under P(c is the label) over 1-6 embedded views per object, 616 cases on 10 scenes with
    # issue 14's perception: 1.442 at 3, 1.462 at 2, 1.529 at 1; docs/data/fit_sensor_train.txt)
    evidence_per_view: float = 3.0
    # how the views' q are pooled into α: "linear" (Σ w q: their mean) or "log" (Σ w times their weighted geometric
    # mean, belief.log_pool)
    label_pool: str = "linear"
    novelty_theta_star_rad: float = math.pi / 4  # the paper's theta*: a view this far in bearing is new
    novelty_distance_scale: float = math.log(2.0)  # ... and so is one at twice (or half) the range
    label_samples: int = 512  # Dirichlet draws behind the published P(c is the label) (seeded by node id)
    # epistemic below this: more views would not change the label. Fitted on recorded train missions
    # (bench/fit_graph.py --settling 0.1, with the other defaults here): the largest threshold whose node states
    # change their label later in the mission at most 10% of the time (0.5: 7.9% of 3,211 states; 0.75: 11.1%)
    ambiguous_epistemic_nats: float = 0.5
    certain_entropy_nats: float = 0.7  # ... and the label's entropy at least the paper's 0.7: confidently ambiguous

    # existence (belief "dirichlet" only): log-odds of being real, raised by association, lowered by a miss.
    # miss, threshold and min_visible fitted on recorded train missions (bench/fit_graph.py, open loop, best mean of
    # node and edge F1 over 20 missions; docs/data/fit_graph_train.txt); hit, clamp and min_area set
    existence_hit: float = 0.85  # logit(0.7): a node seen once (2.0 scored lower on train)
    existence_miss: float = -0.5  # seen once, then missed once: logit^-1(0.85 - 0.5) = 0.59 < threshold
    existence_clamp: float = 3.0  # |log-odds| bound: a long-seen object fades after a few misses, not hundreds
    # below: not a planning target, left out of graph/update, exports, metrics. Kept below P after one hit (0.7)
    # so that a new detection is a planning target (0.75 scored the same on train and hid every new detection)
    existence_threshold: float = 0.6
    existence_min_visible: float = 0.3  # a miss needs this share of the node's points projected unoccluded
    existence_min_area_px: float = 400.0  # ... over at least this image area (smaller is below detection)
    existence_occlusion_margin_m: float = 0.05  # a surface this much in front of a point occludes it
    existence_max_range_m: float = 4.0  # beyond it a node is not expected to be seen

    # edges, on axis-aligned boxes (z up); see services/graph/edges.py
    on_min_xy_overlap: float = 0.5  # area(xy_a & xy_b) / area(xy_a)
    on_max_gap_m: float = 0.03  # support points of b within this height of a's bottom
    on_min_below_m: float = 0.005  # b's box must reach this far below a's bottom
    on_footprint_margin_m: float = 0.08  # support points are looked for in a's footprint grown by this (a board
    # is seen only in front of and beside what stands on it)
    # a partly occluded subject's seen bottom lies above its true one (a stapler behind a mug shows its top only):
    # support points may also lie up to this much further below a's seen bottom
    on_max_drop_m: float = 0.06
    on_min_support_points: int = 2  # a large support is stored coarsely (4-8 cm points): a board edge gives few
    inside_min_ratio: float = 0.85  # vol(a & b) / vol(a)
    inside_max_volume_ratio: float = 0.5  # vol(a) / vol(b)
    belong_margin_m: float = 0.03  # a part lies within b's box grown by this much
    belong_max_volume_ratio: float = 0.1  # vol(part) / vol(whole)
    # box-to-box distance (the paper's proximity threshold; it names no value and expects a larger one to recover
    # the next_to pairs it missed; 0.30 m is also the simulator's ground-truth rule, docs/sim.md)
    next_to_max_gap_m: float = 0.30
    next_to_require_z_overlap: bool = True  # side by side: the boxes' height intervals overlap
    # same surface: both on (or inside) the same node, or both on nothing with bottoms within on_max_gap_m
    next_to_same_support: bool = True

    # graph-level duplicate merge (beyond the paper)
    merge_enabled: bool = True
    merge_min_iou: float = 0.15  # vol(a & b) / vol(a | b) of the boxes, or:
    merge_min_containment: float = 0.5  # vol(a & b) / min(vol(a), vol(b)) (a fragment lies inside the whole)
    merge_min_point_overlap: float = 0.3  # and this share of the smaller node's points lies in the other's voxels
    # and the embeddings agree ... (f_text says "same label"; f_vis cannot tell two instances of one class apart,
    # geometry does, so it is only a loose check: two views of one shelf gave cos 0.73 in the simulated sensor)
    merge_min_vis_cos: float = 0.6
    merge_min_text_cos: float = 0.9
    merge_strong_point_overlap: float = 0.6  # ... unless IoU >= merge_min_iou and the points
    # overlap this much (two label hypotheses of one object: the labels are evidence)
    # a fragment (the smaller box) lying inside a node's box (containment) and on its points (point overlap at
    # least this) merges whatever its embeddings, when its own belief names no label (entropy at least
    # merge_fragment_min_entropy nats; the paper's convergence threshold is 0.7): a poor partial view (a mug's rim,
    # a shelf's back board) whose weak evidence then multiplies into the node's belief. A thing standing on a
    # shelf board reached 0.62 at the shelf's 4 cm point spacing in the simulated missions, fragments 0.87-1.0.
    merge_fragment_point_overlap: float = 0.8
    merge_fragment_min_entropy: float = 1.0
    # ... with the paper's belief only, unless this is on: with the Dirichlet belief existence removes fragments
    # (they are missed from the next views), and the route, whose test reads the views' mean q (flat for most real
    # objects), merged real neighbours; off, train node/edge F1 rose from 0.245/0.293 to 0.302/0.428 (open loop,
    # bench/fit_graph.py; with the paper's belief the route helps: 0.257/0.343 on, 0.226/0.325 off)
    merge_fragment_with_existence: bool = False

    # graph/query: score = w * belief(matching labels) + (1 - w) * cos(query embedding, node text embedding)
    query_belief_weight: float = 0.5

    def __post_init__(self) -> None:
        _check_positive(self, ("lambda_sp", "lambda_vis", "lambda_text"), strict=False)
        total = self.lambda_sp + self.lambda_vis + self.lambda_text
        if not math.isclose(total, 1.0, abs_tol=1e-6):
            raise ValueError(f"lambda_sp + lambda_vis + lambda_text must be 1 (the paper's constraint), got {total}")
        _check_positive(self, ("overlap_voxel_m", "point_voxel_m", "tau", "on_max_gap_m"))
        _check_positive(self, ("box_margin_m", "on_min_below_m", "on_max_drop_m", "on_footprint_margin_m",
                               "belong_margin_m", "next_to_max_gap_m"), strict=False)
        _check_range(self, ("on_min_xy_overlap", "inside_min_ratio", "inside_max_volume_ratio",
                            "belong_max_volume_ratio", "merge_min_iou", "query_belief_weight", "merge_min_containment",
                            "merge_min_point_overlap", "association_min_overlap",
                            "association_override_min_iou"), 0.0, 1.0)
        _check_range(self, ("association_overlap_override", "merge_strong_point_overlap",
                            "merge_fragment_point_overlap"), 0.0, 1.01)
        _check_positive(self, ("merge_fragment_min_entropy",), strict=False)
        _check_range(self, ("association_threshold", "merge_min_vis_cos", "merge_min_text_cos"), -1.0, 1.0)
        if self.belief not in ("paper", "dirichlet"):
            raise ValueError(f"belief must be 'paper' or 'dirichlet', got {self.belief!r}")
        if self.label_pool not in ("linear", "log"):
            raise ValueError(f"label_pool must be 'linear' or 'log', got {self.label_pool!r}")
        _check_positive(self, ("prior_concentration", "evidence_per_view", "novelty_theta_star_rad",
                               "novelty_distance_scale", "existence_hit", "existence_clamp",
                               "existence_max_range_m"))
        _check_positive(self, ("ambiguous_epistemic_nats", "existence_min_area_px",
                               "existence_occlusion_margin_m"), strict=False)
        _check_range(self, ("existence_min_visible",), 0.0, 1.0)
        _check_positive(self, ("certain_entropy_nats",))
        if self.label_samples < 16:
            raise ValueError(f"label_samples must be >= 16, got {self.label_samples}")
        _check_range(self, ("existence_threshold",), 1e-6, 1.0 - 1e-6)
        if not self.existence_miss < 0:
            raise ValueError(f"existence_miss must be < 0, got {self.existence_miss}")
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
