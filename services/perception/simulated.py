"""``simulated`` backend: privileged masks plus a seeded sensor model of label evidence (for planner studies).

Masks are the simulator's segmentation (object id per pixel, -1 background); an id's true label comes from
``sim/ground_truth``. The visual embedding is synthesised in the MiniLM text space, so that the graph's in-frame
belief q(c) = softmax(tau cos(f_vis, e_c)) behaves like a real open-vocabulary detector:

    quality  s = g_vis * g_area * g_angle                       in [0, 1]
      g_vis   = clip(v / V_FULL, 0, 1)       v = visible pixels / pixels of the projected 3D box hull
      g_area  = 1 - exp(-A / A_REF)          A = visible pixels
      g_angle = 1 - a * (1 - |cos theta|) * ANGLE_LOSS
                a = 1 - min(extent_xy) / max(extent_xy) (flatness), theta = angle between the viewing ray and the
                normal of the object's widest vertical face (a flat box seen edge-on is hard; a mug is not)
    alpha    = s + (1 - s) * u,   u ~ U(0, 1)
    confuser c' ~ P(c') ∝ exp(KAPPA cos(e_true, e_c')), c' != true label  (text-close labels are confused)
    f_vis    = normalize(g_s (alpha e_true + (1 - alpha) e_c') + (ETA_0 + ETA (1 - s)) xi),   xi ~ N(0, I / D)
    g_s      = S_FLOOR + (1 - S_FLOOR) s        (signal weight)

As s falls the evidence is weaker against the noise (flatter q) and more often points at a text-similar label.

Errors (``errors``):
- ``independent``: every draw is seeded by (seed, frame_id, object_id): errors are independent per view, which is
  exactly the naive-Bayes assumption of the paper's update (planner studies with it are too easy).
- ``correlated`` (default): errors persist the way real perception's do. Each object has one persistent confuser
  c'_o and a persistent bias beta_o = PERSIST u_o (u_o ~ U(0, 1)), both drawn once, seeded by the object's
  identity: how much the object looks like c'_o from anywhere. A view's draws mix a part shared by every view from
  the same viewpoint cell (bearing sector of VIEW_CELL_RAD around the object, range octave) with weight RHO and a
  per-frame part:
      u     = RHO u_cell + (1 - RHO) u_frame,      xi = normalize(sqrt(RHO) xi_cell + sqrt(1 - RHO) xi_frame)
      alpha = s + (1 - s) u,    e_view = alpha e_true + (1 - alpha) e_c'_cell
      f_vis = normalize(g_s ((1 - beta_o) e_view + beta_o e_c'_o) + eta xi)
  so repeated views from one place repeat their error, and an object with a large beta_o is seen as c'_o from
  everywhere. RHO, PERSIST and ETA_0 are fitted so that per-view top-1, the concentration of each object's errors on
  one label and their persistence across nearby views match what ``embedded`` measures on scenes that none of its
  fitted parts saw (bench/fit_sensor.py; the val suite, see below).
The noise floor ETA_0 keeps even a perfect view (s = 1) from being the true label's embedding itself: with the
calibrated tau (temperature scaling, bench/perception.py --calibrate) such a view gives q(true) about 0.9, not 1,
and is wrong now and then with a small margin, as a real detector is; before this floor (ETA_0 = 0, g_s = 1) every
view with s > 0.5 was right with q(true) > 0.99, so a single view made a node's label certain and temperature
scaling could only learn "good views are never wrong". Draws use numpy's PCG64 seeded by (seed, frame_id,
object_id), so a run is reproducible. Every observation it makes is published with backend="simulated".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from common.geometry import project
from common.messages import Frame, GroundTruth, GroundTruthObject

from .core import Proposal, mask_bbox
from .text import MiniLMEncoder, l2_normalize

V_FULL = 0.75  # a fully visible object fills about this share of its box hull
A_REF = 800.0  # pixels
ANGLE_LOSS = 0.7
KAPPA = 10.0
ETA = 3.0  # noise weight that fades with quality
ETA_0 = 2.5  # noise floor of every view (see module docstring)
S_FLOOR = 0.1  # signal weight at s = 0
ERROR_MODES = ("correlated", "independent")
VIEW_CELL_RAD = math.pi / 8  # viewpoint cells: 22.5 degree bearing sectors around the object ...
RANGE_CELL = math.log(2.0)  # ... and range octaves
# Correlated mode, fitted to embedded with the learned projection on 10 VAL scenes x 16 views (bench/fit_sensor.py,
# docs/data/fit_sensor_val.txt; val, because the projection was fitted on the train scenes and is in-sample there:
# top-1 0.82): embedded top-1 0.755, error concentration 0.68, persistence 0.36; this sensor 0.62, 0.60, 0.23 (the
# best point has no noise floor at all, ETA_0 = 0: it names fewer views right, while real errors concentrate on
# one wrong label and repeat from nearby views more). Before the projection: RHO 1, PERSIST 1, ETA_0 0.5.
RHO = 1.0  # share of a view's randomness that its viewpoint cell shares (1: a cell's views err alike)
PERSIST = 0.6  # largest persistent bias of an object towards its confuser
ETA_0_CORRELATED = 0.0  # the noise floor of the correlated mode


def sensor_quality(*, visible_fraction: float, area_px: float, view_angle_rad: float, flatness: float) -> float:
    """Sensor-model quality s = g_vis * g_area * g_angle in [0, 1] (see module docstring)."""
    g_vis = min(max(visible_fraction / V_FULL, 0.0), 1.0)
    g_area = 1.0 - math.exp(-max(area_px, 0.0) / A_REF)
    g_angle = 1.0 - min(max(flatness, 0.0), 1.0) * (1.0 - abs(math.cos(view_angle_rad))) * ANGLE_LOSS
    return g_vis * g_area * g_angle


def box_hull_pixels(obj: GroundTruthObject, frame: Frame) -> int:
    """Pixels covered by the convex hull of the projected corners of the object's box (unclipped area)."""
    lo, hi = obj.box_min, obj.box_max
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    uv, z = project(corners, frame.intrinsics, frame.T_world_cam)
    uv = uv[z > 0.05]
    if len(uv) < 3:
        return 0
    hull = cv2.convexHull(uv.astype(np.float32))
    return round(cv2.contourArea(hull))


