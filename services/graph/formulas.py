"""The paper's formulas of the PSGG (section "Probabilistic Scene Graph Generator"), each unit-tested on
hand-computed values: the association score, count-weighted embeddings, the in-frame belief q, the Bayesian update
and entropy, and the greedy one-to-one association. Pure numpy; ``core.Psgg`` applies them.
"""

from __future__ import annotations

import math

import numpy as np

from services.graph.params import PsggParams
from services.graph.voxels import (
    l2_normalize,
)


def association_score(s_sp: float, s_vis: float, s_text: float, p: PsggParams) -> float:
    """A(d, o_i) = l_sp S_sp + l_vis S_vis + l_text S_text."""
    return p.lambda_sp * s_sp + p.lambda_vis * s_vis + p.lambda_text * s_text


def count_weighted_embedding(f_node: np.ndarray, n_node: int, f_new: np.ndarray, n_new: int = 1) -> np.ndarray:
    """Detection-count-weighted average (n_o f_o + n_d f_d) / (n_o + n_d), then l2-normalised."""
    return l2_normalize((n_node * np.asarray(f_node, np.float64) + n_new * np.asarray(f_new, np.float64))
                        / (n_node + n_new))


def in_frame_belief(f: np.ndarray, label_embeddings: np.ndarray, tau: float) -> np.ndarray:
    """q_i^t(c) = exp(tau sim(f, e_c)) / sum_c' exp(tau sim(f, e_c')), the in-frame belief (rows of
    ``label_embeddings`` are the e_c)."""
    return np.exp(log_in_frame_belief(f, label_embeddings, tau))


def log_in_frame_belief(f: np.ndarray, label_embeddings: np.ndarray, tau: float,
                        log_prior: np.ndarray | None = None) -> np.ndarray:
    """log q_i^t(c), computed stably (log-sum-exp); ``log_prior`` b_c (the vocabulary's prior adjustment) is added
    to tau sim(f, e_c) before the softmax."""
    E = np.asarray(label_embeddings, np.float64)
    norms = np.linalg.norm(E, axis=1)
    norms[norms == 0] = 1.0
    sims = np.einsum("cd,d->c", E / norms[:, None], l2_normalize(f))
    z = tau * sims
    if log_prior is not None:
        z = z + np.asarray(log_prior, np.float64)
    return z - _logsumexp(z)


def _logsumexp(z: np.ndarray) -> float:
    m = float(np.max(z))
    return m + math.log(float(np.sum(np.exp(z - m))))


def log_bayes_update(log_prior: np.ndarray, log_q: np.ndarray) -> np.ndarray:
    """log p_i^t = log(p^{t-1} q / sum_c' p^{t-1}(c') q(c')); log space so that confident beliefs do not
    underflow to 0/0."""
    z = np.asarray(log_prior, np.float64) + np.asarray(log_q, np.float64)
    return z - _logsumexp(z)


def bayes_update(prior: np.ndarray, q: np.ndarray) -> np.ndarray:
    """p_i^t(c) = p_i^{t-1}(c) q_i^t(c) / sum_c' p_i^{t-1}(c') q_i^t(c') (multiplicative Bayesian fusion)."""
    with np.errstate(divide="ignore"):
        return np.exp(log_bayes_update(np.log(prior), np.log(q)))


def shannon_entropy(p: np.ndarray) -> float:
    """H = -sum_c p(c) log p(c) (natural log; 0 log 0 = 0)."""
    p = np.asarray(p, np.float64)
    nz = p[p > 0]
    return float(-np.sum(nz * np.log(nz)))


def greedy_one_to_one(scores: np.ndarray, threshold: float, *, eligible: np.ndarray | None = None) -> dict[int, int]:
    """One-to-one assignment of observations (rows) to nodes (columns): repeatedly take the highest remaining
    A(d, o) whose row and column are both free, among pairs with A above ``threshold`` (or marked in the boolean
    ``eligible``, same shape, e.g. by the spatial override). So each observation merges into its best available
    node, and no two observations of one frame merge into the same node."""
    out: dict[int, int] = {}
    if scores.size == 0:
        return out
    ok = scores > threshold
    if eligible is not None:
        ok |= eligible
    rows, cols = np.nonzero(ok)
    order = np.argsort(-scores[rows, cols], kind="stable")
    used_cols: set[int] = set()
    for k in order:
        r, c = int(rows[k]), int(cols[k])
        if r in out or c in used_cols:
            continue
        out[r] = c
        used_cols.add(c)
    return out


def association_eligible(s_sp: np.ndarray, scores: np.ndarray, box_iou_do: np.ndarray, p: PsggParams
                         ) -> np.ndarray:
    """Which (d, o_i) pairs may associate: geometry gates (S_sp > association_min_overlap), then A(d, o_i) >
    association_threshold, or d occupies o_i's space: S_sp >= association_overlap_override and box IoU
    (``box_iou_do``, same shape) >= association_override_min_iou. A label that disagrees then enters the belief
    update as evidence instead of vetoing the association."""
    gate = s_sp > p.association_min_overlap
    same_space = (s_sp >= p.association_overlap_override) & (box_iou_do >= p.association_override_min_iou)
    return gate & ((scores > p.association_threshold) | same_space)
