"""Builds the configured backend's detector -> segmenter -> embedder into a ``Perceiver``."""

from __future__ import annotations

from .config import PerceptionConfig
from .core import Perceiver, PipelineParams
from .text import MiniLMEncoder

#: Measured best f_vis fusion weight per backend (bench/perception.py; the simulated sensor ignores it).
DEFAULT_FUSION_WEIGHT = {"embedded": 0.75, "openvocab": 0.5, "simulated": 0.5}


def pipeline_params(cfg: PerceptionConfig) -> PipelineParams:
    """The core's numbers from the service config."""
    w = cfg.fusion_weight_crop if cfg.fusion_weight_crop is not None else DEFAULT_FUSION_WEIGHT[cfg.backend]
    return PipelineParams(fusion_weight_crop=w, tau=cfg.tau, dbscan_eps_m=cfg.dbscan_eps_m,
                          dbscan_min_points=cfg.dbscan_min_points, voxel_m=cfg.voxel_m,
                          min_mask_pixels=cfg.min_mask_pixels, min_points=cfg.min_points,
                          min_confidence=cfg.min_confidence, max_depth_m=cfg.max_depth_m)


def build_perceiver(cfg: PerceptionConfig, *, encoder: MiniLMEncoder | None = None) -> Perceiver:
    """The ``Perceiver`` of ``cfg.backend`` (models are loaded here, once)."""
    params = pipeline_params(cfg)
    if cfg.backend == "openvocab":
        from .openvocab import load_openvocab

        det, seg, emb = load_openvocab(detector_model=cfg.detector_model, segmenter_model=cfg.segmenter_model,
                                       embedder_model=cfg.embedder_model, device=cfg.device,
                                       box_threshold=cfg.box_threshold, text_threshold=cfg.text_threshold)
        return Perceiver(backend="openvocab", labels=cfg.vocabulary, detector=det, segmenter=seg, embedder=emb,
                         params=params)
    encoder = encoder or MiniLMEncoder()
    if cfg.backend == "simulated":
        from .simulated import SimulatedSensor

        sensor = SimulatedSensor(encoder=encoder, seed=cfg.seed)
        return Perceiver(backend="simulated", labels=cfg.vocabulary, detector=sensor, segmenter=sensor,
                         embedder=sensor, params=params)
    from .embedded import ConSEEmbedder, DepthProposer, SSDDetector

    ssd = SSDDetector(score_threshold=cfg.ssd_score_threshold) if cfg.use_ssd else None
    proposer = DepthProposer(min_mask_pixels=cfg.min_mask_pixels, max_instance_extent_m=cfg.max_instance_extent_m,
                             max_depth_m=cfg.max_depth_m, ssd=ssd)
    emb = ConSEEmbedder(encoder=encoder, top_k=cfg.conse_top_k, center=cfg.center_text_space, csls=cfg.csls,
                        crop_margin=cfg.crop_margin)
    return Perceiver(backend="embedded", labels=cfg.vocabulary, detector=proposer, segmenter=proposer, embedder=emb,
                     params=params)
