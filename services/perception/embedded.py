"""``embedded`` backend: offline CPU models that ship inside registry packages.

Detector + segmenter: class-agnostic depth segmentation, ``segmentation.py`` (re-exported here).
Embedder (ConSE, Norouzi et al. ICLR 2014, in the MiniLM sentence space):
  f(image) = normalize( sum_{i in top-T} p_i t_i ),  p = EfficientNet-Lite3 ImageNet probabilities,
  t_i the MiniLM embedding of ImageNet class i's name. With ``center_text_space`` every text embedding (ImageNet
  names, vocabulary labels, f_text) is first centred on the mean ImageNet-name embedding mu and renormalised,
  t~ = normalize(t - mu): MiniLM puts all object nouns in a narrow cone, and centring spreads the cosines so
  tau * cos separates labels. No table from ImageNet classes to scene labels exists anywhere: any label works.
  ImageNet classes are named by their whole synonym line ("analog clock", "packet", "coffee mug, ...").
Prior adjustment (Saerens et al., Neural Computation 2002), replacing the former CSLS hubness coordinate (which
  scaled each label's cosine by its own 1 / sqrt(1 + r_c^2 / beta^2), i.e. a per-label temperature, and made labels
  with no ImageNet neighbour into sinks): q(c) = softmax(tau cos(f_vis, e_c) + b_c), with b fitted so that the
  mean belief over unlabelled proposals of the TRAINING scenes is uniform (``calibration.prior_adjustment``). The
  proposals' fused ConSE vectors are stored (``assets/embedded_label_prior.npz``, made by ``bench/perception.py
  --fit-embedded``), so b is computed at start-up for any vocabulary and tau; the core publishes it as
  ``Vocabulary.label_log_prior``. f_vis and e_c stay plain unit vectors of the centred MiniLM space (D = 384).
Learned projection (``projection.py``, DeViSE-style, default on): f = normalize(x W) + beta normalize(f_ConSE)
  with x the crops' top-T probabilities, the SSD scores (with the SSD expert) and (``size_scale`` > 0) size and
  (``shape_rows``) shape bins of the proposal's support points, which the core hands to ``finish`` once it has
  denoised them, W a ridge fit on the TRAINING scenes towards ConSE's own map (``assets/embedded_projection.npz``,
  one entry per recipe); used only with the recipe it was fitted for.
Crops: the box crop with ``crop_margin`` context, and the masked crop (the mask's box, non-mask pixels filled with
  the box's mean colour with ``crop_fill="mean"``, black with "zero"); both are square-padded with the same fill
  and resized to the classifier's 280 x 280. The int8 EfficientNet-Lite3 has a fixed batch of 1, so it is invoked
  once per crop; with ``workers`` > 1 the crops (and the SSD pass) run on worker threads, one single-threaded
  interpreter each, while the core denoises the support points (``start_instances``, ``workers.py``; the same
  outputs bit for bit).
Prompt templates (``prompt_templates``, as CLIP's zero-shot recipe, Radford et al. 2021): every text, ImageNet
  class names and vocabulary labels alike, is embedded as the normalised mean over PROMPT_TEMPLATES ("a photo of
  a {}." ...), so both sides of the cosine are the same kind of sentence.
Visual prior (``visual_calibration``), estimated once on proposals of many random rendered views and stored as
  ``assets/embedded_visual_prior.npz`` (top-T ImageNet probabilities of the box and masked crops of every
  proposal; made by ``bench/perception.py --make-prior``):
  "mean": f = normalize(f_fused - mu_vis), mu_vis the mean fused ConSE vector of those proposals (removes the
          direction every rendered crop shares, the image-side analogue of centring the text space);
  "prior": p'_i = (p_i / (pbar_i + EPS_PRIOR)) / Z, pbar the mean probability of the proposals (the classifier's
          prior on this renderer), i.e. "Calibrate before use" (Zhao et al. ICML 2021: W = diag(p_cf)^-1) with the
          average proposal as the content-free input.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from common.messages import Frame

from .core import Proposal, crop_pair, square_pad

# the stored tables (ImageNet-name embeddings, label and visual priors) live in embedded_assets.py
from .embedded_assets import (  # noqa: F401
    ASSETS,
    LABEL_PRIOR_PATH,
    NAMES_CACHE_PATH,
    PRIOR_PATH,
    cached_text_embeddings,
    dense_probs,
    load_label_counts,
    load_label_prior,
    load_label_priors,
    load_visual_prior,
    prior_target,
    save_label_prior,
    texts_key,
)
from .projection import TextProjection, projection_inputs, support_extent

# the segmentation lived here; its names stay importable from this module
from .segmentation import (  # noqa: F401
    DZ_ABS_M,
    DZ_REL,
    FLOOR_CLEAR_M,
    PLANE_MIN_SHARE,
    PLANE_TOL_M,
    STRUCT_MARGIN_M,
    UP_NORMAL_Z,
    DepthProposer,
    depth_edges,
    normals_from_points,
    point_map,
    structure_proposals,
    support_plane_heights,
    vertical_plane_fragment,
)

# the SSD models live in ssd.py; their names stay importable from this module
from .ssd import COCO_NAMES, SSD_MIN_SCORE, SSD_SIZE, SSDDetector, SSDExpert, models_dir  # noqa: F401
from .text import MiniLMEncoder, l2_normalize
from .workers import ModelWorkers, Pending

CLASSIFIER_SIZE = 280
PROMPT_TEMPLATES = ("a photo of a {}.", "a photo of the {}.", "a close-up photo of a {}.", "a photo of a small {}.",
                    "a rendering of a {}.")
EPS_PRIOR = 1e-3


class ConSEEmbedder:
    """EfficientNet-Lite3 ImageNet probabilities mapped into the MiniLM text space by ConSE (see module doc)."""

    def __init__(self, *, encoder: MiniLMEncoder, top_k: int = 10, center: bool = True,
                 crop_margin: float = 0.5, crop_fill: str = "mean", full_names: bool = True,
                 folder: Path | None = None, num_threads: int = 2, prompt_templates: bool = False,
                 visual_calibration: str = "none", fusion_weight_crop: float = 0.75,
                 visual_prior: dict[str, np.ndarray] | None = None, prior_adjust: bool = True,
                 label_prior: tuple[np.ndarray, str] | None = None, ssd_weight: float = 0.0,
                 ssd: SSDExpert | None = None, prior_power: float = 0.0,
                 label_counts: dict[str, int] | None = None,
                 projections: Mapping[str, TextProjection] | None = None, workers: int = 1) -> None:
        from ai_edge_litert.interpreter import Interpreter

        folder = folder or models_dir()
        self.encoder = encoder
        self.top_k = top_k
        self.crop_margin = crop_margin
        if crop_fill not in ("zero", "mean"):
            raise ValueError(f"crop_fill must be zero or mean, got {crop_fill!r}")
        self.crop_fill = crop_fill
        self.fusion_weight_crop = fusion_weight_crop
        self.templates = PROMPT_TEMPLATES if prompt_templates else ("{}",)
        if visual_calibration not in ("none", "mean", "prior"):
            raise ValueError(f"visual_calibration must be none, mean or prior, got {visual_calibration!r}")
        self.visual_calibration = visual_calibration
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        # one interpreter per worker thread (an interpreter is not thread-safe), see workers.py
        interps = [Interpreter(model_path=str(folder / "efficientnet_lite3.tflite"), num_threads=num_threads)
                   for _ in range(workers)]
        for it in interps:
            it.allocate_tensors()
        self.interp = interps[0]
        self.workers = ModelWorkers(interps)
        inp, outp = self.interp.get_input_details()[0], self.interp.get_output_details()[0]
        self._in, self._out = inp["index"], outp["index"]
        self._out_scale, self._out_zero = outp["quantization"]
        lines = [line.strip() for line in (folder / "efficientnet_labels.txt").read_text().splitlines() if line.strip()]
        self.class_names = [line.split(",")[0].strip() for line in lines]
        names = lines if full_names else self.class_names
        # the 1000 class-name embeddings are stored (start-up: encoding them takes ~10 s on 2 cores)
        raw = cached_text_embeddings(self._names_key(names))
        if raw is None:
            raw = self._encode(names)
        self.mu = raw.mean(axis=0) if center else np.zeros(encoder.dim, dtype=np.float32)
        self.class_emb = self._centred(raw)  # t~_i
        self.dim = encoder.dim
        self.prior_p = np.zeros(len(lines), dtype=np.float32)  # pbar (only used by "prior")
        self.mu_vis = np.zeros(encoder.dim, dtype=np.float32)  # mu_vis (only used by "mean")
        if visual_calibration != "none":
            st = visual_prior if visual_prior is not None else load_visual_prior()
            pc = dense_probs(st["idx_crop"], st["p_crop"], len(lines))
            pm = dense_probs(st["idx_masked"], st["p_masked"], len(lines))
            self.prior_p = np.concatenate([pc, pm]).mean(axis=0)
            if visual_calibration == "mean":
                self.mu_vis = np.mean([l2_normalize(self.fused(a, b, fusion_weight_crop, calibrated=False))
                                       for a, b in zip(pc, pm, strict=True)], axis=0)
        tag = "-centred" if center else ""
        tag += "-prompts" if prompt_templates else ""
        tag += f"-vis{visual_calibration}" if visual_calibration != "none" else ""
        tag += f"-m{crop_margin:g}-{crop_fill}-w{fusion_weight_crop:g}"
        # the second expert (SSD COCO on upscaled crops), its COCO class names in the same centred text space
        self.ssd_weight = float(ssd_weight)
        self.ssd = ssd if ssd is not None or ssd_weight <= 0 else SSDExpert(folder=folder)
        self.coco_emb = self._centred(self._encode(self.ssd.names)) if self.ssd is not None else None
        tag += f"-ssd{ssd_weight:g}t{self.ssd.tile}" if self.ssd is not None and ssd_weight > 0 else ""
        #: the ConSE recipe without a learned projection (what a stored projection must have been fitted on)
        self.base_recipe = f"conse-efficientnet-lite3-top{top_k}{tag}+{encoder.model_id}"
        # the learned text-space map (projection.py) fitted for exactly this recipe (crops, weights, SSD expert)
        self.projection = (projections or {}).get(self.base_recipe)
        tag += f"-proj{self.projection.key}" if self.projection is not None else ""
        self.model_id = f"conse-efficientnet-lite3-top{top_k}{tag}+{encoder.model_id}"
        #: the recipe a stored label prior must have been made with (its proposals' f are this embedder's f)
        self.recipe = self.model_id
        # training proposals' f for the prior adjustment, when stored for this very recipe
        self.prior_f: np.ndarray | None = None
        #: target prior pi ~ training label share ** prior_power (0: uniform), see ``prior_target``
        self.prior_power = float(prior_power)
        self.label_counts: dict[str, int] = {}
        if prior_adjust:
            stored = label_prior if label_prior is not None else load_label_prior(self.recipe)
            if stored is not None and stored[1] == self.recipe:
                self.prior_f = l2_normalize(stored[0])
                self.label_counts = label_counts if label_counts is not None else load_label_counts()
        #: the fused (unnormalised) vector of each proposal of the last ``embed_instances`` call (projected when
        #: a projection is in use; ``last_conse``: before it)
        self.last_inputs = np.zeros((0, encoder.dim), dtype=np.float32)
        self.last_conse = self.last_inputs
        self.last_ssd: np.ndarray | None = None

    def _names_key(self, names: Sequence[str]) -> str:
        return texts_key(self.encoder.model_id, [tpl.format(t) for tpl in self.templates for t in names])

    def _centred(self, emb: np.ndarray) -> np.ndarray:
        return l2_normalize(emb - self.mu)

    def _encode(self, texts: Sequence[str]) -> np.ndarray:
        """MiniLM embedding of each text, averaged over the prompt templates (one template "{}": the text)."""
        acc = np.zeros((len(texts), self.encoder.dim), dtype=np.float32)
        for tpl in self.templates:
            acc += self.encoder.encode([tpl.format(t) for t in texts])
        return l2_normalize(acc)

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """Text embeddings in the space of f_vis: MiniLM, centred on the ImageNet-name mean, unit norm."""
        return self._centred(self._encode(list(texts)))

    def to_visual(self, f: np.ndarray) -> np.ndarray:
        """Map a (fused) ConSE vector into the f_vis space (unit norm)."""
        return l2_normalize(f)

    def label_log_prior(self, labels: Sequence[str], label_embeddings: np.ndarray, tau: float) -> np.ndarray | None:
        """The prior adjustment b (one per label) for this vocabulary and tau: mean softmax(tau cos + b) over the
        stored training proposals is the target prior (``prior_target``: uniform at prior_power 0); None when no
        label prior is stored for this embedder's recipe."""
        if self.prior_f is None:
            return None
        from .calibration import prior_adjustment

        target = prior_target(labels, self.label_counts, self.prior_power)
        return prior_adjustment(self.prior_f @ l2_normalize(label_embeddings).T, tau, target=target)

    def _prepare(self, img: np.ndarray, fill: np.ndarray | None) -> np.ndarray:
        return cv2.resize(padded(img, fill), (CLASSIFIER_SIZE, CLASSIFIER_SIZE), interpolation=cv2.INTER_AREA)

    def _classify(self, x: np.ndarray, interp: object | None = None) -> np.ndarray:
        it = self.interp if interp is None else interp
        it.set_tensor(self._in, x[None])  # type: ignore[attr-defined]
        it.invoke()  # type: ignore[attr-defined]
        q = it.get_tensor(self._out)[0].astype(np.float32)  # type: ignore[attr-defined]
        return (q - self._out_zero) * self._out_scale

    def probabilities(self, img: np.ndarray, fill: np.ndarray | None = None) -> np.ndarray:
        """ImageNet class probabilities (1000,) of an RGB uint8 image (square-padded with ``fill``, black when
        None, resized to 280)."""
        return self._classify(self._prepare(img, fill))

    def probabilities_batch(self, imgs: Sequence[np.ndarray],
                            fills: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
        """(len(imgs), 1000) probabilities of all crops in one call: every crop prepared first, then the
        classifier invoked per crop (its input has a fixed batch of 1; resize_tensor_input fails on this model)."""
        out = np.zeros((len(imgs), len(self.class_names)), dtype=np.float32)
        xs = [self._prepare(im, None if fills is None else fills[i]) for i, im in enumerate(imgs)]
        for i, x in enumerate(xs):
            out[i] = self._classify(x)
        return out

    def conse(self, probs: np.ndarray) -> np.ndarray:
        """ConSE embedding normalize(sum_{top-T} p_i t~_i)."""
        if self.visual_calibration == "prior":
            probs = probs / (self.prior_p + EPS_PRIOR)
            probs = probs / max(float(probs.sum()), 1e-12)
        top = np.argsort(probs)[::-1][: self.top_k]
        w = probs[top]
        if w.sum() <= 0:
            w = np.ones_like(w)
        return l2_normalize(w @ self.class_emb[top])

    def fused(self, p_crop: np.ndarray | None, p_masked: np.ndarray | None, weight_crop: float, *,
              calibrated: bool = True) -> np.ndarray:
        """w f(crop) + (1 - w) f(masked crop) from the two crops' probabilities (a None crop is skipped), minus
        mu_vis with ``visual_calibration="mean"``; not normalised, not yet in the f_vis space."""
        f = np.zeros(self.encoder.dim, dtype=np.float32)
        if weight_crop > 0 and p_crop is not None:
            f += weight_crop * self.conse(p_crop)
        if weight_crop < 1 and p_masked is not None:
            f += (1.0 - weight_crop) * self.conse(p_masked)
        if calibrated and self.visual_calibration == "mean":
            f = l2_normalize(f) - self.mu_vis
        return f

    def warm_up(self) -> None:
        """One classifier pass (and one SSD pass) on a blank crop, so that the first frame is not slower."""
        blank = np.zeros((CLASSIFIER_SIZE, CLASSIFIER_SIZE, 3), dtype=np.uint8)
        for it in self.workers.models:
            self._classify(blank, it)
        if self.ssd is not None:
            self.ssd.scores([blank])

    def ssd_conse(self, scores: np.ndarray) -> np.ndarray:
        """The SSD expert's vector: max_k s_k * normalize(sum_{top-T} s_k t~_k) over the COCO class names
        (zero when it detects nothing), so a weak detection weighs little."""
        assert self.coco_emb is not None
        if scores.max(initial=0.0) <= 0:
            return np.zeros(self.encoder.dim, dtype=np.float32)
        top = np.argsort(scores)[::-1][: self.top_k]
        return float(scores.max()) * l2_normalize(scores[top] @ self.coco_emb[top])

    def combine(self, f_img: np.ndarray, ssd_scores: np.ndarray | None) -> np.ndarray:
        """Log-linear fusion of the two experts in the cosine space: (1 - a) normalize(f_img) + a f_ssd with
        a = ``ssd_weight`` (tau cos(f, e_c) is then, up to the norm, (1 - a) tau cos(f_img, e_c) + a tau cos(f_ssd,
        e_c): a weighted sum of the experts' logits); f_img unchanged without the SSD expert."""
        if self.ssd_weight <= 0 or ssd_scores is None:
            return f_img
        return (1.0 - self.ssd_weight) * l2_normalize(f_img) + self.ssd_weight * self.ssd_conse(ssd_scores)

    def crops(self, rgb: np.ndarray, prop: Proposal) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(box crop, masked crop, padding colour) of one proposal, as the classifier gets them."""
        assert prop.mask is not None
        crop, masked = crop_pair(rgb, prop.mask, prop.box_xyxy, margin=self.crop_margin, fill=self.crop_fill)
        fill = None
        if self.crop_fill == "mean":
            x0, y0, x1, y1 = prop.box_xyxy
            region = rgb[y0:y1, x0:x1]
            fill = region.reshape(-1, 3).mean(axis=0).round().astype(np.uint8) if region.size else None
        return crop, masked, fill

    def embed_instances(self, frame: Frame, proposals: list[Proposal], *, fusion_weight_crop: float,
                        labels: Sequence[str], points: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """f_vis = normalize(w f(crop) + (1 - w) f(masked crop)) per proposal (one crop skipped at w = 0 or 1),
        fused with the SSD expert and projected as configured: ``start_instances`` then ``finish`` on all
        (``points``: each proposal's support points in the world frame; needed by a projection with size rows)."""
        pending = self.start_instances(frame, proposals, fusion_weight_crop=fusion_weight_crop, labels=labels)
        return pending.finish(range(len(proposals)), points=points)

    def start_instances(self, frame: Frame, proposals: list[Proposal], *, fusion_weight_crop: float,
                        labels: Sequence[str]) -> PendingInstances:
        """Start classifying every crop of ``proposals`` (and the SSD pass over their mosaics) on the worker
        threads and return at once (with one worker: everything done here); ``finish(keep)`` gives f_vis of the
        proposals kept. The core denoises the support points meanwhile (which proposals it keeps is known only
        then; it rarely drops one)."""
        w = fusion_weight_crop
        imgs: list[np.ndarray] = []
        fills: list[np.ndarray | None] = []
        box_crops: list[tuple[np.ndarray, np.ndarray | None]] = []
        for prop in proposals:
            crop, masked, fill = self.crops(frame.rgb, prop)
            box_crops.append((crop, fill))
            if w > 0:
                imgs.append(crop)
                fills.append(fill)
            if w < 1:
                imgs.append(masked)
                fills.append(fill)
        ssd = self.ssd
        run_ssd = None if ssd is None else (lambda: ssd.scores([padded(c, f) for c, f in box_crops]))
        pending = self.workers.run(len(imgs), len(self.class_names),
                                   lambda it, i: self._classify(self._prepare(imgs[i], fills[i]), it), run_ssd)
        return PendingInstances(self, pending, box_crops, w)

    def finish_instances(self, probs: np.ndarray, ssd_scores: np.ndarray | None, w: float, *,
                         extents_m: np.ndarray | None = None) -> np.ndarray:
        """f_vis of proposals from their crops' probabilities (box crop first), SSD scores and support-point
        extents (``projection.support_extent``; used by a projection with size rows), rows in order."""
        n = len(ssd_scores) if ssd_scores is not None else len(probs) // (int(w > 0) + int(w < 1))
        per = int(w > 0) + int(w < 1)
        raw = np.zeros((n, self.encoder.dim), dtype=np.float32)
        for i in range(n):
            pc = probs[per * i] if w > 0 else None
            pm = probs[per * i + per - 1] if w < 1 else None
            raw[i] = self.fused(pc, pm, w)
        self.last_ssd = ssd_scores
        if ssd_scores is not None and self.ssd_weight > 0:
            raw = np.stack([self.combine(raw[i], ssd_scores[i]) for i in range(len(raw))]) if len(raw) else raw
        self.last_conse = raw
        if self.projection is not None and len(raw) and w == self.fusion_weight_crop:
            x = projection_inputs(probs[0::per] if w > 0 else None, probs[per - 1::per] if w < 1 else None,
                                  ssd_scores if self.ssd_weight > 0 else None, top_k=self.top_k,
                                  extent_m=extents_m, size_scale=self.projection.size_scale,
                                  shape_rows=self.projection.shape_rows)
            raw = self.projection.apply(x, raw)
        self.last_inputs = raw
        self.last_probs = (probs, per)  # the crops' probabilities (box crop first), for the benchmarks
        return l2_normalize(raw) if len(raw) else np.zeros((0, self.dim), dtype=np.float32)


def padded(img: np.ndarray, fill: np.ndarray | None) -> np.ndarray:
    """``core.square_pad`` of an (h, w, 3) uint8 image (centred square, padding ``fill``, black when None), by
    OpenCV's border copy: the same pixels without filling the whole square first."""
    h, w = img.shape[:2]
    if h == 0 or w == 0:
        return square_pad(img, fill)
    s = max(h, w)
    y, x = (s - h) // 2, (s - w) // 2
    value = (0, 0, 0) if fill is None else tuple(int(v) for v in fill)
    return cv2.copyMakeBorder(img, y, s - h - y, x, s - w - x, cv2.BORDER_CONSTANT, value=value)


class PendingInstances:
    """Crops of a frame's proposals being classified (``ConSEEmbedder.start_instances``)."""

    def __init__(self, embedder: ConSEEmbedder, pending: Pending,
                 box_crops: list[tuple[np.ndarray, np.ndarray | None]], w: float) -> None:
        self.embedder, self.pending, self.box_crops, self.w = embedder, pending, box_crops, w

    def finish(self, keep: Iterable[int], *, points: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """(len(keep), D) f_vis of the proposals ``keep`` (indices in start order), ``points`` their denoised
        support points (world frame, one array per kept proposal; a projection with size rows needs them); waits
        for the workers. The SSD mosaics group proposals four by four, so when a proposal was dropped the SSD pass
        is redone on the kept ones' crops (as the serial path, which ran it after the drop)."""
        keep = list(keep)
        if points is not None and len(points) != len(keep):
            raise ValueError(f"{len(points)} support point sets for {len(keep)} kept proposals")
        probs, ssd_scores = self.pending.result()
        per = int(self.w > 0) + int(self.w < 1)
        e = self.embedder
        if keep != list(range(len(self.box_crops))):
            probs = probs[[per * i + j for i in keep for j in range(per)]].reshape(-1, probs.shape[1])
            if e.ssd is not None:
                ssd_scores = e.ssd.scores([padded(*self.box_crops[i]) for i in keep])
        sized = e.projection is not None and e.projection.size_scale > 0  # (only then are the extents read)
        extents = np.array([support_extent(p) for p in points]).reshape(-1, 3) if sized and points is not None \
            else None
        return e.finish_instances(probs, ssd_scores, self.w, extents_m=extents)
