"""What ``scout run`` writes for one mission: the status log, the final scene graph and a summary."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import Node
from common.messages import MissionStatus
from scout.bustools import summarize


def write_mission_outputs(
    node: Node, *, out_dir: Path, statuses: list[MissionStatus], method: str, scenario: str, perception: str, seed: int
) -> dict[str, Any]:
    """Write ``mission.jsonl`` and ``graph.json`` (node-link) into ``out_dir``; returns the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with open(out_dir / "mission.jsonl", "w") as f:
        for st in statuses:
            f.write(json.dumps(summarize(st), default=str) + "\n")
    graph = node.get(K.GRAPH_STATE, timeout_s=10.0)
    if graph is not None:
        from services.graph.export import scene_graph_to_node_link

        (out_dir / "graph.json").write_text(json.dumps(scene_graph_to_node_link(graph), indent=1))
    last = statuses[-1]
    summary = {"scenario": scenario, "method": method, "perception": perception, "seed": seed,
               "observations": last.step, "converged": last.converged, "coverage": round(last.coverage, 4),
               "mean_entropy": round(last.mean_entropy, 4), "max_entropy": round(last.max_entropy, 4),
               "nodes": last.n_nodes, "edges": last.n_edges, "path_length_m": round(last.path_length_m, 3)}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary
