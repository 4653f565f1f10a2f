"""Scene generator benchmark: N generated scenes (all families, several suites) are valid, build in pybullet, and
stay at rest under gravity; ground-truth relation counts per suite; generation and validation time.

Run: ``.venv/bin/python bench/scenes.py [--scenes 100]``. Prints figures, then one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.sim import generate, layout
from services.sim.relations import compute_relations, count_by_relation
from services.sim.scenario import parse_scenario
from services.sim.validate import scene_models, violations
from services.sim.world import World

REST_LIMIT_M = 0.01  # the bound: objects at rest stay within 1 cm of their pose


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--scenes", type=int, default=100, help="scenes to check (drawn from val, then test, train)")
    ap.add_argument("--steps", type=int, default=240, help="physics steps at 240 Hz")
    args = ap.parse_args(argv)
    per_suite = -(-args.scenes // 3)
    scenes = []
    gen_s = []
    for name in ("val", "test", "train"):
        for i in range(per_suite):
            if len(scenes) == args.scenes:
                break
            t0 = time.perf_counter()
            family = generate.FAMILIES[i % len(generate.FAMILIES)]
            data = generate.generate_scene(family=family, seed=generate.SUITE_SEEDS[name] + i,
                                           name=f"{name}-{i:02d}-{family}")
            gen_s.append(time.perf_counter() - t0)
            scenes.append((name, data))
    invalid, moved_worst, failures = 0, [], []
    relations: dict[str, dict[str, int]] = {}
    objects = 0
    for suite, data in scenes:
        sc = parse_scenario(data, src=data["name"])
        models = scene_models(sc)
        invalid += bool(violations(sc, models))
        items = layout.relation_items(sc, layout.place_scene(sc, models), models)
        for rel, n in count_by_relation(compute_relations(items, max_gap_m=sc.next_to_max_gap_m)).items():
            relations.setdefault(suite, {}).setdefault(rel, 0)
            relations[suite][rel] += n
        with World(sc, renderer="tiny", width=32, height=24, dynamic_objects=True) as world:
            moved = world.settle(steps=args.steps)
        objects += len(moved)
        worst = max(moved.values())
        moved_worst.append(worst)
        if worst >= REST_LIMIT_M:
            name = max(moved, key=moved.__getitem__)
            failures.append(f"{data['name']}: {name} moved {1000 * worst:.1f} mm")
    print(f"{len(scenes)} scenes ({objects} objects): {invalid} invalid, {len(failures)} with an object moving "
          f">= {1000 * REST_LIMIT_M:.0f} mm in {args.steps} steps; worst displacement "
          f"{1000 * max(moved_worst):.1f} mm, median scene worst {1000 * statistics.median(moved_worst):.1f} mm")
    for f in failures:
        print("  moved:", f)
    print(f"generation incl. validation: median {statistics.median(gen_s):.2f} s per scene, max {max(gen_s):.2f} s")
    for suite, counts in relations.items():
        print(f"ground truth in {suite}: {counts}")
    print(json.dumps({"scenes": len(scenes), "objects": objects, "invalid": invalid, "moved_over_1cm": len(failures),
                      "worst_displacement_mm": round(1000 * max(moved_worst), 2),
                      "generate_median_s": round(statistics.median(gen_s), 3), "relations": relations}))
    return 0 if not invalid and not failures else 1


if __name__ == "__main__":
    sys.exit(main())
