"""Fit the graph's next-to distance bound on a training suite, offline, from the missions' final graph states.

Each mission folder of ``scout eval`` keeps the graph service's final state (``graph-state/``: every node with its
support points) and the ground truth (``ground_truth.json``). Edges are a function of the nodes only, so every
candidate ``next_to_max_gap_m`` is scored on exactly the same nodes: load the state with the candidate, recompute
E_t, score with the evaluator. Among the candidates the graph can afford (``--max-affordable-m``), the one with
the best pooled edge F1 over all missions wins; the others are printed for the record.

Run: ``.venv/bin/python bench/fit_edges.py out/eval-suite-train-simulated [--candidates 0.3,0.6,1,2,10]``.
Only fit on a training suite (``scout eval --suite train``); the last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.messages import GroundTruth, GroundTruthObject, Relation
from scout.evaluation.metrics import score_graph
from services.graph.params import PsggParams
from services.graph.persist import STATE_FILE, load_state


def truth_from_json(path: Path) -> GroundTruth:
    """The evaluator's ground truth from a mission's ``ground_truth.json``."""
    d = json.loads(path.read_text())
    return GroundTruth(scenario=d["scenario"], objects=[
        GroundTruthObject(object_id=o["object_id"], label=o["label"], kind=o["kind"], box_min=np.array(o["box_min"]),
                          box_max=np.array(o["box_max"]), yaw_rad=o["yaw_rad"]) for o in d["objects"]],
        relations=[Relation(subject=r["subject"], relation=r["relation"], object=r["object"])
                   for r in d["relations"]])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("eval_dirs", nargs="+", help="scout eval output folders of a TRAINING suite")
    ap.add_argument("--candidates", default="0.15,0.3,0.5,0.75,1.0,1.5,2.0,3.0,10.0")
    ap.add_argument("--max-affordable-m", type=float, default=1.0,
                    help="largest bound the graph can afford at room scale (edge refresh cost)")
    args = ap.parse_args(argv)
    if any("test" in Path(d).name for d in args.eval_dirs):
        print("fit_edges: refusing a folder named like a test suite: fit on train only", file=sys.stderr)
        return 2
    missions = sorted(m for d in args.eval_dirs for m in Path(d).iterdir()
                      if (m / "graph-state" / STATE_FILE).is_file() and (m / "ground_truth.json").is_file())
    if not missions:
        print("fit_edges: no mission folder with graph-state/ and ground_truth.json", file=sys.stderr)
        return 2
    truths = {m: truth_from_json(m / "ground_truth.json") for m in missions}
    states = {m: (m / "graph-state" / STATE_FILE).read_bytes() for m in missions}
    base = PsggParams()
    results = []
    for gap in (float(c) for c in args.candidates.split(",")):
        params = replace(base, next_to_max_gap_m=gap)
        tot = {"all": [0, 0, 0, 0], "next_to": [0, 0, 0, 0]}
        for m in missions:
            core, version, stamp = load_state(states[m], params, source=str(m))
            score = score_graph(core.to_message(version=version, frame_id=core.last_frame_id, stamp_s=stamp),
                                truths[m])
            for key, pr in (("all", score.edges), ("next_to", score.edges_by_relation.get("next_to"))):
                if pr is not None:
                    tot[key] = [a + b for a, b in zip(tot[key], (pr.correct_pred, pr.n_pred, pr.correct_gt, pr.n_gt),
                                                      strict=True)]
        row = {"next_to_max_gap_m": gap}
        for key, (cp, n_p, cg, n_g) in tot.items():
            p, r = (cp / n_p if n_p else 0.0), (cg / n_g if n_g else 0.0)
            row[f"{key}_precision"], row[f"{key}_recall"] = round(p, 4), round(r, 4)
            row[f"{key}_f1"] = round(2 * p * r / (p + r), 4) if p + r else 0.0
        results.append(row)
        print(f"next_to_max_gap_m {gap:6.2f}: edge P/R/F1 {row['all_precision']:.3f} {row['all_recall']:.3f} "
              f"{row['all_f1']:.3f}   next_to P/R/F1 {row['next_to_precision']:.3f} {row['next_to_recall']:.3f} "
              f"{row['next_to_f1']:.3f}")
    # A larger bound makes more pairs to test in every frame's edge refresh (bench/graph.py, 500 nodes: 77 ms per
    # frame at 0.30 m, 12.9 s at 3.0 m), so candidates above --max-affordable-m compete only for the record.
    affordable = [r for r in results if r["next_to_max_gap_m"] <= args.max_affordable_m] or results
    best = max(affordable, key=lambda r: (r["all_f1"], -r["next_to_max_gap_m"]))
    print(f"best on {len(missions)} training missions: next_to_max_gap_m = {best['next_to_max_gap_m']}")
    print(json.dumps({"missions": len(missions), "best_next_to_max_gap_m": best["next_to_max_gap_m"],
                      "best_edge_f1": best["all_f1"], "candidates": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