def view_geometry(obj: GroundTruthObject, T_world_cam: np.ndarray) -> tuple[float, float]:
    """(theta, flatness): angle of the horizontal viewing ray to the widest face's normal, and box flatness."""
    ext = np.asarray(obj.box_max) - np.asarray(obj.box_min)
    sx, sy = float(ext[0]), float(ext[1])
    flatness = 1.0 - min(sx, sy) / max(sx, sy, 1e-9)
    centre = (np.asarray(obj.box_min) + np.asarray(obj.box_max)) / 2.0
    ray = centre[:2] - T_world_cam[:2, 3]
    norm = float(np.linalg.norm(ray))
    if norm < 1e-9:
        return 0.0, flatness
    normal = np.array([1.0, 0.0]) if sx < sy else np.array([0.0, 1.0])  # the widest face is across the thin axis
    return math.acos(min(1.0, abs(float(ray @ normal)) / norm)), flatness


class SimulatedSensor:
    """Detector, segmenter and embedder of the ``simulated`` backend (one object, three roles)."""

    def __init__(self, *, encoder: MiniLMEncoder, seed: int = 0, errors: str = "correlated",
                 eta_0: float | None = None, rho: float = RHO, persist: float = PERSIST) -> None:
        if errors not in ERROR_MODES:
            raise ValueError(f"errors must be one of {list(ERROR_MODES)}, got {errors!r}")
        self.errors = errors
        self.eta_0 = eta_0 if eta_0 is not None else ETA_0_CORRELATED if errors == "correlated" else ETA_0
        self.rho = rho
        self.persist = persist
        self.encoder = encoder
        self.model_id = encoder.model_id
        self.dim = encoder.dim
        self.seed = seed
        self.objects: dict[int, GroundTruthObject] = {}

    def set_ground_truth(self, gt: GroundTruth) -> None:
        """Labels and boxes of the simulator's object ids."""
        self.objects = {o.object_id: o for o in gt.objects}

    # -- detector ---------------------------------------------------------------------------------------------
    def detect(self, frame: Frame, labels: Sequence[str]) -> list[Proposal]:
        """One proposal per known object id present in the privileged segmentation (mask included)."""
        seg = frame.segmentation
        if seg is None:
            return []
        ids, counts = np.unique(seg[seg >= 0], return_counts=True)
        out = []
        for oid, n in zip(ids.tolist(), counts.tolist(), strict=True):
            obj = self.objects.get(int(oid))
            if obj is None:
                continue
            mask = seg == oid
            box = mask_bbox(mask)
            assert box is not None
            hull = box_hull_pixels(obj, frame)
            out.append(Proposal(box_xyxy=box, score=1.0, mask=mask, object_id=int(oid),
                                extras={"visible_fraction": n / hull if hull > 0 else 0.0, "area_px": float(n)}))
        return out

    # -- segmenter --------------------------------------------------------------------------------------------
    def segment(self, frame: Frame, proposals: list[Proposal]) -> list[Proposal]:
        """Masks already come from the segmentation."""
        return proposals

    # -- embedder ---------------------------------------------------------------------------------------------
    @staticmethod
    def quality(obj: GroundTruthObject, T_world_cam: np.ndarray, *, visible_fraction: float,
                area_px: float) -> float:
        """Sensor-model quality s of ``obj`` seen from ``T_world_cam`` (``sensor_quality`` with its view geometry)."""
        theta, flat = view_geometry(obj, T_world_cam)
        return sensor_quality(visible_fraction=visible_fraction, area_px=area_px, view_angle_rad=theta,
                              flatness=flat)

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """MiniLM embeddings (the same space as the vocabulary)."""
        return self.encoder.encode(list(texts))

    def embed_instances(self, frame: Frame, proposals: list[Proposal], *, fusion_weight_crop: float,
                        labels: Sequence[str]) -> np.ndarray:
        """Synthetic f_vis per proposal from the sensor model (``fusion_weight_crop`` plays no role here)."""
        label_emb = self.encoder.encode(list(labels))
        out = np.zeros((len(proposals), self.dim), dtype=np.float32)
        for i, prop in enumerate(proposals):
            obj = self.objects[prop.object_id]
            s = self.quality(obj, frame.T_world_cam, visible_fraction=prop.extras.get("visible_fraction", 1.0),
                             area_px=prop.extras.get("area_px", float(prop.mask.sum()) if prop.mask is not None
                                                     else 0.0))
            prop.extras["quality"] = s
            if self.errors == "independent":
                out[i] = self.evidence(true_label=obj.label, labels=labels, label_emb=label_emb, quality=s,
                                       frame_id=frame.frame_id, object_id=prop.object_id)
            else:
                out[i] = self.correlated_evidence(true_label=obj.label, labels=labels, label_emb=label_emb,
                                                  quality=s, frame_id=frame.frame_id, object_id=prop.object_id,
                                                  cell=viewpoint_cell(obj, frame.T_world_cam))
        return out

    def evidence(self, *, true_label: str, labels: Sequence[str], label_emb: np.ndarray, quality: float,
                 frame_id: int, object_id: int) -> np.ndarray:
        """f_vis = normalize(g_s (alpha e_true + (1 - alpha) e_c') + (ETA_0 + ETA (1 - s)) xi), seeded by
        (seed, frame, object)."""
        rng = np.random.default_rng([self.seed & 0xFFFFFFFF, frame_id & 0xFFFFFFFF, object_id & 0xFFFFFFFF])
        e_true = self.encoder.encode([true_label])[0]
        s = min(max(quality, 0.0), 1.0)
        alpha = s + (1.0 - s) * rng.uniform()
        others = [j for j, lab in enumerate(labels) if lab != true_label]
        if others:
            logits = KAPPA * (label_emb[others] @ e_true)
            p = np.exp(logits - logits.max())
            e_conf = label_emb[others[rng.choice(len(others), p=p / p.sum())]]
        else:
            e_conf = e_true
        xi = rng.standard_normal(self.dim) / math.sqrt(self.dim)
        g = S_FLOOR + (1.0 - S_FLOOR) * s
        return l2_normalize(g * (alpha * e_true + (1.0 - alpha) * e_conf) + (self.eta_0 + ETA * (1.0 - s)) * xi)

    def correlated_evidence(self, *, true_label: str, labels: Sequence[str], label_emb: np.ndarray, quality: float,
                            frame_id: int, object_id: int, cell: tuple[int, int]) -> np.ndarray:
        """f_vis of the correlated mode (module docstring): persistent confuser per object, draws shared within a
        viewpoint cell, the rest per frame."""
        seed = self.seed & 0xFFFFFFFF
        oid = object_id & 0xFFFFFFFF
        r_obj = np.random.default_rng([seed, 0x0B1EC7, oid])
        r_cell = np.random.default_rng([seed, 0xCE11, oid, cell[0] & 0xFFFF, cell[1] & 0xFFFF])
        r_frame = np.random.default_rng([seed, frame_id & 0xFFFFFFFF, oid])
        e_true = self.encoder.encode([true_label])[0]
        s = min(max(quality, 0.0), 1.0)
        u = self.rho * r_cell.uniform() + (1.0 - self.rho) * r_frame.uniform()
        alpha = s + (1.0 - s) * u
        others = sorted((lab, j) for j, lab in enumerate(labels) if lab != true_label)
        beta = self.persist * r_obj.uniform()
        if others:
            idx = [j for _, j in others]
            logits = KAPPA * (label_emb[idx] @ e_true)
            p = np.exp(logits - logits.max())
            p /= p.sum()
            e_persist = label_emb[idx[r_obj.choice(len(idx), p=p)]]
            e_cell = label_emb[idx[r_cell.choice(len(idx), p=p)]]
        else:
            e_persist = e_cell = e_true
        xi = (math.sqrt(self.rho) * r_cell.standard_normal(self.dim)
              + math.sqrt(1.0 - self.rho) * r_frame.standard_normal(self.dim)) / math.sqrt(self.dim)
        g = S_FLOOR + (1.0 - S_FLOOR) * s
        e_view = alpha * e_true + (1.0 - alpha) * e_cell
        return l2_normalize(g * ((1.0 - beta) * e_view + beta * e_persist) + (self.eta_0 + ETA * (1.0 - s)) * xi)


def viewpoint_cell(obj: GroundTruthObject, T_world_cam: np.ndarray) -> tuple[int, int]:
    """(bearing sector, range octave) of the camera around the object's centre: views in one cell share draws."""
    centre = (np.asarray(obj.box_min) + np.asarray(obj.box_max)) / 2.0
    d = T_world_cam[:2, 3] - centre[:2]
    bearing = math.atan2(float(d[1]), float(d[0]))
    rng_m = max(float(np.hypot(d[0], d[1])), 1e-3)
    return math.floor((bearing + math.pi) / VIEW_CELL_RAD), math.floor(math.log(rng_m) / RANGE_CELL)
