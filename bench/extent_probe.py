"""Probe for issue 14's hub bar: does a proposal's metric size, added to the learned projection's input, separate
the look-alike cylinders (can / canister / mug) that absorb a quarter of the test errors?

Offline, on proposals collected by ``bench/perception.py --eval-frames FRAMES --save-collected OUT.npz --set
prior_adjust=false --set learned_projection=false`` (each row: both crops' ImageNet probabilities, the SSD scores,
ConSE's f, the support points' 5-95% extent per world axis, the true label). The projection is refitted on TRAIN
rows with the former default recipe's lam 3 / beta 0.75 and the extent appended as the projection's size rows
(``projection.size_features``), scaled by each ``--scales`` value (0 = no size rows); top-1 and the largest hub are
reported on the TEST rows, without b (both sides alike). A probe on test, not a fit: the backend's size scale is
chosen on train with lam and beta (``bench/projection_fit.py``).

    python bench/extent_probe.py --train TRAIN.npz --test TEST.npz [--scales 0,0.1,0.2,0.4]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.perception.backends import build_perceiver
from services.perception.config import PerceptionConfig
from services.perception.projection import (
    TextProjection,
    conse_prior_map,
    fit_ridge,
    projection_inputs,
    size_features,
)
from services.perception.text import MiniLMEncoder

LAM, BLEND = 3.0, 0.75  # the default recipe's choice before size rows (docs/data/fit_embedded_train.txt at f881781)


def load(path: str) -> dict:
    d = np.load(path)
    return {"X": projection_inputs(d["p1"].astype(np.float32), d["p2"].astype(np.float32), d["ssd"], top_k=10),
            "f": d["f"], "y": d["y"], "obj": d["obj"], "scene": d["scene"], "ext": d["ext"],
            "vocabs": json.loads(str(d["meta_vocab"]))}


def unseen_top1(X: np.ndarray, Y: np.ndarray, d: dict, E: list[np.ndarray], W0: np.ndarray) -> float:
    """Top-1 on labels left out of the fit (3 label folds x 2 scene halves, as bench/projection_fit.py): size
    features learnt for the fitted labels must not pull objects of unseen labels towards them."""
    names = np.array([d["vocabs"][s][y] if y >= 0 else "" for s, y in zip(d["scene"], d["y"], strict=True)])
    lab = np.flatnonzero(d["y"] >= 0)
    labels = sorted(set(names[lab]))
    np.random.default_rng(0).shuffle(labels)
    hits: list[int] = []
    for fold in (set(labels[i::3]) for i in range(3)):
        for half in (0, 1):
            fit = lab[(d["scene"][lab] % 2 == half) & ~np.isin(names[lab], list(fold))]
            test = lab[(d["scene"][lab] % 2 != half) & (d["obj"][lab] == 1) & np.isin(names[lab], list(fold))]
            W = fit_ridge(X[fit], Y[fit], lam=LAM, W0=W0)
            F = TextProjection(W=W, blend=BLEND, lam=LAM, base_recipe="").apply(X[test], d["f"][test])
            hits += [int(np.argmax(F[j] @ E[d["scene"][i]].T) == d["y"][i]) for j, i in enumerate(test)]
    return float(np.mean(hits))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", required=True)
    ap.add_argument("--test", required=True)
    ap.add_argument("--scales", default="0,0.05,0.1,0.2,0.4")
    args = ap.parse_args()
    emb = build_perceiver(PerceptionConfig(learned_projection=False, prior_adjust=False),
                          encoder=MiniLMEncoder()).embedder
    W0 = conse_prior_map(emb.class_emb, emb.coco_emb, weight_crop=emb.fusion_weight_crop,  # type: ignore[attr-defined]
                         ssd_weight=emb.ssd_weight)  # type: ignore[attr-defined]
    tr, te = load(args.train), load(args.test)
    E_tr = [emb.embed_text(list(v)) for v in tr["vocabs"]]
    E_te = [emb.embed_text(list(v)) for v in te["vocabs"]]
    lab = np.flatnonzero(tr["y"] >= 0)
    Y = np.zeros((len(tr["y"]), E_tr[0].shape[1]), np.float32)
    Y[lab] = np.array([E_tr[tr["scene"][i]][tr["y"][i]] for i in lab])
    rows = np.flatnonzero((te["y"] >= 0) & (te["obj"] == 1))
    results = []
    for scale in (float(s) for s in args.scales.split(",")):
        X_tr = np.hstack([tr["X"], size_features(tr["ext"], scale=scale)]) if scale else tr["X"]
        X_te = np.hstack([te["X"], size_features(te["ext"], scale=scale)]) if scale else te["X"]
        W0_x = np.vstack([W0, np.zeros((X_tr.shape[1] - W0.shape[0], W0.shape[1]), np.float32)])
        W = fit_ridge(X_tr[lab], Y[lab], lam=LAM, W0=W0_x)
        F = TextProjection(W=W, blend=BLEND, lam=LAM, base_recipe="").apply(X_te, te["f"])
        pred = np.array([int(np.argmax(F[i] @ E_te[te["scene"][i]].T)) for i in rows])
        wrong = pred != te["y"][rows]
        hubs = Counter(te["vocabs"][te["scene"][i]][p] for i, p in zip(rows[wrong], pred[wrong], strict=True))
        top = hubs.most_common(3)
        res = {"scale": scale, "top1": round(float(1 - wrong.mean()), 4), "errors": int(wrong.sum()),
               "hubs": [(k, v, round(v / max(1, int(wrong.sum())), 3)) for k, v in top],
               "unseen_top1_train": round(unseen_top1(X_tr, Y, tr, E_tr, W0_x), 4)}
        results.append(res)
        print(f"size features x {scale}: test top-1 {res['top1']:.3f} ({len(rows)} objects, no b), "
              f"largest hubs {res['hubs']}; train, labels left out of the fit: {res['unseen_top1_train']:.3f}",
              flush=True)
    print(json.dumps({"objects": len(rows), "results": results}))


if __name__ == "__main__":
    main()
