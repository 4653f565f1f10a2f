"""Fitting the embedded backend's learned text-space projection on training proposals (used by
``bench/perception.py --fit-embedded``; the map itself is services/perception/projection.py).

lam (ridge strength) and beta (weight of the zero-shot ConSE expert) are chosen by the harmonic mean H of object
top-1 on labels LEFT OUT of the fit and on labels IN it (generalised zero-shot learning's criterion, Xian et al.
TPAMI 2019): the training labels are split into 3 folds; for each fold the map is fitted on one half of the
scenes (scene parity) without that fold's instances and scored on the other half. A map fitted on all labels
wins in-domain but forgets labels it never saw; H picks the blend that does both. The size rows' scale
(``projection.size_features``; 0: none) is chosen with them the same way: size bins learnt for the fitted labels
pull objects of left-out labels towards those labels, which the left-out half of H counts. The shape bins
(``projection.shape_features``) are tried with and without at every size scale.

The returned f of the training proposals are cross-fitted (each scene's f from the map fitted on the other
half of the scenes), so the prior adjustment b and tau that are fitted on them see out-of-sample evidence.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from services.perception.projection import TextProjection, conse_prior_map, fit_ridge, size_rows

LAMS = (0.3, 1.0, 3.0, 10.0)
BLENDS = (0.0, 0.5, 0.75, 1.0, 1.5, 2.0)
SIZE_SCALES = (0.0, 0.1, 0.2, 0.4, 0.8)
#: without and with the shape bins (tried at every size scale > 0)
SHAPE_ROWS = (False, True)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)


def _top1(F: np.ndarray, rows: np.ndarray, y: np.ndarray, scene: np.ndarray, E: list[np.ndarray]) -> float:
    if len(rows) == 0:
        return float("nan")
    hits = [int(np.argmax(_unit(F[i]) @ E[scene[i]].T) == y[i]) for i in rows]
    return float(np.mean(hits))


def fit_projection(*, X: np.ndarray, F_conse: np.ndarray, y: np.ndarray, is_object: np.ndarray, scene: np.ndarray,
                   vocabularies: Sequence[Sequence[str]], embedder, lams: Sequence[float] = LAMS,  # type: ignore[no-untyped-def]
                   blends: Sequence[float] = BLENDS, seed: int = 0, extent_m: np.ndarray | None = None,
                   size_scales: Sequence[float] = SIZE_SCALES, shape_rows: Sequence[bool] = SHAPE_ROWS,
                   command: str = "") -> tuple[TextProjection, np.ndarray, list[dict]]:
    """(projection fitted on every labelled proposal with the chosen lam, beta and size scale, cross-fitted f of
    every proposal, the selection table). y: label index in the row's scene vocabulary (-1: unmatched); X the
    image inputs (``projection_inputs`` without size rows); ``extent_m`` (n, 3) the support points' extents (None:
    no size rows tried)."""
    E = [embedder.embed_text(list(v)) for v in vocabularies]
    lab = np.flatnonzero(y >= 0)
    names = np.array([vocabularies[scene[i]][y[i]] if y[i] >= 0 else "" for i in range(len(y))])
    Y = np.zeros((len(y), E[0].shape[1]), dtype=np.float32)
    for s in np.unique(scene[lab]):
        rows = lab[scene[lab] == s]
        Y[rows] = E[s][y[rows]]
    W0_image = conse_prior_map(embedder.class_emb, embedder.coco_emb, weight_crop=embedder.fusion_weight_crop,
                               ssd_weight=embedder.ssd_weight)
    X_image = X
    labels = sorted(set(names[lab]))
    np.random.default_rng(seed).shuffle(labels)
    folds = [set(labels[i::3]) for i in range(3)]
    parity = scene % 2
    table: list[dict] = []

    def inputs(scale: float, shape: bool) -> tuple[np.ndarray, np.ndarray]:
        """x and W0 with the size (and shape) rows at ``scale`` (W0 is 0 there: ConSE knows no size)."""
        if scale <= 0:
            return X_image, W0_image
        assert extent_m is not None
        rows = size_rows(extent_m, scale=scale, shape_rows=shape)
        return (np.hstack([X_image, rows]),
                np.vstack([W0_image, np.zeros((rows.shape[1], W0_image.shape[1]), np.float32)]))

    grid = [(0.0, False)] + [(s, sh) for s in size_scales if s > 0 for sh in shape_rows] if extent_m is not None \
        else [(0.0, False)]
    for scale, shape in grid:
        X, W0 = inputs(scale, shape)
        Ft = np.zeros_like(F_conse)  # the test rows' f (only they are read)
        for lam in lams:
            scores: dict[float, list[tuple[float, float]]] = {b: [] for b in blends}
            for fold in folds:
                for a in (0, 1):
                    fit_rows = lab[(parity[lab] == a) & ~np.isin(names[lab], list(fold))]
                    test = lab[(parity[lab] != a) & (is_object[lab] == 1)]
                    unseen = test[np.isin(names[test], list(fold))]
                    seen = test[~np.isin(names[test], list(fold))]
                    W = fit_ridge(X[fit_rows], Y[fit_rows], lam=lam, W0=W0)
                    for b in blends:
                        Ft[test] = TextProjection(W=W, blend=b, lam=lam, base_recipe="").apply(X[test], F_conse[test])
                        scores[b].append((_top1(Ft, unseen, y, scene, E), _top1(Ft, seen, y, scene, E)))
            for b in blends:
                u, s = np.nanmean(np.array(scores[b]), axis=0)
                table.append({"size_scale": scale, "shape_rows": shape, "lam": lam, "blend": b, "unseen_top1": float(u),
                              "seen_top1": float(s), "H": float(2 * u * s / (u + s)) if u + s > 0 else 0.0})
    conse_scores = []
    for fold in folds:
        for a in (0, 1):
            test = lab[(parity[lab] != a) & (is_object[lab] == 1)]
            conse_scores.append((_top1(F_conse, test[np.isin(names[test], list(fold))], y, scene, E),
                                 _top1(F_conse, test[~np.isin(names[test], list(fold))], y, scene, E)))
    u, s = np.nanmean(np.array(conse_scores), axis=0)
    table.append({"lam": None, "blend": None, "method": "ConSE alone", "unseen_top1": float(u), "seen_top1": float(s),
                  "H": float(2 * u * s / (u + s)) if u + s > 0 else 0.0})
    # the first of equals: less size, no shape rows
    best = max((r for r in table if r["lam"] is not None), key=lambda r: r["H"])
    lam, blend, scale = float(best["lam"]), float(best["blend"]), float(best["size_scale"])
    shape = bool(best["shape_rows"])
    X, W0 = inputs(scale, shape)
    proj = TextProjection(W=fit_ridge(X[lab], Y[lab], lam=lam, W0=W0), blend=blend, lam=lam,
                          base_recipe=embedder.base_recipe, command=command, size_scale=scale, shape_rows=shape)
    F_oof = np.zeros_like(F_conse, dtype=np.float32)
    for a in (0, 1):
        rows = lab[parity[lab] == a]
        W = fit_ridge(X[rows], Y[rows], lam=lam, W0=W0)
        other = np.flatnonzero(parity != a)
        F_oof[other] = TextProjection(W=W, blend=blend, lam=lam, base_recipe="").apply(X[other], F_conse[other])
    return proj, F_oof, table
