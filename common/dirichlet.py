"""Dirichlet uncertainty, shared by the graph (which keeps the evidence) and the planner (which plans on it).

For concentrations α over the labels (α_0 = Σ_c α(c), mean p = α / α_0), the entropy of the mean splits into

    aleatoric  E_{π~Dir(α)}[H(π)] = ψ(α_0 + 1) - Σ_c p(c) ψ(α(c) + 1)
    epistemic  I(c; π) = H(p) - aleatoric    (the mutual information of BALD)

and ``epistemic_gain`` is the expected drop of the epistemic part when a view adds Δ to the concentration of the
label it shows, that label drawn from p.
"""

from __future__ import annotations

import numpy as np
from scipy.special import digamma


def entropy_split(alpha: np.ndarray) -> tuple[float, float, float]:
    """(H(p), aleatoric, epistemic) of Dir(α) in nats, p = α/α_0 (module docstring); epistemic >= 0."""
    a = np.asarray(alpha, np.float64)
    a0 = float(a.sum())
    p = a / a0
    nz = p[p > 0]
    total = float(-np.sum(nz * np.log(nz)))
    aleatoric = float(digamma(a0 + 1.0) - np.sum(p * digamma(a + 1.0)))
    return total, aleatoric, max(0.0, total - aleatoric)


def epistemic_batch(alpha: np.ndarray) -> np.ndarray:
    """I(c; π) of each row of ``alpha`` (M, |L|)."""
    a = np.asarray(alpha, np.float64)
    a0 = a.sum(axis=1, keepdims=True)
    p = a / a0
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -np.sum(np.where(p > 0, p * np.log(p), 0.0), axis=1)
    ale = digamma(a0[:, 0] + 1.0) - np.sum(p * digamma(a + 1.0), axis=1)
    return np.maximum(0.0, h - ale)


def expected_epistemic(alpha: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """E_{c~p}[I(α + Δ e_c)] for M (node, view) pairs: rows of ``alpha`` (M, |L|), ``increment`` Δ (M,) the
    evidence the view is expected to add (κ times its predicted weight). The predicted label c follows the current
    mean p, as in BALD's look-ahead; O(M |L|) through running sums (no (M, |L|, |L|) array)."""
    a = np.asarray(alpha, np.float64)
    inc = np.asarray(increment, np.float64)[:, None]
    a0 = a.sum(axis=1, keepdims=True)
    p = a / a0
    # Sums over labels that one added count changes in exactly one term.
    s_log = np.sum(a * np.log(a), axis=1, keepdims=True)  # Σ α log α
    s_psi = np.sum(a * digamma(a + 1.0), axis=1, keepdims=True)  # Σ α ψ(α + 1)
    b = a + inc  # the label that received the count
    a0n = a0 + inc
    h_new = np.log(a0n) - (s_log - a * np.log(a) + b * np.log(b)) / a0n
    ale_new = digamma(a0n + 1.0) - (s_psi - a * digamma(a + 1.0) + b * digamma(b + 1.0)) / a0n
    return np.sum(p * np.maximum(0.0, h_new - ale_new), axis=1)


def epistemic_gain(alpha: np.ndarray, increment: np.ndarray) -> np.ndarray:
    """ΔI = I(α) - E[I(α + Δ e_c)] >= 0: the expected reduction of the epistemic uncertainty by one view."""
    return np.maximum(0.0, epistemic_batch(alpha) - expected_epistemic(alpha, increment))
