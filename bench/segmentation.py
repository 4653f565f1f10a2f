"""Detection recall and precision loss of the ``embedded`` segmentation on cached frames (issue 14).

The cached frames (``bench/perception.py --render-frames``) hold RGB-D, the privileged segmentation and the scene's
labels and kinds, but not the pixel counts of each object rendered alone that the live benchmark's ">= 30%
visible" uses. ``--alone OUT.json`` renders them once (``World.render_alone`` at every cached pose, the same
renderer: the cached segmentation is reproduced exactly) into a JSON side file; with it, a target counts when it
is >= 30% visible (visible pixels / pixels rendered alone) and shows >= 120 px (the proposer's minimum mask),
as the live benchmark's. Without it, the proxy is >= ``MIN_VISIBLE_PX`` (300) visible pixels. Matching is
``bench/perception.py``'s (greedy one-to-one, mask IoU >= 0.5).

``tally`` is called per frame by ``bench/perception.py --eval-frames`` (its report gains per-kind recall and the
unmatched categories); run alone, this module times and scores the detector only (the embedder replaced by a stub
that classifies nothing), which is what the segmentation thresholds were chosen with:

    .venv/bin/python bench/segmentation.py --frames /tmp/p14/frames-train [--set key=value ...] [--trays]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

MIN_VISIBLE_PX = 300
MIN_VISIBLE_FRACTION = 0.3
MIN_MASK_PX = 120
#: furniture labels reported apart; "container" (paper scenes) and "tray" (generated suites) are one group
FURNITURE_GROUPS = {"shelf": "shelf", "table": "table", "cabinet": "cabinet", "box": "box", "tray": "tray/container",
                    "container": "tray/container"}
#: why a prediction matched nothing, in the order they are tested
UNMATCHED = ("background", "merged", "fragment_of_furniture", "fragment_of_object", "other")


def group_of(label: str, kind: str) -> str:
    """Report group of a ground-truth instance: "object", or its furniture group (``FURNITURE_GROUPS``)."""
    if kind == "object":
        return "object"
    return FURNITURE_GROUPS.get(label, f"furniture:{label}")


def unmatched_category(mask: np.ndarray, seg: np.ndarray, kinds: dict[int, str]) -> str:
    """Why prediction ``mask`` matched no ground truth: "background" (>= half its pixels on the room, seg -1:
    walls, floor), "merged" (two instances each hold >= 20% of it), "fragment_of_furniture" / "fragment_of_object"
    (>= half of it on one instance, too small a part of it for IoU 0.5), else "other"."""
    ids, counts = np.unique(seg[mask], return_counts=True)
    n = max(1, int(mask.sum()))
    share = dict(zip(ids.tolist(), (counts / n).tolist(), strict=True))
    if share.get(-1, 0.0) >= 0.5:
        return "background"
    inst = sorted(((s, i) for i, s in share.items() if i >= 0), reverse=True)
    if len(inst) >= 2 and inst[1][0] >= 0.2:
        return "merged"
    if inst and inst[0][0] >= 0.5:
        return "fragment_of_object" if kinds.get(inst[0][1]) == "object" else "fragment_of_furniture"
    return "other"


def is_target(n_visible: int, n_alone: int | None) -> bool:
    """Whether an instance with ``n_visible`` pixels counts for recall: >= 30% of its ``n_alone`` pixels rendered
    alone and >= 120 px when known, else >= MIN_VISIBLE_PX visible pixels (the proxy)."""
    if n_alone is None:
        return n_visible >= MIN_VISIBLE_PX
    return n_visible >= MIN_MASK_PX and n_visible >= MIN_VISIBLE_FRACTION * n_alone


def tally(c: dict, masks: Sequence[np.ndarray], matched: dict[int, tuple[int, float]], seg: np.ndarray,
          objects: dict[int, list[str]], *, alone: dict[int, int] | None = None) -> None:
    """Add one frame to the counters ``c`` (a defaultdict(int)): per group, the targets (``is_target``; ``alone``:
    object id -> pixels rendered alone in this view, None: the pixel-count proxy) and how many of them a
    prediction matched; per ``UNMATCHED`` category, the unmatched predictions."""
    kinds = {i: v[1] for i, v in objects.items()}
    ids, counts = np.unique(seg, return_counts=True)
    hit = {oid for oid, _ in matched.values()}
    c["visibility_rendered_alone" if alone is not None else "visibility_pixel_proxy"] = 1
    for oid, n in zip(ids.tolist(), counts.tolist(), strict=True):
        if oid < 0 or oid not in objects or not is_target(n, None if alone is None else alone.get(oid, n)):
            continue
        g = group_of(*objects[oid])
        c[f"target:{g}"] += 1
        c[f"found:{g}"] += int(oid in hit)
    for i, m in enumerate(masks):
        if i not in matched:
            c[f"unmatched:{unmatched_category(m, seg, kinds)}"] += 1
    c["pred_all"] += len(masks)
    c["pred_matched_all"] += len(matched)


def summary(c: dict) -> dict:
    """Recall per group (found / targets), furniture recall, unmatched counts per category and precision."""
    groups = sorted(k.removeprefix("target:") for k in c if k.startswith("target:"))
    recall = {g: {"found": c[f"found:{g}"], "targets": c[f"target:{g}"],
                  "recall": round(c[f"found:{g}"] / max(1, c[f"target:{g}"]), 3)} for g in groups}
    furn = [g for g in groups if g != "object"]
    ft, ff = sum(c[f"target:{g}"] for g in furn), sum(c[f"found:{g}"] for g in furn)
    vis = (f">= {MIN_VISIBLE_FRACTION:.0%} visible (rendered alone), >= {MIN_MASK_PX} px"
           if c.get("visibility_rendered_alone") else f">= {MIN_VISIBLE_PX} visible px (proxy)")
    return {"targets_are": vis, "recall": recall,
            "furniture_recall": round(ff / max(1, ft), 3),
            "unmatched": {k: c[f"unmatched:{k}"] for k in UNMATCHED},
            "precision": round(c["pred_matched_all"] / max(1, c["pred_all"]), 3), "predictions": c["pred_all"]}


def print_summary(s: dict) -> None:
    """The summary as a few readable lines."""
    print(f"recall (targets: {s['targets_are']}):")
    for g, r in s["recall"].items():
        print(f"  {g:16s} {r['found']:4d}/{r['targets']:<4d} {r['recall']:.3f}")
    print(f"  furniture recall {s['furniture_recall']:.3f}; precision {s['precision']:.3f} of {s['predictions']}; "
          f"unmatched: {s['unmatched']}")


class StubEmbedder:
    """An embedder that classifies nothing (constant vectors): the detector's masks and cost alone."""

    model_id = "stub"
    dim = 4

    def embed_text(self, texts: Sequence[str]) -> np.ndarray:
        """One constant unit vector per text."""
        return np.tile(np.eye(1, self.dim, dtype=np.float32), (len(texts), 1))

    def embed_instances(self, frame: object, proposals: Sequence[object], *, fusion_weight_crop: float,
                        labels: Sequence[str]) -> np.ndarray:
        """One constant unit vector per proposal."""
        return self.embed_text(["x"] * len(proposals))


