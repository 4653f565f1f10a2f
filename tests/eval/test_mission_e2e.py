"""A short mission over the four real service processes, through the `scout` command, as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import uuid
from pathlib import Path

import networkx as nx
import pytest

from common.testing import REPO_ROOT


def test_scout_run_writes_graph_metrics_and_plots(tmp_path: Path) -> None:
    out = tmp_path / "mission"
    cmd = [sys.executable, "-m", "scout", "run", "--scenario", "simple", "--method", "scout", "--perception",
           "simulated", "--max-observations", "3", "--port", "0", "--namespace", f"t-{uuid.uuid4().hex[:8]}",
           "--out", str(out), "--record"]
    proc = subprocess.run(cmd, cwd=REPO_ROOT, capture_output=True, text=True, timeout=240,
                          env={"OPENBLAS_NUM_THREADS": "1", **os.environ})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "step   3/3" in proc.stdout
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["observations"] == 3 and summary["nodes"] > 0
    metrics = json.loads((out / "metrics.json").read_text())
    final = metrics["final"]
    assert final["nodes"]["n_gt"] == 13  # the paper's scene: 10 on the shelf, shelf, container, lamp
    assert 0.0 < final["nodes"]["recall"] <= 1.0
    assert [p[0] for p in metrics["f1_over_observations"]] == [1, 2, 3]
    assert summary["node_f1@10"] == metrics["f1_over_observations"][-1][1]  # ended at 3: final graph counts
    graph = nx.node_link_graph(json.loads((out / "graph.json").read_text()), edges="edges")
    assert graph.number_of_nodes() == summary["nodes"]
    spark_dsg = pytest.importorskip("spark_dsg")  # the optional export: graph/state's graph, node by node
    from services.graph.export import node_link_to_scene_graph
    from services.graph.spark import differences

    final = node_link_to_scene_graph(json.loads((out / "graph.json").read_text()))
    assert differences(final, spark_dsg.DynamicSceneGraph.load(str(out / "graph.sparkdsg.json"))) == []
    for name in ("entropy.png", "trajectory.png", "f1.png", "mission.jsonl", "ground_truth.json", "mission.mcap"):
        assert (out / name).stat().st_size > 0, name
    statuses = [json.loads(line) for line in (out / "mission.jsonl").read_text().splitlines()]
    assert statuses[-1]["done"] is True
    coverage = [s["coverage"] for s in statuses]
    assert coverage == sorted(coverage) and coverage[-1] > 0.0  # coverage only grows
    for service in ("sim", "perception", "graph", "planner"):
        log = (out / "logs" / f"{service}.log").read_text()
        assert "service down" in log, service  # each one shut down cleanly on SIGTERM
