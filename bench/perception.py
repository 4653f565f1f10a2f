"""Perception benchmark on rendered frames of both scenes (World from services/sim).

For every scene, >= 20 viewpoints on arcs in front of the shelf, each backend (embedded, simulated) processes the
640x480 frame; predictions are matched one-to-one to the privileged segmentation (greedy, mask IoU >= 0.5).
Reports per backend: instance recall on >= 30%-visible objects and furniture (``embedded_nostruct``: the embedded
backend without its furniture proposals, for before/after) (visible fraction = pixels in the scene / pixels of
the object rendered alone), precision (matched / predicted), top-1 accuracy of the in-frame belief argmax
softmax(tau cos(f_vis, e_c)) on matched instances, and median time per frame. For ``embedded`` it also compares
f_vis fusion weights (crop-only w=1, mask-only w=0, fused) and ConSE variants on the matched instances, and the
ConSE top-1 on privileged masks (comparable to the 30/77 baseline in shared/notes/models.md).
Ends with one line of JSON holding every figure.

``--calibrate``: temperature scaling (Guo et al. 2017) of q(c) = softmax(tau cos(f_vis, e_c)) per backend. Seeded
random viewpoints in free space around the shelf (both scenes; a cell is free when the prior occupancy map is free
within the robot footprint), every matched instance (objects and furniture, IoU >= 0.5) gives its cosines to the
scene vocabulary and its true label; tau minimises the NLL over them. Prints NLL / ECE (10 bins) / top-1 / mean
confidence before (tau 30, and the graph's old 100) and after, a 2-fold check (fit on even views, evaluated on odd),
and for ``simulated`` the belief per sensor-quality band. Ends with one line of JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import os
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.messages import BasePose, Frame, GroundTruth, GroundTruthObject
from services.perception.backends import build_perceiver
from services.perception.calibration import calibration_report, fit_temperature
from services.perception.config import PerceptionConfig
from services.perception.core import Proposal, crop_pair, in_frame_belief
from services.perception.embedded import ConSEEmbedder
from services.perception.projection import support_extent
from services.perception.simulated import SimulatedSensor, box_hull_pixels
from services.perception.text import MiniLMEncoder
from services.sim.scenario import load_scenario
from services.sim.world import World

WEIGHTS = (0.0, 0.25, 0.5, 0.75, 1.0)


def viewpoints(world: World, n: int) -> list[BasePose]:
    """n base poses on three arcs (1.2-2.0 m) around the shelf front, all looking at the shelf centre."""
    gt = world.ground_truth()
    shelf = _target(gt)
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


def _target(gt: GroundTruth) -> GroundTruthObject:
    """What the views look at: the shelf (paper scenes), else the furniture holding the most objects."""
    shelf = next((o for o in gt.objects if o.label == "shelf"), None)
    if shelf is not None:
        return shelf
    held = defaultdict(int)
    for r in gt.relations:
        if r.relation in ("on", "inside"):
            held[r.object] += 1
    furniture = [o for o in gt.objects if o.kind == "furniture"]
    return max(furniture, key=lambda o: held[o.object_id])


def random_viewpoints(world: World, n: int, *, seed: int, min_range_m: float = 0.8,
                      max_range_m: float = 3.0, yaw_jitter_deg: float = 20.0) -> list[BasePose]:
    """n seeded base poses uniform in free space at ``min_range_m``-``max_range_m`` from the shelf centre, yawed at
    it +- ``yaw_jitter_deg`` (free: every occupancy cell within the footprint radius + 5 cm is free)."""
    rng = np.random.default_rng(seed)
    gt = world.ground_truth()
    shelf = _target(gt)
    c = (shelf.box_min[:2] + shelf.box_max[:2]) / 2.0
    occ = world.occupancy_map(0.05)
    grid = occ.grid
    clear_m = world.scenario.robot.footprint_radius_m + 0.05
    sx, sy = world.scenario.room.size_x_m, world.scenario.room.size_y_m
    poses: list[BasePose] = []
    for _ in range(200 * n):
        if len(poses) == n:
            break
        x, y = rng.uniform(-sx / 2, sx / 2), rng.uniform(-sy / 2, sy / 2)
        r = math.hypot(x - c[0], y - c[1])
        if not min_range_m <= r <= max_range_m:
            continue
        c0 = int((x - clear_m - occ.origin_x_m) / occ.resolution_m)
        c1 = int((x + clear_m - occ.origin_x_m) / occ.resolution_m) + 1
        r0 = int((y - clear_m - occ.origin_y_m) / occ.resolution_m)
        r1 = int((y + clear_m - occ.origin_y_m) / occ.resolution_m) + 1
        if c0 < 0 or r0 < 0 or r1 > grid.shape[0] or c1 > grid.shape[1] or grid[r0:r1, c0:c1].any():
            continue
        yaw = math.atan2(c[1] - y, c[0] - x) + math.radians(rng.uniform(-yaw_jitter_deg, yaw_jitter_deg))
        poses.append(BasePose(x_m=float(x), y_m=float(y), yaw_rad=float(yaw)))
    return poses


def calibrate(args: argparse.Namespace) -> None:
    """Fit tau per backend by temperature scaling on matched instances of random views (see module doc)."""
    encoder = MiniLMEncoder()
    backends = args.backends.split(",")
    data: dict[str, dict[str, list]] = {be: defaultdict(list) for be in backends}
    for si, scene in enumerate(args.scenes.split(",")):
        scen = load_scenario(scene)
        world = World.from_scenario(scen)
        try:
            gt = world.ground_truth()
            labels_of = {o.object_id: o.label for o in gt.objects}
            objs = {o.object_id: o for o in gt.objects}
            vocab = list(scen.vocabulary)
            perceivers = {}
            for be in backends:
                p = build_perceiver(PerceptionConfig(backend=be, vocabulary=vocab), encoder=encoder)
                if be == "simulated":
                    p.detector.set_ground_truth(gt)  # type: ignore[attr-defined]
                perceivers[be] = p
            poses = random_viewpoints(world, args.views, seed=args.seed + 1000 * si)
            for vi, pose in enumerate(poses):
                T = world.camera_pose_for(pose)
                r = world.render(T)
                seg = r.segmentation
                present = [int(i) for i in np.unique(seg) if i >= 0]
                frame = frame_of(r, vi)
                line = []
                for be, p in perceivers.items():
                    obs = p.process(frame)
                    masks = full_masks(obs, seg.shape)
                    mt = match(masks, seg, present)
                    for i, (oid, _) in mt.items():
                        if labels_of[oid] not in vocab:
                            continue
                        o = obs.observations[i]
                        d = data[be]
                        d["cos"].append(p.label_embeddings @ o.f_vis)
                        d["y"].append(vocab.index(labels_of[oid]))
                        d["fold"].append(vi % 2)
                        d["furniture"].append(objs[oid].kind != "object")
                        if be == "simulated":
                            n_px = int((seg == oid).sum())
                            hull = box_hull_pixels(objs[oid], frame)
                            d["quality"].append(SimulatedSensor.quality(
                                objs[oid], r.T_world_cam, visible_fraction=n_px / hull if hull else 0.0,
                                area_px=float(n_px)))
                    line.append(f"{be} {len(mt)} matched")
                print(f"{scene} view {vi} ({pose.x_m:+.2f}, {pose.y_m:+.2f}, {math.degrees(pose.yaw_rad):+.0f} deg): "
                      + ", ".join(line), flush=True)
        finally:
            world.close()
    results: dict[str, dict] = {}
    for be in backends:
        d = data[be]
        if not d["y"]:
            continue
        # Scenes have vocabularies of different sizes: pad with -inf (a label that is not there gets q = 0).
        width = max(len(c) for c in d["cos"])
        S = np.full((len(d["cos"]), width), -np.inf)
        for i, c in enumerate(d["cos"]):
            S[i, : len(c)] = c
        y, fold = np.array(d["y"]), np.array(d["fold"])
        tau = fit_temperature(S, y)
        res: dict = {"tau_fitted": tau, "n": len(y)}
        for name, t in (("before_tau30", 30.0), ("before_tau100", 100.0), ("after", tau)):
            res[name] = calibration_report(S, y, t)
        tau_even = fit_temperature(S[fold == 0], y[fold == 0])
        res["twofold"] = {"tau_even_views": tau_even,
                          "odd_views_before_tau30": calibration_report(S[fold == 1], y[fold == 1], 30.0),
                          "odd_views_after": calibration_report(S[fold == 1], y[fold == 1], tau_even)}
        if be == "simulated":
            qual = np.array(d["quality"])
            bands = {}
            for lo, hi in ((0.0, 0.2), (0.2, 0.5), (0.5, 0.8), (0.8, 1.01)):
                sel = (qual >= lo) & (qual < hi)
                if sel.any():
                    bands[f"s{lo:.1f}-{min(hi, 1.0):.1f}"] = calibration_report(S[sel], y[sel], tau)
            res["by_quality"] = bands
        results[be] = res
    for be, res in results.items():
        print(f"== {be}: tau fitted {res['tau_fitted']:.2f} on {res['n']} matched instances")
        for name in ("before_tau30", "before_tau100", "after"):
            rep = res[name]
            print(f"  {name:14s} tau={rep['tau']:7.2f} NLL={rep['nll']:.3f} ECE={rep['ece']:.3f} "
                  f"top1={rep['top1']:.3f} conf={rep['mean_confidence']:.3f} H={rep['mean_entropy_nats']:.2f}")
        tf = res["twofold"]
        print(f"  2-fold: tau(even)={tf['tau_even_views']:.2f}; odd views ECE {tf['odd_views_before_tau30']['ece']:.3f}"
              f" (tau 30) -> {tf['odd_views_after']['ece']:.3f}, NLL {tf['odd_views_before_tau30']['nll']:.3f} -> "
              f"{tf['odd_views_after']['nll']:.3f}")
        for band, rep in res.get("by_quality", {}).items():
            print(f"  quality {band}: n={rep['n']} top1={rep['top1']:.3f} conf={rep['mean_confidence']:.3f} "
                  f"H={rep['mean_entropy_nats']:.2f} nats")
    print(json.dumps(results))


def frame_of(r, frame_id: int) -> Frame:  # type: ignore[no-untyped-def]
    """A bus Frame of one World render (privileged segmentation included)."""
    return Frame(frame_id=frame_id, goal_id=0, stamp_s=float(frame_id), T_world_cam=r.T_world_cam,
                 intrinsics=r.intrinsics, rgb=r.rgb, depth=r.depth, segmentation=r.segmentation)


def full_masks(obs: object, shape: tuple[int, ...]) -> list[np.ndarray]:
    """Each observation's bbox-cropped mask pasted into a full-image boolean mask."""
    masks = []
    for o in obs.observations:  # type: ignore[attr-defined]
        m = np.zeros(shape, bool)
        x0, y0, x1, y1 = o.bbox_xyxy.tolist()
        m[y0:y1, x0:x1] = o.mask
        masks.append(m)
    return masks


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


