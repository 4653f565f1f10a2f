"""What ``scout run`` writes for one mission.

``out_dir``: ``mission.jsonl`` (status stream), ``graph.json`` (final scene graph, networkx node-link JSON),
``ground_truth.json``, ``metrics.json`` (node/edge precision and recall, per relation, F1 against observations),
``summary.json``, the figures ``entropy.png``, ``trajectory.png``, ``f1.png``, and ``graph.sparkdsg.json`` (the
final graph in Spark-DSG's JSON format, when the optional ``spark-dsg`` package is installed).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import Node
from common.log import kv
from common.messages import GroundTruth, MissionStatus, OccupancyMap, SceneGraph
from scout.bustools import summarize
from scout.evaluation import plots
from scout.evaluation.metrics import score_graph
from scout.stack import MissionRecord

log = logging.getLogger("scout.report")


def f1_over_observations(record: MissionRecord, truth: GroundTruth) -> list[tuple[int, float, float]]:
    """(observations, node F1, edge F1) after every step that had a graph."""
    points = []
    for status, graph in zip(record.statuses, record.graphs, strict=True):
        if graph is not None:
            s = score_graph(graph, truth)
            points.append((status.step, round(s.nodes.f1, 4), round(s.edges.f1, 4)))
    return points


def f1_at_observations(points: list[tuple[int, float, float]], counts: tuple[int, ...]) -> dict[str, float]:
    """Node and edge F1 after ``n`` observations; a mission that ended earlier keeps its final graph."""
    out: dict[str, float] = {}
    for n in counts:
        upto = [p for p in points if p[0] <= n]
        if upto:
            out[f"node_f1@{n}"], out[f"edge_f1@{n}"] = upto[-1][1], upto[-1][2]
    return out


def goal_repeats(statuses: list[MissionStatus], *, tolerance_xy_m: float = 0.10,
                 tolerance_yaw_rad: float = 0.1047) -> tuple[int, int]:
    """(goals that ask for an earlier achieved pose again, the most goals spent on any one achieved pose), with
    "again" meaning within the simulator's pose tolerance (default 10 cm, 6 degrees)."""
    achieved: list[tuple[float, float, float]] = []
    hits: list[int] = []
    repeated = 0
    for st in statuses:
        if st.goal is not None and achieved:
            g = st.goal
            near = [k for k, (x, y, yaw) in enumerate(achieved)
                    if math.hypot(g.x_m - x, g.y_m - y) <= tolerance_xy_m
                    and abs(math.remainder(g.yaw_rad - yaw, math.tau)) <= tolerance_yaw_rad]
            if near:
                repeated += 1
                hits[near[0]] += 1
        if st.achieved_pose is not None:
            p = st.achieved_pose
            achieved.append((p.x_m, p.y_m, p.yaw_rad))
            hits.append(0)
    return repeated, max(hits, default=0)


def mission_summary(
    *, statuses: list[MissionStatus], graph: SceneGraph | None, truth: GroundTruth | None, **labels: Any
) -> dict[str, Any]:
    """The per-mission numbers: observations, path, convergence, entropy, and precision/recall when truth exists."""
    last = statuses[-1]
    out: dict[str, Any] = {**labels, "observations": last.step, "converged": last.converged, "reason": last.reason,
                           "coverage": round(last.coverage, 4), "mean_entropy": round(last.mean_entropy, 4),
                           "max_entropy": round(last.max_entropy, 4), "path_length_m": round(last.path_length_m, 3),
                           "nodes": last.n_nodes, "edges": last.n_edges}
    out["repeated_goals"], out["max_goals_on_one_pose"] = goal_repeats(statuses)
    out["refused_goals"] = last.refused_goals
    out["ambiguous_nodes"] = last.n_ambiguous  # settled as confidently ambiguous (Dirichlet belief)
    if graph is not None:
        out["belief"] = graph.belief_model  # what the graph ran with, whatever configured it
        out["hidden_nodes"] = graph.n_hidden  # kept in the graph's state, left out of the graph (existence)
    if graph is not None and truth is not None:
        score = score_graph(graph, truth)
        d = score.as_dict()
        out.update(node_precision=round(score.nodes.precision, 4), node_recall=round(score.nodes.recall, 4),
                   edge_precision=round(score.edges.precision, 4), edge_recall=round(score.edges.recall, 4),
                   node_f1=round(score.nodes.f1, 4), edge_f1=round(score.edges.f1, 4),
                   edge_strict_precision=round(score.edges_strict.precision, 4),
                   edge_strict_recall=round(score.edges_strict.recall, 4),
                   edge_strict_f1=round(score.edges_strict.f1, 4), edges_by_relation=d["edges_by_relation"],
                   edges_strict_by_relation=d["edges_strict_by_relation"])
    return out


