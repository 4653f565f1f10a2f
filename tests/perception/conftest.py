"""Fixtures of the perception tests: one shared MiniLM encoder, and tiny random transformers models."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from services.perception.text import TOKENIZER_PATH, MiniLMEncoder


@pytest.fixture(scope="session")
def encoder() -> MiniLMEncoder:
    return MiniLMEncoder()


def tiny_openvocab(*, box_threshold: float = 0.0, text_threshold: float = 0.0):  # type: ignore[no-untyped-def]
    """Grounding DINO, SAM and CLIP with random weights from small configs (no download); the BERT tokenizer of
    MiniLM serves Grounding DINO and CLIP (the real CLIP has its own BPE tokenizer)."""
    import torch
    from transformers import (
        BertConfig,
        BertTokenizerFast,
        CLIPConfig,
        CLIPImageProcessor,
        CLIPModel,
        CLIPProcessor,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoImageProcessor,
        GroundingDinoProcessor,
        SamConfig,
        SamImageProcessor,
        SamMaskDecoderConfig,
        SamModel,
        SamProcessor,
        SamPromptEncoderConfig,
        SamVisionConfig,
        SwinConfig,
    )

    from services.perception.openvocab import ClipEmbedder, GroundingDinoDetector, HFComponent, SamSegmenter

    torch.manual_seed(0)
    tok = BertTokenizerFast(tokenizer_file=str(TOKENIZER_PATH))
    swin = SwinConfig(window_size=7, embed_dim=8, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], image_size=64,
                      out_features=["stage2", "stage3", "stage4"], out_indices=[2, 3, 4])
    bert = BertConfig(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                      vocab_size=tok.vocab_size, max_position_embeddings=64)
    gcfg = GroundingDinoConfig(backbone_config=swin, text_config=bert, d_model=32, encoder_layers=1, decoder_layers=1,
                               encoder_attention_heads=2, decoder_attention_heads=2, encoder_ffn_dim=32,
                               decoder_ffn_dim=32, num_queries=6, num_feature_levels=4, encoder_n_points=2,
                               decoder_n_points=2, max_text_len=64)
    gdino = HFComponent(GroundingDinoForObjectDetection(gcfg), GroundingDinoProcessor(
        image_processor=GroundingDinoImageProcessor(size={"shortest_edge": 64, "longest_edge": 96}), tokenizer=tok))
    scfg = SamConfig(
        vision_config=SamVisionConfig(hidden_size=16, num_hidden_layers=2, num_attention_heads=2, image_size=64,
                                      patch_size=8, output_channels=16, global_attn_indexes=[1], mlp_dim=32,
                                      window_size=4, num_pos_feats=8),
        prompt_encoder_config=SamPromptEncoderConfig(hidden_size=16, image_size=64, patch_size=8,
                                                     mask_input_channels=4),
        mask_decoder_config=SamMaskDecoderConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                                                 mlp_dim=32, iou_head_hidden_dim=16))
    sam = HFComponent(SamModel(scfg), SamProcessor(
        image_processor=SamImageProcessor(size={"longest_edge": 64}, pad_size={"height": 64, "width": 64})))
    ccfg = CLIPConfig(
        text_config=dict(vocab_size=tok.vocab_size, hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                         intermediate_size=32, max_position_embeddings=64),
        vision_config=dict(image_size=32, patch_size=8, hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
                           intermediate_size=32),
        projection_dim=12)
    clip = HFComponent(CLIPModel(ccfg), CLIPProcessor(
        image_processor=CLIPImageProcessor(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32}),
        tokenizer=tok))
    return (GroundingDinoDetector(gdino, device="cpu", box_threshold=box_threshold, text_threshold=text_threshold),
            SamSegmenter(sam, device="cpu"), ClipEmbedder(clip, device="cpu", model_id="tiny-random-clip"))


@pytest.fixture(scope="session")
def tiny_openvocab_stack() -> Iterator[tuple]:  # type: ignore[type-arg]
    pytest.importorskip("transformers")
    yield tiny_openvocab()

