"""Fit the correlated simulated sensor to what ``embedded`` perception does on the TRAIN scenes.

Seeded random views of each scene (bench/perception.py's ``random_viewpoints``) are rendered once; ``embedded``
labels its proposals, which are matched to the privileged segmentation (mask IoU >= 0.5); the simulated sensor
labels the same objects in the same frames for every point of a grid over (ETA_0, RHO, PERSIST). Per setting:

- ``top1``: share of matched instances whose argmax label is the true one (per view);
- ``concentration``: over objects with >= 2 wrong views, the share of their wrong views that name the object's most
  frequent wrong label (1 = an object is always confused with the same label: persistent errors);
- ``persistence``: P(wrong | another view of the same object within 45 degrees is wrong) - P(wrong) (how much an
  error repeats from nearby viewpoints beyond the base rate).

The chosen point minimises the squared distance to embedded's three figures.

It also fits the graph's ``evidence_per_view`` kappa on embedded's views: for every object seen in >= 2 views, the
Dirichlet belief of its first n views (n = 1..6, in a seeded order, each weighted by the graph's novelty of its
bearing against the earlier ones) gives P(c is the label) (services/graph/belief.py); kappa minimises the mean
negative log-likelihood of the true label (and its ECE is printed). Ends with one line of JSON.

    scout scenes generate --suite train --size 10 --out out/scenes-train
    python bench/fit_sensor.py --scenes out/scenes-train/*.yaml --views 16
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.perception import frame_of, full_masks, match, random_viewpoints
from services.perception.backends import build_perceiver
from services.perception.config import PerceptionConfig
from services.perception.text import MiniLMEncoder
from services.sim.scenario import load_scenario
from services.sim.world import World

GRID = {"eta_0": (1.5, 2.5, 3.5), "rho": (0.3, 0.6, 0.9), "persist": (0.4, 0.7, 1.0)}
NEAR_RAD = math.pi / 4


def error_stats(rows: list[tuple[str, int, float, str, str]]) -> dict[str, float]:
    """top1, concentration and persistence of (scene, object id, camera bearing, predicted, true) rows."""
    if not rows:
        return {"top1": math.nan, "concentration": math.nan, "persistence": math.nan, "n": 0}
    wrong = [r for r in rows if r[3] != r[4]]
    by_obj: dict[tuple[str, int], list[tuple[float, bool, str]]] = defaultdict(list)
    for scene, oid, bearing, pred, true in rows:
        by_obj[(scene, oid)].append((bearing, pred != true, pred))
    conc = []
    for views in by_obj.values():
        labels = [p for _, w, p in views if w]
        if len(labels) >= 2:
            conc.append(Counter(labels).most_common(1)[0][1] / len(labels))
    base = len(wrong) / len(rows)
    cond_n = cond_w = 0
    for views in by_obj.values():
        for (b1, w1, _), (b2, w2, _) in itertools.permutations(views, 2):
            if w2 and abs(math.remainder(b1 - b2, math.tau)) <= NEAR_RAD:
                cond_n += 1
                cond_w += int(w1)
    return {"top1": 1.0 - base, "concentration": float(np.mean(conc)) if conc else math.nan,
            "persistence": (cond_w / cond_n - base) if cond_n else math.nan, "n": len(rows)}


def render_views(paths: list[str], views: int, seed: int) -> list[tuple[str, list[str], object, list]]:
    """(scene name, vocabulary, ground truth, [(render, camera bearing per object id)]) per scene."""
    out = []
    for si, path in enumerate(paths):
        scen = load_scenario(path)
        world = World.from_scenario(scen)
        try:
            gt = world.ground_truth()
            renders = []
            for pose in random_viewpoints(world, views, seed=seed + 1000 * si):
                r = world.render(world.camera_pose_for(pose))
                bearings = {}
                for o in gt.objects:
                    c = (np.asarray(o.box_min) + np.asarray(o.box_max)) / 2.0
                    bearings[o.object_id] = math.atan2(pose.y_m - c[1], pose.x_m - c[0])
                renders.append((r, bearings))
            out.append((scen.name, list(scen.vocabulary), gt, renders))
        finally:
            world.close()
    return out


def label_rows(perceiver: object, scenes_views: list, *, backend: str, q_out: list | None = None
               ) -> list[tuple[str, int, float, str, str]]:
    """(scene, object id, bearing, predicted label, true label) of every matched instance."""
    rows = []
    for name, vocab, gt, renders in scenes_views:
        labels_of = {o.object_id: o.label for o in gt.objects}
        p = perceiver[name] if isinstance(perceiver, dict) else perceiver
        if backend == "simulated":
            p.detector.set_ground_truth(gt)
        for k, (r, bearings) in enumerate(renders):
            seg = r.segmentation
            present = [int(i) for i in np.unique(seg) if i >= 0]
            obs = p.process(frame_of(r, k))
            masks = full_masks(obs, seg.shape)
            for i, (oid, _iou) in match(masks, seg, present).items():
                o = obs.observations[i]
                pred = vocab[int(np.argmax(o.label_scores))] if o.label_scores is not None else o.label
                rows.append((name, oid, bearings[oid], pred, labels_of[oid]))
                if q_out is not None and o.label_scores is not None and labels_of[oid] in vocab:
                    q_out.append((name, oid, bearings[oid], np.asarray(o.label_scores, np.float64),
                                  vocab.index(labels_of[oid])))
    return rows


KAPPAS = (0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0)


def fit_kappa(q_rows: list, *, seed: int) -> dict[str, object]:
    """Mean NLL (and 10-bin ECE of the top label) of the true label under the Dirichlet label probability of 1..6
    views per object, per kappa; the best kappa."""
    from services.graph.belief import dirichlet_alpha, label_probability, view_novelty

    rng = np.random.default_rng(seed)
    by_obj: dict[tuple[str, int], list] = defaultdict(list)
    for name, oid, bearing, q, true in q_rows:
        by_obj[(name, oid)].append((bearing, q, true))
    cases = []  # (weighted q sum, true index) per prefix
    for views in by_obj.values():
        if len(views) < 2:
            continue
        order = rng.permutation(len(views))
        acc = np.zeros(len(views[0][1]))
        seen: list[float] = []
        for n, k in enumerate(order[:6]):
            bearing, q, true = views[k]
            w = view_novelty(bearing_rad=bearing, distance_m=1.0, past_bearings_rad=np.array(seen),
                             past_distances_m=np.ones(len(seen)), theta_star_rad=math.pi / 4,
                             distance_scale=math.log(2.0))
            acc = acc + w * q
            seen.append(bearing)
            cases.append((acc.copy(), true, n + 1))
    table = {}
    for kappa in KAPPAS:
        nll, conf, hit = [], [], []
        for acc, true, _n in cases:
            a = dirichlet_alpha(n_labels=len(acc), prior_total=1.0, evidence_per_view=kappa, weighted_q=acc)
            p = label_probability(a, samples=256, seed=0)
            nll.append(-math.log(p[true]))
            conf.append(float(p.max()))
            hit.append(float(int(np.argmax(p)) == true))
        conf_a, hit_a = np.array(conf), np.array(hit)
        bins = np.minimum((conf_a * 10).astype(int), 9)
        ece = sum(abs(conf_a[bins == b].mean() - hit_a[bins == b].mean()) * (bins == b).mean()
                  for b in range(10) if (bins == b).any())
        table[kappa] = {"nll": float(np.mean(nll)), "ece": float(ece), "accuracy": float(hit_a.mean())}
        print(f"  kappa {kappa}: " + json.dumps({k: round(v, 4) for k, v in table[kappa].items()}), flush=True)
    best = min(table, key=lambda k: table[k]["nll"])
    return {"kappa": best, "cases": len(cases), "table": table}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="+", required=True, help="TRAIN scene files")
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", default="", help="JSON of embedded's rows: written after the first run, then reused")
    ap.add_argument("--grid", nargs="*", default=[], metavar="NAME=V1,V2",
                    help=f"replace a grid axis (names {', '.join(GRID)}; default {GRID})")
    args = ap.parse_args()
    grid = dict(GRID)
    for item in args.grid:
        name, _, values = item.partition("=")
        if name not in GRID:
            ap.error(f"--grid: unknown axis {name!r} (axes: {', '.join(GRID)})")
        grid[name] = tuple(float(v) for v in values.split(","))
    t0 = time.perf_counter()
    encoder = MiniLMEncoder()
    data = render_views(args.scenes, args.views, args.seed)
    cache = Path(args.cache) if args.cache else None
    if cache is not None and cache.exists():
        saved = json.loads(cache.read_text())
        rows = [tuple(r) for r in saved["rows"]]
        q_rows = [(n, o, b, np.array(q), t) for n, o, b, q, t in saved["q_rows"]]
        print(f"embedded rows from {cache}", flush=True)
    else:
        emb = {name: build_perceiver(PerceptionConfig(backend="embedded", vocabulary=vocab), encoder=encoder)
               for name, vocab, _gt, _r in data}
        q_rows = []
        rows = label_rows(emb, data, backend="embedded", q_out=q_rows)
        if cache is not None:
            cache.write_text(json.dumps({"rows": rows, "q_rows": [(n, o, b, q.tolist(), t)
                                                                  for n, o, b, q, t in q_rows]}))
    target = error_stats(rows)  # type: ignore[arg-type]
    print(f"embedded on {len(data)} scenes x {args.views} views: " + json.dumps(target), flush=True)
    kappa = fit_kappa(q_rows, seed=args.seed)
    print(f"evidence_per_view: kappa {kappa['kappa']} on {kappa['cases']} view prefixes", flush=True)
    sims = {name: build_perceiver(PerceptionConfig(backend="simulated", vocabulary=vocab), encoder=encoder)
            for name, vocab, _gt, _r in data}
    best: tuple[float, dict[str, float], dict[str, float]] | None = None
    independent = None
    for eta_0, rho, persist in itertools.product(grid["eta_0"], grid["rho"], grid["persist"]):
        for p in sims.values():
            p.embedder.eta_0, p.embedder.rho, p.embedder.persist = eta_0, rho, persist  # type: ignore[attr-defined]
        st = error_stats(label_rows(sims, data, backend="simulated"))
        dist = sum((st[k] - target[k]) ** 2 for k in ("top1", "concentration", "persistence")
                   if not (math.isnan(st[k]) or math.isnan(target[k])))
        point = {"eta_0": eta_0, "rho": rho, "persist": persist}
        print(f"  {point}: {json.dumps({k: round(v, 3) for k, v in st.items()})} distance {dist:.4f}", flush=True)
        if best is None or dist < best[0]:
            best = (dist, point, st)
    for p in sims.values():
        p.embedder.errors, p.embedder.eta_0 = "independent", 2.5  # type: ignore[attr-defined]
    independent = error_stats(label_rows(sims, data, backend="simulated"))
    assert best is not None
    print(f"best: {best[1]} -> {json.dumps(best[2])} (embedded {json.dumps(target)}); independent mode: "
          f"{json.dumps(independent)}")
    print(json.dumps({"embedded": target, "fitted": best[1], "simulated_correlated": best[2],
                      "simulated_independent": independent, "kappa": kappa["kappa"],
                      "scenes": len(data), "views_per_scene": args.views,
                      "wall_s": round(time.perf_counter() - t0, 1)}))


if __name__ == "__main__":
    main()
