"""Temperature scaling of the in-frame belief (Guo et al., "On Calibration of Modern Neural Networks", ICML 2017).

The paper's in-frame belief is q(c) = softmax_c(tau cos(f_vis, e_c)). The cosines of an embedder are fixed; tau
decides how confident q is. Temperature scaling picks the tau that minimises the negative log-likelihood of the
true labels y_i over held-out instances i:

    NLL(tau) = -1/N sum_i log q_i(y_i) = 1/N sum_i [ logsumexp_c(tau s_ic) - tau s_iy_i ],   s_ic = cos(f_vis_i, e_c)

NLL is convex in tau (a log-sum-exp of functions linear in tau, minus a linear term), so a bounded 1-D search
finds the optimum. Calibration is measured by the expected calibration error over M equal-width confidence bins,
ECE = sum_m |B_m| / N |acc(B_m) - conf(B_m)| with conf = max_c q(c) and acc the share of argmax hits.
Pure numpy/scipy, no I/O (bench/perception.py --calibrate collects the cosines from rendered frames).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.special import logsumexp


def softmax_rows(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax of (N, C) logits (shifted by the row max for stability)."""
    z = np.asarray(logits, dtype=np.float64)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def temperature_nll(cosines: np.ndarray, true_idx: np.ndarray, tau: float) -> float:
    """Mean -log q_i(y_i) with q_i = softmax(tau * cosines_i); ``cosines`` (N, C), ``true_idx`` (N,) ints."""
    s = np.asarray(cosines, dtype=np.float64)
    y = np.asarray(true_idx, dtype=np.int64)
    if s.ndim != 2 or len(s) != len(y) or len(y) == 0:
        raise ValueError(f"need (N, C) cosines and N labels, N > 0; got {s.shape} and {y.shape}")
    z = tau * s
    return float(np.mean(logsumexp(z, axis=1) - z[np.arange(len(y)), y]))


def fit_temperature(cosines: np.ndarray, true_idx: np.ndarray, *, tau_min: float = 0.1,
                    tau_max: float = 1000.0) -> float:
    """The tau in [tau_min, tau_max] minimising ``temperature_nll`` (bounded search on log tau; NLL is convex)."""
    res = minimize_scalar(lambda lt: temperature_nll(cosines, true_idx, math.exp(lt)),
                          bounds=(math.log(tau_min), math.log(tau_max)), method="bounded",
                          options={"xatol": 1e-5})
    return float(math.exp(res.x))


def expected_calibration_error(q: np.ndarray, true_idx: np.ndarray, *, n_bins: int = 10) -> float:
    """ECE over ``n_bins`` equal-width bins of confidence max_c q(c) (bin m holds conf in ((m-1)/M, m/M])."""
    q = np.asarray(q, dtype=np.float64)
    y = np.asarray(true_idx, dtype=np.int64)
    if len(y) == 0:
        return 0.0
    conf = q.max(axis=1)
    hit = (q.argmax(axis=1) == y).astype(np.float64)
    # ceil puts conf exactly m/M in bin m-1 (right-closed bins); conf = 0 cannot occur for a softmax
    b = np.clip(np.ceil(conf * n_bins).astype(np.int64) - 1, 0, n_bins - 1)
    ece = 0.0
    for m in range(n_bins):
        sel = b == m
        if sel.any():
            ece += sel.mean() * abs(hit[sel].mean() - conf[sel].mean())
    return float(ece)


def calibration_report(cosines: np.ndarray, true_idx: np.ndarray, tau: float, *, n_bins: int = 10) -> dict[str, float]:
    """NLL, ECE, top-1, mean confidence and mean entropy (nats) of q = softmax(tau cos) on the given instances."""
    q = softmax_rows(tau * np.asarray(cosines, dtype=np.float64))
    y = np.asarray(true_idx, dtype=np.int64)
    ent = -(q * np.log(np.clip(q, 1e-300, None))).sum(axis=1)
    return {"tau": float(tau), "nll": temperature_nll(cosines, y, tau),
            "ece": expected_calibration_error(q, y, n_bins=n_bins),
            "top1": float((q.argmax(axis=1) == y).mean()), "mean_confidence": float(q.max(axis=1).mean()),
            "mean_entropy_nats": float(ent.mean()), "n": len(y)}


def prior_adjustment(cosines: np.ndarray, tau: float, *, target: np.ndarray | None = None, max_iter: int = 500,
                     tol: float = 1e-7) -> np.ndarray:
    """Per-label bias b (C,) such that the mean of q_i = softmax(tau s_i + b) over the N unlabelled instances is
    the target prior pi (uniform, 1/C each, when None) (prior adjustment, Saerens, Latinne & Decaestecker, Neural
    Computation 2002): the fixed point of b <- b - log(mean_i q_i / pi), which leaves no label a sink that wins for
    inputs it does not fit. ``cosines`` (N, C) of the instances to the labels; b is returned with mean 0 (softmax
    is shift-invariant). Pure numpy."""
    s = np.asarray(cosines, dtype=np.float64)
    if s.ndim != 2 or len(s) == 0:
        raise ValueError(f"need (N, C) cosines with N > 0, got {s.shape}")
    n_labels = s.shape[1]
    pi = np.full(n_labels, 1.0 / n_labels) if target is None else np.asarray(target, np.float64) / np.sum(target)
    if pi.shape != (n_labels,) or not (pi > 0).all():
        raise ValueError(f"target must be {n_labels} positive values, got {pi}")
    b = np.zeros(n_labels)
    for _ in range(max_iter):
        m = softmax_rows(tau * s + b).mean(axis=0)
        step = np.log(np.clip(m / pi, 1e-300, None))
        b -= step
        if np.abs(step).max() < tol:
            break
    return (b - b.mean()).astype(np.float32)
