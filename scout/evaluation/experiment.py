"""``scout eval``: scenes x methods x seeds, the paper's Table I, and the statistics of a scene suite.

Every mission runs on a fresh set of service processes (an empty graph, a reseeded simulator and sensor model),
with the same observation cap for both methods. Results: ``results.md`` (Table I shape, mean +- standard deviation
over trials, the paper's numbers beside them, and the strict edge metric), ``results.csv``, ``results.json``, and
per scene ``entropy_<scene>.png`` with both methods. For a suite (any scene besides the paper's two, or a suite
name given), ``results.md`` starts with the suite tables: per method the mean over scenes with a 95% confidence
interval, SCOUT minus lawnmower per scene with paired tests, and edge precision/recall per relation type
(``scout.evaluation.stats``); ``suite.json`` holds those numbers. Scenes are shown and files named by scene name,
never by path.
"""

from __future__ import annotations

import csv
import json
import platform
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from common.messages import RELATIONS, MissionStatus
from scout.evaluation import plots
from scout.evaluation.stats import suite_stats, to_jsonable, trial_value
from scout.interrupts import InterruptedRunError

# Table I of the paper: (node precision, node recall, edge precision, edge recall).
PAPER_TABLE = {
    ("simple", "scout"): (1.00, 1.00, 1.00, 0.62),
    ("simple", "lawnmower"): (0.86, 0.79, 0.86, 0.48),
    ("challenging", "scout"): (0.93, 0.94, 0.67, 0.39),
    ("challenging", "lawnmower"): (0.72, 0.74, 0.54, 0.27),
}
PAPER_SCENES = ("simple", "challenging")
METRICS = ("node_precision", "node_recall", "edge_precision", "edge_recall")
# Derived from the summary's precision/recall when it lacks them (see stats.trial_value).
DERIVED = ("node_f1", "edge_f1", "edge_strict_precision", "edge_strict_recall", "edge_strict_f1")
SUITE_METRICS = (("node_precision", "Node precision"), ("node_recall", "Node recall"), ("node_f1", "Node F1"),
                 ("edge_precision", "Edge precision"), ("edge_recall", "Edge recall"), ("edge_f1", "Edge F1"),
                 ("edge_strict_f1", "Strict edge F1"), ("observations", "Observations"),
                 ("repeated_goals", "Goals repeating an achieved pose"),
                 ("max_goals_on_one_pose", "Most goals on one achieved pose"))
PAIRED_METRICS = (("node_f1", "Node F1"), ("edge_f1", "Edge F1"), ("edge_strict_f1", "Strict edge F1"))
F1_AT = ("node_f1@10", "node_f1@20", "node_f1@30")


@dataclass(kw_only=True)
class Trial:
    """One mission's outcome: ``scenario`` is the scene's name, ``summary`` the mission summary (scout.report)."""

    scenario: str
    method: str
    seed: int
    summary: dict[str, Any]
    statuses: list[MissionStatus]
    wall_s: float


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    arr = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    return (float(arr.mean()), float(arr.std(ddof=0))) if arr.size else (float("nan"), float("nan"))


def scene_label(name: str) -> str:
    """A scene as titles and tables show it: its name, or a scene file's stem when given a path."""
    text = str(name)
    if "/" in text or "\\" in text or text.endswith((".yaml", ".yml")):
        return Path(text.replace("\\", "/")).stem
    return text


def safe_file_stem(name: str) -> str:
    """``scene_label(name)`` reduced to characters safe in a file name (letters, digits, ``.``, ``_``, ``-``)."""
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", scene_label(name)).strip("._")
    return stem or "scene"


def is_paper_experiment(trials: Sequence[Trial]) -> bool:
    """Whether the trials cover only the paper's scenes (then Table I alone is the result)."""
    return {scene_label(t.scenario) for t in trials} <= set(PAPER_SCENES)


def aggregate(trials: Sequence[Trial]) -> list[dict[str, Any]]:
    """One row per (scenario, method): mean and spread of each metric over its trials (seeds)."""
    rows = []
    keys = sorted({(t.scenario, t.method) for t in trials},
                  key=lambda k: (scene_label(k[0]) != "simple", scene_label(k[0]), k[1] != "scout", k[1]))
    for scenario, method in keys:
        group = [t for t in trials if (t.scenario, t.method) == (scenario, method)]
        row: dict[str, Any] = {"scenario": scene_label(scenario), "method": method, "trials": len(group),
                               "seeds": [t.seed for t in group]}
        for metric in (*METRICS, *DERIVED, *F1_AT, "observations", "path_length_m", "mean_entropy", "max_entropy",
                       "coverage"):
            vals = [trial_value(t.summary, metric) for t in group]
            row[metric], row[f"{metric}_std"] = _mean_std(vals)
        row["converged"] = sum(bool(t.summary.get("converged")) for t in group)
        row["wall_s"] = _mean_std([t.wall_s for t in group])[0]
        rows.append(row)
    return rows


