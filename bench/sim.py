"""Simulator benchmark: goal-to-frame time (move + tolerance + render + Frame message + encode) at 640x480.

Runs in-process (no bus), for both scenes and both renderers where available, over a fixed ring of viewpoints.
Prints one line per case and ends with one JSON line. ``python bench/sim.py [--n 20]``
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.messages import Goal, encode
from services.sim.core import Simulator
from services.sim.scenario import load_scenario
from services.sim.world import World


def bench_case(scenario: str, renderer: str, n: int) -> dict[str, object]:
    t0 = time.perf_counter()
    world = World.from_scenario(load_scenario(scenario), renderer=renderer)  # type: ignore[arg-type]
    build_s = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        occ = world.occupancy_map(0.05)
        map_s = time.perf_counter() - t0
        sim = Simulator(world, occ, tolerance_xy_m=0.1, tolerance_yaw_rad=math.radians(6), seed=0,
                        publish_segmentation=True)
        shelf = world.scenario.furniture[0]
        times: list[float] = []
        for i in range(n + 2):
            a = shelf.yaw_rad + math.radians(-50 + 100 * (i % 5) / 4)
            d = 1.1 + 0.2 * (i % 3)
            x, y = shelf.x_m + d * math.cos(a), shelf.y_m + d * math.sin(a)
            goal = Goal(goal_id=i, x_m=x, y_m=y, yaw_rad=math.atan2(shelf.y_m - y, shelf.x_m - x))
            t = time.perf_counter()
            step = sim.handle_goal(goal)
            if step.frame is not None:
                encode(step.frame)
            dt = time.perf_counter() - t
            if i >= 2:  # warm-up
                times.append(dt)
        return {"scenario": scenario, "renderer": world.renderer_name, "n": len(times),
                "goal_to_frame_median_ms": round(1000 * statistics.median(times), 1),
                "goal_to_frame_p90_ms": round(1000 * sorted(times)[int(0.9 * (len(times) - 1))], 1),
                "build_s": round(build_s, 2), "map_ms": round(1000 * map_s, 1)}
    finally:
        world.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    args = ap.parse_args()
    results = []
    for renderer in ("tiny", "egl"):
        for scenario in ("simple", "challenging"):
            try:
                r = bench_case(scenario, renderer, args.n)
            except RuntimeError as exc:
                print(f"{scenario} {renderer}: unavailable ({exc})")
                continue
            print(f"{scenario:12s} {r['renderer']:5s} goal->frame median {r['goal_to_frame_median_ms']} ms, "
                  f"p90 {r['goal_to_frame_p90_ms']} ms (n={r['n']}), build {r['build_s']} s, map {r['map_ms']} ms")
            results.append(r)
    print(json.dumps({"bench": "sim", "size": "640x480", "results": results}))


if __name__ == "__main__":
    main()
