"""Configuration of the perception service (``SCOUT_<FIELD>`` environment variables override the defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from common.bus import BusConfig

#: Default open vocabulary: the labels of both scenes plus distractors that look alike in text or in images.
DEFAULT_VOCABULARY: tuple[str, ...] = (
    "cereal box",
    "canister",
    "clock",
    "stapler",
    "toy",
    "can",
    "mug",
    "bottle",
    "book",
    "lamp",
    "shelf",
    "tray",
    "container",
    "cup",
    "bowl",
    "jar",
    "box",
    "vase",
    "plant",
    "phone",
)

Backend = Literal["embedded", "simulated", "openvocab"]
Device = Literal["auto", "cpu", "cuda"]


@dataclass(kw_only=True)
class PerceptionConfig:
    """Parameters of the per-frame open-vocabulary observation extraction (paper: D_t = {d_j^t})."""

    bus: BusConfig = field(default_factory=BusConfig)
    log_level: str = "INFO"
    log_json: bool = False

    backend: Backend = "embedded"
    #: The label vocabulary L, free text (SCOUT_VOCABULARY="mug,clock,cereal box").
    vocabulary: list[str] = field(default_factory=lambda: list(DEFAULT_VOCABULARY))
    #: f_vis = w * f(crop) + (1 - w) * f(masked crop), then L2-normalised (paper: "fused by a weighted sum").
    #: None: the backend's measured default (embedded 1.0, see docs/perception.md; openvocab 0.5).
    fusion_weight_crop: float | None = None
    #: Temperature tau of the in-frame belief q(c) = softmax(tau * cos(f_vis, e_c)) used for label_scores and
    #: published as Vocabulary.logit_scale. None: the backend's calibrated default (backends.DEFAULT_TAU,
    #: temperature scaling, see docs/perception.md); openvocab: CLIP's own logit scale exp(model.logit_scale).
    tau: float | None = None
    #: DBSCAN denoising of the lifted support points (metres, count), after a voxel downsample of voxel_m.
    dbscan_eps_m: float = 0.03
    dbscan_min_points: int = 8
    voxel_m: float = 0.01
    #: Observations below these are dropped (pixels of mask, support points after denoising, detector score).
    min_mask_pixels: int = 120
    min_points: int = 15
    min_confidence: float = 0.0
    #: Valid depth range (metres); depth outside counts as no return.
    max_depth_m: float = 8.0

    # -- embedded backend -------------------------------------------------------------------------------------
    #: Merge SSD-MobileNet COCO boxes into the class-agnostic depth/colour proposals.
    use_ssd: bool = False
    ssd_score_threshold: float = 0.5
    #: Weight a of the second label expert, SSD-MobileNet COCO on upscaled proposal crops, fused log-linearly
    #: with the EfficientNet ConSE vector (0 = off, no SSD pass, the default). 0.5: best of 0-0.7 on the train
    #: suite (fit on its even scenes, scored on its odd ones; docs/perception.md), the recipe with SSD; off by
    #: default because that recipe takes 280 ms per frame on 2 cores (issue 14's bar is 200 ms) and of the two
    #: recipes within it, no SSD has the better train criterion (docs/perception.md "Recipes now").
    ssd_expert_weight: float = 0.0
    #: The SSD expert's mosaic: tile x tile proposal crops per 300 x 300 forward pass.
    ssd_tile: int = 2
    #: Worker threads of the model invocations (workers.py): each has its own EfficientNet interpreter and takes
    #: crops from one queue, one of them runs the SSD pass first, and meanwhile the support points are denoised
    #: on the calling thread. 1: all one after the other on the calling thread (the former path). The outputs
    #: are the same either way (bit for bit).
    model_workers: int = 2
    #: Intra-op threads of each model invocation (EfficientNet interpreter; OpenCV DNN, process-wide). 1 with 2
    #: workers uses two cores best (the SSD: 91 ms on one thread, 57 ms on two, i.e. 114 core-ms); 2 with 1
    #: worker is the former path.
    model_threads: int = 1
    #: ConSE: number T of top ImageNet classes whose text embeddings are mixed.
    conse_top_k: int = 10
    #: Centre the text space on the mean ImageNet class-name embedding (removes the shared "object" direction).
    center_text_space: bool = True
    #: Prior adjustment of the label scores (Saerens et al. 2002): per-label biases b_c, fitted so that the mean
    #: belief over unlabelled training-scene proposals is uniform, published as Vocabulary.label_log_prior.
    prior_adjust: bool = True
    #: Target prior of that adjustment: pi_c ~ (share of label c among the train suite's matched instances)^power
    #: (labels never seen there: the smallest share); 0 = uniform. 0.5: best of 0 / 0.5 / 1 on the train suite
    #: (fit on its even scenes, scored on its odd ones; 1 makes "mug" absorb 25% of the errors).
    prior_power: float = 0.5
    #: The learned map of the classifier outputs into the text space (projection.py), fused with ConSE; used when
    #: assets/embedded_projection.npz holds one fitted for this recipe (crops, fusion weight, SSD expert).
    learned_projection: bool = True
    #: Largest extent (m) an instance may have; bigger clusters are structure (walls, furniture sides).
    max_instance_extent_m: float = 0.9
    #: Drop proposals that are fragments of large vertical planes (walls), see embedded.vertical_plane_fragment.
    drop_wall_fragments: bool = True
    #: Split a piece too large for an object at its vertical planes (objects against a panel or wall, panels.py).
    #: Off: in single views it finds 0.712 of the train objects instead of 0.636, but it lowered SCOUT's closed loop
    #: on train (docs/perception.md "Objects against panels"); the projection was not fitted on its proposals.
    split_panels: bool = False
    #: Label-side calibration of the embedded ConSE: prompt templates for every text (CLIP's zero-shot recipe).
    prompt_templates: bool = False
    #: Image-side calibration from the stored visual prior: none | mean (subtract mu_vis) | prior (p / pbar).
    visual_calibration: str = "none"
    #: Class-agnostic proposals of supporting structures (furniture: regions around the removed support planes).
    propose_structures: bool = True
    #: Context margin around the box crop, as a fraction of the box size (0, 0.1, 0.25, 0.5, 0.75 measured on the
    #: train suite: tighter is worse, 0.5 best overall; docs/perception.md).
    crop_margin: float = 0.5
    #: Fill of the masked crop's non-mask pixels and of the square padding: mean (the box's mean colour) | zero.
    crop_fill: str = "mean"

    # -- simulated backend ------------------------------------------------------------------------------------
    seed: int = 0
    #: Sensor-model errors: correlated (persistent per object and viewpoint, like real perception; the default) |
    #: independent (drawn afresh every frame: the paper's naive-Bayes assumption holds by construction).
    sensor_errors: str = "correlated"
    #: How long to wait for sim/ground_truth (labels of the segmentation ids).
    ground_truth_timeout_s: float = 5.0

    # -- openvocab backend ------------------------------------------------------------------------------------
    detector_model: str = "IDEA-Research/grounding-dino-tiny"
    segmenter_model: str = "facebook/sam-vit-base"
    embedder_model: str = "openai/clip-vit-base-patch32"
    device: Device = "auto"
    box_threshold: float = 0.35
    text_threshold: float = 0.25

    #: How long the worker waits for a frame before re-checking for shutdown.
    poll_s: float = 0.2

    def __post_init__(self) -> None:
        if self.sensor_errors not in ("correlated", "independent"):
            raise ValueError(f"sensor_errors must be correlated or independent, got {self.sensor_errors!r}")
        labels = [str(v).strip() for v in self.vocabulary]
        if not labels or any(not v for v in labels):
            raise ValueError("vocabulary must be a non-empty list of non-empty labels")
        if len(set(labels)) != len(labels):
            raise ValueError(f"vocabulary labels must be unique, got {labels}")
        self.vocabulary = labels
        if self.backend not in ("embedded", "simulated", "openvocab"):
            raise ValueError(f"backend must be embedded, simulated or openvocab, got {self.backend!r}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")
        if self.fusion_weight_crop is not None and not 0.0 <= self.fusion_weight_crop <= 1.0:
            raise ValueError(f"fusion_weight_crop must be in [0, 1], got {self.fusion_weight_crop}")
        if self.tau is not None and not (math.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"tau must be positive, got {self.tau}")
        if self.dbscan_eps_m <= 0 or self.dbscan_min_points < 1 or self.voxel_m < 0:
            raise ValueError("dbscan_eps_m must be > 0, dbscan_min_points >= 1 and voxel_m >= 0")
        if self.min_mask_pixels < 1 or self.min_points < 1:
            raise ValueError("min_mask_pixels and min_points must be >= 1")
        for name in ("min_confidence", "ssd_score_threshold", "box_threshold", "text_threshold"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.visual_calibration not in ("none", "mean", "prior"):
            raise ValueError(f"visual_calibration must be none, mean or prior, got {self.visual_calibration!r}")
        if not 0.0 <= self.ssd_expert_weight < 1.0:
            raise ValueError(f"ssd_expert_weight must be in [0, 1), got {self.ssd_expert_weight}")
        if not 0.0 <= self.prior_power <= 2.0:
            raise ValueError(f"prior_power must be in [0, 2], got {self.prior_power}")
        if self.model_workers < 1 or self.model_threads < 1:
            raise ValueError(f"model_workers and model_threads must be >= 1, got {self.model_workers}, "
                             f"{self.model_threads}")
        if self.ssd_tile < 1:
            raise ValueError(f"ssd_tile must be >= 1, got {self.ssd_tile}")
        if self.crop_fill not in ("zero", "mean"):
            raise ValueError(f"crop_fill must be zero or mean, got {self.crop_fill!r}")
        if self.conse_top_k < 1:
            raise ValueError(f"conse_top_k must be >= 1, got {self.conse_top_k}")
        if self.max_depth_m <= 0 or self.max_instance_extent_m <= 0 or self.crop_margin < 0:
            raise ValueError("max_depth_m and max_instance_extent_m must be > 0, crop_margin >= 0")
        if self.ground_truth_timeout_s <= 0 or self.poll_s <= 0:
            raise ValueError("ground_truth_timeout_s and poll_s must be positive")