def _pm(row: dict[str, Any], metric: str) -> str:
    mean, std = row.get(metric, float("nan")), row.get(f"{metric}_std", float("nan"))
    return "-" if np.isnan(mean) else f"{mean:.2f} ± {std:.2f}"


def table_markdown(rows: Sequence[dict[str, Any]], *, perception: str, command: str) -> str:
    """The paper's Table I layout with measured mean +- std over trials, the strict edge metric, and the paper's
    numbers alongside (``-`` for a scene the paper does not have)."""
    lines = [
        f"Perception backend: `{perception}`. Command: `{command}`.",
        f"Machine: {platform.machine()}, {platform.system()} {platform.release()}, Python {platform.python_version()}.",
        "",
        "| Scenario | Method | Node precision | Node recall | Edge precision | Edge recall | Strict edge precision | "
        "Strict edge recall | Observations | Path [m] | Converged | Paper (node P/R, edge P/R) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cells = [_pm(r, m) for m in (*METRICS, "edge_strict_precision", "edge_strict_recall")]
        paper = PAPER_TABLE.get((r["scenario"], r["method"]))
        paper_txt = " / ".join(f"{v:.2f}" for v in paper) if paper else "-"
        lines.append(f"| {r['scenario']} | {r['method']} | {' | '.join(cells)} | {r['observations']:.1f} | "
                     f"{r['path_length_m']:.1f} | {r['converged']}/{r['trials']} | {paper_txt} |")
    lines += ["", "Strict edges: both end nodes matched and correctly labelled (the paper's edge metric needs only "
              "the match).", "", "Node F1 after a given number of observations (mean over trials; a mission that "
              "converged earlier keeps its final graph):", "",
              "| Scenario | Method | " + " | ".join(f"@{k.split('@')[1]}" for k in F1_AT) + " |",
              "|---|---|" + "---|" * len(F1_AT)]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['method']} | "
                     + " | ".join("-" if np.isnan(r[k]) else f"{r[k]:.2f}" for k in F1_AT) + " |")
    return "\n".join(lines) + "\n"


def _p_text(p: float) -> str:
    return "-" if np.isnan(p) else f"{p:.3g}"


def _ratio(num: int, den: int) -> str:
    return f"{num / den:.2f} ({num}/{den})" if den else "-"


def compute_suite_stats(trials: Sequence[Trial]) -> dict[str, Any]:
    """``stats.suite_stats`` for the metrics, relations and SCOUT-minus-lawnmower pairs the suite tables show."""
    return suite_stats(trials, metrics=[m for m, _ in SUITE_METRICS], relations=RELATIONS,
                       paired=[m for m, _ in PAIRED_METRICS], method_a="scout", method_b="lawnmower")


def suite_markdown(trials: Sequence[Trial], *, suite: str, perception: str, command: str) -> str:
    """The suite's tables: per method mean [95% CI] over scenes, SCOUT minus lawnmower per scene with paired tests,
    and per relation type edge precision/recall."""
    return _suite_tables(compute_suite_stats(trials), seeds=sorted({t.seed for t in trials}), suite=suite,
                         perception=perception, command=command)


