"""Suite statistics: confidence intervals, paired tests, per-scene reduction, values read from summaries."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import pytest

from scout.evaluation.stats import mean_ci, paired_test, per_scene, relation_value, suite_stats, trial_value


@dataclass
class FakeTrial:
    scenario: str
    method: str
    seed: int
    summary: dict[str, Any] = field(default_factory=dict)


def test_mean_ci_by_hand() -> None:
    ci = mean_ci([0.5, 0.7, 0.9])
    # s = 0.2 (ddof 1), t_{0.975, 2} = 4.303: half width 4.303 * 0.2 / sqrt(3) = 0.4969.
    half_width = 4.303 * 0.2 / math.sqrt(3)
    assert ci.mean == pytest.approx(0.7)
    assert ci.low == pytest.approx(0.7 - half_width, abs=1e-3) and ci.high == pytest.approx(0.7 + half_width, abs=1e-3)
    assert ci.n == 3 and ci.text() == "0.70 [0.20, 1.20]"


def test_mean_ci_degenerate() -> None:
    one = mean_ci([0.4])
    assert one.mean == 0.4 and math.isnan(one.low) and one.text() == "0.40 [n=1]"
    none = mean_ci([float("nan")])
    assert none.n == 0 and math.isnan(none.mean) and none.text() == "-"


def test_paired_test_scout_always_better_on_six_scenes() -> None:
    scout = [0.9, 0.8, 0.85, 0.7, 0.95, 0.6]
    lawnmower = [0.5, 0.6, 0.55, 0.65, 0.6, 0.3]
    pt = paired_test(scout, lawnmower)
    assert pt.n == 6 and (pt.n_better, pt.n_worse, pt.n_tied) == (6, 0, 0)
    assert pt.wilcoxon_p == pytest.approx(2 / 2**6)  # exact: only the all-positive and all-negative sign patterns
    assert pt.wilcoxon_p < 0.05 and pt.t_test_p < 0.05
    assert pt.mean_diff.mean == pytest.approx(1.6 / 6)
    assert pt.notes == []
    # Five scenes cannot reach p < 0.05 with the exact two-sided Wilcoxon test.
    assert paired_test(scout[:5], lawnmower[:5]).wilcoxon_p == pytest.approx(2 / 2**5)


def test_paired_test_undefined_cases_give_nan_and_a_note() -> None:
    one = paired_test([0.9], [0.5])
    assert one.n == 1 and math.isnan(one.wilcoxon_p) and math.isnan(one.t_test_p) and "no test" in one.notes[0]
    zeros = paired_test([0.5, 0.6, 0.7], [0.5, 0.6, 0.7])
    assert math.isnan(zeros.wilcoxon_p) and zeros.n_tied == 3 and "zero" in zeros.notes[0]
    constant = paired_test([0.6, 0.7, 0.8], [0.5, 0.6, 0.7])  # every difference 0.1
    assert constant.wilcoxon_p == pytest.approx(0.25) and math.isnan(constant.t_test_p)
    assert any("constant" in n for n in constant.notes)


def test_trial_value_derives_f1_and_relation_value_skips_undefined_ratios() -> None:
    s = {"node_precision": 0.5, "node_recall": 1.0, "edges_by_relation": {
        "on": {"precision": 0.0, "recall": 0.0, "n_pred": 0, "n_gt": 3, "correct_pred": 0, "correct_gt": 0}}}
    assert trial_value(s, "node_f1") == pytest.approx(2 / 3)
    assert math.isnan(trial_value(s, "edge_f1"))  # no edge numbers at all
    assert trial_value({**s, "node_f1": 0.1}, "node_f1") == 0.1  # the summary's own value wins
    assert math.isnan(relation_value(s, "on", "precision"))  # nothing predicted: precision undefined
    assert relation_value(s, "on", "recall") == 0.0
    assert math.isnan(relation_value(s, "next_to", "recall"))


def test_per_scene_is_the_mean_over_seeds_and_scenes_weigh_equally() -> None:
    trials = [FakeTrial("a", "scout", 0, {"node_precision": 0.2}), FakeTrial("a", "scout", 1, {"node_precision": 0.4}),
              FakeTrial("b", "scout", 0, {"node_precision": 1.0})]
    values = per_scene(trials, lambda s: trial_value(s, "node_precision"))
    assert values == {("a", "scout"): pytest.approx(0.3), ("b", "scout"): 1.0}
    st = suite_stats(trials, metrics=["node_precision"], relations=[], paired=["node_precision"])
    assert st["methods"]["scout"]["node_precision"].mean == pytest.approx(0.65)  # not the trial mean 0.533
    assert st["paired"]["node_precision"].n == 0  # no lawnmower trials to pair with