VARIANTS = {  # name -> ConSEEmbedder options (label-method comparison, --labels)
    "baseline": {},
    "prompts": {"prompt_templates": True},
    "mean": {"visual_calibration": "mean"},
    "prior": {"visual_calibration": "prior"},
    "prompts+mean": {"prompt_templates": True, "visual_calibration": "mean"},
    "prompts+prior": {"prompt_templates": True, "visual_calibration": "prior"},
    "baseline w=1": {"w": 1.0},
    "prompts w=1": {"prompt_templates": True, "w": 1.0},
    "mean w=1": {"visual_calibration": "mean", "w": 1.0},
    "prompts+mean w=1": {"prompt_templates": True, "visual_calibration": "mean", "w": 1.0},
    "prior w=1": {"visual_calibration": "prior", "w": 1.0},
}


def collect(args: argparse.Namespace, *, seed: int, all_proposals: bool) -> dict[str, list]:
    """Seeded random views of every scene through the embedded backend (current config): per-frame ms, per
    prediction (matched or not, share of its pixels on room background = walls/floor, seg id -1) and, per matched
    instance (every proposal with ``all_proposals``), the ImageNet probabilities of its box and masked crops."""
    encoder = MiniLMEncoder()
    rows: dict[str, list] = defaultdict(list)
    for si, scene in enumerate(args.scenes.split(",")):
        scen = load_scenario(scene)
        world = World.from_scenario(scen)
        try:
            objs = {o.object_id: o for o in world.ground_truth().objects}
            vocab = list(scen.vocabulary)
            rows["vocab"].append(vocab)
            p = build_perceiver(PerceptionConfig(backend="embedded", vocabulary=vocab,
                                                 drop_wall_fragments=not args.keep_walls), encoder=encoder)
            e = p.embedder
            for vi, pose in enumerate(random_viewpoints(world, args.views, seed=seed + 1000 * si)):
                r = world.render(world.camera_pose_for(pose))
                seg = r.segmentation
                present = [int(i) for i in np.unique(seg) if i >= 0]
                frame = frame_of(r, vi)
                t0 = time.perf_counter()
                obs = p.process(frame)
                rows["ms"].append(1000 * (time.perf_counter() - t0))
                masks = full_masks(obs, seg.shape)
                mt = match(masks, seg, present)
                for i, m in enumerate(masks):
                    rows["pred"].append((si, vi, int(i in mt), float((seg[m] < 0).mean())))
                    if i not in mt and not all_proposals:
                        continue
                    crop, masked = crop_pair(r.rgb, m, tuple(obs.observations[i].bbox_xyxy.tolist()),
                                             margin=e.crop_margin)  # type: ignore[attr-defined]
                    rows["pc"].append(e.probabilities(crop))  # type: ignore[attr-defined]
                    rows["pm"].append(e.probabilities(masked))  # type: ignore[attr-defined]
                    o = objs[mt[i][0]] if i in mt else None
                    rows["inst"].append((si, vi, vocab.index(o.label) if o and o.label in vocab else -1,
                                         int(o is not None and o.kind == "object")))
                print(f"{scene} view {vi}: {len(masks)} predictions, {len(mt)} matched, {rows['ms'][-1]:.0f} ms",
                      flush=True)
        finally:
            world.close()
    return rows


