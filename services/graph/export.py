"""Node-link JSON export of a ``SceneGraph`` (networkx ``node_link_data`` layout, as Spark-DSG's JSON export uses).

``networkx.node_link_graph(d, directed=True, multigraph=False, edges="edges")`` loads the result. Field names are
the bus message's (``GraphNode``, ``GraphEdge``, docs/protocol.md), as in the Spark-DSG export
(``services.graph.spark``): nodes carry ``id`` (networkx's key, = ``node_id``), ``node_id``, ``label``, ``center``
[x, y, z], ``box_min``, ``box_max``, ``belief`` {label: p}, ``entropy``, ``n_detections``, ``bearings_rad``,
``last_frame_id``, ``n_points``, ``existence``, ``concentration`` ({label: alpha} or null), ``epistemic``,
``aleatoric``, ``ambiguous``; edges carry ``source``, ``target``, ``relation`` (on / inside / belong / next_to) and
``directed`` (false for next_to, stored once with source < target). ``graph`` holds the message metadata and the
label order, so that the round trip is exact. The reader also accepts the names of earlier releases (``box``
{min, max}, ``view_history``, ``uncertainty``, an edge's ``type``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.messages import GraphEdge, GraphNode, SceneGraph

FORMAT = "scout-graph-node-link"


def scene_graph_to_node_link(msg: SceneGraph) -> dict[str, Any]:
    """networkx node-link dict (JSON-serialisable) of a scene graph."""
    nodes = []
    for n in msg.nodes:
        nodes.append({
            "id": int(n.node_id),
            "node_id": int(n.node_id),
            "label": n.label,
            "center": [float(v) for v in n.center],
            "box_min": [float(v) for v in n.box_min],
            "box_max": [float(v) for v in n.box_max],
            "belief": {c: float(p) for c, p in zip(msg.labels, n.belief, strict=True)},
            "entropy": float(n.entropy),
            "n_detections": int(n.n_detections),
            "bearings_rad": [float(b) for b in n.bearings_rad],
            "last_frame_id": int(n.last_frame_id),
            "n_points": int(n.n_points),
            "existence": float(n.existence),
            "concentration": None if n.concentration is None else
            {c: float(a) for c, a in zip(msg.labels, n.concentration, strict=True)},
            "epistemic": float(n.epistemic),
            "aleatoric": float(n.aleatoric),
            "ambiguous": bool(n.ambiguous),
        })
    edges = [{"source": int(e.source), "target": int(e.target), "relation": e.relation,
              "directed": e.relation != "next_to"} for e in msg.edges]
    return {
        "directed": True,
        "multigraph": False,
        "graph": {
            "format": FORMAT,
            "version": int(msg.version),
            "frame_id": int(msg.frame_id),
            "stamp_s": float(msg.stamp_s),
            "frames_integrated": int(msg.frames_integrated),
            "labels": list(msg.labels),
            "belief_model": msg.belief_model,
            "evidence_per_view": float(msg.evidence_per_view),
            "n_hidden": int(msg.n_hidden),
        },
        "nodes": nodes,
        "edges": edges,
    }


def node_link_to_scene_graph(d: dict[str, Any]) -> SceneGraph:
    """Inverse of ``scene_graph_to_node_link`` (also accepts networkx's older ``links`` key); raises ValueError on a
    dict that is not such an export."""
    try:
        meta = d["graph"]
        labels = list(meta["labels"])
        nodes = []
        for n in d["nodes"]:
            belief = n["belief"]
            u = n.get("uncertainty", n)  # earlier releases nested these under "uncertainty"
            if set(belief) != set(labels):
                raise ValueError(f"node {n['id']}: belief labels {sorted(belief)} differ from the graph's {labels}")
            box_min, box_max = (n["box_min"], n["box_max"]) if "box_min" in n else (n["box"]["min"], n["box"]["max"])
            bearings = n["bearings_rad"] if "bearings_rad" in n else n["view_history"]["bearings_rad"]
            concentration = u.get("concentration")
            nodes.append(GraphNode(
                node_id=int(n.get("node_id", n["id"])),
                label=str(n["label"]),
                center=np.array(n["center"], dtype=np.float64),
                box_min=np.array(box_min, dtype=np.float64),
                box_max=np.array(box_max, dtype=np.float64),
                belief=np.array([belief[c] for c in labels], dtype=np.float64),
                entropy=float(n["entropy"]),
                n_detections=int(n["n_detections"]),
                bearings_rad=np.array(bearings, dtype=np.float64).reshape(-1),
                last_frame_id=int(n.get("last_frame_id", -1)),
                n_points=int(n.get("n_points", 0)),
                existence=float(n.get("existence", 1.0)),
                concentration=None if concentration is None else np.array(
                    [concentration[c] for c in labels], dtype=np.float64),
                epistemic=float(u.get("epistemic", u.get("epistemic_nats", 0.0))),
                aleatoric=float(u.get("aleatoric", u.get("aleatoric_nats", 0.0))),
                ambiguous=bool(u.get("ambiguous", False)),
            ))
        raw_edges = d["edges"] if "edges" in d else d["links"]
        edges = [GraphEdge(source=int(e["source"]), target=int(e["target"]),
                           relation=str(e["relation"] if "relation" in e else e["type"])) for e in raw_edges]
        return SceneGraph(version=int(meta["version"]), frame_id=int(meta["frame_id"]),
                          stamp_s=float(meta["stamp_s"]), labels=labels, nodes=nodes, edges=edges,
                          frames_integrated=int(meta.get("frames_integrated", 0)),
                          belief_model=str(meta.get("belief_model", "paper")),
                          evidence_per_view=float(meta.get("evidence_per_view", 0.0)),
                          n_hidden=int(meta.get("n_hidden", 0)))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a SCOUT node-link graph: missing or malformed {exc}") from exc
