"""Statistics of a scene suite: per-scene values, means with a 95% confidence interval, paired method differences.

The unit of replication is the scene: a suite's scenes are drawn from a generator, while a scene's seeds only
reseed the sensor model and the planner. So every statistic here first reduces each (scene, method) to one value,
the mean over its seeds (trials), and then works over scenes:

- ``mean_ci``: mean over scenes and the two-sided Student t interval, mean +- t_{(1+c)/2, n-1} * s / sqrt(n) with
  the sample standard deviation s (ddof 1); the interval is NaN for fewer than 2 scenes.
- ``paired_test``: per scene, method A minus method B (SCOUT minus lawnmower); the mean difference with its t
  interval, the Wilcoxon signed-rank p-value (two-sided; scipy's exact distribution for small suites without
  ties, zero differences dropped) and the paired t-test p-value. Undefined cases (fewer than 2 scenes, every
  difference zero, constant differences for the t-test) give NaN and a note instead of an exception or a warning.

A trial's numbers come from its ``summary`` (``scout/report.py``); ``trial_value`` derives F1 from precision and
recall when the summary has no F1, so older summaries still work.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy import stats

NAN = float("nan")

# Metric name -> (precision key, recall key) for metrics that can be derived when the summary lacks them.
F1_FROM = {
    "node_f1": ("node_precision", "node_recall"),
    "edge_f1": ("edge_precision", "edge_recall"),
    "edge_strict_f1": ("edge_strict_precision", "edge_strict_recall"),
}


class TrialLike(Protocol):
    """What the statistics need of a trial (``scout.evaluation.experiment.Trial``)."""

    scenario: str
    method: str
    seed: int
    summary: dict[str, Any]


@dataclass(frozen=True, kw_only=True)
class MeanCI:
    """A mean over ``n`` values and its confidence interval [low, high] (NaN when n < 2)."""

    mean: float
    low: float
    high: float
    n: int
    confidence: float = 0.95

    def as_dict(self) -> dict[str, float | int]:
        """Plain JSON (NaN kept as NaN)."""
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n, "confidence": self.confidence}

    def text(self, *, digits: int = 2) -> str:
        """``0.70 [0.20, 1.20]``; ``-`` without values; ``0.70 [n=1]`` when no interval can be given."""
        if self.n == 0 or math.isnan(self.mean):
            return "-"
        if math.isnan(self.low):
            return f"{self.mean:.{digits}f} [n={self.n}]"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


@dataclass(frozen=True, kw_only=True)
class PairedTest:
    """Per-scene differences A - B and the tests of 'no difference' on them."""

    n: int
    mean_diff: MeanCI
    n_better: int
    n_worse: int
    n_tied: int
    wilcoxon_p: float
    t_test_p: float
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON."""
        return {"n": self.n, "mean_diff": self.mean_diff.as_dict(), "n_better": self.n_better,
                "n_worse": self.n_worse, "n_tied": self.n_tied, "wilcoxon_p": self.wilcoxon_p,
                "t_test_p": self.t_test_p, "notes": list(self.notes)}


def mean_ci(values: Iterable[float], *, confidence: float = 0.95) -> MeanCI:
    """Mean of the finite ``values`` and its Student t interval (NaN interval for fewer than 2 values)."""
    arr = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = int(arr.size)
    if n == 0:
        return MeanCI(mean=NAN, low=NAN, high=NAN, n=0, confidence=confidence)
    mean = float(arr.mean())
    if n < 2:
        return MeanCI(mean=mean, low=NAN, high=NAN, n=n, confidence=confidence)
    half_width = float(stats.t.ppf((1.0 + confidence) / 2.0, n - 1)) * float(arr.std(ddof=1)) / math.sqrt(n)
    return MeanCI(mean=mean, low=mean - half_width, high=mean + half_width, n=n, confidence=confidence)


def paired_test(a: Sequence[float], b: Sequence[float], *, confidence: float = 0.95,
                tie_tolerance: float = 1e-9) -> PairedTest:
    """Differences ``a[i] - b[i]`` (one pair per scene) with Wilcoxon signed-rank and paired t-test p-values."""
    diffs = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    diffs = diffs[np.isfinite(diffs)]
    # Metric values are rounded to 4 digits in summaries: a difference this small is a tie, not a win.
    diffs = np.where(np.abs(diffs) <= tie_tolerance, 0.0, diffs)
    n = int(diffs.size)
    notes: list[str] = []
    wilcoxon_p = t_test_p = NAN
    if n < 2:
        notes.append(f"{n} paired scene(s): no test")
    elif not np.any(diffs):
        notes.append("every difference is zero: no test")
    else:
        wilcoxon_p = _quiet_p(lambda: stats.wilcoxon(diffs, alternative="two-sided").pvalue, "Wilcoxon", notes)
        if float(np.ptp(diffs)) <= tie_tolerance:
            notes.append("constant differences: t-test undefined")
        else:
            t_test_p = _quiet_p(lambda: stats.ttest_1samp(diffs, 0.0).pvalue, "t-test", notes)
    return PairedTest(n=n, mean_diff=mean_ci(diffs.tolist(), confidence=confidence),
                      n_better=int(np.sum(diffs > 0)), n_worse=int(np.sum(diffs < 0)), n_tied=int(np.sum(diffs == 0)),
                      wilcoxon_p=wilcoxon_p, t_test_p=t_test_p, notes=notes)


