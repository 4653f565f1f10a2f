"""``scout eval --settings``: the settings parser and the side-by-side tables."""

from __future__ import annotations

import argparse
import json

import pytest

from scout.cli import build_parser, eval_settings
from scout.evaluation.experiment import Trial
from scout.evaluation.matrix import write_matrix


def _trial(scene: str, method: str, node_f1: float, edge_f1: float, repeats: int = 0) -> Trial:
    return Trial(scenario=scene, method=method, seed=0, statuses=[], wall_s=1.0,
                 summary={"node_f1": node_f1, "edge_f1": edge_f1, "max_goals_on_one_pose": repeats,
                          "refused_goals": 0, "ambiguous_nodes": 1, "observations": 50})


def test_settings_expand_to_perception_times_belief() -> None:
    args = build_parser().parse_args(["eval", "--settings", "simulated-correlated,embedded", "--beliefs",
                                      "paper,dirichlet"])
    names = [(n, a.perception, a.sensor_errors, a.belief) for n, a in eval_settings(args)]
    assert names == [("simulated-correlated-paper", "simulated", "correlated", "paper"),
                     ("simulated-correlated-dirichlet", "simulated", "correlated", "dirichlet"),
                     ("embedded-paper", "embedded", "correlated", "paper"),
                     ("embedded-dirichlet", "embedded", "correlated", "dirichlet")]
    plain = build_parser().parse_args(["eval"])
    assert [n for n, _ in eval_settings(plain)] == ["embedded"]
    with pytest.raises(ValueError, match="simulated-sometimes"):
        eval_settings(argparse.Namespace(settings="simulated-sometimes", beliefs="paper"))


def test_matrix_puts_settings_side_by_side_per_scene(tmp_path) -> None:
    matrix = {
        "a-paper": [_trial("s1", "scout", 0.5, 0.4, repeats=7), _trial("s1", "lawnmower", 0.6, 0.5),
                    _trial("s2", "scout", 0.7, 0.6), _trial("s2", "lawnmower", 0.6, 0.5)],
        "a-dirichlet": [_trial("s1", "scout", 0.9, 0.8, repeats=1), _trial("s1", "lawnmower", 0.6, 0.5),
                        _trial("s2", "scout", 0.8, 0.7), _trial("s2", "lawnmower", 0.5, 0.5)],
    }
    numbers = write_matrix(matrix, tmp_path, command="scout eval --settings a")
    assert numbers["a-dirichlet"]["mean"]["scout"]["node_f1"] == pytest.approx(0.85)
    assert numbers["a-paper"]["max_goals_on_one_pose_scout"] == 7
    md = (tmp_path / "matrix.md").read_text()
    assert "| s1 | 0.50 | 0.60 | 0.90 | 0.60 |" in md  # node F1: both settings' SCOUT and lawnmower
    assert "| SCOUT - lawnmower | +0.00 |  | +0.30 |  |" in md
    assert json.loads((tmp_path / "matrix.json").read_text())["settings"]["a-paper"]["scenes"]["s2"]