def make_prior(args: argparse.Namespace) -> None:
    """Write assets/embedded_visual_prior.npz: top-T probabilities of both crops of every embedded proposal."""
    from services.perception.embedded import PRIOR_PATH

    rows = collect(args, seed=args.seed, all_proposals=True)
    k = 10
    pc, pm = np.array(rows["pc"]), np.array(rows["pm"])
    ic, im = np.argsort(-pc, axis=1)[:, :k], np.argsort(-pm, axis=1)[:, :k]
    cmd = (f"bench/perception.py --make-prior --views {args.views} --seed {args.seed} --scenes {args.scenes}")
    np.savez_compressed(PRIOR_PATH, idx_crop=ic.astype(np.int16), p_crop=np.take_along_axis(pc, ic, 1).astype(
        np.float32), idx_masked=im.astype(np.int16), p_masked=np.take_along_axis(pm, im, 1).astype(np.float32),
        command=np.array(cmd))
    print(json.dumps({"prior_path": str(PRIOR_PATH), "proposals": len(pc), "command": cmd}))


def label_report(args: argparse.Namespace) -> None:
    """Label methods (VARIANTS) on the same matched instances of seeded random views of both scenes: top-1 and the
    labels that absorb others (hubs), on even views (dev) and odd views (held out); plus precision, background
    false positives and ms/frame of the current detector."""
    from services.perception.calibration import fit_temperature

    if args.cache and Path(args.cache).exists():
        with np.load(args.cache, allow_pickle=False) as z:
            rows = {k: z[k] for k in ("inst", "pc", "pm", "pred", "ms")}
            rows["vocab"] = json.loads(str(z["vocab"]))
    else:
        rows = collect(args, seed=args.seed, all_proposals=False)
        if args.cache:
            np.savez_compressed(args.cache, **{k: np.array(rows[k]) for k in ("inst", "pc", "pm", "pred", "ms")},
                                vocab=np.array(json.dumps(rows["vocab"])))
    encoder = MiniLMEncoder()
    inst = np.array(rows["inst"])
    pc, pm = np.array(rows["pc"]), np.array(rows["pm"])
    pred = np.array(rows["pred"])
    keep = inst[:, 2] >= 0
    w0 = 0.75  # the fusion weight the masked crop's probabilities were computed for (both crops are stored)
    out: dict = {"views_per_scene": args.views, "seed": args.seed,
                 "precision": float(pred[:, 2].mean()), "predictions": len(pred),
                 "false_pos_mostly_background": int(((pred[:, 2] == 0) & (pred[:, 3] > 0.5)).sum()),
                 "median_ms": float(np.median(rows["ms"])), "variants": {}}
    for name, opts in VARIANTS.items():
        opts = dict(opts)
        w = float(opts.pop("w", w0))
        e = ConSEEmbedder(encoder=encoder, fusion_weight_crop=w, **opts)
        res: dict = {}
        cos_rows = []
        for j in range(len(inst)):
            vocab = rows["vocab"][inst[j, 0]]
            E = e.embed_text(vocab)
            f = e.to_visual(e.fused(pc[j], pm[j], w))
            cos_rows.append(E @ f)
        for split, sel in (("dev", keep & (inst[:, 1] % 2 == 0)), ("heldout", keep & (inst[:, 1] % 2 == 1))):
            objs = sel & (inst[:, 3] == 1)
            ok = [int(np.argmax(cos_rows[j])) == inst[j, 2] for j in np.flatnonzero(objs)]
            absorbed: dict[str, int] = defaultdict(int)
            for j in np.flatnonzero(objs):
                vocab = rows["vocab"][inst[j, 0]]
                k = int(np.argmax(cos_rows[j]))
                if k != inst[j, 2]:
                    absorbed[vocab[k]] += 1
            hubs = sorted(absorbed.items(), key=lambda kv: -kv[1])[:4]
            res[split] = {"top1_objects": float(np.mean(ok)) if ok else 0.0, "n": len(ok),
                          "top1_all": float(np.mean([int(np.argmax(cos_rows[j])) == inst[j, 2]
                                                     for j in np.flatnonzero(sel)])),
                          "hubs": hubs}
        dev = np.flatnonzero(keep & (inst[:, 1] % 2 == 0))
        same = all(len(cos_rows[j]) == len(cos_rows[dev[0]]) for j in dev)
        if same and len(dev):
            res["tau_dev"] = fit_temperature(np.stack([cos_rows[j] for j in dev]), inst[dev, 2])
        out["variants"][name] = res
        print(f"{name:16s} dev top1 {res['dev']['top1_objects']:.3f} (n={res['dev']['n']}) held-out "
              f"{res['heldout']['top1_objects']:.3f} (n={res['heldout']['n']}) hubs(held-out) "
              f"{res['heldout']['hubs']}", flush=True)
    print(f"precision {out['precision']:.3f} ({out['predictions']} predictions), background FPs "
          f"{out['false_pos_mostly_background']}, median {out['median_ms']:.0f} ms/frame")
    print(json.dumps(out))


