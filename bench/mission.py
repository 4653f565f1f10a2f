"""Wall time of whole missions per perception backend, and each observation's time split by service.

The split comes from the bus itself: the launcher's session sees every step's messages arrive, so for step k
  planner = goal(k) - graph update(k-1)          (deciding the next viewpoint)
  sim     = frame(k) - goal(k)                   (moving, rendering, publishing)
  perception = observations(k) - frame(k)
  graph   = graph update(k) - observations(k)
Targets: a 50-observation `embedded` mission under 3 minutes, `simulated` under 1 minute (2 cores).

    python bench/mission.py [--backends simulated,embedded] [--observations 50] [--scenario challenging]
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import keys as K
from scout.cli import _scenario
from scout.stack import Stack, StackOptions, run_mission


def bench_backend(backend: str, *, scenario: str, observations: int, out_dir: Path, log_level: str = "WARNING"
                  ) -> dict[str, float]:
    scenario_path, vocabulary = _scenario(scenario)
    opts = StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception=backend, out_dir=out_dir,
                        log_level=log_level)
    arrivals: dict[str, dict[int, float]] = {"goal": {}, "frame": {}, "obs": {}, "graph": {}}
    frame_of_goal: dict[int, int] = {}
    lock = threading.Lock()

    def stamp(kind: str, key: int) -> None:
        with lock:
            arrivals[kind].setdefault(key, time.monotonic())

    t_start = time.monotonic()
    with Stack(opts) as stack:
        missing = stack.wait_ready(timeout_s=300)
        if missing:
            raise SystemExit(f"{backend}: services not alive: {sorted(missing)}")
        t_ready = time.monotonic()
        node = stack.node
        assert node is not None
        node.subscribe(K.GOAL, lambda g: stamp("goal", g.goal_id))
        def on_frame(f: object) -> None:
            frame_of_goal[f.goal_id] = f.frame_id  # type: ignore[attr-defined]
            stamp("frame", f.frame_id)  # type: ignore[attr-defined]

        node.subscribe(K.FRAME, on_frame)
        node.subscribe(K.OBSERVATIONS, lambda o: stamp("obs", o.frame_id))
        node.subscribe(K.GRAPH_UPDATE, lambda g: stamp("graph", g.frame_id))
        t0 = time.monotonic()
        record = run_mission(stack, method="scout", max_observations=observations, seed=0)
        t_mission = time.monotonic() - t0
    splits: dict[str, list[float]] = {"planner": [], "sim": [], "perception": [], "graph": []}
    with lock:
        goals = sorted(arrivals["goal"].items(), key=lambda kv: kv[1])
        prev_graph_t: float | None = None
        for goal_id, t_goal in goals:
            frame_id = frame_of_goal.get(goal_id)
            if frame_id is None or frame_id not in arrivals["graph"] or frame_id not in arrivals["obs"]:
                prev_graph_t = None
                continue
            t_frame, t_obs = arrivals["frame"][frame_id], arrivals["obs"][frame_id]
            t_graph = arrivals["graph"][frame_id]
            if prev_graph_t is not None:
                splits["planner"].append(t_goal - prev_graph_t)
            splits["sim"].append(t_frame - t_goal)
            splits["perception"].append(t_obs - t_frame)
            splits["graph"].append(t_graph - t_obs)
            prev_graph_t = t_graph
    steps = record.statuses[-1].step if record.statuses else 0
    nodes = record.statuses[-1].n_nodes if record.statuses else 0
    result = {f"{backend}_mission_s": round(t_mission, 1), f"{backend}_startup_s": round(t_ready - t_start, 1),
              f"{backend}_observations": steps,
              f"{backend}_per_observation_s": round(t_mission / max(1, steps), 3), f"{backend}_graph_nodes": nodes}
    for service, values in splits.items():
        result[f"{backend}_{service}_median_ms"] = round(1e3 * float(np.median(values)), 1) if values else None
        result[f"{backend}_{service}_p95_ms"] = round(1e3 * float(np.percentile(values, 95)), 1) if values else None
    print(f"{backend}: {steps} observations in {t_mission:.1f} s ({t_mission / max(1, steps):.2f} s each; "
          f"start-up {t_ready - t_start:.1f} s); median per step: "
          + ", ".join(f"{s} {result[f'{backend}_{s}_median_ms']} ms" for s in splits))
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backends", default="simulated,embedded")
    p.add_argument("--observations", type=int, default=50)
    p.add_argument("--scenario", default="challenging")
    p.add_argument("--out", default="out/bench-mission")
    args = p.parse_args()
    results: dict[str, float] = {}
    for backend in [b for b in args.backends.split(",") if b]:
        results.update(bench_backend(backend, scenario=args.scenario, observations=args.observations,
                                     out_dir=Path(args.out) / backend))
    print(json.dumps(results))


if __name__ == "__main__":
    main()