SPARK_DSG_FILE = "graph.sparkdsg.json"


def write_spark_export(graph: SceneGraph, path: Path) -> bool:
    """Write the Spark-DSG export of the final graph; False (logged) when the optional spark-dsg is missing."""
    from services.graph.spark import write_spark_dsg

    try:
        write_spark_dsg(graph, path)
    except RuntimeError as exc:  # spark-dsg not installed: the export is optional
        log.info("no Spark-DSG export", extra=kv(reason=str(exc)))
        return False
    return True


def write_mission_outputs(
    node: Node, *, out_dir: Path, record: MissionRecord, **labels: Any
) -> dict[str, Any]:
    """Fetch the final graph, truth and map from the bus; score, plot and write everything; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "mission.jsonl", "w") as f:
        for st in record.statuses:
            f.write(json.dumps(summarize(st), default=str) + "\n")
    graph: SceneGraph | None = node.get(K.GRAPH_STATE, timeout_s=10.0)
    truth: GroundTruth | None = node.get(K.GROUND_TRUTH, timeout_s=10.0)
    occupancy: OccupancyMap | None = node.get(K.OCCUPANCY, timeout_s=10.0)
    if graph is not None:
        from services.graph.export import scene_graph_to_node_link

        (out_dir / "graph.json").write_text(json.dumps(scene_graph_to_node_link(graph), indent=1))
        write_spark_export(graph, out_dir / SPARK_DSG_FILE)
    summary = mission_summary(statuses=record.statuses, graph=graph, truth=truth, **labels)
    scene, perception = str(labels.get("scenario", "")), str(labels.get("perception", ""))
    metrics: dict[str, Any] = {"summary": summary}
    if truth is not None:
        (out_dir / "ground_truth.json").write_text(json.dumps(summarize_truth(truth), indent=1))
        if graph is not None:
            metrics["final"] = score_graph(graph, truth).as_dict()
        f1 = f1_over_observations(record, truth)
        metrics["f1_over_observations"] = f1
        summary.update(f1_at_observations(f1, (10, 20, 30)))
        plots.plot_f1({labels.get("method", "mission"): f1}, out_dir / "f1.png", title="F1 against observations",
                      scene=scene, perception=perception)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    title = " ".join(str(labels[k]) for k in ("scenario", "method") if k in labels)
    plots.plot_entropy({labels.get("method", "mission"): record.statuses}, out_dir / "entropy.png", title=title,
                       scene=scene, perception=perception)
    plots.plot_trajectory(record.statuses, occupancy, truth, out_dir / "trajectory.png", title=title,
                          scene=scene, perception=perception)
    return summary


def summarize_truth(truth: GroundTruth) -> dict[str, Any]:
    """Ground truth as plain JSON (boxes as lists)."""
    return {"scenario": truth.scenario,
            "objects": [{"object_id": o.object_id, "label": o.label, "kind": o.kind, "box_min": o.box_min.tolist(),
                         "box_max": o.box_max.tolist(), "yaw_rad": o.yaw_rad} for o in truth.objects],
            "relations": [{"subject": r.subject, "relation": r.relation, "object": r.object} for r in truth.relations]}