def _suite_tables(st: dict[str, Any], *, seeds: list[int], suite: str, perception: str, command: str) -> str:
    n_scenes = len(st["scenes"])
    lines = [f"### Suite `{suite}`: {n_scenes} scenes, seeds {seeds}", "",
             f"Perception backend: `{perception}`. Command: `{command}`.", "",
             "Each scene's value is the mean over its seeds; the mean over scenes is given with its 95% Student t "
             "confidence interval [low, high] (`[n=1]`: one scene, no interval).", ""]
    for method, row in st["methods"].items():
        lines += [f"**{method}** ({row['scenes']} scenes, {row['trials']} trials)", "",
                  "| Metric | Mean [95% CI] | Scenes |", "|---|---|---|"]
        lines += [f"| {title} | {row[m].text(digits=2 if m.startswith(('node', 'edge')) else 1)} | {row[m].n} |"
                  for m, title in SUITE_METRICS]
        lines.append("")
    a, b = st["method_a"], st["method_b"]
    lines += [f"{a} minus {b}, per scene (scenes where both ran); p-values of the two-sided Wilcoxon signed-rank "
              "test (zero differences dropped) and of the paired t-test:", "",
              f"| Metric | Scenes | Mean difference [95% CI] | {a} better / worse / tied | Wilcoxon p | "
              "Paired t p | Note |", "|---|---|---|---|---|---|---|"]
    for m, title in PAIRED_METRICS:
        pt = st["paired"][m]
        lines.append(f"| {title} | {pt.n} | {pt.mean_diff.text(digits=3)} | {pt.n_better} / {pt.n_worse} / "
                     f"{pt.n_tied} | {_p_text(pt.wilcoxon_p)} | {_p_text(pt.t_test_p)} | "
                     f"{'; '.join(pt.notes) or '-'} |")
    lines += ["", "Edges per relation type: mean [95% CI] over the scenes where the ratio is defined (precision: "
              "the method predicted such an edge; recall: the ground truth has one), and pooled over every trial "
              "(correct / total), for the paper's and the strict metric:", "",
              "| Method | Relation | Precision [95% CI] | Recall [95% CI] | Pooled precision | Pooled recall | "
              "Strict pooled precision | Strict pooled recall |", "|---|---|---|---|---|---|---|---|"]
    for method, rels in st["relations"].items():
        for rel, r in rels.items():
            cp, n_pred, cg, n_gt = r["pooled"]
            scp, _, scg, _ = r["pooled_strict"]
            lines.append(f"| {method} | {rel} | {r['precision'].text()} | {r['recall'].text()} | "
                         f"{_ratio(cp, n_pred)} | {_ratio(cg, n_gt)} | {_ratio(scp, n_pred)} | {_ratio(scg, n_gt)} |")
    return "\n".join(lines) + "\n"


def write_results(trials: Sequence[Trial], out_dir: Path, *, perception: str, command: str,
                  suite: str | None = None) -> list[dict[str, Any]]:
    """Write results.md / .csv / .json and the entropy figures; returns the aggregated rows.

    ``results.md`` holds Table I (one row per scene and method). With a ``suite`` name, or when any scene is not
    one of the paper's, it starts with the suite tables (``suite_markdown``), and ``suite.json`` holds their
    numbers. Figures are named by scene (``entropy_<scene>.png``, the name sanitised for a file name).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = aggregate(trials)
    text = table_markdown(rows, perception=perception, command=command)
    if suite is not None or not is_paper_experiment(trials):
        name = suite or "scenes"
        st = compute_suite_stats(trials)
        text = (_suite_tables(st, seeds=sorted({t.seed for t in trials}), suite=name, perception=perception,
                              command=command) + "\n### Per scene\n\n" + text)
        (out_dir / "suite.json").write_text(json.dumps(
            to_jsonable({"suite": name, "perception": perception, "command": command, **st}), indent=1))
    (out_dir / "results.md").write_text(text)
    with open(out_dir / "results.csv", "w", newline="") as f:
        fields = [k for k in rows[0] if k != "seeds"] if rows else []
        writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    (out_dir / "results.json").write_text(json.dumps(
        {"perception": perception, "command": command, "rows": rows,
         "trials": [{**t.summary, "scenario": scene_label(t.scenario), "method": t.method, "seed": t.seed,
                     "wall_s": round(t.wall_s, 1)} for t in trials]}, indent=1, default=str))
    used: set[str] = set()
    for scenario in sorted({t.scenario for t in trials}):
        runs = {m: [t.statuses for t in trials if t.scenario == scenario and t.method == m]
                for m in ("scout", "lawnmower")}
        stem = safe_file_stem(scenario)
        while stem in used:  # two scenes with one sanitised name must not overwrite each other's figure
            stem += "_"
        used.add(stem)
        plots.plot_entropy_bands({m: v for m, v in runs.items() if v}, out_dir / f"entropy_{stem}.png",
                                 title=f"{scene_label(scenario)}: mean node entropy ({perception} perception)")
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
    """Run every (scenario, method, seed) mission through ``run_one`` and collect the trials.

    A mission that ``run_one`` ends with ``InterruptedRunError`` (SIGINT/SIGTERM) is not a trial: the error
    propagates at once, no further mission starts, and no trial list (so no results table) comes back."""
    trials: list[Trial] = []
    total = len(scenarios) * len(methods) * len(seeds)
    for scenario in scenarios:
        for seed in seeds:
            for method in methods:
                k = len(trials) + 1
                on_progress(f"[{k}/{total}] {scenario} {method} seed {seed}")
                t0 = time.monotonic()
                try:
                    summary, statuses = run_one(scenario, method, seed, out_dir / f"{scenario}-{method}-{seed}")
                except InterruptedRunError as exc:
                    on_progress(f"[{k}/{total}] {exc} after {time.monotonic() - t0:.0f} s: not a trial; "
                                f"{len(trials)} of {total} missions had finished")
                    raise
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
