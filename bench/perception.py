"""Perception benchmark on rendered frames of both scenes (World from services/sim).

For every scene, >= 20 viewpoints on arcs in front of the shelf, each backend (embedded, simulated) processes the
640x480 frame; predictions are matched one-to-one to the privileged segmentation (greedy, mask IoU >= 0.5).
Reports per backend: instance recall on >= 30%-visible objects (visible fraction = pixels in the scene / pixels of
the object rendered alone), precision (matched / predicted), top-1 accuracy of the in-frame belief argmax
softmax(tau cos(f_vis, e_c)) on matched instances, and median time per frame. For ``embedded`` it also compares
f_vis fusion weights (crop-only w=1, mask-only w=0, fused) and ConSE variants on the matched instances, and the
ConSE top-1 on privileged masks (comparable to the 30/77 baseline in shared/notes/models.md).
Ends with one line of JSON holding every figure.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import defaultdict

import numpy as np

from common.messages import BasePose, Frame
from services.perception.backends import build_perceiver
from services.perception.config import PerceptionConfig
from services.perception.core import Proposal, crop_pair, in_frame_belief
from services.perception.embedded import ConSEEmbedder
from services.perception.text import MiniLMEncoder
from services.sim.scenario import load_scenario
from services.sim.world import World

WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)


def viewpoints(world: World, n: int) -> list[BasePose]:
    """n base poses on three arcs (1.2-2.0 m) around the shelf front, all looking at the shelf centre."""
    gt = world.ground_truth()
    shelf = next(o for o in gt.objects if o.label == "shelf")
    c = (shelf.box_min[:2] + shelf.box_max[:2]) / 2.0
    start = world.start_pose
    front = math.atan2(start.y_m - c[1], start.x_m - c[0])
    sx, sy = world.scenario.room.size_x_m, world.scenario.room.size_y_m
    poses = []
    radii = (1.2, 1.6, 2.0)
    per = math.ceil(n / len(radii))
    for r in radii:
        for k in range(per):
            b = front + math.radians(-45 + 90 * (k + 0.5) / per)
            x, y = c[0] + r * math.cos(b), c[1] + r * math.sin(b)
            x = float(np.clip(x, -sx / 2 + 0.3, sx / 2 - 0.3))
            y = float(np.clip(y, -sy / 2 + 0.3, sy / 2 - 0.3))
            poses.append(BasePose(x_m=x, y_m=y, yaw_rad=math.atan2(c[1] - y, c[0] - x)))
    return poses[:n]


def match(pred_masks: list[np.ndarray], seg: np.ndarray, ids: list[int]) -> dict[int, tuple[int, float]]:
    """Greedy one-to-one matching by mask IoU >= 0.5: prediction index -> (object id, IoU)."""
    cands = []
    for i, m in enumerate(pred_masks):
        for oid in ids:
            g = seg == oid
            inter = int((m & g).sum())
            if inter:
                iou = inter / int((m | g).sum())
                if iou >= 0.5:
                    cands.append((iou, i, oid))
    out: dict[int, tuple[int, float]] = {}
    used: set[int] = set()
    for iou, i, oid in sorted(cands, reverse=True):
        if i not in out and oid not in used:
            out[i] = (oid, iou)
            used.add(oid)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--scenes", default="simple,challenging")
    ap.add_argument("--backends", default="embedded,simulated")
    ap.add_argument("--fusion-weight", type=float, default=None)
    args = ap.parse_args()
    encoder = MiniLMEncoder()
    results: dict[str, dict] = {}
    times: dict[str, list[float]] = defaultdict(list)
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    # embedded f_vis variants on matched instances: key -> [correct, total]
    variants: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    gt_mask_correct = [0, 0]
    # plain ConSE (the notes' baseline recipe): first class name, no centring, no CSLS
    raw_conse = ConSEEmbedder(encoder=encoder, top_k=10, center=False, csls=False, full_names=False)
    for scene in args.scenes.split(","):
        scen = load_scenario(scene)
        world = World.from_scenario(scen)
        try:
            gt = world.ground_truth()
            labels_of = {o.object_id: o.label for o in gt.objects}
            kind_of = {o.object_id: o.kind for o in gt.objects}
            vocab = list(scen.vocabulary)
            perceivers = {}
            for be in args.backends.split(","):
                kw = {} if args.fusion_weight is None else {"fusion_weight_crop": args.fusion_weight}
                p = build_perceiver(PerceptionConfig(backend=be, vocabulary=vocab, **kw), encoder=encoder)
                if be == "simulated":
                    p.detector.set_ground_truth(gt)  # type: ignore[attr-defined]
                perceivers[be] = p
            emb = perceivers.get("embedded")
            for vi, pose in enumerate(viewpoints(world, args.views)):
                T = world.camera_pose_for(pose)
                r = world.render(T)
                seg = r.segmentation
                present = [int(i) for i in np.unique(seg) if i >= 0]
                vis = {}
                for oid in present:
                    alone = int((world.render_alone(oid, T).segmentation == oid).sum())
                    vis[oid] = float((seg == oid).sum()) / alone if alone else 0.0
                targets = [oid for oid in present if vis[oid] >= 0.3 and kind_of[oid] == "object"]
                frame = Frame(frame_id=vi, goal_id=0, stamp_s=float(vi), T_world_cam=r.T_world_cam,
                              intrinsics=r.intrinsics, rgb=r.rgb, depth=r.depth, segmentation=seg)
                for be, p in perceivers.items():
                    t0 = time.perf_counter()
                    obs = p.process(frame)
                    times[be].append(time.perf_counter() - t0)
                    masks = []
                    for o in obs.observations:
                        m = np.zeros(seg.shape, bool)
                        x0, y0, x1, y1 = o.bbox_xyxy.tolist()
                        m[y0:y1, x0:x1] = o.mask
                        masks.append(m)
                    mt = match(masks, seg, present)
                    c = counts[be]
                    c["pred"] += len(masks)
                    c["pred_matched"] += len(mt)
                    c["targets"] += len(targets)
                    matched_targets = {oid for (oid, _) in mt.values() if oid in targets}
                    c["targets_found"] += len(matched_targets)
                    for i, (oid, _) in mt.items():
                        if kind_of[oid] != "object":
                            continue
                        o = obs.observations[i]
                        ok = vocab[int(np.argmax(o.label_scores))] == labels_of[oid]
                        c["label_total"] += 1
                        c["label_correct"] += int(ok)
                        if be == "embedded" and emb is not None:
                            e = emb.embedder
                            crop, masked = crop_pair(r.rgb, masks[i], tuple(o.bbox_xyxy.tolist()),
                                                     margin=e.crop_margin)  # type: ignore[attr-defined]
                            pc, pm = e.probabilities(crop), e.probabilities(masked)  # type: ignore[attr-defined]
                            for space, model in (("csls", e), ("conse", raw_conse)):
                                E = model.embed_text(vocab)
                                for k in (5, 10, 20):
                                    model.top_k = k
                                    fc, fm = model.conse(pc), model.conse(pm)
                                    for w in WEIGHTS:
                                        f = model.to_visual(w * fc + (1 - w) * fm)
                                        q = in_frame_belief(f, E, 30.0)[0]
                                        v = variants[f"{space}_top{k}_w{w}"]
                                        v[0] += int(vocab[int(q.argmax())] == labels_of[oid])
                                        v[1] += 1
                            e.top_k = 10  # type: ignore[attr-defined]
                            raw_conse.top_k = 10
                # ConSE on privileged masks (notes' probe): fused default weight, centred space
                if emb is not None:
                    for oid in targets:
                        g = seg == oid
                        ys, xs = np.nonzero(g)
                        box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
                        f = emb.embedder.embed_instances(frame, [Proposal(box_xyxy=box, mask=g)],
                                                         fusion_weight_crop=emb.params.fusion_weight_crop,
                                                         labels=vocab)
                        q = in_frame_belief(f, emb.label_embeddings, 30.0)[0]
                        gt_mask_correct[0] += int(vocab[int(q.argmax())] == labels_of[oid])
                        gt_mask_correct[1] += 1
                print(f"{scene} view {vi}: {len(targets)} targets, " + ", ".join(
                    f"{be} {counts[be]['targets_found']}/{counts[be]['targets']}" for be in perceivers), flush=True)
        finally:
            world.close()
    for be, c in counts.items():
        results[be] = {
            "recall_visible30": c["targets_found"] / max(1, c["targets"]),
            "precision": c["pred_matched"] / max(1, c["pred"]),
            "top1_matched": c["label_correct"] / max(1, c["label_total"]),
            "matched_labelled": c["label_total"],
            "median_ms": 1000 * float(np.median(times[be])),
            "frames": len(times[be]),
        }
    var = {k: v[0] / max(1, v[1]) for k, v in variants.items()}
    if var:
        best = max(var, key=var.get)
        results["embedded_variants"] = var
        results["embedded_best_variant"] = {"name": best, "top1": var[best], "n": variants[best][1]}
    if gt_mask_correct[1]:
        results["embedded_top1_on_privileged_masks"] = {"correct": gt_mask_correct[0], "total": gt_mask_correct[1]}
    for be in counts:
        print(f"{be}: " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                    for k, v in results[be].items()))
    if var:
        for k in sorted(var, key=var.get, reverse=True)[:8]:
            print(f"  variant {k}: top1={var[k]:.3f}")
    print(json.dumps(results))


if __name__ == "__main__":
    main()
