"""Probe for issue 14's hub bar: does a proposal's metric size, added to the learned projection's input, separate
the look-alike cylinders (can / canister / mug) that absorb a quarter of the test errors?

Offline, on proposals collected by ``bench/perception.py --eval-frames FRAMES --save-collected OUT.npz --set
prior_adjust=false --set learned_projection=false`` (each row: both crops' ImageNet probabilities, the SSD scores,
ConSE's f, the support points' 5-95% extent per world axis, the true label). The projection is refitted on TRAIN
rows with the default recipe's chosen lam 3 / beta 0.75 and the extent appended as one-hot log-size bins (height,
smaller and larger horizontal extent), scaled by each ``--scales`` value (0 = today's inputs); top-1 and the largest
hub are reported on the TEST rows, without b (both sides alike). Not in the backend yet: a probe, not a fit.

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
from services.perception.projection import TextProjection, conse_prior_map, fit_ridge, projection_inputs
from services.perception.text import MiniLMEncoder

#: Bin edges of log extent (metres): shelf objects span ~3 cm to ~0.7 m.
SIZE_EDGES_M = (0.03, 0.05, 0.07, 0.1, 0.14, 0.2, 0.3, 0.45, 0.7)
LAM, BLEND = 3.0, 0.75  # the default recipe's choice (docs/data/fit_embedded_train.txt)


def size_features(extent_m: np.ndarray, *, scale: float) -> np.ndarray:
    """One-hot log-size bins of (height, smaller, larger horizontal extent), times ``scale``: (n, 3 x 10)."""
    edges = np.log(np.array(SIZE_EDGES_M))
    e = np.log(np.maximum(extent_m, 1e-3))
    horizontal = np.sort(e[:, :2], axis=1)
    out = []
    for v in (e[:, 2], horizontal[:, 0], horizontal[:, 1]):
        onehot = np.zeros((len(v), len(edges) + 1), np.float32)
        onehot[np.arange(len(v)), np.digitize(v, edges)] = 1.0
        out.append(onehot)
    return scale * np.hstack(out)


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
