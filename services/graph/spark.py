"""Spark-DSG export of a ``SceneGraph``: a file that ``spark_dsg.DynamicSceneGraph.load`` reads (Hydra's scene-graph
library; optional dependency ``spark-dsg``, the ``export`` extra).

One node per graph node in the ``OBJECTS`` layer, id ``NodeSymbol("O", node_id)``, as ``ObjectNodeAttributes``:
``position`` = ``center``, ``bounding_box`` = the axis-aligned box ``box_min``..``box_max`` (stored as float32
dimensions and centre, as Spark-DSG does), ``name`` = ``label``, ``semantic_label`` = the label's index in the
graph's ``labels`` (the objects layer's label space); every other ``GraphNode`` field under its own name in the
node's ``metadata`` (``node_id``, ``label``, ``belief`` {label: p}, ``entropy``, ``n_detections``,
``bearings_rad``, ``last_frame_id``, ``n_points``, ``existence``, ``concentration``, ``epistemic``, ``aleatoric``,
``ambiguous``). Each relation is an edge ``O(source)`` - ``O(target)`` with ``metadata`` {``relation``,
``directed``}. The graph's ``metadata`` holds the ``SceneGraph`` fields (``version``, ``frame_id``, ``labels``...).
The names are the bus message's and ``graph.json``'s (``services.graph.export``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from common.messages import GraphNode, SceneGraph
from services.graph.export import FORMAT, scene_graph_to_node_link

OBJECT_PREFIX = "O"  # Spark-DSG's category character of object nodes
SPARK_FORMAT = "scout-spark-dsg"


def _spark() -> Any:
    try:
        import spark_dsg
    except ImportError as exc:  # the optional dependency
        raise RuntimeError("the Spark-DSG export needs the spark-dsg package: pip install '.[export]'") from exc
    return spark_dsg


def node_metadata(node: dict[str, Any]) -> dict[str, Any]:
    """A node-link node (``services.graph.export``) as Spark-DSG node metadata: the same names, less networkx's
    ``id`` and the attributes Spark-DSG holds itself (position, box)."""
    return {k: v for k, v in node.items() if k not in ("id", "center", "box_min", "box_max")}


def to_spark_dsg(msg: SceneGraph) -> Any:
    """The ``spark_dsg.DynamicSceneGraph`` of a scene graph."""
    dsg = _spark()
    link = scene_graph_to_node_link(msg)
    graph = dsg.DynamicSceneGraph()
    index = {c: i for i, c in enumerate(msg.labels)}
    for node, raw in zip(msg.nodes, link["nodes"], strict=True):
        attrs = dsg.ObjectNodeAttributes()
        attrs.position = np.asarray(node.center, dtype=np.float64)
        size = np.asarray(node.box_max - node.box_min, dtype=np.float32)
        attrs.bounding_box = dsg.BoundingBox(size, np.asarray((node.box_min + node.box_max) / 2, dtype=np.float32))
        attrs.name = node.label
        attrs.semantic_label = index.get(node.label, attrs.NO_SEMANTIC_LABEL)
        attrs.metadata.set(node_metadata(raw))
        graph.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol(OBJECT_PREFIX, node.node_id), attrs)
    for edge in link["edges"]:
        info = dsg.EdgeAttributes()
        info.metadata.set({"relation": edge["relation"], "directed": edge["directed"]})
        graph.insert_edge(dsg.NodeSymbol(OBJECT_PREFIX, edge["source"]), dsg.NodeSymbol(OBJECT_PREFIX, edge["target"]),
                          info)
    graph.metadata.set({**link["graph"], "format": SPARK_FORMAT, "node_link_format": FORMAT})
    # After the metadata (which holds the label spaces): by layer id, where get_labelspace(layer, 0) finds it.
    graph.set_labelspace(dsg.Labelspace(dict(enumerate(msg.labels))), graph.layer_names[dsg.DsgLayers.OBJECTS].layer, 0)
    return graph


def write_spark_dsg(msg: SceneGraph, path: Path) -> Path:
    """Save the Spark-DSG file of ``msg`` (``.json``: Spark-DSG's JSON; any other suffix: its binary format)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    to_spark_dsg(msg).save(str(path), include_mesh=False)
    return path


def node_from_spark(node: Any, labels: list[str]) -> GraphNode:
    """A ``GraphNode`` read back from a loaded Spark-DSG object node (box in float32, as Spark-DSG stores it)."""
    attrs = node.attributes
    meta = attrs.metadata.get()
    belief = meta["belief"]
    concentration = meta.get("concentration")
    return GraphNode(
        node_id=int(meta["node_id"]), label=str(attrs.name), center=np.asarray(attrs.position, dtype=np.float64),
        box_min=np.asarray(attrs.bounding_box.min, dtype=np.float64),
        box_max=np.asarray(attrs.bounding_box.max, dtype=np.float64),
        belief=np.array([belief[c] for c in labels], dtype=np.float64), entropy=float(meta["entropy"]),
        n_detections=int(meta["n_detections"]), bearings_rad=np.array(meta["bearings_rad"], dtype=np.float64),
        last_frame_id=int(meta["last_frame_id"]), n_points=int(meta["n_points"]), existence=float(meta["existence"]),
        concentration=None if concentration is None else np.array([concentration[c] for c in labels]),
        epistemic=float(meta["epistemic"]), aleatoric=float(meta["aleatoric"]), ambiguous=bool(meta["ambiguous"]))


def differences(graph: SceneGraph, loaded: Any) -> list[str]:
    """How a loaded Spark-DSG graph differs from ``graph``, node by node and edge by edge (boxes compared to
    float32 precision, everything else exactly); empty when it holds the same graph."""
    dsg = _spark()
    layer = loaded.get_layer(dsg.DsgLayers.OBJECTS)
    got = {n.attributes.metadata.get()["node_id"]: n for n in layer.nodes}
    out = []
    if sorted(got) != sorted(n.node_id for n in graph.nodes):
        out.append(f"node ids {sorted(got)} != {sorted(n.node_id for n in graph.nodes)}")
    for want in graph.nodes:
        node = got.get(want.node_id)
        if node is None:
            continue
        if (node.id.category, node.id.category_id) != (OBJECT_PREFIX, want.node_id):
            out.append(f"node {want.node_id}: symbol {node.id}")
        space = loaded.get_labelspace(loaded.layer_names[dsg.DsgLayers.OBJECTS].layer, 0)
        if space.labels_to_names.get(node.attributes.semantic_label) != want.label:
            out.append(f"node {want.node_id}: semantic_label {node.attributes.semantic_label} is not "
                       f"{want.label!r} in the label space")
        back = node_from_spark(node, graph.labels)
        for name in GraphNode.__dataclass_fields__:
            a, b = getattr(want, name), getattr(back, name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                tol = 1e-6 if name.startswith("box") else 0.0
                if a is None or b is None or np.shape(a) != np.shape(b) or not np.allclose(a, b, rtol=0, atol=tol):
                    out.append(f"node {want.node_id}: {name} {b} != {a}")
            elif a != b:
                out.append(f"node {want.node_id}: {name} {b!r} != {a!r}")
    edges = {(int(e.source), int(e.target)): e.info.metadata.get() for e in layer.edges}
    want_edges = {(dsg.NodeSymbol(OBJECT_PREFIX, e.source).value, dsg.NodeSymbol(OBJECT_PREFIX, e.target).value):
                  {"relation": e.relation, "directed": e.relation != "next_to"} for e in graph.edges}
    if edges != want_edges:
        out.append(f"edges {edges} != {want_edges}")
    return out
