"""Score terms of UGT on hand-computed values (paper: View Novelty, Certainty-gain Score, S_final)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.ugt import (
    entropy_reduction,
    final_score,
    min_angular_separation,
    novelty,
    novelty_from_history,
    remap_t,
)


def test_novelty_zero_at_repeat_peak_at_theta_star_zero_at_antipode() -> None:
    theta_star = math.pi / 4
    assert novelty(np.array([0.0]), theta_star)[0] == pytest.approx(0.0, abs=1e-12)
    assert novelty(np.array([theta_star]), theta_star)[0] == pytest.approx(1.0)
    assert novelty(np.array([math.pi]), theta_star)[0] == pytest.approx(0.0, abs=1e-12)


def test_novelty_between_the_breakpoints() -> None:
    theta_star = math.pi / 4
    # Half-way up: t = pi/4 -> sin = sqrt(2)/2. Half-way down (theta* + (pi - theta*)/2): t = 3pi/4 -> sqrt(2)/2.
    assert novelty(np.array([math.pi / 8]), theta_star)[0] == pytest.approx(math.sqrt(0.5))
    assert novelty(np.array([theta_star + 0.5 * (math.pi - theta_star)]), theta_star)[0] == pytest.approx(
        math.sqrt(0.5))
    # An asymmetric check: at 90 degrees, t = pi/2 + (pi/2)(pi/4)/(3pi/4) = 2pi/3 -> sin = sqrt(3)/2.
    assert novelty(np.array([math.pi / 2]), theta_star)[0] == pytest.approx(math.sqrt(3) / 2)
    assert remap_t(np.array([math.pi / 2]), theta_star)[0] == pytest.approx(2 * math.pi / 3)


def test_novelty_other_theta_star() -> None:
    # theta* = pi/2: at 60 degrees t = (pi/2)(1/3 pi)/(pi/2) = pi/3 -> sqrt(3)/2
    assert novelty(np.array([math.pi / 3]), math.pi / 2)[0] == pytest.approx(math.sqrt(3) / 2)
    # theta* = pi: no descending branch, Nov(pi) = sin(pi/2) = 1
    assert novelty(np.array([math.pi]), math.pi)[0] == pytest.approx(1.0)


def test_min_angular_separation_wraps_and_takes_the_minimum() -> None:
    hist = np.array([[-3.0, 1.0, np.nan]])
    # 3.0 vs -3.0 is 2pi - 6 apart through pi; vs 1.0 it is 2.0
    assert min_angular_separation(np.array([3.0]), hist)[0] == pytest.approx(2 * math.pi - 6.0)


def test_novelty_is_one_without_history() -> None:
    hist = np.array([[np.nan, np.nan], [0.0, np.nan]])
    nov = novelty_from_history(np.array([0.3, 0.0]), hist, math.pi / 4)
    assert nov[0] == 1.0  # K_i = 0
    assert nov[1] == pytest.approx(0.0, abs=1e-12)  # repeats a past bearing
    assert novelty_from_history(np.array([0.5]), np.zeros((1, 0)), math.pi / 4)[0] == 1.0


def test_entropy_reduction_and_its_saturation() -> None:
    H = np.array([1.0, 2.0, 0.5])
    obs = np.array([0.0, 0.1, 10.0])
    dH = entropy_reduction(H, obs, alpha=10.0)
    assert dH[0] == 0.0
    assert dH[1] == pytest.approx(2.0 * (1.0 - math.exp(-1.0)))
    assert dH[2] == pytest.approx(0.5)  # 1 - exp(-100)
    # saturation: doubling an already strong observation adds (almost) nothing, and dH never exceeds H
    strong = entropy_reduction(np.array([1.0, 1.0]), np.array([0.5, 1.0]), alpha=10.0)
    assert strong[1] - strong[0] < 0.01
    assert np.all(strong <= 1.0)


def test_final_score_with_travel_floor() -> None:
    s = final_score(np.array([0.2, 0.2]), np.array([0.4, 0.4]), np.array([2.0, 0.1]), w_cert=0.25, w_cov=0.75,
                    travel_floor_m=0.5)
    assert s[0] == pytest.approx((0.25 * 0.2 + 0.75 * 0.4) / 2.0)
    assert s[1] == pytest.approx((0.25 * 0.2 + 0.75 * 0.4) / 0.5)