def tray_diagnosis(frame: object, seg: np.ndarray, objects: dict[int, list[str]], masks: Sequence[np.ndarray],
                   matched: dict[int, tuple[int, float]], d: dict) -> None:
    """For each visible tray/container of the frame: where its pixels went (kept in a matched / unmatched
    prediction, removed as support plane or floor, at depth edges) and whether it was found."""
    from services.perception.embedded import FLOOR_CLEAR_M, point_map

    k = frame.intrinsics  # type: ignore[attr-defined]
    P = point_map(np.asarray(frame.depth, np.float32), k.fx, k.fy, k.cx, k.cy,  # type: ignore[attr-defined]
                  np.asarray(frame.T_world_cam))  # type: ignore[attr-defined]
    hit = {oid: i for i, (oid, _) in matched.items()}
    for oid, (label, kind) in objects.items():
        if group_of(label, kind) != "tray/container":
            continue
        t = seg == oid
        n = int(t.sum())
        if n < MIN_VISIBLE_PX:
            continue
        d["n"] += 1
        d["found"] += int(oid in hit)
        d["px"] += n
        d["px_low"] += int((t & (P[..., 2] <= FLOOR_CLEAR_M)).sum())  # at or under the floor clearance
        best, best_iou = -1, 0.0
        for i, m in enumerate(masks):
            inter = int((m & t).sum())
            if inter:
                iou = inter / int((m | t).sum())
                if iou > best_iou:
                    best, best_iou = i, iou
        d["covered"] += int(sum(int((m & t).sum()) for m in masks))
        if oid not in hit:
            why = "no_prediction" if best < 0 else unmatched_category(masks[best], seg, {i: v[1] for i, v in
                                                                                         objects.items()})
            d[f"missed:{why}"] += 1


def load_alone(path: str | None) -> dict[str, list[dict[int, int]]]:
    """scene -> per view {object id: pixels rendered alone}, from a ``--alone`` side file ({} without one)."""
    if not path:
        return {}
    raw = json.loads(Path(path).read_text())
    return {scene: [{int(k): int(v) for k, v in view.items()} for view in views] for scene, views in raw.items()}