def _quiet_p(compute: Any, name: str, notes: list[str]) -> float:
    """A p-value from scipy with its warnings turned into notes (the test suite treats warnings as errors)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            p = float(compute())
        except ValueError as exc:
            notes.append(f"{name}: {exc}")
            return NAN
    notes.extend(f"{name}: {w.message}" for w in caught)
    return p


def trial_value(summary: Mapping[str, Any], metric: str) -> float:
    """``summary[metric]`` as a float; F1 derived from precision and recall when absent; NaN when unavailable."""
    value = summary.get(metric)
    if value is None and metric in F1_FROM:
        p, r = (summary.get(k) for k in F1_FROM[metric])
        if p is None or r is None:
            return NAN
        p, r = float(p), float(r)
        return 2 * p * r / (p + r) if p + r > 0 else 0.0
    if value is None or isinstance(value, (dict, list, str)):
        return NAN
    return float(value)


def relation_value(summary: Mapping[str, Any], relation: str, ratio: str, *, strict: bool = False) -> float:
    """Per-relation ``precision`` or ``recall`` of a trial; NaN when undefined (nothing predicted / in truth)."""
    by_relation = summary.get("edges_strict_by_relation" if strict else "edges_by_relation") or {}
    entry = by_relation.get(relation)
    if entry is None:
        return NAN  # score_graph leaves a relation out when it is neither predicted nor in the ground truth
    count_key = "n_pred" if ratio == "precision" else "n_gt"
    if count_key in entry and not entry[count_key]:
        return NAN  # 0/0: a trial that predicted no such edge says nothing about its precision
    return float(entry[ratio])


def relation_counts(summary: Mapping[str, Any], relation: str, *, strict: bool = False) -> tuple[int, int, int, int]:
    """(correct_pred, n_pred, correct_gt, n_gt) of one relation in a trial; zeros when absent."""
    by_relation = summary.get("edges_strict_by_relation" if strict else "edges_by_relation") or {}
    entry = by_relation.get(relation) or {}
    return tuple(int(entry.get(k, 0)) for k in ("correct_pred", "n_pred", "correct_gt", "n_gt"))  # type: ignore[return-value]


def per_scene(trials: Iterable[TrialLike], value: Any) -> dict[tuple[str, str], float]:
    """{(scene, method): mean over seeds of ``value(summary)``}, leaving out NaN trials and all-NaN groups."""
    groups: dict[tuple[str, str], list[float]] = {}
    for t in trials:
        groups.setdefault((t.scenario, t.method), []).append(float(value(t.summary)))
    out = {}
    for key, vals in groups.items():
        finite = [v for v in vals if math.isfinite(v)]
        if finite:
            out[key] = float(np.mean(finite))
    return out


def suite_stats(trials: Sequence[TrialLike], *, metrics: Sequence[str], relations: Sequence[str],
                paired: Sequence[str], method_a: str = "scout", method_b: str = "lawnmower") -> dict[str, Any]:
    """Everything the suite tables show, as plain data.

    ``methods``: {method: {metric: MeanCI over scenes}}; ``paired``: {metric: PairedTest of method_a - method_b
    over the scenes both ran}; ``relations``: {method: {relation: {...}}} with mean [CI] over scenes of paper
    precision and recall, and the pooled (summed over every trial) paper and strict counts.
    """
    methods = sorted({t.method for t in trials}, key=lambda m: (m != method_a, m != method_b, m))
    out: dict[str, Any] = {"scenes": sorted({t.scenario for t in trials}), "method_a": method_a,
                           "method_b": method_b, "methods": {}, "paired": {}, "relations": {}}
    for method in methods:
        mine = [t for t in trials if t.method == method]
        out["methods"][method] = {
            "scenes": len({t.scenario for t in mine}), "trials": len(mine),
            **{m: mean_ci(per_scene(mine, lambda s, m=m: trial_value(s, m)).values()) for m in metrics}}
        rel_rows = {}
        for rel in relations:
            rel_rows[rel] = {
                "precision": mean_ci(per_scene(mine, lambda s, r=rel: relation_value(s, r, "precision")).values()),
                "recall": mean_ci(per_scene(mine, lambda s, r=rel: relation_value(s, r, "recall")).values()),
                "pooled": _pooled(mine, rel, strict=False), "pooled_strict": _pooled(mine, rel, strict=True)}
        out["relations"][method] = rel_rows
    for metric in paired:
        values = per_scene(trials, lambda s, m=metric: trial_value(s, m))
        scenes = sorted(sc for sc in {k[0] for k in values} if (sc, method_a) in values and (sc, method_b) in values)
        out["paired"][metric] = paired_test([values[(sc, method_a)] for sc in scenes],
                                            [values[(sc, method_b)] for sc in scenes])
    return out


def _pooled(trials: Sequence[TrialLike], relation: str, *, strict: bool) -> list[int]:
    """(correct_pred, n_pred, correct_gt, n_gt) summed over ``trials``."""
    total = [0, 0, 0, 0]
    for t in trials:
        total = [a + b for a, b in zip(total, relation_counts(t.summary, relation, strict=strict), strict=True)]
    return total


def to_jsonable(obj: Any) -> Any:
    """``suite_stats`` output as JSON-ready data (dataclasses through their ``as_dict``; NaN as null)."""
    if isinstance(obj, (MeanCI, PairedTest)):
        return to_jsonable(obj.as_dict())
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
