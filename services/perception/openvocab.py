"""``openvocab`` backend: the paper's stack, Grounding DINO -> SAM -> CLIP, through Hugging Face transformers.

- Detector: Grounding DINO prompted with the vocabulary ("mug. clock. cereal box."), boxes kept above
  ``box_threshold`` (and phrase tokens above ``text_threshold``); each box carries the vocabulary label of its
  phrase and its score.
- Segmenter: SAM prompted by each box; of SAM's three mask hypotheses the one with the highest predicted IoU is
  kept (the paper: "the highest-scoring mask is kept").
- Embedder: CLIP image embeddings of the box crop and of the masked crop (cut to the mask's box, zeros outside),
  fused by the weighted sum; CLIP text embeddings of the labels.

Models are given as hub ids or local folders (``from_pretrained``); they run on CUDA when present (``device``
auto), else CPU. Nothing here downloads anything by itself beyond what ``from_pretrained`` does on a machine with
the weights cached or reachable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.messages import Frame

from .core import Proposal, crop_pair, square_pad
from .text import l2_normalize


def resolve_device(device: str) -> str:
    """'cuda' when asked or when ``auto`` finds a GPU, else 'cpu'."""
    import torch

    if device == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device=cuda was requested but torch sees no CUDA device")
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def prompt_text(labels: Sequence[str]) -> str:
    """Grounding DINO's prompt: lower-case phrases, each ending with a period."""
    return " ".join(f"{lab.strip().lower()}." for lab in labels)


def match_phrase(phrase: str, labels: Sequence[str]) -> str | None:
    """The vocabulary label a detected phrase stands for: exact match, else the longest label inside it, else the
    label sharing most words; None when nothing overlaps."""
    p = phrase.strip().lower()
    lowered = [lab.lower() for lab in labels]
    if p in lowered:
        return labels[lowered.index(p)]
    inside = [lab for lab, low in zip(labels, lowered, strict=True) if low in p]
    if inside:
        return max(inside, key=len)
    words = set(p.split())
    overlap = [(len(words & set(low.split())), lab) for lab, low in zip(labels, lowered, strict=True)]
    best = max(overlap, default=(0, None))
    return best[1] if best[0] > 0 else None


@dataclass
class HFComponent:
    """A transformers model with its processor."""

    model: Any
    processor: Any


class GroundingDinoDetector:
    """Vocabulary-prompted boxes from Grounding DINO."""

    def __init__(self, comp: HFComponent, *, device: str, box_threshold: float, text_threshold: float) -> None:
        self.comp, self.device = comp, device
        self.box_threshold, self.text_threshold = box_threshold, text_threshold
        self.comp.model.to(device).eval()

    def detect(self, frame: Frame, labels: Sequence[str]) -> list[Proposal]:
        """Boxes above the thresholds, each with its vocabulary label and score."""
        import torch
        from PIL import Image

        image = Image.fromarray(np.ascontiguousarray(frame.rgb))
        inputs = self.comp.processor(images=image, text=prompt_text(labels), return_tensors="pt").to(self.device)
        with torch.inference_mode():
            outputs = self.comp.model(**inputs)
        h, w = frame.rgb.shape[:2]
        res = self.comp.processor.post_process_grounded_object_detection(
            outputs, inputs["input_ids"], threshold=self.box_threshold, text_threshold=self.text_threshold,
            target_sizes=[(h, w)])[0]
        phrases = res["text_labels"] if "text_labels" in res else res["labels"]
        out = []
        for box, score, phrase in zip(res["boxes"].tolist(), res["scores"].tolist(), phrases, strict=True):
            label = match_phrase(str(phrase), labels)
            if label is None:
                continue
            x0, y0 = max(0, int(np.floor(box[0]))), max(0, int(np.floor(box[1])))
            x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
            if x1 > x0 and y1 > y0:
                out.append(Proposal(box_xyxy=(x0, y0, x1, y1), score=float(score), label=label))
        return out


class SamSegmenter:
    """Box-prompted SAM masks, the highest predicted-IoU mask of the three kept."""

    def __init__(self, comp: HFComponent, *, device: str) -> None:
        self.comp, self.device = comp, device
        self.comp.model.to(device).eval()

    def segment(self, frame: Frame, proposals: list[Proposal]) -> list[Proposal]:
        """Fill each proposal's full-frame mask."""
        import torch
        from PIL import Image

        if not proposals:
            return []
        image = Image.fromarray(np.ascontiguousarray(frame.rgb))
        boxes = [[[float(v) for v in p.box_xyxy] for p in proposals]]
        inputs = self.comp.processor(image, input_boxes=boxes, return_tensors="pt").to(self.device)
        with torch.inference_mode():
            outputs = self.comp.model(**inputs, multimask_output=True)
        masks = self.comp.processor.image_processor.post_process_masks(
            outputs.pred_masks.cpu(), inputs["original_sizes"].cpu(), inputs["reshaped_input_sizes"].cpu())[0]
        iou = outputs.iou_scores.cpu()[0]  # (n_boxes, 3)
        for i, prop in enumerate(proposals):
            best = int(iou[i].argmax())
            prop.mask = masks[i, best].numpy().astype(bool)
            prop.extras["sam_iou"] = float(iou[i, best])
        return proposals