def render_alone_counts(frames_dirs: str, out: str) -> None:
    """Write the side file: every cached view re-posed in its scene, each instance it shows rendered alone."""
    from perception import cached_scenes

    from services.sim.scenario import load_scenario
    from services.sim.world import World

    res: dict[str, list[dict[str, int]]] = {}
    for meta, frames in cached_scenes(frames_dirs):
        world = World.from_scenario(load_scenario(meta["scene"]))
        try:
            views = []
            for f in frames:
                seg = f.segmentation
                assert seg is not None
                views.append({str(oid): int((world.render_alone(oid, np.asarray(f.T_world_cam)).segmentation
                                             == oid).sum()) for oid in np.unique(seg).tolist() if oid >= 0})
            res[meta["scene"]] = views
        finally:
            world.close()
        print(f"{meta['scene']}: {len(frames)} views", flush=True)
    Path(out).write_text(json.dumps(res) + "\n")


def arc_frames(scenes: str, views: int):  # type: ignore[no-untyped-def]
    """Yield (meta, frames, alone) of the live benchmark's views (``bench/perception.py``'s arcs in front of the
    shelf, ``viewpoints``), rendered now, with every shown instance's pixels rendered alone per view."""
    from perception import frame_of, viewpoints

    from services.sim.scenario import load_scenario
    from services.sim.world import World

    for scene in scenes.split(","):
        scen = load_scenario(scene)
        world = World.from_scenario(scen)
        try:
            gt = world.ground_truth()
            meta = {"scene": scene, "vocabulary": list(scen.vocabulary),
                    "objects": {str(o.object_id): [o.label, o.kind] for o in gt.objects}}
            frames, alone = [], []
            for vi, pose in enumerate(viewpoints(world, views)):
                T = world.camera_pose_for(pose)
                r = world.render(T)
                frames.append(frame_of(r, vi))
                alone.append({oid: int((world.render_alone(oid, T).segmentation == oid).sum())
                              for oid in np.unique(r.segmentation).tolist() if oid >= 0})
        finally:
            world.close()
        yield meta, frames, alone


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", default=None, help="cached frame folders (comma-separated)")
    ap.add_argument("--arcs", default=None, help="instead: render the live benchmark's views of these scenes")
    ap.add_argument("--views", type=int, default=20, help="--arcs: views per scene")
    ap.add_argument("--set", action="append", default=[], help="PerceptionConfig override key=value (repeatable)")
    ap.add_argument("--trays", action="store_true", help="also where the tray/container pixels went")
    ap.add_argument("--alone", default=None, help="JSON side file of pixels rendered alone (made if missing)")
    ap.add_argument("--out", default=None, help="also write the JSON result here")
    args = ap.parse_args()
    from perception import cached_scenes, full_masks, match, parse_overrides

    from services.perception.backends import pipeline_params
    from services.perception.config import PerceptionConfig
    from services.perception.core import Perceiver
    from services.perception.embedded import DepthProposer

    if args.frames is None and args.arcs is None:
        ap.error("--frames or --arcs is required")
    if args.frames and args.alone and not Path(args.alone).exists():
        render_alone_counts(args.frames, args.alone)
    alone = load_alone(args.alone)
    if args.arcs:
        source = [(m, f, a) for m, f, a in arc_frames(args.arcs, args.views)]
    else:
        source = [(m, f, alone.get(m["scene"])) for m, f in cached_scenes(args.frames)]
    overrides = parse_overrides(args.set)
    c: dict = defaultdict(int)
    d: dict = defaultdict(int)
    ms: list[float] = []
    for meta, frames, views in source:
        cfg = PerceptionConfig(backend="embedded", vocabulary=meta["vocabulary"], **overrides)
        det = DepthProposer(min_mask_pixels=cfg.min_mask_pixels, max_instance_extent_m=cfg.max_instance_extent_m,
                            max_depth_m=cfg.max_depth_m, propose_structures=cfg.propose_structures,
                            drop_wall_fragments=cfg.drop_wall_fragments)
        p = Perceiver(backend="embedded", labels=cfg.vocabulary, detector=det, segmenter=det,
                      embedder=StubEmbedder(), params=pipeline_params(cfg))
        objs = {int(k): v for k, v in meta["objects"].items()}
        for frame in frames:
            seg = frame.segmentation
            assert seg is not None
            t0 = time.perf_counter()
            obs = p.process(frame)
            ms.append(1000 * (time.perf_counter() - t0))
            masks = full_masks(obs, seg.shape)
            mt = match(masks, seg, [int(i) for i in np.unique(seg) if i >= 0])
            tally(c, masks, mt, seg, objs, alone=None if views is None else views[frame.frame_id])
            if args.trays:
                tray_diagnosis(frame, seg, objs, masks, mt, d)
    s = summary(c)
    s.update(frames=args.frames or f"arcs:{args.arcs}x{args.views}", set=overrides, n_frames=len(ms),
             median_ms_detector=round(float(np.median(ms)), 1))
    if args.trays:
        s["trays"] = dict(d)
    print_summary(s)
    print(json.dumps(s))
    if args.out:
        Path(args.out).write_text(json.dumps(s) + "\n")


if __name__ == "__main__":
    main()