# ---------------------------------------------------------------------------------------------------------------
# Cached frames (--render-frames) and the label benchmark on them (--eval-frames, --fit-embedded)


def render_frames(args: argparse.Namespace) -> None:
    """Render ``--views`` seeded random views (the ``--calibrate`` sampler, seed + 1000 scene index) of every scene
    into one npz per scene under ``--render-frames`` (RGB, depth, segmentation, pose, intrinsics, ground-truth
    labels and kinds, vocabulary): the label benchmarks then run without the simulator."""
    out = Path(args.render_frames)
    out.mkdir(parents=True, exist_ok=True)
    for si, scene in enumerate(args.scenes.split(",")):
        scen = load_scenario(scene)
        world = World.from_scenario(scen)
        try:
            gt = world.ground_truth()
            meta = {"scene": scene, "vocabulary": list(scen.vocabulary), "seed": args.seed + 1000 * si,
                    "objects": {str(o.object_id): [o.label, o.kind] for o in gt.objects}}
            rs = [world.render(world.camera_pose_for(pose))
                  for pose in random_viewpoints(world, args.views, seed=args.seed + 1000 * si)]
        finally:
            world.close()
        k = rs[0].intrinsics
        np.savez_compressed(out / f"{si:02d}-{Path(scene).stem}.npz", rgb=np.stack([r.rgb for r in rs]),
                            depth=np.stack([r.depth for r in rs]),
                            seg=np.stack([r.segmentation for r in rs]).astype(np.int16),
                            T=np.stack([r.T_world_cam for r in rs]),
                            K=np.array([k.width, k.height, k.fx, k.fy, k.cx, k.cy], np.float64),
                            meta=np.array(json.dumps(meta)))
        print(f"{scene}: {len(rs)} views -> {out}", flush=True)