class ClipEmbedder:
    """CLIP image and text embeddings (projected, L2-normalised)."""

    def __init__(self, comp: HFComponent, *, device: str, model_id: str) -> None:
        self.comp, self.device, self.model_id = comp, device, model_id
        self.comp.model.to(device).eval()
        self.dim = int(self.comp.model.config.projection_dim)
        # CLIP's learnt temperature: its contrastive loss is softmax(exp(logit_scale) cos), so this is the tau
        # that fits its cosines (100 for the released models, whose logit scale was clipped at log 100).
        self.logit_scale = float(self.comp.model.logit_scale.detach().exp().item())

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """CLIP text features of ``texts``."""
        import torch

        tok = self.comp.processor.tokenizer(list(texts), padding=True, truncation=True, return_tensors="pt")
        tok = {k: v.to(self.device) for k, v in tok.items() if k in ("input_ids", "attention_mask")}
        with torch.inference_mode():
            f = self.comp.model.get_text_features(**tok)
        return l2_normalize(f.float().cpu().numpy())

    def pixel_values(self, images: list[np.ndarray]):  # type: ignore[no-untyped-def]
        """CLIP's input tensor of RGB uint8 images, each square-padded first (with its own mean colour): CLIP's
        image processor resizes the shortest side and centre-crops, which would cut off the ends of a tall or wide
        crop (a bottle, a lying book); a square reaches the model whole."""
        from PIL import Image

        padded = [square_pad(im, im.reshape(-1, 3).mean(axis=0).round().astype(np.uint8) if im.size else None)
                  for im in images]
        return self.comp.processor.image_processor([Image.fromarray(im) for im in padded],
                                                   return_tensors="pt")["pixel_values"]

    def embed_images(self, images: list[np.ndarray]) -> np.ndarray:
        """CLIP image features of RGB uint8 images (square-padded, see ``pixel_values``)."""
        import torch

        pix = self.pixel_values(images)
        with torch.inference_mode():
            f = self.comp.model.get_image_features(pixel_values=pix.to(self.device))
        return l2_normalize(f.float().cpu().numpy())

    def embed_instances(self, frame: Frame, proposals: list[Proposal], *, fusion_weight_crop: float,
                        labels: Sequence[str]) -> np.ndarray:
        """f_vis = normalize(w f(crop) + (1 - w) f(masked crop)) in one batch of 2N images."""
        crops, masked = [], []
        for p in proposals:
            assert p.mask is not None
            c, m = crop_pair(frame.rgb, p.mask, p.box_xyxy, fill="mean")
            crops.append(c)
            masked.append(m)
        f = self.embed_images(crops + masked)
        n = len(proposals)
        return l2_normalize(fusion_weight_crop * f[:n] + (1.0 - fusion_weight_crop) * f[n:])


def load_openvocab(*, detector_model: str, segmenter_model: str, embedder_model: str, device: str,
                   box_threshold: float, text_threshold: float
                   ) -> tuple[GroundingDinoDetector, SamSegmenter, ClipEmbedder]:
    """Load the three models from hub ids or local folders (``from_pretrained``)."""
    from transformers import (
        AutoModelForZeroShotObjectDetection,
        AutoProcessor,
        CLIPModel,
        CLIPProcessor,
        SamModel,
        SamProcessor,
    )

    dev = resolve_device(device)
    det = HFComponent(AutoModelForZeroShotObjectDetection.from_pretrained(detector_model),
                      AutoProcessor.from_pretrained(detector_model))
    seg = HFComponent(SamModel.from_pretrained(segmenter_model), SamProcessor.from_pretrained(segmenter_model))
    emb = HFComponent(CLIPModel.from_pretrained(embedder_model), CLIPProcessor.from_pretrained(embedder_model))
    return (GroundingDinoDetector(det, device=dev, box_threshold=box_threshold, text_threshold=text_threshold),
            SamSegmenter(seg, device=dev), ClipEmbedder(emb, device=dev, model_id=embedder_model))
