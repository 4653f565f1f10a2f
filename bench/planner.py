"""Planner benchmark: median time per UGT decision and its split (travel/A*, candidates, visibility, scoring).

Two scales:
- paper: the 5 x 4 m room with a shelf, 13 object nodes, a 640x480 camera, ray stride 16 px, the default
  0.5 m lattice; decisions timed along a closed-loop ToyWorld mission (so histories and coverage evolve);
- large: a 30 x 20 m hall with shelf rows holding 500 nodes and a lattice spacing fitted to give about 10,000
  candidates; decisions timed from several robot positions.
Both scales run with the paper's gain (ΔH) and, as ``*_dirichlet``, with the Dirichlet belief's expected epistemic
gain (ΔI over 30 labels, ``services/planner/ugt.py``).
Ray rate (``rays``): the large scale's visibility (Vis(v, i) for its ~10,000 candidates against the 500 boxes) timed
whole (with one and with two threads, interleaved) and by its ray casts alone, beside a bare Open3D
``RaycastingScene`` holding the same boxes as one mesh and casting the same rays in one call; its Vis matrix is
compared exactly with casting every ray of every candidate's lattice. Prints a table and ends with one line of JSON.
Run: ``.venv/bin/python bench/planner.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import open3d as o3d

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.messages import OccupancyMap
from services.planner import synthetic as S
from services.planner.config import PlannerConfig
from services.planner.mission import Mission
from services.planner.ugt import lattice_positions, nodes_from_graph
from services.planner.visibility import _BOX_TRIANGLES, DEFAULT_THREADS, VisibilityModel, box_corners

STAGES = ("travel", "candidates", "visibility", "scoring", "total")


def summarise(timings: list[dict[str, float]]) -> dict[str, float]:
    return {k: 1000.0 * statistics.median(t[k] for t in timings) for k in STAGES}


def bench_paper(n_decisions: int, *, dirichlet: bool = False) -> dict[str, float]:
    robot = S.robot_description()
    w = S.ToyWorld(robot=robot, occupancy=S.room_map(), nodes=S.shelf_nodes(), pose_noise_m=0.1,
                   pose_noise_rad=math.radians(6), seed=0)

    def graph():  # type: ignore[no-untyped-def]
        return S.dirichlet_graph(w.graph().nodes) if dirichlet else w.graph()

    cfg = PlannerConfig(adaptive=False)
    t0 = time.perf_counter()
    m = Mission(cfg, mission_id="bench", method="scout", max_steps=n_decisions, occupancy=w.occupancy,
                robot=robot, graph=graph())
    setup_ms = 1000.0 * (time.perf_counter() - t0)
    timings, n_cands, rays = [], [], []
    while True:
        t = time.perf_counter()
        goal = m.next_goal()
        wall = time.perf_counter() - t
        if goal is None:
            break
        timings.append({k.removeprefix("t_").removesuffix("_ms"): v / 1000.0 for k, v in goal.scores.items()
                        if k.startswith("t_")} | {"wall": wall})
        n_cands.append(goal.scores["n_candidates"])
        rays.append(m.planner._vis_model.last_rays_cast if m.planner._vis_model else 0)
        m.on_result(w.go(goal.goal_id, goal.x_m, goal.y_m, goal.yaw_rad))
        m.on_graph(graph())
        m.end_step()
        if m.done:
            break
    out = summarise(timings)
    out.update(decisions=len(timings), n_candidates=statistics.median(n_cands), rays_cast=statistics.median(rays),
               rays_per_view=m.planner._vis_model.n_rays if m.planner._vis_model else 0, setup_ms=setup_ms,
               wall_ms=1000.0 * statistics.median(t["wall"] for t in timings), first_decision_ms=1000.0 * (
                   timings[0]["total"]))
    return out


def hall(width_m: float = 30.0, depth_m: float = 20.0, n_nodes: int = 500, res_m: float = 0.05, seed: int = 0):
    """Shelf rows (0.4 m deep, 1 m apart from their neighbours' aisle) with objects on two boards."""
    rng = np.random.default_rng(seed)
    cols, rows = round(width_m / res_m), round(depth_m / res_m)
    grid = np.zeros((rows, cols), dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = 100
    shelves = []
    for y0 in np.arange(2.0, depth_m - 1.5, 2.5):
        for x0 in np.arange(2.0, width_m - 4.0, 6.0):
            shelves.append((x0, y0, x0 + 4.0, y0 + 0.4))
            grid[int(y0 / res_m) : int((y0 + 0.4) / res_m), int(x0 / res_m) : int((x0 + 4.0) / res_m)] = 100
    nodes = []
    for i in range(n_nodes):
        x0, y0, x1, y1 = shelves[i % len(shelves)]
        c = (rng.uniform(x0 + 0.1, x1 - 0.1), rng.uniform(y0 + 0.1, y1 - 0.1), rng.choice([0.5, 0.9]))
        nodes.append(S.node(i, c, tuple(rng.uniform(0.03, 0.12, 3)), float(rng.uniform(0.1, 2.0)),
                            bearings=list(rng.uniform(-math.pi, math.pi, rng.integers(0, 4)))))
    return OccupancyMap(resolution_m=res_m, origin_x_m=0.0, origin_y_m=0.0, grid=grid), nodes


def lattice_spacing(probe: Mission, target_candidates: int) -> float:
    """The lattice spacing that gives about ``target_candidates`` candidates (8 headings per point)."""
    n_free = int(probe.grid.traversable.sum())
    spacing = math.sqrt(n_free * probe.grid.resolution_m**2 * 8 / target_candidates)
    while len(lattice_positions(probe.grid, spacing)) * 8 < 0.97 * target_candidates:
        spacing -= probe.grid.resolution_m
    return spacing


def bench_large(n_decisions: int, target_candidates: int = 10_000, *, dirichlet: bool = False) -> dict[str, float]:
    occ, nodes = hall()
    robot = S.robot_description(x_m=1.0, y_m=1.0)
    # Fit the lattice spacing to about target_candidates candidates (8 headings per point).
    probe = Mission(PlannerConfig(), mission_id="probe", method="scout", max_steps=1, occupancy=occ, robot=robot,
                    graph=None)
    spacing = lattice_spacing(probe, target_candidates)
    cfg = PlannerConfig(geo_spacing_m=spacing)
    t0 = time.perf_counter()
    m = Mission(cfg, mission_id="bench", method="scout", max_steps=n_decisions, occupancy=occ, robot=robot,
                graph=S.graph_of(nodes))
    setup_ms = 1000.0 * (time.perf_counter() - t0)
    ns = nodes_from_graph(S.dirichlet_graph(nodes) if dirichlet else S.graph_of(nodes))
    rng = np.random.default_rng(1)
    lattice = m.planner.lattice_xy
    timings, n_cands, rays = [], [], []
    for _ in range(n_decisions):
        xy = lattice[rng.integers(len(lattice))]
        decision, why = m.planner.decide(ns, (float(xy[0]), float(xy[1])), m.memory)
        assert decision is not None, why
        timings.append(decision.timings_s)
        n_cands.append(decision.n_candidates)
        rays.append(m.planner._vis_model.last_rays_cast if m.planner._vis_model else 0)
        m.coverage.observe(decision.x_m, decision.y_m, decision.yaw_rad)
    out = summarise(timings)
    out.update(decisions=len(timings), n_candidates=statistics.median(n_cands), nodes=len(nodes),
               spacing_m=spacing, rays_cast=statistics.median(rays), setup_ms=setup_ms,
               first_decision_ms=1000.0 * timings[0]["total"])
    return out


class _RecordingVisibility(VisibilityModel):
    """The planner's visibility model, keeping the rays it casts and the time spent casting them (bench only)."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.rays: list[np.ndarray] = []
        self.cast_s = 0.0

    def _cast(self, rays: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        node = super()._cast(rays)
        self.cast_s += time.perf_counter() - t0
        self.rays.append(rays)
        return node


def full_lattice_vis(model: VisibilityModel, xy: np.ndarray, yaw: np.ndarray, block: int = 500) -> np.ndarray:
    """The simple reference: every ray of every candidate's lattice cast (no culling), the same float32 rays as
    the model's (the yaw-0 direction rotated about z in float32), Vis counted by bincount."""
    d0 = model._ray_yaw0.reshape(-1, 3)
    vis = np.zeros((len(xy), model.n_nodes), dtype=np.float32)
    for s in range(0, len(xy), block):
        c, sn = np.cos(yaw[s : s + block]).astype(np.float32), np.sin(yaw[s : s + block]).astype(np.float32)
        rays = np.empty((len(c), len(d0), 6), np.float32)
        rays[..., :2] = xy[s : s + block, None, :].astype(np.float32)
        rays[..., 2] = np.float32(model.height_m)
        rays[..., 3] = c[:, None] * d0[:, 0] - sn[:, None] * d0[:, 1]
        rays[..., 4] = sn[:, None] * d0[:, 0] + c[:, None] * d0[:, 1]
        rays[..., 5] = d0[:, 2]
        node = VisibilityModel._cast(model, rays.reshape(-1, 6)).reshape(len(c), len(d0))
        for k in range(len(c)):
            vis[s + k] = np.bincount(node[k][node[k] >= 0], minlength=model.n_nodes) / model.n_rays
    return vis


def bench_rays(repeats: int = 3, target_candidates: int = 10_000) -> dict[str, float]:
    """Rays per second of the planner's visibility (one and two threads, interleaved) and of a
    bare RaycastingScene on the same rays and boxes; the Vis matrix compared exactly with a full-lattice cast."""
    occ, nodes = hall()
    robot = S.robot_description(x_m=1.0, y_m=1.0)
    probe = Mission(PlannerConfig(), mission_id="probe", method="scout", max_steps=1, occupancy=occ, robot=robot,
                    graph=None)
    cfg = probe.cfg
    xy = lattice_positions(probe.grid, lattice_spacing(probe, target_candidates))
    headings = np.linspace(-math.pi, math.pi, cfg.geo_headings, endpoint=False)
    cand_xy, cand_yaw = np.repeat(xy, len(headings), axis=0), np.tile(headings, len(xy))
    box_min, box_max = np.array([n.box_min for n in nodes]), np.array([n.box_max for n in nodes])
    kwargs = dict(intrinsics=robot.intrinsics, camera_height_m=robot.camera_height_m,
                  camera_pitch_rad=robot.camera_pitch_rad, stride_px=cfg.ray_stride_px, max_range_m=robot.max_range_m,
                  centers=np.array([n.center for n in nodes]))
    whole: dict[int, list[float]] = {1: [], 2: []}  # by threads
    casts, bare = [], []
    model = vis = None
    for _ in range(repeats):
        for threads in (1, 2):
            m = VisibilityModel(box_min, box_max, threads=threads, **kwargs)  # type: ignore[arg-type]
            t0 = time.perf_counter()
            v = m.compute(cand_xy, cand_yaw)
            whole[threads].append(time.perf_counter() - t0)
            assert vis is None or np.array_equal(v, vis)
            vis = v
        # One thread: its casts are timed alone (with threads, a cast's timer would also count the other's turn).
        model = _RecordingVisibility(box_min, box_max, threads=1, **kwargs)  # type: ignore[arg-type]
        model.compute(cand_xy, cand_yaw)
        casts.append(model.cast_s)
    assert model is not None and vis is not None
    rays = np.concatenate(model.rays).astype(np.float32)
    verts = box_corners(box_min, box_max).reshape(-1, 3).astype(np.float32)
    tris = (_BOX_TRIANGLES[None] + (8 * np.arange(len(nodes), dtype=np.uint32))[:, None, None]).reshape(-1, 3)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(tris))
    rays_t = o3d.core.Tensor(rays)
    for _ in range(repeats):
        t0 = time.perf_counter()
        scene.cast_rays(rays_t)["t_hit"].numpy()
        bare.append(time.perf_counter() - t0)
    n = len(rays)
    default = DEFAULT_THREADS
    med = {t: statistics.median(w) for t, w in whole.items()}
    out = {"candidates": len(cand_xy), "nodes": len(nodes), "rays": n, "threads": default,
           "visibility_ms": 1e3 * med[default], "visibility_1thread_ms": 1e3 * med[1],
           "visibility_2threads_ms": 1e3 * med[2], "casts_ms": 1e3 * statistics.median(casts),
           "bare_open3d_ms": 1e3 * statistics.median(bare)}
    out.update(visibility_rays_per_s=n / med[default], visibility_1thread_rays_per_s=n / med[1],
               visibility_2threads_rays_per_s=n / med[2], casts_rays_per_s=n / statistics.median(casts),
               bare_open3d_rays_per_s=n / statistics.median(bare))
    out["casts_to_bare_ratio"] = out["casts_rays_per_s"] / out["bare_open3d_rays_per_s"]
    out["vis_equals_full_lattice_cast"] = bool(np.array_equal(vis, full_lattice_vis(model, cand_xy, cand_yaw)))
    out["load_average_1min"] = os.getloadavg()[0]
    return out


def print_rays(rays: dict[str, float]) -> None:
    print(f"rays: {rays['rays']:.0f} rays for {rays['candidates']} candidates x {rays['nodes']} boxes: visibility "
          f"{rays['visibility_ms']:.0f} ms ({rays['visibility_rays_per_s'] / 1e6:.1f} M rays/s whole, "
          f"{rays['threads']} threads; one thread {rays['visibility_1thread_ms']:.0f} ms, "
          f"{rays['visibility_1thread_rays_per_s'] / 1e6:.1f} M rays/s, two {rays['visibility_2threads_ms']:.0f} ms, "
          f"{rays['visibility_2threads_rays_per_s'] / 1e6:.1f} M rays/s; "
          f"{rays['casts_rays_per_s'] / 1e6:.1f} M rays/s in its casts); bare RaycastingScene "
          f"{rays['bare_open3d_ms']:.0f} ms ({rays['bare_open3d_rays_per_s'] / 1e6:.1f} M rays/s); Vis "
          f"{'identical to' if rays['vis_equals_full_lattice_cast'] else 'DIFFERS from'} a full-lattice cast; "
          f"load average {rays['load_average_1min']:.1f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="fewer decisions")
    parser.add_argument("--rays-only", action="store_true", help="only the ray rate (``rays``)")
    parser.add_argument("--repeats", type=int, default=None, help="ray-rate repeats (default 3, --quick 2)")
    args = parser.parse_args()
    repeats = args.repeats or (2 if args.quick else 3)
    if args.rays_only:
        rays = bench_rays(repeats)
        print_rays(rays)
        print(json.dumps({"rays": rays}))
        return
    paper = bench_paper(10 if args.quick else 30)
    paper_d = bench_paper(10 if args.quick else 30, dirichlet=True)
    large = bench_large(3 if args.quick else 7)
    large_d = bench_large(3 if args.quick else 7, dirichlet=True)
    rays = bench_rays(repeats)
    for name, r in (("paper", paper), ("paper_dirichlet", paper_d), ("large", large), ("large_dirichlet", large_d)):
        print(f"{name:15s} decisions={r['decisions']:3.0f} candidates={r['n_candidates']:7.0f} "
              f"rays_cast={r['rays_cast']:9.0f}  median ms: " + "  ".join(f"{k}={r[k]:.1f}" for k in STAGES)
              + f"  (first decision {r['first_decision_ms']:.1f} ms, setup {r['setup_ms']:.0f} ms)")
    print_rays(rays)
    print(json.dumps({"paper": paper, "paper_dirichlet": paper_d, "large": large, "large_dirichlet": large_d,
                      "rays": rays}))


if __name__ == "__main__":
    main()
