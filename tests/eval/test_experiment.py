"""Aggregation of trials into the paper's Table I, and the docs section it keeps current."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from common.messages import MissionStatus
from scout.evaluation.experiment import (
    Trial,
    aggregate,
    append_to_docs,
    run_experiment,
    safe_file_stem,
    scene_label,
    suite_markdown,
    write_results,
)


def status(step: int, h: float) -> MissionStatus:
    return MissionStatus(mission_id="m", method="scout", step=step, max_steps=3, coverage=0.3 * step,
                         mean_entropy=h, max_entropy=2 * h, n_nodes=2, n_edges=1, converged=False, done=step == 3)


def fake_run(scenario: str, method: str, seed: int, _out: Path) -> tuple[dict, list[MissionStatus]]:
    p = 0.5 + 0.1 * seed if method == "scout" else 0.4
    return ({"node_precision": p, "node_recall": p, "edge_precision": p, "edge_recall": p, "observations": 3,
             "path_length_m": 2.0, "mean_entropy": 0.5, "max_entropy": 1.0, "coverage": 0.9,
             "converged": seed == 0, "node_f1@10": 0.3 + 0.1 * seed, "node_f1@20": 0.9},
            [status(1, 1.0), status(2, 0.7), status(3, 0.5)])


def test_mean_and_spread_over_trials(tmp_path: Path) -> None:
    trials = run_experiment(scenarios=["simple"], methods=["scout", "lawnmower"], seeds=[0, 1, 2],
                            run_one=fake_run, out_dir=tmp_path, on_progress=lambda _m: None)
    assert len(trials) == 6
    rows = aggregate(trials)
    scout = next(r for r in rows if r["method"] == "scout")
    assert scout["node_precision"] == pytest.approx(0.6)  # mean of 0.5, 0.6, 0.7
    assert scout["node_precision_std"] == pytest.approx((2 * 0.1**2 / 3) ** 0.5)
    assert scout["converged"] == 1 and scout["trials"] == 3
    write_results(trials, tmp_path, perception="simulated", command="scout eval")
    table = (tmp_path / "results.md").read_text()
    assert "| simple | scout | 0.60 ± 0.08 |" in table
    assert "1.00 / 1.00 / 1.00 / 0.62" in table  # the paper's row beside ours
    assert "| simple | scout | 0.40 | 0.90 | - |" in table  # F1 after 10 and 20 observations; none after 30
    assert (tmp_path / "entropy_simple.png").stat().st_size > 0
    assert (tmp_path / "results.csv").read_text().count("\n") == 3


def test_docs_section_is_replaced_not_duplicated(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    docs = tmp_path / "results.md"
    (out / "results.md").write_text("first table\n")
    append_to_docs(docs, out, perception="simulated")
    (out / "results.md").write_text("second table\n")
    append_to_docs(docs, out, perception="simulated")
    (out / "results.md").write_text("embedded table\n")
    append_to_docs(docs, out, perception="embedded")
    text = docs.read_text()
    assert text.count("## `simulated` perception") == 1
    assert "second table" in text and "first table" not in text and "embedded table" in text


def pr(correct: int, n_pred: int, n_gt: int) -> dict[str, float | int]:
    """A per-relation entry as ``PR.as_dict`` writes it."""
    return {"precision": correct / n_pred if n_pred else 0.0, "recall": correct / n_gt if n_gt else 0.0,
            "correct_pred": correct, "n_pred": n_pred, "correct_gt": correct, "n_gt": n_gt}


def suite_trials() -> list[Trial]:
    """Six generated scenes (one given as a path) x {scout, lawnmower} x 2 seeds; SCOUT better on every scene."""
    trials = []
    for k in range(6):
        scene = f"gen-{k:03d}" if k < 5 else "scenes/test/gen-005.yaml"
        for seed in (0, 1):
            for method in ("scout", "lawnmower"):
                good = method == "scout"
                p = (0.8 + 0.02 * k if good else 0.5 + 0.03 * k) + 0.02 * seed
                summary = {"node_precision": p, "node_recall": p, "edge_precision": p, "edge_recall": p - 0.1,
                           "edge_strict_precision": p - 0.2, "edge_strict_recall": p - 0.3, "observations": 50,
                           "path_length_m": 10.0, "converged": False,
                           "edges_by_relation": {"on": pr(9 if good else 6, 10, 11), "next_to": pr(4, 8, 12),
                                                 "inside": pr(1, 1, 1), "belong": pr(0, 0, 2)},
                           "edges_strict_by_relation": {"on": pr(8 if good else 3, 10, 11), "next_to": pr(2, 8, 12),
                                                        "inside": pr(0, 1, 1), "belong": pr(0, 0, 2)}}
                trials.append(Trial(scenario=scene, method=method, seed=seed, summary=summary,
                                    statuses=[status(1, 1.0), status(2, 0.7)], wall_s=1.0))
    return trials


def test_suite_markdown_has_ci_paired_and_relation_rows() -> None:
    md = suite_markdown(suite_trials(), suite="test", perception="simulated", command="scout eval --suite test")
    assert "### Suite `test`: 6 scenes, seeds [0, 1]" in md
    assert md.count("| Node F1 | ") == 3  # scout table, lawnmower table, paired table
    assert "| Strict edge F1 | " in md and "| Observations | 50.0 [" in md
    assert "| Node precision | 0.86 [" in md  # scout per scene (mean over seeds): 0.81 + 0.02 k, k = 0..5
    paired = next(line for line in md.splitlines() if line.startswith("| Node F1 | 6 |"))
    assert "| 0.275 [" in paired  # per-scene differences 0.3 - 0.01 k
    assert "| 6 / 0 / 0 | 0.0312 | " in paired  # exact Wilcoxon, 6 scenes all better: 2 / 64
    assert paired.endswith("| - |")  # no note: both tests are defined
    assert "| scout | on | 0.90 [" in md and "| lawnmower | on | 0.60 [" in md
    assert "| scout | belong | - | 0.00 [" in md  # never predicted: precision undefined, recall 0
    assert "| scout | next_to | 0.50 [0.50, 0.50] | 0.33 [0.33, 0.33] | 0.50 (48/96) | 0.33 (48/144) | " in md
    assert "scenes/test" not in md


def test_write_results_for_a_suite(tmp_path: Path) -> None:
    trials = suite_trials()
    write_results(trials, tmp_path, perception="simulated", command="scout eval --suite test", suite="test")
    text = (tmp_path / "results.md").read_text()
    assert text.startswith("### Suite `test`") and "### Per scene" in text
    assert "| gen-005 | scout |" in text and "scenes/test" not in text
    assert sorted(p.name for p in tmp_path.glob("entropy_*.png")) == [f"entropy_gen-{k:03d}.png" for k in range(6)]
    st = json.loads((tmp_path / "suite.json").read_text())
    assert st["paired"]["edge_f1"]["n"] == 6 and st["paired"]["edge_f1"]["wilcoxon_p"] == pytest.approx(2 / 64)
    assert st["methods"]["scout"]["node_f1"]["n"] == 6
    # The paper scenes alone: Table I only, no suite tables.
    paper = [t for t in trials if t.scenario == "gen-000"]
    for t in paper:
        t.scenario = "simple"
    write_results(paper, tmp_path / "paper", perception="simulated", command="scout eval")
    assert not (tmp_path / "paper" / "suite.json").exists()
    assert "### Suite" not in (tmp_path / "paper" / "results.md").read_text()


def test_scene_names_not_paths() -> None:
    assert scene_label("scenarios/generated/h3.yaml") == "h3" and scene_label("challenging") == "challenging"
    assert safe_file_stem("my scene: v2") == "my_scene_v2" and safe_file_stem("dir/my scene: v2.yaml") == "my_scene_v2"
    assert safe_file_stem("../..") == "scene"