def cached_scenes(dirs: str):  # type: ignore[no-untyped-def]
    """Yield (meta, frames, segmentations) per cached scene file of the comma-separated folders."""
    from common.geometry import PinholeIntrinsics

    for d in dirs.split(","):
        for f in sorted(Path(d).glob("*.npz")):
            with np.load(f, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                w, h, fx, fy, cx, cy = z["K"].tolist()
                k = PinholeIntrinsics(width=int(w), height=int(h), fx=fx, fy=fy, cx=cx, cy=cy)
                frames = [Frame(frame_id=i, goal_id=0, stamp_s=float(i), T_world_cam=z["T"][i], intrinsics=k,
                                rgb=z["rgb"][i], depth=z["depth"][i], segmentation=z["seg"][i].astype(np.int32))
                          for i in range(len(z["T"]))]
            yield meta, frames


def parse_overrides(items: list[str]) -> dict:
    """``--set key=value`` pairs as PerceptionConfig keyword arguments (JSON values, else strings)."""
    out: dict = {}
    for item in items or []:
        key, _, val = item.partition("=")
        try:
            out[key] = json.loads(val)
        except json.JSONDecodeError:
            out[key] = val
    return out


#: --synonyms: each scene label replaced by a common synonym (a person's word for the same thing), and distractors
SYNONYMS = {
    "banana": "plantain", "book": "novel", "bottle": "flask", "bowl": "dish", "box": "carton", "cabinet": "cupboard",
    "can": "tin", "candle": "taper", "canister": "tin container", "cereal box": "breakfast cereal packet",
    "clock": "timepiece", "container": "bin", "glasses case": "spectacle case", "handle": "grip", "keyboard":
    "computer keyboard", "knob": "door knob", "lamp": "light", "laptop": "notebook computer", "mug": "coffee cup",
    "pen": "ballpoint", "phone": "mobile phone", "plate": "dinner plate", "potted plant": "houseplant",
    "remote control": "remote", "scissors": "shears", "shelf": "bookcase", "stapler": "paper stapler", "table":
    "desk", "toothbrush": "tooth brush", "toy": "teddy bear", "tray": "serving tray", "vase": "flower pot",
}
SYNONYM_DISTRACTORS = ("hammer", "sock", "wallet", "umbrella", "helmet", "guitar", "pillow", "kettle", "shoe",
                       "backpack", "towel", "glove", "spoon", "fork", "hat", "wrench", "comb", "candle holder",
                       "speaker", "sponge")


def synonym_vocabulary(vocab: list[str]) -> list[str]:
    """The scene vocabulary with every label replaced by its SYNONYMS entry, plus the 20 distractors (in the order
    labels first, so index i still names label i)."""
    out = [SYNONYMS.get(v, v) for v in vocab]
    return out + [d for d in SYNONYM_DISTRACTORS if d not in out]


def eval_frames(args: argparse.Namespace) -> dict:
    """The embedded backend (current config plus ``--set`` overrides) on cached frames: object top-1 on matched
    instances (greedy mask IoU >= 0.5), the share of the errors each label absorbs, furniture top-1, precision, ms
    per frame; with ``--collect`` also every prediction's fused ConSE inputs for ``--fit-embedded``. Detection:
    recall per kind and furniture label, unmatched predictions by cause (``bench/segmentation.py``)."""
    from segmentation import load_alone, print_summary, summary, tally

    alone = load_alone(getattr(args, "alone", None))
    det: dict = defaultdict(int)
    encoder = MiniLMEncoder()
    overrides = parse_overrides(args.set)
    c: dict = defaultdict(int)
    absorbed: dict[str, int] = defaultdict(int)
    absorbed_from: dict[str, Counter[str]] = defaultdict(Counter)
    ms: list[float] = []
    collected: dict[str, list] = defaultdict(list)
    by_depth: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for si, (meta, frames) in enumerate(cached_scenes(args.eval_frames)):
        vocab = meta["vocabulary"]
        if args.synonyms:
            vocab = synonym_vocabulary(vocab)
        objs = {int(k): v for k, v in meta["objects"].items()}
        p = build_perceiver(PerceptionConfig(backend=args.backends.split(",")[0], vocabulary=vocab, **overrides),
                            encoder=encoder)
        if hasattr(p.detector, "set_ground_truth"):
            raise SystemExit("--eval-frames runs the embedded or openvocab backend (no ground truth in the cache)")
        for frame in frames:
            seg = frame.segmentation
            assert seg is not None
            present = [int(i) for i in np.unique(seg) if i >= 0]
            t0 = time.perf_counter()
            obs = p.process(frame)
            ms.append(1000 * (time.perf_counter() - t0))
            masks = full_masks(obs, seg.shape)
            mt = match(masks, seg, present)
            views = alone.get(meta["scene"])
            tally(det, masks, mt, seg, objs, alone=None if views is None else views[frame.frame_id])
            depth_recall(by_depth, mt, seg, frame.depth, objs)
            c["pred"] += len(masks)
            c["pred_matched"] += len(mt)
            for i, o in enumerate(obs.observations):
                if args.collect and hasattr(p.embedder, "last_inputs"):
                    collected["f"].append(p.embedder.last_conse[i])  # type: ignore[attr-defined]
                    probs, per = p.embedder.last_probs  # type: ignore[attr-defined]
                    collected["p1"].append(probs[per * i].astype(np.float16))
                    collected["p2"].append(probs[per * i + per - 1].astype(np.float16))
                    # the support points' metric extent (5-95% per world axis): the projection's size rows
                    collected["ext"].append(support_extent(o.points))
                    ssd = p.embedder.last_ssd  # type: ignore[attr-defined]
                    if ssd is not None:
                        collected["ssd"].append(ssd[i])
                    y, is_obj = -1, 0
                    if i in mt:
                        label, kind = objs[mt[i][0]]
                        y = meta["vocabulary"].index(label) if label in meta["vocabulary"] else -1
                        is_obj = int(kind == "object")
                    collected["y"].append(y)
                    collected["obj"].append(is_obj)
                    collected["scene"].append(si)
                if i not in mt:
                    continue
                label, kind = objs[mt[i][0]]
                if label not in meta["vocabulary"]:
                    continue
                want = vocab[meta["vocabulary"].index(label)]
                got = vocab[int(np.argmax(o.label_scores))]
                pre = "label" if kind == "object" else "furniture_label"
                c[f"{pre}_total"] += 1
                c[f"{pre}_correct"] += int(got == want)
                if kind == "object" and got != want:
                    absorbed[got] += 1
                    absorbed_from[got][want] += 1
        if args.collect:
            collected["vocab"].append(vocab)
            collected["meta_vocab"].append(meta["vocabulary"])
        print(f"{meta['scene']}: {c['label_correct']}/{c['label_total']} objects right so far, "
              f"median {np.median(ms):.0f} ms", flush=True)
    errors = max(1, c["label_total"] - c["label_correct"])
    hubs = sorted(absorbed.items(), key=lambda kv: -kv[1])
    res = {"frames": args.eval_frames, "set": overrides, "synonyms": args.synonyms,
           "top1_objects": c["label_correct"] / max(1, c["label_total"]), "objects": c["label_total"],
           "top1_furniture": c["furniture_label_correct"] / max(1, c["furniture_label_total"]),
           "furniture": c["furniture_label_total"], "precision": c["pred_matched"] / max(1, c["pred"]),
           "predictions": c["pred"], "max_error_share": hubs[0][1] / errors if hubs else 0.0,
           "hubs": [(k, v, round(v / errors, 3)) for k, v in hubs[:5]],
           # which true labels each hub took: a look-alike pair (can <- canister) is not a sink (everything <- it)
           "hub_sources": {k: absorbed_from[k].most_common(3) for k, _ in hubs[:3]}, "median_ms": float(np.median(ms)),
           "n_frames": len(ms), "detection": summary(det),
           # every object in view (>= DEPTH_RECALL_MIN_PX visible), by its median depth: how far detection reaches
           "object_recall_by_depth_m": {k: (f, n, round(f / n, 3)) for k in DEPTH_BIN_NAMES
                                        for f, n in [by_depth[k]] if n}}
    print_summary(res["detection"])
    if args.collect:
        res["_collected"] = collected
    return res


DEPTH_BINS_M = (1.0, 1.5, 2.0, 2.5, 3.0)
DEPTH_BIN_NAMES = (f"<{DEPTH_BINS_M[0]:g}", *(f"{a:g}-{b:g}" for a, b in itertools.pairwise(DEPTH_BINS_M)),
                   f">={DEPTH_BINS_M[-1]:g}")
DEPTH_RECALL_MIN_PX = 20


def depth_recall(counts: dict[str, list[int]], matched: dict[int, tuple[int, float]], seg: np.ndarray,
                 depth: np.ndarray, objects: dict[int, list[str]]) -> None:
    """Add one frame's objects (kind "object", >= DEPTH_RECALL_MIN_PX visible pixels) to ``counts``: per median-depth
    bin, [found, in view]; found = a prediction matched it."""
    hit = {oid for oid, _ in matched.values()}
    ids, n_px = np.unique(seg[seg >= 0], return_counts=True)
    for oid, n in zip(ids.tolist(), n_px.tolist(), strict=True):
        if n < DEPTH_RECALL_MIN_PX or objects.get(oid, ["", ""])[1] != "object":
            continue
        d = depth[seg == oid]
        d = d[d > 0]
        if len(d) == 0:
            continue
        c = counts[DEPTH_BIN_NAMES[int(np.digitize(float(np.median(d)), DEPTH_BINS_M))]]
        c[0] += int(oid in hit)
        c[1] += 1


def fit_embedded(args: argparse.Namespace) -> None:
    """Fit the embedded backend on cached TRAIN frames (``--fit-embedded DIRS``): its proposals' fused ConSE
    vectors (every prediction, labelled or not) become ``assets/embedded_label_prior.npz`` (the prior
    adjustment's unlabelled set), the ImageNet-name table ``assets/imagenet_names_minilm.npz`` is written, and
    tau is fitted by temperature scaling with the prior adjustment b(tau) of each scene vocabulary recomputed for
    every tau (objects and furniture matched with IoU >= 0.5). Prints the fit; ends with one line of JSON."""
    from scipy.optimize import minimize_scalar

    from services.perception.calibration import prior_adjustment, temperature_nll
    from services.perception.embedded import LABEL_PRIOR_PATH, NAMES_CACHE_PATH, prior_target, save_label_prior

    args.eval_frames = args.fit_embedded
    args.collect = True
    overrides = parse_overrides(args.set)
    args.set = [*args.set, "prior_adjust=false", "learned_projection=false"]
    res = eval_frames(args)
    col = res.pop("_collected")
    F = np.array(col["f"], np.float32)
    if args.save_collected:
        np.savez_compressed(args.save_collected, f=F, p1=np.array(col["p1"]), p2=np.array(col["p2"]),
                            ssd=np.array(col["ssd"], np.float32), ext=np.array(col["ext"], np.float32),
                            meta_vocab=np.array(json.dumps(col["meta_vocab"])),
                            y=np.array(col["y"]), obj=np.array(col["obj"]), scene=np.array(col["scene"]),
                            vocab=np.array(json.dumps(col["vocab"])))
    y, scene = np.array(col["y"]), np.array(col["scene"])
    encoder = MiniLMEncoder()
    cfg = PerceptionConfig(**overrides)
    projection_report: dict = {}
    if cfg.learned_projection:
        from bench.projection_fit import fit_projection
        from services.perception.projection import PROJECTION_PATH, projection_inputs, save_projection

        base = build_perceiver(dataclasses.replace(cfg, learned_projection=False), encoder=encoder).embedder
        w, a = base.fusion_weight_crop, base.ssd_weight  # type: ignore[attr-defined]
        # p1 is the box crop's probabilities and p2 the masked crop's (the same row when only one is computed)
        X = projection_inputs(np.array(col["p1"], np.float32) if w > 0 else None,
                              np.array(col["p2"], np.float32) if w < 1 else None,
                              np.array(col["ssd"], np.float32) if a > 0 else None, top_k=cfg.conse_top_k)
        cmd = f"bench/perception.py --fit-embedded {args.fit_embedded} " + " ".join(
            f"--set {s}" for s in parse_overrides_raw(args))
        proj, F, table = fit_projection(X=X, F_conse=F, y=y, is_object=np.array(col["obj"]), scene=scene,
                                        vocabularies=col["meta_vocab"], embedder=base, command=cmd.strip(),
                                        extent_m=np.array(col["ext"], np.float32))
        for r in table:
            print(f"projection size {r.get('size_scale')} shape {r.get('shape_rows')} lam {r['lam']} "
                  f"blend {r['blend']}: top-1 on left-out "
                  f"labels {r['unseen_top1']:.3f}, on fitted labels {r['seen_top1']:.3f}, H {r['H']:.3f}")
        projection_report = {"lam": proj.lam, "blend": proj.blend, "size_scale": proj.size_scale,
                             "shape_rows": proj.shape_rows, "key": proj.key,
                             "selection": table}
        print(f"projection chosen: lam {proj.lam:g}, blend {proj.blend:g}, size scale {proj.size_scale:g}, shape rows "
              f"{proj.shape_rows}")
        if not args.dry_run:
            save_projection(proj)
            projection_report["written"] = str(PROJECTION_PATH)
    p = build_perceiver(cfg, encoder=encoder)
    emb = p.embedder
    Fn = F / np.maximum(np.linalg.norm(F, axis=1, keepdims=True), 1e-12)
    E = [emb.embed_text(v) for v in col["vocab"]]  # type: ignore[attr-defined]
    lab = np.flatnonzero(y >= 0)
    # matched training instances per label name: the target prior's frequencies (stored with the proposals)
    counts: dict[str, int] = defaultdict(int)
    meta_vocab = col["meta_vocab"]
    for i in lab:
        counts[meta_vocab[scene[i]][y[i]]] += 1
    prior_cache: dict[tuple, np.ndarray] = {}

    def bias(tau: float, s: int) -> np.ndarray:
        key = (round(tau, 6), tuple(col["vocab"][s]))
        if key not in prior_cache:
            target = prior_target(col["vocab"][s], dict(counts), cfg.prior_power)
            prior_cache[key] = prior_adjustment(Fn @ E[s].T, tau, target=target)
        return prior_cache[key]

    def logits(tau: float, rows: np.ndarray, with_prior: bool = True) -> np.ndarray:
        width = max(len(v) for v in col["vocab"])
        out = np.full((len(rows), width), -np.inf)
        for s in np.unique(scene[rows]):
            sel = rows[scene[rows] == s]
            b = bias(tau, int(s)) if with_prior else 0.0
            out[np.searchsorted(rows, sel), : len(E[s])] = tau * (Fn[sel] @ E[s].T) + b
        return out

    def nll(tau: float, rows: np.ndarray, with_prior: bool = True) -> float:
        return temperature_nll(logits(tau, rows, with_prior), y[rows], 1.0)

    def fit(rows: np.ndarray, with_prior: bool = True) -> float:
        r = minimize_scalar(lambda lt: nll(math.exp(lt), rows, with_prior), bounds=(math.log(1.0), math.log(200.0)),
                            method="bounded", options={"xatol": 1e-4})
        return float(math.exp(r.x))

    tau = fit(lab)
    tau_plain = fit(lab, with_prior=False)
    top1 = float((logits(tau, lab).argmax(axis=1) == y[lab]).mean())
    top1_plain = float((logits(tau_plain, lab, False).argmax(axis=1) == y[lab]).mean())
    is_obj = np.array(col["obj"])[lab] == 1
    top1_obj = float((logits(tau, lab).argmax(axis=1) == y[lab])[is_obj].mean())
    even = lab[scene[lab] % 2 == 0]
    odd = lab[scene[lab] % 2 == 1]
    tau_even = fit(even)
    out = {"recipe": emb.recipe, "proposals": len(F), "labelled": len(lab),  # type: ignore[attr-defined]
           "prior_power": cfg.prior_power, "label_counts": dict(counts),
           "tau_fitted": tau, "nll": nll(tau, lab), "top1_in_sample": top1,
           "top1_objects_in_sample": top1_obj,
           "tau_without_prior": tau_plain, "nll_without_prior": nll(tau_plain, lab, False),
           "top1_without_prior": top1_plain, "tau_even_scenes": tau_even,
           "odd_scenes_nll_with_even_tau": nll(tau_even, odd), "eval": res, "frames": args.fit_embedded,
           "projection": projection_report}
    if not args.dry_run:
        cmd = f"bench/perception.py --fit-embedded {args.fit_embedded} " + " ".join(f"--set {s}" for s in
                                                                                    parse_overrides_raw(args))
        save_label_prior(F, emb.recipe, cmd.strip(), label_counts=dict(counts))  # type: ignore[attr-defined]
        lines = [ln.strip() for ln in (models_dir_path() / "efficientnet_labels.txt").read_text().splitlines()
                 if ln.strip()]
        names = emb._encode(lines)  # type: ignore[attr-defined]
        np.savez_compressed(NAMES_CACHE_PATH, emb=names.astype(np.float32),
                            key=np.array(emb._names_key(lines)))  # type: ignore[attr-defined]
        out["written"] = [str(LABEL_PRIOR_PATH), str(NAMES_CACHE_PATH)]
    print(f"tau {tau:.2f} (without prior {tau_plain:.2f}), NLL {out['nll']:.3f} "
          f"(without {out['nll_without_prior']:.3f})"
          f", in-sample top-1 {top1:.3f} (without {top1_plain:.3f}; objects {top1_obj:.3f}), {len(F)} proposals, "
          f"{len(lab)} labelled")
    print(json.dumps(out))


def parse_overrides_raw(args: argparse.Namespace) -> list[str]:
    """The ``--set`` items the user gave (without the ones --fit-embedded adds)."""
    return [s for s in args.set if s not in ("prior_adjust=false", "learned_projection=false")]


def models_dir_path() -> Path:
    from services.perception.embedded import models_dir

    return models_dir()


def startup(args: argparse.Namespace) -> None:
    """Start ``python -m services.perception`` (default config, listening on a free local port) ``--views`` times
    and time each start until its ``perception/vocabulary`` queryable answers a client; one line of JSON."""
    import os
    import subprocess
    import sys

    from common import keys as K
    from common.bus import BusConfig, Node, free_port

    times = []
    for _ in range(args.views or 3):
        # the probe listens first and the service connects to it (as a robot's services connect to a router), so
        # no connection retry of the probe's own adds to the time
        port = free_port()
        env = dict(os.environ, SCOUT_BUS__CONNECT=f"tcp/127.0.0.1:{port}")
        ready = None
        with Node("startup-probe", BusConfig(mode="peer", listen=[f"tcp/127.0.0.1:{port}"])) as node:
            t0 = time.monotonic()
            proc = subprocess.Popen([sys.executable, "-m", "services.perception"], env=env,
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                while ready is None and time.monotonic() - t0 < 60 and proc.poll() is None:
                    if node.get(K.VOCABULARY, timeout_s=0.2) is not None:
                        ready = time.monotonic() - t0
                    else:
                        time.sleep(0.02)
            finally:
                proc.terminate()
                proc.wait(10)
        times.append(ready)
        print(f"vocabulary served {ready:.2f} s after the process started" if ready else "not ready in 60 s",
              flush=True)
    ok = [t for t in times if t is not None]
    print(json.dumps({"startup_to_vocabulary_s": times, "median_s": float(np.median(ok)) if ok else None}))


def time_variants(args: argparse.Namespace) -> None:
    """Median ms per frame of several embedded configurations on the same cached frames, interleaved frame by frame
    in one process (so that a shared machine's load hits all alike): ``--time-variants "a:k=v,k=v;b:k=v"``
    (an empty override list is the default config), over the first ``--views`` frames of each cached scene."""
    encoder = MiniLMEncoder()
    specs = []
    for item in args.time_variants.split(";"):
        name, _, kv = item.partition(":")
        specs.append((name, parse_overrides([x for x in kv.split(",") if x])))
    times: dict[str, list[float]] = defaultdict(list)
    cpu: dict[str, list[float]] = defaultdict(list)  # process CPU time (all threads): steadier on a busy machine
    load0 = " ".join(f"{v:.2f}" for v in os.getloadavg())
    for meta, frames in cached_scenes(args.eval_frames):
        ps = {n: build_perceiver(PerceptionConfig(vocabulary=meta["vocabulary"], **o), encoder=encoder)
              for n, o in specs}
        for p in ps.values():
            getattr(p, "warm_up", lambda: None)()  # older Perceivers (before/after timings) have none
        for frame in frames[: args.views or len(frames)]:
            for n, p in ps.items():
                t0, c0 = time.perf_counter(), time.process_time()
                p.process(frame)
                times[n].append(1000 * (time.perf_counter() - t0))
                cpu[n].append(1000 * (time.process_time() - c0))
        print(meta["scene"] + ": " + ", ".join(f"{n} {np.median(t):.0f} ms" for n, t in times.items()), flush=True)
    print(json.dumps({n: {"median_ms": float(np.median(t)), "p90_ms": float(np.percentile(t, 90)),
                          "cpu_median_ms": float(np.median(cpu[n])), "frames": len(t)} for n, t in times.items()}
                     | {"variants": dict(specs), "load_average_before": load0,
                        "load_average_after": " ".join(f"{v:.2f}" for v in os.getloadavg())}))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--views", type=int, default=None, help="viewpoints per scene (default 20, --calibrate 40)")
    ap.add_argument("--scenes", default="simple,challenging")
    ap.add_argument("--backends", default="embedded,simulated")
    ap.add_argument("--fusion-weight", type=float, default=None)
    ap.add_argument("--calibrate", action="store_true", help="fit tau per backend (temperature scaling)")
    ap.add_argument("--seed", type=int, default=0, help="viewpoint seed of --calibrate")
    ap.add_argument("--legacy-sensor", action="store_true",
                    help="simulated: the sensor model without noise floor (ETA 0.8, ETA_0 0, S_FLOOR 1)")
    ap.add_argument("--labels", action="store_true", help="label methods on random views, dev/held-out split")
    ap.add_argument("--keep-walls", action="store_true", help="--labels: wall-fragment filter off (before)")
    ap.add_argument("--cache", default=None, help="--labels: npz of the collected views (reused if it exists)")
    ap.add_argument("--make-prior", action="store_true", help="write assets/embedded_visual_prior.npz")
    ap.add_argument("--render-frames", default=None, help="write random views of --scenes to this folder")
    ap.add_argument("--eval-frames", default=None, help="label benchmark on cached frames (comma-separated folders)")
    ap.add_argument("--alone", default=None, help="--eval-frames: pixels rendered alone (bench/segmentation.py)")
    ap.add_argument("--set", action="append", default=[], help="PerceptionConfig override key=value (repeatable)")
    ap.add_argument("--out", default=None, help="--eval-frames: also write the JSON result here")
    ap.add_argument("--fit-embedded", default=None, help="fit the embedded label prior and tau on cached TRAIN frames")
    ap.add_argument("--dry-run", action="store_true", help="--fit-embedded: print the fit, write no asset")
    ap.add_argument("--save-collected", default=None, help="npz of every prediction's inputs")
    ap.add_argument("--synonyms", action="store_true", help="--eval-frames: synonym vocabulary + 20 distractors")
    ap.add_argument("--time-variants", default=None, help="--eval-frames: 'name:k=v,k=v;name2:...' timed alike")
    ap.add_argument("--startup", action="store_true", help="time service start -> vocabulary served (--views runs)")
    args = ap.parse_args()
    args.collect = False
    if args.startup:
        startup(args)
        return
    if args.fit_embedded:
        args.backends = "embedded"
        fit_embedded(args)
        return
    if args.render_frames:
        args.views = args.views or 12
        render_frames(args)
        return
    if args.time_variants:
        time_variants(args)
        return
    if args.eval_frames:
        args.backends = "embedded" if args.backends == "embedded,simulated" else args.backends
        args.collect = bool(args.save_collected)
        res = eval_frames(args)
        col = res.pop("_collected", None)
        if col is not None:
            np.savez_compressed(args.save_collected, f=np.array(col["f"], np.float32), p1=np.array(col["p1"]),
                                ext=np.array(col["ext"], np.float32), ssd=np.array(col["ssd"], np.float32),
                                meta_vocab=np.array(json.dumps(col["meta_vocab"])),
                                p2=np.array(col["p2"]), y=np.array(col["y"]), obj=np.array(col["obj"]),
                                scene=np.array(col["scene"]), vocab=np.array(json.dumps(col["vocab"])))
        line = json.dumps(res)
        print(line)
        if args.out:
            Path(args.out).write_text(line + "\n")
        return
    if args.labels or args.make_prior:
        args.views = args.views or 30
        (label_report if args.labels else make_prior)(args)
        return
    if args.legacy_sensor:  # the simulated sensor model before its noise floor (for the before/after figures)
        from services.perception import simulated

        simulated.ETA, simulated.ETA_0, simulated.S_FLOOR = 0.8, 0.0, 1.0
    if args.calibrate:
        args.views = args.views or 40
        calibrate(args)
        return
    args.views = args.views or 20
    encoder = MiniLMEncoder()
    results: dict[str, dict] = {}
    times: dict[str, list[float]] = defaultdict(list)
    counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    # embedded f_vis variants on matched instances: key -> [correct, total]
    variants: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    gt_mask_correct = [0, 0]
    # plain ConSE (the notes' baseline recipe): first class name, no centring, no prior adjustment
    raw_conse = ConSEEmbedder(encoder=encoder, top_k=10, center=False, full_names=False, prior_adjust=False)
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
                kw: dict = {} if args.fusion_weight is None else {"fusion_weight_crop": args.fusion_weight}
                if be == "embedded_nostruct":  # the embedded backend without furniture proposals (before/after)
                    kw["propose_structures"] = False
                p = build_perceiver(PerceptionConfig(backend=be.split("_")[0], vocabulary=vocab, **kw),
                                    encoder=encoder)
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
                furniture = [oid for oid in present if vis[oid] >= 0.3 and kind_of[oid] != "object"]
                frame = frame_of(r, vi)
                for be, p in perceivers.items():
                    t0 = time.perf_counter()
                    obs = p.process(frame)
                    times[be].append(time.perf_counter() - t0)
                    masks = full_masks(obs, seg.shape)
                    mt = match(masks, seg, present)
                    c = counts[be]
                    c["pred"] += len(masks)
                    c["pred_matched"] += len(mt)
                    c["targets"] += len(targets)
                    matched_targets = {oid for (oid, _) in mt.values() if oid in targets}
                    c["targets_found"] += len(matched_targets)
                    c["furniture_targets"] += len(furniture)
                    found_f = {oid for (oid, _) in mt.values() if oid in furniture}
                    c["furniture_found"] += len(found_f)
                    for oid in found_f:
                        c[f"furniture_found_{labels_of[oid]}"] += 1
                    for oid in furniture:
                        c[f"furniture_targets_{labels_of[oid]}"] += 1
                    for i, (oid, _) in mt.items():
                        if kind_of[oid] != "object":
                            o = obs.observations[i]
                            c["furniture_label_total"] += 1
                            c["furniture_label_correct"] += int(vocab[int(np.argmax(o.label_scores))]
                                                                == labels_of[oid])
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
                            for space, model in (("default", e), ("conse", raw_conse)):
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
                        pts = emb.support_points(frame, g)
                        if len(pts) == 0:
                            continue
                        f = emb.embedder.embed_instances(frame, [Proposal(box_xyxy=box, mask=g)],
                                                         fusion_weight_crop=emb.params.fusion_weight_crop,
                                                         labels=vocab, points=[pts])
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
            "targets": c["targets"],
            "furniture_recall_visible30": c["furniture_found"] / max(1, c["furniture_targets"]),
            "furniture_targets": c["furniture_targets"],
            "recall_incl_furniture": (c["targets_found"] + c["furniture_found"])
            / max(1, c["targets"] + c["furniture_targets"]),
            "furniture_top1_matched": c["furniture_label_correct"] / max(1, c["furniture_label_total"]),
            **{k: v for k, v in c.items() if k.startswith(("furniture_found_", "furniture_targets_"))},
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
