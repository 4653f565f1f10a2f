"""Per-step cost of the graph and the planner in a room-sized scene: a generated ``apartment`` (four rooms joined by
doorways, at least 100 objects; ``services/sim/generate.py``) written to ``out/bench-room/``, then a short mission with
simulated perception (``bench/mission.py``'s bus timing: graph = graph update - observations, planner = goal - the
previous graph update), median and p95 per step; and the graph service's own time per frame (integrate, the
published graph and the state packing: ``integrate_ms`` of its "frame integrated" log lines).

    python bench/room.py [--observations 20] [--seed 0]

Prints figures, then one line of JSON.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from mission import bench_backend

from scout.scenes import write_scene
from services.sim import generate

_INTEGRATED = re.compile(r"frame integrated .*?nodes=(\d+) .*integrate_ms=([0-9.]+)")


def service_graph_ms(log: Path) -> tuple[list[float], int]:
    """The graph service's integrate_ms of each frame and the node count after the last one."""
    found = [(int(m.group(1)), float(m.group(2))) for m in map(_INTEGRATED.search, log.read_text().splitlines()) if m]
    return [ms for _, ms in found], (found[-1][0] if found else 0)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--observations", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="out/bench-room")
    args = p.parse_args()
    t0 = time.monotonic()
    data = generate.generate_scene(family="apartment", seed=args.seed)
    gen_s = time.monotonic() - t0
    path = write_scene(data, Path(args.out))
    n_parts = sum(1 for o in data["objects"] if "part_of" in o)
    print(f"{path}: {len(data['objects'])} objects ({n_parts} drawer parts), {len(data['furniture'])} furniture, "
          f"{generate.APARTMENT_ROOMS} rooms, generated in {gen_s:.1f} s")
    graph_log = Path(args.out) / "simulated" / "logs" / "graph.log"
    graph_log.unlink(missing_ok=True)  # the services append: an earlier run's lines would be counted
    r = bench_backend("simulated", scenario=str(path.resolve()), observations=args.observations,
                      out_dir=Path(args.out) / "simulated", log_level="INFO")
    service_ms, nodes = service_graph_ms(graph_log)
    out = {"room_objects": len(data["objects"]), "room_parts": n_parts, "room_furniture": len(data["furniture"]),
           "room_rooms": generate.APARTMENT_ROOMS, "room_generate_s": round(gen_s, 1)}
    out.update({k.replace("simulated_", "room_"): v for k, v in r.items()})
    if service_ms:
        out["room_graph_service_median_ms"] = round(float(np.median(service_ms)), 1)
        out["room_graph_service_p95_ms"] = round(float(np.percentile(service_ms, 95)), 1)
        out["room_graph_published_nodes"] = nodes
    print(f"graph {out.get('room_graph_median_ms')} ms/frame median (p95 {out.get('room_graph_p95_ms')}) on the bus, "
          f"{out.get('room_graph_service_median_ms')} (p95 {out.get('room_graph_service_p95_ms')}) in the service; "
          f"planner {out.get('room_planner_median_ms')} ms/decision median (p95 {out.get('room_planner_p95_ms')}); "
          f"{out.get('room_graph_nodes')} nodes at the end")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
