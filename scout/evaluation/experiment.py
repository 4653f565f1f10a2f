"""``scout eval``: the paper's experiment, {simple, challenging} x {scout, lawnmower} x trials, and its Table I.

Every mission runs on a fresh set of service processes (an empty graph, a reseeded simulator and sensor model),
with the same observation cap for both methods. Results: ``results.md`` (Table I shape, mean +- standard deviation
over trials, the paper's numbers beside them), ``results.csv``, ``results.json``, and per scene
``entropy_<scene>.png`` with both methods.
"""

from __future__ import annotations

import csv
import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.messages import MissionStatus
from scout.evaluation import plots

# Table I of the paper: (node precision, node recall, edge precision, edge recall).
PAPER_TABLE = {
    ("simple", "scout"): (1.00, 1.00, 1.00, 0.62),
    ("simple", "lawnmower"): (0.86, 0.79, 0.86, 0.48),
    ("challenging", "scout"): (0.93, 0.94, 0.67, 0.39),
    ("challenging", "lawnmower"): (0.72, 0.74, 0.54, 0.27),
}
METRICS = ("node_precision", "node_recall", "edge_precision", "edge_recall")
F1_AT = ("node_f1@10", "node_f1@20", "node_f1@30")


@dataclass(kw_only=True)
class Trial:
    scenario: str
    method: str
    seed: int
    summary: dict[str, Any]
    statuses: list[MissionStatus]
    wall_s: float


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    arr = np.asarray(values, dtype=float)
    return (float(arr.mean()), float(arr.std(ddof=0))) if arr.size else (float("nan"), float("nan"))


def aggregate(trials: Sequence[Trial]) -> list[dict[str, Any]]:
    """One row per (scenario, method): mean and spread of each metric over its trials."""
    rows = []
    keys = sorted({(t.scenario, t.method) for t in trials}, key=lambda k: (k[0] != "simple", k[0], k[1] != "scout"))
    for scenario, method in keys:
        group = [t for t in trials if (t.scenario, t.method) == (scenario, method)]
        row: dict[str, Any] = {"scenario": scenario, "method": method, "trials": len(group),
                               "seeds": [t.seed for t in group]}
        for metric in (*METRICS, *F1_AT, "observations", "path_length_m", "mean_entropy", "max_entropy", "coverage"):
            vals = [t.summary[metric] for t in group if metric in t.summary]
            row[metric], row[f"{metric}_std"] = _mean_std(vals)
        row["converged"] = sum(bool(t.summary.get("converged")) for t in group)
        row["wall_s"] = _mean_std([t.wall_s for t in group])[0]
        rows.append(row)
    return rows


def table_markdown(rows: Sequence[dict[str, Any]], *, perception: str, command: str) -> str:
    """The paper's Table I layout with measured mean +- std, and the paper's numbers alongside."""
    lines = [
        f"Perception backend: `{perception}`. Command: `{command}`.",
        f"Machine: {platform.machine()}, {platform.system()} {platform.release()}, Python {platform.python_version()}.",
        "",
        "| Scenario | Method | Node precision | Node recall | Edge precision | Edge recall | Observations | "
        "Path [m] | Converged | Paper (node P/R, edge P/R) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [f"{r[m]:.2f} ± {r[m + '_std']:.2f}" for m in METRICS]
        paper = PAPER_TABLE.get((r["scenario"], r["method"]))
        paper_txt = " / ".join(f"{v:.2f}" for v in paper) if paper else "-"
        lines.append(f"| {r['scenario']} | {r['method']} | {' | '.join(cells)} | {r['observations']:.1f} | "
                     f"{r['path_length_m']:.1f} | {r['converged']}/{r['trials']} | {paper_txt} |")
    lines += ["", "Node F1 after a given number of observations (mean over trials; a mission that converged earlier "
              "keeps its final graph):", "", "| Scenario | Method | " + " | ".join(f"@{k.split('@')[1]}" for k in F1_AT)
              + " |", "|---|---|" + "---|" * len(F1_AT)]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['method']} | "
                     + " | ".join("-" if np.isnan(r[k]) else f"{r[k]:.2f}" for k in F1_AT) + " |")
    return "\n".join(lines) + "\n"


def write_results(trials: Sequence[Trial], out_dir: Path, *, perception: str, command: str) -> list[dict[str, Any]]:
    """Write results.md / .csv / .json and the entropy figures; returns the aggregated rows."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = aggregate(trials)
    (out_dir / "results.md").write_text(table_markdown(rows, perception=perception, command=command))
    with open(out_dir / "results.csv", "w", newline="") as f:
        fields = [k for k in rows[0] if k != "seeds"] if rows else []
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    (out_dir / "results.json").write_text(json.dumps(
        {"perception": perception, "command": command, "rows": rows,
         "trials": [{"scenario": t.scenario, "method": t.method, "seed": t.seed, "wall_s": round(t.wall_s, 1),
                     **t.summary} for t in trials]}, indent=1, default=str))
    for scenario in sorted({t.scenario for t in trials}):
        runs = {m: [t.statuses for t in trials if t.scenario == scenario and t.method == m]
                for m in ("scout", "lawnmower")}
        plots.plot_entropy_bands({m: v for m, v in runs.items() if v}, out_dir / f"entropy_{scenario}.png",
                                 title=f"{scenario}: mean node entropy ({perception} perception)")
    return rows


def run_experiment(
    *,
    scenarios: Sequence[str],
    methods: Sequence[str],
    seeds: Sequence[int],
    run_one: Callable[[str, str, int, Path], tuple[dict[str, Any], list[MissionStatus]]],
    out_dir: Path,
    on_progress: Callable[[str], None] = print,
) -> list[Trial]:
    """Run every (scenario, method, seed) mission through ``run_one`` and collect the trials."""
    trials: list[Trial] = []
    total = len(scenarios) * len(methods) * len(seeds)
    for scenario in scenarios:
        for seed in seeds:
            for method in methods:
                k = len(trials) + 1
                on_progress(f"[{k}/{total}] {scenario} {method} seed {seed}")
                t0 = time.monotonic()
                summary, statuses = run_one(scenario, method, seed, out_dir / f"{scenario}-{method}-{seed}")
                trials.append(Trial(scenario=scenario, method=method, seed=seed, summary=summary,
                                    statuses=statuses, wall_s=time.monotonic() - t0))
                on_progress(f"[{k}/{total}] done in {trials[-1].wall_s:.0f} s: " + json.dumps(
                    {m: summary.get(m) for m in (*METRICS, "observations", "converged")}))
    return trials


def append_to_docs(docs_path: Path, out_dir: Path, *, perception: str) -> None:
    """Put the latest table for ``perception`` into ``docs_path`` (one section per backend, replaced in place)."""
    header = f"## `{perception}` perception"
    body = f"{header}\n\n{(out_dir / 'results.md').read_text()}\nFigures and per-trial data: `{out_dir}`.\n"
    text = docs_path.read_text() if docs_path.exists() else "# Measured results\n\n"
    sections = text.split("\n## ")
    kept = [sections[0].rstrip() + "\n"] + ["## " + sec.rstrip() + "\n" for sec in sections[1:]
                                          if not ("## " + sec).startswith(header)]
    docs_path.write_text("\n".join([*kept, body]))
