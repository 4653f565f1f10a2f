"""Builds the configured backend's detector -> segmenter -> embedder into a ``Perceiver``."""

from __future__ import annotations

import dataclasses

from .config import PerceptionConfig
from .core import Perceiver, PipelineParams
from .text import MiniLMEncoder

#: f_vis fusion weight per backend (bench/perception.py; the simulated sensor ignores it). embedded: 0.75, the best
#: of crop-only / mask-only / fused on held-out views (0.383 vs 0.379 crop-only; issue 14 on the train suite's odd
#: scenes: 0.411 vs 0.405 crop-only); 1.0 saves one classifier pass per proposal (docs/perception.md).
DEFAULT_FUSION_WEIGHT = {"embedded": 0.75, "openvocab": 0.5, "simulated": 0.5}

#: Calibrated temperature tau of q(c) = softmax(tau cos(f_vis, e_c) + b_c) per backend: temperature scaling (Guo et
#: al. 2017, minimum NLL of the true label) on matched instances of rendered frames of the TRAIN suite.
#: embedded: 11.82 for the default recipe (no SSD expert, both crops w = 0.75), fitted jointly with its prior
#: adjustment b(tau) on the cross-fitted f of the learned projection (lam 10 / blend 0.75 / size and shape rows
#: 0.4; no hubness coordinate, mean-filled crops, target prior = train label share ** 0.5) by `bench/perception.py
#: --fit-embedded <train frames>` on the train suite with object sizes varied (`scout
#: scenes generate --suite train --size-jitter 0.25`), 20 scenes x 10 random views, 1,364 matched instances of
#: the segmentation with the board rule (structures.board_members; output: docs/data/fit_embedded_train_boards.txt).
#: The fallback of recipes without a tau of their own.
#: simulated: 26.67 on 2,300 instances of the first 10 train scenes x 20 views (`bench/perception.py
#: --calibrate`, docs/data/calibrate_train.txt). openvocab uses the CLIP model's own logit scale instead.
DEFAULT_TAU = {"embedded": 11.82, "simulated": 26.67}
#: embedded's other recipes have their own projection, b and tau, fitted the same way on the same frames
#: (docs/data/fit_embedded_train.txt with the SSD expert, ..._fast.txt crop only; both on the segmentation before
#: the board rule, which changes few proposals), keyed by (ssd_expert_weight,
#: fusion_weight_crop): with ``tau`` unset, choosing the recipe's two settings is enough. Any other recipe gets
#: DEFAULT_TAU["embedded"].
EMBEDDED_RECIPE_TAU = {(0.0, 0.75): 11.82, (0.5, 0.75): 11.53, (0.0, 1.0): 10.72}


def resolve_tau(cfg: PerceptionConfig, *, model_logit_scale: float | None = None) -> float:
    """The tau in use: the configured one, else the backend's default (embedded: its recipe's, openvocab: the
    model's logit scale)."""
    if cfg.tau is not None:
        return float(cfg.tau)
    if cfg.backend == "openvocab":
        if model_logit_scale is None or not model_logit_scale > 0:
            raise ValueError("openvocab needs the embedder's logit scale (or an explicit tau)")
        return float(model_logit_scale)
    if cfg.backend == "embedded":
        w = cfg.fusion_weight_crop if cfg.fusion_weight_crop is not None else DEFAULT_FUSION_WEIGHT["embedded"]
        return EMBEDDED_RECIPE_TAU.get((float(cfg.ssd_expert_weight), float(w)), DEFAULT_TAU["embedded"])
    return DEFAULT_TAU[cfg.backend]


def pipeline_params(cfg: PerceptionConfig, *, model_logit_scale: float | None = None) -> PipelineParams:
    """The core's numbers from the service config (``model_logit_scale``: CLIP's exp(logit_scale), openvocab)."""
    w = cfg.fusion_weight_crop if cfg.fusion_weight_crop is not None else DEFAULT_FUSION_WEIGHT[cfg.backend]
    tau = resolve_tau(cfg, model_logit_scale=model_logit_scale)
    # Every pipeline number the service config also names is copied by name; w and tau are resolved above.
    shared = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(PipelineParams)
              if hasattr(cfg, f.name) and f.name not in ("fusion_weight_crop", "tau")}
    return PipelineParams(fusion_weight_crop=w, tau=tau, **shared)


def build_perceiver(cfg: PerceptionConfig, *, encoder: MiniLMEncoder | None = None) -> Perceiver:
    """The ``Perceiver`` of ``cfg.backend`` (models are loaded here, once)."""
    if cfg.backend == "openvocab":
        from .openvocab import load_openvocab

        det, seg, emb = load_openvocab(detector_model=cfg.detector_model, segmenter_model=cfg.segmenter_model,
                                       embedder_model=cfg.embedder_model, device=cfg.device,
                                       box_threshold=cfg.box_threshold, text_threshold=cfg.text_threshold)
        return Perceiver(backend="openvocab", labels=cfg.vocabulary, detector=det, segmenter=seg, embedder=emb,
                         params=pipeline_params(cfg, model_logit_scale=emb.logit_scale))
    params = pipeline_params(cfg)
    encoder = encoder or MiniLMEncoder()
    if cfg.backend == "simulated":
        from .simulated import SimulatedSensor

        sensor = SimulatedSensor(encoder=encoder, seed=cfg.seed, errors=cfg.sensor_errors)
        return Perceiver(backend="simulated", labels=cfg.vocabulary, detector=sensor, segmenter=sensor,
                         embedder=sensor, params=params)
    from .embedded import ConSEEmbedder, DepthProposer, SSDDetector, SSDExpert
    from .projection import load_projections

    ssd = SSDDetector(score_threshold=cfg.ssd_score_threshold) if cfg.use_ssd else None
    proposer = DepthProposer(min_mask_pixels=cfg.min_mask_pixels, max_instance_extent_m=cfg.max_instance_extent_m,
                             max_depth_m=cfg.max_depth_m, ssd=ssd, propose_structures=cfg.propose_structures,
                             drop_wall_fragments=cfg.drop_wall_fragments, split_panels=cfg.split_panels)
    emb = ConSEEmbedder(encoder=encoder, top_k=cfg.conse_top_k, center=cfg.center_text_space,
                        crop_margin=cfg.crop_margin, crop_fill=cfg.crop_fill, prompt_templates=cfg.prompt_templates,
                        prior_adjust=cfg.prior_adjust, prior_power=cfg.prior_power, ssd_weight=cfg.ssd_expert_weight,
                        ssd=SSDExpert(tile=cfg.ssd_tile, threads=cfg.model_threads) if cfg.ssd_expert_weight > 0
                        else None, workers=cfg.model_workers, num_threads=cfg.model_threads,
                        visual_calibration=cfg.visual_calibration, fusion_weight_crop=params.fusion_weight_crop,
                        projections=load_projections() if cfg.learned_projection else None)
    return Perceiver(backend="embedded", labels=cfg.vocabulary, detector=proposer, segmenter=proposer, embedder=emb,
                     params=params)
