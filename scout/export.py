"""``scout export``: a mission's final graph in another format.

``scout export out/<mission>/graph.json --format spark-dsg --out graph.sparkdsg.json`` writes the file that
``spark_dsg.DynamicSceneGraph.load`` reads (``services.graph.spark``; a ``.json`` suffix gives Spark-DSG's JSON,
any other its binary format). The input is a mission's ``graph.json`` (node-link, ``services.graph.export``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from common.messages import SceneGraph


def read_graph(path: Path) -> SceneGraph:
    """The scene graph of a mission's ``graph.json`` (node-link); ValueError when it is not one."""
    from services.graph.export import node_link_to_scene_graph

    return node_link_to_scene_graph(json.loads(path.read_text()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scout export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("graph", type=Path, help="a mission's graph.json")
    p.add_argument("--format", choices=["spark-dsg", "node-link"], default="spark-dsg")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    try:
        graph = read_graph(args.graph)
    except (OSError, ValueError) as exc:
        print(f"scout export: cannot read {args.graph}: {exc}", file=sys.stderr)
        return 2
    if args.format == "node-link":
        from services.graph.export import scene_graph_to_node_link

        args.out.write_text(json.dumps(scene_graph_to_node_link(graph), indent=1))
    else:
        from services.graph.spark import write_spark_dsg

        try:
            write_spark_dsg(graph, args.out)
        except RuntimeError as exc:
            print(f"scout export: {exc}", file=sys.stderr)
            return 2
    print(f"scout export: {len(graph.nodes)} nodes, {len(graph.edges)} edges -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
