"""Spark-DSG export and one naming of fields across the bus message, graph.json and the Spark-DSG attributes."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from common import keys as K
from common.messages import GraphNode, SceneGraph, encode
from common.samples import sample_messages
from services.graph.export import node_link_to_scene_graph, scene_graph_to_node_link
from services.graph.spark import node_metadata

GRAPH: SceneGraph = sample_messages()[K.GRAPH_UPDATE]  # two nodes (one with a Dirichlet concentration), one edge
NODE_FIELDS = {f.name for f in dataclasses.fields(GraphNode)}


def test_graph_json_uses_the_bus_names() -> None:
    link = scene_graph_to_node_link(GRAPH)
    for node in link["nodes"]:
        assert set(node) - {"id"} == NODE_FIELDS
        assert node["id"] == node["node_id"]
    assert {k for e in link["edges"] for k in e} == {"source", "target", "relation", "directed"}
    assert set(node_metadata(link["nodes"][0])) == NODE_FIELDS - {"center", "box_min", "box_max"}


def test_graph_json_of_earlier_releases_still_loads() -> None:
    link = scene_graph_to_node_link(GRAPH)
    old = json.loads(json.dumps(link))
    for n in old["nodes"]:
        n["box"] = {"min": n.pop("box_min"), "max": n.pop("box_max")}
        n["view_history"] = {"bearings_rad": n.pop("bearings_rad")}
        n["uncertainty"] = {"concentration": n.pop("concentration"), "epistemic_nats": n.pop("epistemic"),
                            "aleatoric_nats": n.pop("aleatoric"), "ambiguous": n.pop("ambiguous")}
        del n["node_id"]
    for e in old["edges"]:
        e["type"] = e.pop("relation")
    assert encode(node_link_to_scene_graph(old)) == encode(GRAPH)


def assert_same_nodes(graph: SceneGraph, loaded: object) -> None:
    from services.graph.spark import differences

    assert differences(graph, loaded) == []


def test_differences_are_found() -> None:
    spark_dsg = pytest.importorskip("spark_dsg")
    from services.graph.spark import differences, to_spark_dsg

    node = dataclasses.replace(GRAPH.nodes[0], entropy=0.5, box_max=GRAPH.nodes[0].box_max + 0.01)
    other = dataclasses.replace(GRAPH, nodes=[node, GRAPH.nodes[1]], edges=[])
    found = differences(other, to_spark_dsg(GRAPH))
    assert any("entropy" in d for d in found) and any("box_max" in d for d in found)
    assert any(d.startswith("edges") for d in found)
    assert spark_dsg is not None


@pytest.mark.parametrize("suffix", [".json", ".sparkdsg"])
def test_spark_dsg_loads_the_export_node_by_node(tmp_path: Path, suffix: str) -> None:
    spark_dsg = pytest.importorskip("spark_dsg")
    from services.graph.spark import write_spark_dsg

    path = write_spark_dsg(GRAPH, tmp_path / f"graph{suffix}")
    loaded = spark_dsg.DynamicSceneGraph.load(str(path))
    assert loaded.num_nodes() == len(GRAPH.nodes) and loaded.num_edges() == len(GRAPH.edges)
    assert_same_nodes(GRAPH, loaded)
    meta = loaded.metadata.get()
    assert meta["labels"] == GRAPH.labels and meta["frame_id"] == GRAPH.frame_id


def test_scout_export_writes_a_spark_dsg_file(tmp_path: Path) -> None:
    spark_dsg = pytest.importorskip("spark_dsg")
    from scout import export

    src = tmp_path / "graph.json"
    src.write_text(json.dumps(scene_graph_to_node_link(GRAPH)))
    assert export.main([str(src), "--format", "spark-dsg", "--out", str(tmp_path / "g.json")]) == 0
    assert_same_nodes(GRAPH, spark_dsg.DynamicSceneGraph.load(str(tmp_path / "g.json")))
    (tmp_path / "bad.json").write_text("{}")
    assert export.main([str(tmp_path / "bad.json"), "--out", str(tmp_path / "x.json")]) == 2
