"""Temperature scaling of q(c) = softmax(tau cos(f_vis, e_c)) and the tau each backend publishes."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from common.messages import Vocabulary, decode, encode
from services.perception.backends import DEFAULT_TAU, build_perceiver, resolve_tau
from services.perception.calibration import (
    calibration_report,
    expected_calibration_error,
    fit_temperature,
    temperature_nll,
)
from services.perception.config import PerceptionConfig


def test_nll_of_a_two_label_case_at_known_tau() -> None:
    # cos = (1, 0), true label 0, tau = ln 3: q(0) = 3 / (3 + 1) = 0.75, NLL = -ln 0.75 = 0.28768
    assert temperature_nll(np.array([[1.0, 0.0]]), np.array([0]), math.log(3.0)) == pytest.approx(0.287682, abs=1e-6)
    # the same instance labelled 1: q(1) = 0.25, NLL = ln 4; mean of both = (ln(4/3) + ln 4) / 2
    nll = temperature_nll(np.array([[1.0, 0.0], [1.0, 0.0]]), np.array([0, 1]), math.log(3.0))
    assert nll == pytest.approx((math.log(4 / 3) + math.log(4)) / 2, abs=1e-9)
    # tau = 0: uniform q over C = 3 labels, NLL = ln 3 whatever the cosines
    assert temperature_nll(np.array([[0.2, 0.9, -0.4]]), np.array([2]), 0.0) == pytest.approx(math.log(3.0))


def test_fitted_tau_matches_the_empirical_accuracy() -> None:
    # Four identical instances, cos = (1, 0), three labelled 0 and one 1: NLL(tau) = [3 ln(1 + e^-tau) +
    # ln(1 + e^tau)] / 4 is smallest where q(0) = e^tau / (e^tau + 1) = 3/4, i.e. tau = ln 3 = 1.0986.
    cos = np.tile([1.0, 0.0], (4, 1))
    y = np.array([0, 0, 0, 1])
    assert fit_temperature(cos, y) == pytest.approx(math.log(3.0), abs=1e-3)
    # always right: NLL = ln(1 + e^-tau) keeps falling with tau (below 1e-8 past tau = 20), so the fit is large
    assert fit_temperature(cos[:3], y[:3], tau_max=200.0) > 20.0


def test_ece_of_a_hand_made_case() -> None:
    # conf 0.9 twice (one hit, one miss) -> bin (0.8, 0.9]: |0.5 - 0.9| weight 2/3; conf 0.6 hit -> bin (0.5, 0.6]:
    # |1 - 0.6| weight 1/3. ECE = 0.4 * 2/3 + 0.4 * 1/3 = 0.4
    q = np.array([[0.9, 0.1], [0.9, 0.1], [0.6, 0.4]])
    assert expected_calibration_error(q, np.array([0, 1, 0]), n_bins=10) == pytest.approx(0.4)
    # perfectly calibrated: conf 0.75 and 3 of 4 right
    q = np.tile([0.75, 0.25], (4, 1))
    assert expected_calibration_error(q, np.array([0, 0, 0, 1])) == pytest.approx(0.0, abs=1e-12)


def test_report_of_flat_beliefs() -> None:
    rep = calibration_report(np.zeros((5, 4)), np.arange(5) % 4, 10.0)
    assert rep["mean_entropy_nats"] == pytest.approx(math.log(4.0))
    assert rep["nll"] == pytest.approx(math.log(4.0)) and rep["mean_confidence"] == pytest.approx(0.25)


def test_tau_resolution_per_backend() -> None:
    assert resolve_tau(PerceptionConfig(backend="embedded")) == DEFAULT_TAU["embedded"]
    assert resolve_tau(PerceptionConfig(backend="simulated")) == DEFAULT_TAU["simulated"]
    assert resolve_tau(PerceptionConfig(backend="simulated", tau=7.0)) == 7.0
    assert resolve_tau(PerceptionConfig(backend="openvocab"), model_logit_scale=100.0) == 100.0
    assert resolve_tau(PerceptionConfig(backend="openvocab", tau=20.0), model_logit_scale=100.0) == 20.0
    with pytest.raises(ValueError, match="logit scale"):
        resolve_tau(PerceptionConfig(backend="openvocab"))


def test_embedded_faster_recipes_get_their_own_fitted_tau() -> None:
    """Two settings pick another recipe; its tau (fitted with its projection and b) comes with it."""
    crop_only = PerceptionConfig(backend="embedded", ssd_expert_weight=0.0, fusion_weight_crop=1.0)
    with_ssd = PerceptionConfig(backend="embedded", ssd_expert_weight=0.5)
    assert resolve_tau(crop_only) == pytest.approx(10.72) and resolve_tau(with_ssd) == pytest.approx(11.53)
    assert resolve_tau(PerceptionConfig(backend="embedded")) == pytest.approx(11.82)  # the default: no SSD
    assert resolve_tau(dataclasses.replace(crop_only, tau=5.0)) == 5.0  # an explicit tau still wins
    odd = PerceptionConfig(backend="embedded", ssd_expert_weight=0.25)  # a recipe nothing was fitted for
    assert resolve_tau(odd) == DEFAULT_TAU["embedded"]
    with pytest.raises(ValueError, match="tau"):
        PerceptionConfig(tau=0.0)


@pytest.mark.parametrize("tau", [None, 12.5])
def test_vocabulary_carries_the_tau_in_use(encoder, tau: float | None) -> None:  # type: ignore[no-untyped-def]
    per = build_perceiver(PerceptionConfig(backend="simulated", vocabulary=["mug", "cup"], tau=tau), encoder=encoder)
    voc = decode(Vocabulary, encode(per.vocabulary()))
    want = DEFAULT_TAU["simulated"] if tau is None else tau
    assert voc.logit_scale == pytest.approx(want) and per.params.tau == pytest.approx(want)


def test_clip_embedder_reads_its_logit_scale(tiny_openvocab_stack) -> None:  # type: ignore[no-untyped-def]
    _, _, emb = tiny_openvocab_stack
    # a freshly initialised CLIP has logit_scale = logit_scale_init_value (2.6592 = ln(1 / 0.07)): exp = 14.286
    init = float(emb.comp.model.config.logit_scale_init_value)
    assert emb.logit_scale == pytest.approx(math.exp(init), rel=1e-5)
    assert emb.logit_scale == pytest.approx(1 / 0.07, rel=1e-3)


def test_prior_adjustment_cancels_a_label_offset_exactly() -> None:
    from services.perception.calibration import prior_adjustment

    # every instance has the same cosines d: mean q is uniform iff tau d + b is constant, so b = -tau (d - mean d)
    d = np.array([0.30, 0.10, 0.05, 0.20])
    b = prior_adjustment(np.tile(d, (7, 1)), 10.0)
    assert np.allclose(b, -10.0 * (d - d.mean()), atol=1e-4)


def test_prior_adjustment_makes_the_mean_belief_uniform() -> None:
    from services.perception.calibration import prior_adjustment, softmax_rows

    rng = np.random.default_rng(0)
    s = rng.normal(0.0, 0.1, (300, 5))
    s[:, 2] += 0.15  # label 2 is a sink: it wins most rows before the adjustment
    before = softmax_rows(8.0 * s)
    assert np.bincount(before.argmax(axis=1), minlength=5)[2] > 150
    b = prior_adjustment(s, 8.0)
    after = softmax_rows(8.0 * s + b)
    assert np.allclose(after.mean(axis=0), 0.2, atol=1e-5)
    assert b[2] == b.min() and abs(float(b.sum())) < 1e-4



def test_prior_adjustment_reaches_a_given_target_prior() -> None:
    from services.perception.calibration import prior_adjustment

    # identical rows d: mean q = softmax(tau d + b) = pi iff b = log pi - tau d + const
    d = np.array([0.30, 0.10, 0.05, 0.20])
    pi = np.array([0.4, 0.3, 0.2, 0.1])
    b = prior_adjustment(np.tile(d, (5, 1)), 10.0, target=pi)
    want = np.log(pi) - 10.0 * d
    assert np.allclose(b, want - want.mean(), atol=1e-4)
    with pytest.raises(ValueError, match="target"):
        prior_adjustment(np.tile(d, (5, 1)), 10.0, target=np.array([1.0, 0.0, 1.0, 1.0]))


def test_prior_target_is_the_tempered_training_label_share() -> None:
    from services.perception.embedded import prior_target

    pi = prior_target(["a", "b", "c"], {"a": 30, "b": 10}, 0.5)  # shares 0.75, 0.25, unseen c: the smallest, 0.25
    assert pi is not None
    want = np.sqrt([0.75, 0.25, 0.25])
    assert np.allclose(pi, want / want.sum())
    assert prior_target(["a", "b"], {"a": 3}, 0.0) is None and prior_target(["a"], {}, 0.5) is None
