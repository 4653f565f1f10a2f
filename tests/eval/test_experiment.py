"""Aggregation of trials into the paper's Table I, and the docs section it keeps current."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.messages import MissionStatus
from scout.evaluation.experiment import aggregate, append_to_docs, run_experiment, write_results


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
