"""Fit graph parameters on recorded TRAINING missions, offline: replay each mission's frames and observations
through the graph core with every candidate setting and score the final graph against the ground truth.

Record the missions first (``scout run --record`` writes ``mission.mcap``; every folder also holds
``ground_truth.json`` and the final ``graph-state/``, whose vocabulary the replay reuses):

    scout run --scenario out/scenes-train/train-00-single_shelf.yaml --method scout --perception embedded \
        --record --port 0 --out out/rec-train/train-00-single_shelf-scout
    python bench/fit_graph.py out/rec-train/* --grid existence_miss=-0.5,-1,-2 existence_threshold=0.2,0.3,0.5

The views are the recorded ones (open loop: a setting that would have sent the planner elsewhere is not credited
for it), so this fits what the graph makes of a fixed stream of views: existence, settling and belief constants.
The score per mission is (node F1 + edge F1) / 2; the best setting maximises its mean over missions. Folders
named like a test suite are refused. The last line is JSON.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.fit_edges import truth_from_json
from common import keys as K
from common.messages import Frame, GroundTruth, Observations, SceneGraph, decode
from scout.evaluation.metrics import score_graph
from scout.recorder import read_recording
from services.graph.core import CameraView, Psgg, Vocab
from services.graph.params import PsggParams
from services.graph.persist import STATE_FILE, load_state


def parse_grid(items: list[str]) -> dict[str, list[object]]:
    """``name=v1,v2`` items -> {name: [values]} with each value typed like the PsggParams field."""
    types = {f.name: type(getattr(PsggParams(), f.name)) for f in fields(PsggParams)}
    grid: dict[str, list[object]] = {}
    for item in items:
        name, _, values = item.partition("=")
        if name not in types:
            raise SystemExit(f"fit_graph: {name!r} is not a PsggParams field")
        cast = types[name]
        grid[name] = [v if cast is str else cast(float(v)) if cast is not bool else v == "true"
                      for v in values.split(",")]
    return grid


class Mission:
    """One recorded mission: its observation messages in order, the frames they refer to, vocabulary and truth."""

    def __init__(self, folder: Path) -> None:
        self.name = folder.name
        self.truth: GroundTruth = truth_from_json(folder / "ground_truth.json")
        core, _v, _s = load_state((folder / "graph-state" / STATE_FILE).read_bytes(), PsggParams(),
                                  source=str(folder))
        if core.vocab is None:
            raise SystemExit(f"fit_graph: {folder}: the graph state holds no vocabulary")
        self.vocab: Vocab = core.vocab
        self.frames: dict[int, CameraView] = {}
        self.observations: list[Observations] = []
        for rec in read_recording(folder / "mission.mcap", keys=(K.FRAME, K.OBSERVATIONS)):
            if rec.key == K.FRAME:
                f = decode(Frame, rec.payload)
                self.frames[f.frame_id] = CameraView(depth=f.depth, intrinsics=f.intrinsics,
                                                     T_world_cam=f.T_world_cam)
            else:
                self.observations.append(decode(Observations, rec.payload))

    def replay(self, params: PsggParams, *, trace: list[SceneGraph] | None = None) -> dict[str, float]:
        """Node and edge F1 of the graph built from this mission's views with ``params`` (``trace`` receives the
        published graph after every frame)."""
        core = Psgg(params, self.vocab)
        for msg in self.observations:
            if msg.frame_id in core.integrated_frame_ids:
                continue
            cam = msg.T_world_cam[:3, 3]
            core.integrate(msg.observations, frame_id=msg.frame_id, camera_xy=(float(cam[0]), float(cam[1])),
                           camera=self.frames.get(msg.frame_id))
            if trace is not None:
                trace.append(core.to_message(version=1, frame_id=msg.frame_id, stamp_s=0.0))
        graph = core.to_message(version=1, frame_id=core.last_frame_id, stamp_s=0.0)
        score = score_graph(graph, self.truth)
        return {"node_f1": score.nodes.f1, "edge_f1": score.edges.f1, "nodes": len(graph.nodes),
                "matched": len(score.node_to_object), "hidden": graph.n_hidden}


def settling(trace: list[SceneGraph]) -> list[tuple[float, bool]]:
    """(epistemic part, label changed later) of every node after every frame: whether a node's argmax label then
    differs from its label in the final graph (nodes merged away or hidden at the end are left out)."""
    final = {n.node_id: int(np.argmax(n.belief)) for n in trace[-1].nodes} if trace else {}
    return [(float(n.epistemic), int(np.argmax(n.belief)) != final[n.node_id])
            for g in trace[:-1] for n in g.nodes if n.node_id in final]


def fit_settling(pairs: list[tuple[float, bool]], *, tolerance: float) -> dict[str, object]:
    """The largest epistemic threshold whose settled node states (epistemic below it) change their label later at
    most ``tolerance`` of the time, with the curve."""
    e = np.array([p[0] for p in pairs])
    changed = np.array([p[1] for p in pairs])
    curve = []
    for eps in (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0):
        sel = e < eps
        curve.append({"epistemic_below": eps, "states": int(sel.sum()),
                      "changed_later": round(float(changed[sel].mean()), 4) if sel.any() else None})
    ok = [c["epistemic_below"] for c in curve if c["changed_later"] is not None and c["changed_later"] <= tolerance
          and c["states"] >= 20]
    return {"threshold": max(ok) if ok else None, "tolerance": tolerance, "curve": curve,
            "overall_changed_later": round(float(changed.mean()), 4) if len(changed) else None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("missions", nargs="+", help="recorded mission folders of TRAINING scenes")
    ap.add_argument("--grid", nargs="+", default=[], help="PsggParams field=v1,v2,... (the product is tried)")
    ap.add_argument("--base", nargs="*", default=[], help="field=value settings every candidate shares")
    ap.add_argument("--settling", type=float, default=0.0, metavar="TOLERANCE",
                    help="instead of the grid: fit the epistemic threshold below which at most TOLERANCE of node "
                         "states change their label later in the mission (with the --base setting)")
    args = ap.parse_args(argv)
    folders = [Path(m) for m in args.missions if all((Path(m) / f).exists() for f in (
        "mission.mcap", "ground_truth.json", Path("graph-state") / STATE_FILE))]
    if any("test" in f.name for f in folders):
        print("fit_graph: refusing a mission named like a test scene: fit on train only", file=sys.stderr)
        return 2
    if not folders:
        print("fit_graph: no finished mission folder (mission.mcap, ground_truth.json, graph-state/)",
              file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    base = replace(PsggParams(), **{k: v[0] for k, v in parse_grid(args.base).items()})
    if args.settling > 0:
        pairs: list[tuple[float, bool]] = []
        for folder in folders:
            trace: list[SceneGraph] = []
            Mission(folder).replay(base, trace=trace)
            pairs += settling(trace)
        fit = fit_settling(pairs, tolerance=args.settling)
        for c in fit["curve"]:  # type: ignore[attr-defined]
            print(f"epistemic < {c['epistemic_below']:5.2f}: {c['states']:6d} node states, label changed later "
                  f"{c['changed_later']}")
        print(json.dumps({"missions": len(folders), "base": args.base, **fit,
                          "wall_s": round(time.perf_counter() - t0, 1)}))
        return 0
    grid = parse_grid(args.grid)
    names = list(grid)
    candidates = [dict(zip(names, values, strict=True)) for values in itertools.product(*grid.values())] or [{}]
    per = {i: [] for i in range(len(candidates))}  # type: dict[int, list[dict[str, float]]]
    for folder in folders:
        mission = Mission(folder)  # one mission's frames in memory at a time
        for i, cand in enumerate(candidates):
            per[i].append(mission.replay(replace(base, **cand)))
        print(f"{mission.name}: " + "  ".join(
            f"{i}:{r[-1]['node_f1']:.2f}/{r[-1]['edge_f1']:.2f} n{r[-1]['nodes']} m{r[-1]['matched']} "
            f"h{r[-1]['hidden']}"
            for i, r in per.items()), flush=True)
    results = []
    for i, cand in enumerate(candidates):
        node = float(np.mean([r["node_f1"] for r in per[i]]))
        edge = float(np.mean([r["edge_f1"] for r in per[i]]))
        mean = {k: float(np.mean([r[k] for r in per[i]])) for k in ("nodes", "matched", "hidden")}
        results.append({**cand, "node_f1": round(node, 4), "edge_f1": round(edge, 4),
                        "score": round(0.5 * (node + edge), 4), **{k: round(v, 1) for k, v in mean.items()}})
        print(f"{i:3d} {json.dumps(cand)}: node F1 {node:.3f}  edge F1 {edge:.3f}  nodes {mean['nodes']:.1f}  "
              f"matched {mean['matched']:.1f}  hidden {mean['hidden']:.1f}")
    best = max(results, key=lambda r: r["score"])
    print(f"best on {len(folders)} training missions: {json.dumps({k: best[k] for k in names})}")
    print(json.dumps({"missions": len(folders), "best": best, "candidates": results,
                      "wall_s": round(time.perf_counter() - t0, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
