"""``scout eval --settings``: perception settings x beliefs side by side, per scene and on the mean over scenes.

``matrix.md`` holds, per metric (node F1, edge F1), one row per scene and one column pair (SCOUT, lawnmower) per
setting, then the mean over scenes and SCOUT minus lawnmower; then per setting the most goals spent on one achieved
pose, the goals refused, and the nodes left confidently ambiguous. ``matrix.json`` holds the same numbers.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from scout.evaluation.experiment import Trial, scene_label
from scout.evaluation.stats import to_jsonable, trial_value

METRICS = (("node_f1", "Node F1"), ("edge_f1", "Edge F1"))
SIMULATED_NOTE = ("`simulated-independent` draws label errors afresh every frame (independent per view: kinder "
                  "than real perception, the paper's naive-Bayes assumption holds by construction); "
                  "`simulated-correlated` keeps them persistent per object and viewpoint.")


def matrix_numbers(matrix: dict[str, list[Trial]]) -> dict[str, Any]:
    """{setting: {scene: {method: {metric: mean over seeds}}}} plus per setting the mean over scenes."""
    out: dict[str, Any] = {}
    for name, trials in matrix.items():
        per: dict[str, dict[str, dict[str, list[float]]]] = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
        for t in trials:
            for metric in (*(m for m, _ in METRICS), "max_goals_on_one_pose", "refused_goals", "ambiguous_nodes",
                           "observations"):
                v = trial_value(t.summary, metric)
                if not np.isnan(v):
                    per[t.scenario][t.method][metric].append(v)
        scenes = {sc: {m: {k: float(np.mean(v)) for k, v in d.items()} for m, d in by_m.items()}
                  for sc, by_m in per.items()}
        mean: dict[str, dict[str, float]] = {}
        for method in ("scout", "lawnmower"):
            vals: dict[str, list[float]] = defaultdict(list)
            for sc in scenes.values():
                for k, v in sc.get(method, {}).items():
                    vals[k].append(v)
            mean[method] = {k: float(np.mean(v)) for k, v in vals.items()}
        worst = max((sc.get("scout", {}).get("max_goals_on_one_pose", 0.0) for sc in scenes.values()), default=0.0)
        out[name] = {"scenes": scenes, "mean": mean, "max_goals_on_one_pose_scout": worst}
    return out


def _cell(d: dict[str, Any], scene: str, method: str, metric: str) -> str:
    v = d["scenes"].get(scene, {}).get(method, {}).get(metric)
    return "-" if v is None else f"{v:.2f}"


def matrix_markdown(numbers: dict[str, Any], *, command: str) -> str:
    """The tables of ``matrix.md``."""
    names = list(numbers)
    scenes = sorted({sc for d in numbers.values() for sc in d["scenes"]})
    lines = ["# Perception settings x beliefs", "", f"Command: `{command}`.", "", SIMULATED_NOTE, ""]
    head = "| Scene | " + " | ".join(f"{n} SCOUT | {n} LM" for n in names) + " |"
    rule = "|---|" + "---|---|" * len(names)
    for metric, title in METRICS:
        lines += [f"## {title}", "", head, rule]
        for sc in scenes:
            cells = " | ".join(f"{_cell(numbers[n], sc, 'scout', metric)} | "
                               f"{_cell(numbers[n], sc, 'lawnmower', metric)}" for n in names)
            lines.append(f"| {scene_label(sc)} | {cells} |")
        means = []
        for n in names:
            s, lm = (numbers[n]["mean"].get(m, {}).get(metric) for m in ("scout", "lawnmower"))
            means.append(f"**{s:.2f}** | **{lm:.2f}**" if s is not None and lm is not None else "- | -")
        lines.append(f"| mean over {len(scenes)} scenes | " + " | ".join(means) + " |")
        diffs = []
        for n in names:
            s, lm = (numbers[n]["mean"].get(m, {}).get(metric) for m in ("scout", "lawnmower"))
            diffs.append(f"{s - lm:+.2f} | " if s is not None and lm is not None else "- | ")
        lines += ["| SCOUT - lawnmower | " + " | ".join(diffs) + " |", ""]
    lines += ["## Planning", "", "| Setting | most SCOUT goals on one achieved pose | refused goals (SCOUT, mean) | "
              "ambiguous nodes (SCOUT, mean) | observations (SCOUT, mean) |", "|---|---|---|---|---|"]
    for n in names:
        m = numbers[n]["mean"].get("scout", {})
        lines.append(f"| {n} | {numbers[n]['max_goals_on_one_pose_scout']:.0f} | {m.get('refused_goals', 0):.1f} | "
                     f"{m.get('ambiguous_nodes', 0):.1f} | {m.get('observations', 0):.1f} |")
    return "\n".join(lines) + "\n"


def write_matrix(matrix: dict[str, list[Trial]], out_dir: Path, *, command: str) -> dict[str, Any]:
    """Write ``matrix.md`` and ``matrix.json`` into ``out_dir``; returns the numbers."""
    numbers = matrix_numbers(matrix)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "matrix.md").write_text(matrix_markdown(numbers, command=command))
    (out_dir / "matrix.json").write_text(json.dumps(to_jsonable({"command": command, "settings": numbers}), indent=1))
    return numbers
