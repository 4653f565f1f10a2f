"""Label belief of a node: the paper's multiplicative update and a Dirichlet belief that knows how much it has seen.

``belief: paper`` -- the paper's update p_i^t ∝ p_i^{t-1} q_i^t, i.e. log p_i = Σ_f log q_f normalised: every view
is independent evidence, so repeated views of one persistent error make it certain.

``belief: dirichlet`` -- label evidence accumulates as Dirichlet concentrations (beyond the paper)

    α_i(c) = a_0 / |L| + κ Σ_f w_f q_f(c),        w_f = Nov_f · quality_f ∈ [0, 1]

where q_f is the view's in-frame belief, quality_f the observation's ``view_quality`` and Nov_f the novelty of the
view against the node's earlier views (the paper's sin(t(Δθ)) on [0, θ*], saturating at 1 beyond: a view from
behind is as new as one from the side) on a distance that combines bearing and range (a view from twice as far is
new too). A view repeating an earlier one adds ~nothing, so correlated errors are not counted again. The belief is
the mean p = α / α_0 (α_0 = Σ_c α(c)); its entropy splits into

    aleatoric  E_{π~Dir(α)}[H(π)] = ψ(α_0 + 1) - Σ_c p(c) ψ(α(c) + 1)      (ambiguity no view removes)
    epistemic  I(c; π) = H(p) - aleatoric                                   (what more views can still change)

and the planner's gain is the expected drop of the epistemic part after a view (``common.dirichlet``, BALD's
mutual information seen as a look-ahead). Each frame's evidence is kept per node (``FrameEvidence``) so that a
merge can average two hypotheses formed from the same image instead of counting that image twice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

BELIEFS = ("paper", "dirichlet")


@dataclass
class FrameEvidence:
    """One frame's label evidence on one node: where the camera was, how much the view counts, log q_f."""

    frame_id: int
    camera_x_m: float
    camera_y_m: float
    weight: float  # w_f = Nov_f * quality_f
    log_q: np.ndarray  # (|L|,) log of the in-frame belief (float64)


def view_novelty(*, bearing_rad: float, distance_m: float, past_bearings_rad: np.ndarray,
                 past_distances_m: np.ndarray, theta_star_rad: float, distance_scale: float) -> float:
    """Nov of a new view against past views: sin(π/2 · min(1, δ)), δ = min_k sqrt((Δθ_k/θ*)^2 + (ln(d/d_k)/s)^2);
    1 without past views. ``distance_scale`` s is the log-range ratio that makes a view new on its own."""
    if len(past_bearings_rad) == 0:
        return 1.0
    dtheta = np.abs((bearing_rad - np.asarray(past_bearings_rad) + math.pi) % (2.0 * math.pi) - math.pi)
    d_ratio = np.log(max(distance_m, 1e-3) / np.maximum(np.asarray(past_distances_m, float), 1e-3))
    delta = float(np.min(np.hypot(dtheta / theta_star_rad, d_ratio / distance_scale)))
    return math.sin(0.5 * math.pi * min(1.0, delta))


def dirichlet_alpha(*, n_labels: int, prior_total: float, evidence_per_view: float,
                    weighted_q: np.ndarray) -> np.ndarray:
    """α = a_0/|L| + κ Σ_f w_f q_f, from ``weighted_q`` = Σ_f w_f q_f (shape (|L|,))."""
    return prior_total / n_labels + evidence_per_view * np.asarray(weighted_q, np.float64)


def log_pool(weighted_log_q: np.ndarray, total_weight: float) -> np.ndarray:
    """The views' weighted geometric mean, normalised: exp(Σ_f w_f log q_f / Σ_f w_f) / Z (the logarithmic opinion
    pool); uniform when no view carries weight. A label one view rules out stays low, as in the paper's product,
    but repeated views of one error count once more only as far as they are new."""
    n = len(weighted_log_q)
    if total_weight <= 0:
        return np.full(n, 1.0 / n)
    z = np.asarray(weighted_log_q, np.float64) / total_weight
    e = np.exp(z - float(np.max(z)))
    return e / e.sum()


def label_probability(alpha: np.ndarray, *, samples: int, seed: int) -> np.ndarray:
    """P(c is the object's label) = P(c = argmax_c' π(c')), π ~ Dir(α), by ``samples`` seeded draws (Gamma
    variates normalised); smoothed by one pseudo-draw spread over the labels so that no label is exactly 0. Unlike
    the mean α/α_0 (the share of views that show c), it tends to 1 for a label that views keep preferring, and stays
    split for evidence that stays split."""
    a = np.asarray(alpha, np.float64)
    draws = np.random.default_rng(seed).gamma(a, size=(samples, len(a)))
    counts = np.bincount(np.argmax(draws, axis=1), minlength=len(a)).astype(np.float64)
    return (counts + 1.0 / len(a)) / (samples + 1.0)


def paper_log_belief(log_qs: list[np.ndarray], n_labels: int) -> np.ndarray:
    """log p = log(Π_f q_f / Σ) from the uniform prior p^0 (the paper's update applied frame by frame)."""
    z = np.full(n_labels, -math.log(n_labels)) + (np.sum(log_qs, axis=0) if log_qs else 0.0)
    m = float(np.max(z))
    return z - (m + math.log(float(np.sum(np.exp(z - m)))))


def merge_histories(a: list[FrameEvidence], b: list[FrameEvidence]) -> list[FrameEvidence]:
    """Union of two nodes' per-frame evidence, by frame id; a frame both hold (two hypotheses of one object in one
    image) is averaged (q arithmetic mean, weight mean), not counted twice. Sorted by frame id."""
    by_frame = {e.frame_id: e for e in a}
    for e in b:
        old = by_frame.get(e.frame_id)
        if old is None:
            by_frame[e.frame_id] = e
            continue
        q = 0.5 * (np.exp(old.log_q) + np.exp(e.log_q))
        with np.errstate(divide="ignore"):
            by_frame[e.frame_id] = FrameEvidence(
                frame_id=e.frame_id, camera_x_m=old.camera_x_m, camera_y_m=old.camera_y_m,
                weight=0.5 * (old.weight + e.weight), log_q=np.log(q / q.sum()))
    return [by_frame[f] for f in sorted(by_frame)]
