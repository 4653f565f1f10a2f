"""Graph service benchmark: median time to integrate one frame's observations at the paper's scale (13 objects,
640x480), its growth with the nodes in the graph (100 to 2,000 nodes, 13 observed per frame, a log-log fit of the
median against the nodes: ``growth_exponent``), the TSDF step timed on its own, and the state write.

Run: ``.venv/bin/python bench/graph.py [--frames 20]``. Prints figures, then one line of JSON.

Quality replay: ``.venv/bin/python bench/graph.py --replay OUT_DIR [OUT_DIR ...]`` re-runs the PSGG core on the
observations of recorded missions (``scout run ... --record --out OUT_DIR``: ``mission.mcap``, the graph service's
``graph-state/`` for the vocabulary, ``ground_truth.json``) and scores the graph with the evaluator
(``scout.evaluation.metrics``), so a rule change can be compared on identical observations. ``--set key=value``
overrides a ``PsggParams`` field (repeatable).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common.geometry import PinholeIntrinsics, camera_pose
from common.messages import Observation
from services.graph.core import Psgg, Vocab
from services.graph.params import PsggParams, TsdfParams
from services.graph.persist import dump_state
from services.graph.synthetic import box_surface, observation
from services.graph.tsdf import TsdfMap

DIM = 512  # CLIP ViT-B embedding size
RNG = np.random.default_rng(0)
SWEEP_NODES = (100, 250, 500, 1000, 2000)


def unit_rows(n: int) -> np.ndarray:
    v = RNG.normal(size=(n, DIM))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def paper_scene(step_m: float = 0.005) -> list[tuple[np.ndarray, int]]:
    """13 objects: a 1.3 m two-board shelf, 10 objects on it, a tray on the floor with a lamp. A 5 mm point grid is
    about what a 640x480 view of them back-projects to; 1 cm is what a perception stage that downsamples before
    DBSCAN sends."""
    objs = [(np.concatenate([box_surface((0, 0, 0), (1.3, 0.4, 0.9), faces=("y-", "x-", "x+"), step_m=step_m),
                             box_surface((0, 0, 0.39), (1.3, 0.4, 0.4), faces=("z+",), step_m=step_m),
                             box_surface((0, 0, 0.79), (1.3, 0.4, 0.8), faces=("z+",), step_m=step_m)]), 0)]
    for k in range(10):
        x = 0.06 + 0.25 * (k % 5)
        z = 0.4 if k < 5 else 0.8
        objs.append((box_surface((x, 0.1, z), (x + 0.1, 0.2, z + 0.12), step_m=step_m), k + 1))
    objs.append((box_surface((2.0, 0.0, 0.0), (2.4, 0.3, 0.06), step_m=step_m), 11))
    objs.append((box_surface((2.15, 0.1, 0.02), (2.25, 0.2, 0.35), step_m=step_m), 12))
    return objs


def grid_scene(n: int) -> list[tuple[np.ndarray, int]]:
    """``n`` 10 cm objects on a floor-sized grid, 30 cm apart (1 cm point grid)."""
    cols = int(np.ceil(np.sqrt(n)))
    out = []
    for k in range(n):
        x, y = 0.3 * (k % cols), 0.3 * (k // cols)
        out.append((box_surface((x, y, 0.0), (x + 0.1, y + 0.1, 0.1), step_m=0.01), k))
    return out


def frame_obs(scene: list[tuple[np.ndarray, int]], idx: list[int], F: np.ndarray, T: np.ndarray
              ) -> list[Observation]:
    out = []
    for i in idx:
        pts, k = scene[i]
        noisy = pts + RNG.normal(0, 0.003, pts.shape)
        f = F[k] + RNG.normal(0, 0.2 / np.sqrt(DIM), DIM)
        out.append(observation(noisy, f, T[k]))
    return out


def time_integrate(g: Psgg, frames: list[list[Observation]], first_id: int, *,
                   cpu_s: list[float] | None = None) -> list[float]:
    """Wall time of each frame's integration; with ``cpu_s``, this process's CPU time of each too (on a shared
    machine wall time also counts the waits for a core)."""
    times = []
    for t, obs in enumerate(frames):
        t0, c0 = time.perf_counter(), time.process_time()
        g.integrate(obs, frame_id=first_id + t, camera_xy=(0.6, -1.5))
        times.append(time.perf_counter() - t0)
        if cpu_s is not None:
            cpu_s.append(time.process_time() - c0)
    return times


def bench_paper(n_frames: int, step_m: float) -> dict[str, float]:
    scene = paper_scene(step_m)
    F, T = unit_rows(13), unit_rows(13)
    vocab = Vocab.create(vocabulary_id="v", model_id="bench", labels=[f"c{i}" for i in range(13)], embeddings=T)
    g = Psgg(PsggParams(), vocab)
    frames = [frame_obs(scene, list(range(13)), F, T) for _ in range(n_frames)]
    times = time_integrate(g, frames, 0)
    t0 = time.perf_counter()
    blob = dump_state(g, version=1, stamp_s=0.0)
    dump_s = time.perf_counter() - t0
    return {"paper_integrate_ms_median": 1e3 * statistics.median(times[1:]), "paper_first_frame_ms": 1e3 * times[0],
            "paper_nodes": len(g.nodes), "paper_points_per_obs": int(np.mean([len(o.points) for o in frames[0]])),
            "paper_state_bytes": len(blob), "paper_state_dump_ms": 1e3 * dump_s}


def bench_nodes(n_nodes: int, n_frames: int, *, spatial_index: bool = True) -> dict[str, float]:
    scene = grid_scene(n_nodes)
    F, T = unit_rows(n_nodes), unit_rows(13)
    T_obj = T[np.arange(n_nodes) % 13]
    vocab = Vocab.create(vocabulary_id="v", model_id="bench", labels=[f"c{i}" for i in range(13)], embeddings=T)
    g = Psgg(PsggParams(), vocab, spatial_index=spatial_index)
    for s in range(0, n_nodes, 50):  # populate the graph
        idx = list(range(s, min(n_nodes, s + 50)))
        g.integrate(frame_obs(scene, idx, F, T_obj), frame_id=-1 - s, camera_xy=(0, -1))
    frames = []
    centres = np.array([pts.mean(axis=0)[:2] for pts, _ in scene])
    for _ in range(n_frames):  # a view sees a patch: the 13 objects nearest a random point of the floor
        here = centres[int(RNG.integers(0, n_nodes))]
        idx = np.argsort(np.linalg.norm(centres - here, axis=1), kind="stable")[:13]
        frames.append(frame_obs(scene, sorted(int(i) for i in idx), F, T_obj))
    cpu: list[float] = []
    times = time_integrate(g, frames, 10_000, cpu_s=cpu)
    t0 = time.perf_counter()
    blob = dump_state(g, version=1, stamp_s=0.0)
    dump_s = time.perf_counter() - t0
    return {"integrate_ms_median": 1e3 * statistics.median(times),
            "integrate_cpu_ms_median": 1e3 * statistics.median(cpu),
            "integrate_ms_p95": 1e3 * float(np.percentile(times, 95)), "nodes": len(g.nodes),
            "state_bytes": len(blob), "state_dump_ms": 1e3 * dump_s}


def growth_exponent(nodes: list[int], ms: list[float]) -> float:
    """Slope of log(ms) against log(nodes) (least squares): cost ~ nodes^slope."""
    return float(np.polyfit(np.log(nodes), np.log(ms), 1)[0])


def bench_tsdf(n_frames: int) -> dict[str, float]:
    intr = PinholeIntrinsics.from_fov(width=640, height=480, fov_y_rad=np.deg2rad(58))
    tsdf = TsdfMap(TsdfParams())
    yy, xx = np.mgrid[0:480, 0:640]
    times = []
    for t in range(n_frames):
        depth = (2.0 + 0.3 * np.sin(xx / 60.0 + t) + 0.2 * (yy / 480)).astype(np.float32)
        T = camera_pose(x_m=0.1 * t, y_m=-1.5, yaw_rad=np.pi / 2, height_m=1.2, pitch_rad=0.3)
        t0 = time.perf_counter()
        tsdf.integrate(depth, intr, T)
        times.append(time.perf_counter() - t0)
    return {"tsdf_ms_median": 1e3 * statistics.median(times[1:]), "tsdf_blocks": tsdf.n_blocks,
            "tsdf_voxel_m": tsdf.p.voxel_m}


def replay_mission(out_dir: Path, params: PsggParams) -> dict[str, object]:
    """Node/edge precision and recall of the core re-run on a recorded mission's observations."""
    from common import keys as K
    from common.messages import GroundTruth, GroundTruthObject, Observations, Relation, decode
    from scout.evaluation.metrics import score_graph
    from scout.recorder import read_recording
    from services.graph.persist import load_state, read_state, state_path

    data = read_state(state_path(out_dir / "graph-state"))
    if data is None:
        raise SystemExit(f"{out_dir}: no graph-state/graph_state.msgpack (the vocabulary comes from it)")
    vocab = load_state(data, params, source=str(out_dir))[0].vocab
    t = json.loads((out_dir / "ground_truth.json").read_text())
    truth = GroundTruth(scenario=t["scenario"], relations=[Relation(**r) for r in t["relations"]], objects=[
        GroundTruthObject(object_id=o["object_id"], label=o["label"], kind=o["kind"], box_min=np.array(o["box_min"]),
                          box_max=np.array(o["box_max"]), yaw_rad=o["yaw_rad"]) for o in t["objects"]])
    g = Psgg(params, vocab)
    for rec in read_recording(out_dir / "mission.mcap", keys=[K.OBSERVATIONS]):
        msg = decode(Observations, rec.payload)
        cam = msg.T_world_cam[:3, 3]
        g.integrate(msg.observations, frame_id=msg.frame_id, camera_xy=(float(cam[0]), float(cam[1])))
    score = score_graph(g.to_message(version=0, frame_id=g.last_frame_id, stamp_s=0.0), truth)
    out: dict[str, object] = {"mission": str(out_dir), "frames": g.frames_integrated, "nodes": len(g.nodes),
                              "node_precision": round(score.nodes.precision, 3),
                              "node_recall": round(score.nodes.recall, 3),
                              "edge_precision": round(score.edges.precision, 3),
                              "edge_recall": round(score.edges.recall, 3)}
    for rel, pr in score.edges_by_relation.items():
        out[f"{rel}_precision"], out[f"{rel}_recall"] = round(pr.precision, 3), round(pr.recall, 3)
    return out


def _parse_sets(items: list[str]) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items:
        key, _, value = item.partition("=")
        out[key] = {"true": True, "false": False}.get(value.lower())
        if out[key] is None:
            out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--scan-up-to", type=int, default=1000,
                    help="also time the scan over all nodes (Psgg(spatial_index=False)) up to this many nodes")
    ap.add_argument("--replay", type=Path, nargs="+", help="recorded mission output folders to re-score")
    ap.add_argument("--set", action="append", default=[], help="PsggParams override key=value (with --replay)")
    args = ap.parse_args()
    if args.replay:
        params = PsggParams(**_parse_sets(args.set))  # type: ignore[arg-type]
        results = [replay_mission(d, params) for d in args.replay]
        for r in results:
            print(f"{r['mission']}: {r['frames']} frames, {r['nodes']} nodes, node P/R {r['node_precision']:.2f}/"
                  f"{r['node_recall']:.2f}, edge P/R {r['edge_precision']:.2f}/{r['edge_recall']:.2f}")
        print(json.dumps({"replay": results}))
        return
    out: dict[str, float] = {}
    for tag, step_m in (("", 0.005), ("_1cm", 0.01)):
        r = {k.replace("paper_", f"paper{tag}_"): v for k, v in bench_paper(args.frames, step_m).items()}
        out.update(r)
        print(f"paper scale (13 objects, {step_m * 1e3:.0f} mm grid, ~{r[f'paper{tag}_points_per_obs']} points/obs): "
              f"integrate median {r[f'paper{tag}_integrate_ms_median']:.1f} ms/frame (first frame "
              f"{r[f'paper{tag}_first_frame_ms']:.1f} ms), state {r[f'paper{tag}_state_bytes'] / 1e6:.2f} MB packed in "
              f"{r[f'paper{tag}_state_dump_ms']:.1f} ms")
    scaling = []
    print("nodes  integrate median ms  p95 ms  CPU ms  scan median ms  scan CPU ms  state MB  state dump ms"
          "   (13 observed per frame)")
    for n in SWEEP_NODES:
        r = bench_nodes(n, args.frames)
        r_scan = bench_nodes(n, args.frames, spatial_index=False) if n <= args.scan_up_to else None
        scan = None if r_scan is None else r_scan["integrate_ms_median"]
        if n in (100, 250, 500):
            out[f"n{n}_integrate_ms_median"] = r["integrate_ms_median"]
            out[f"n{n}_state_dump_ms"] = r["state_dump_ms"]
            out[f"n{n}_state_bytes"] = r["state_bytes"]
        scaling.append({"nodes": int(r["nodes"]), "integrate_ms_median": round(r["integrate_ms_median"], 3),
                        "integrate_ms_p95": round(r["integrate_ms_p95"], 3),
                        "integrate_cpu_ms_median": round(r["integrate_cpu_ms_median"], 3),
                        "scan_integrate_ms_median": None if scan is None else round(scan, 3),
                        "scan_integrate_cpu_ms_median": None if r_scan is None else round(
                            r_scan["integrate_cpu_ms_median"], 3)})
        scan_txt = "-" if r_scan is None else f"{scan:14.1f}  {r_scan['integrate_cpu_ms_median']:11.1f}"
        print(f"{r['nodes']:5d}  {r['integrate_ms_median']:19.1f}  {r['integrate_ms_p95']:6.1f}  "
              f"{r['integrate_cpu_ms_median']:6.1f}  {scan_txt:>27}  {r['state_bytes'] / 1e6:8.2f}  "
              f"{r['state_dump_ms']:13.1f}")
    exponent = growth_exponent([s["nodes"] for s in scaling], [s["integrate_ms_median"] for s in scaling])
    exponent_cpu = growth_exponent([s["nodes"] for s in scaling], [s["integrate_cpu_ms_median"] for s in scaling])
    print(f"growth: integrate median ~ nodes^{exponent:.2f} wall, nodes^{exponent_cpu:.2f} CPU "
          "(log-log slope; 0 = flat, 1 = linear)")
    out.update(bench_tsdf(args.frames))
    print(f"TSDF (640x480, {out['tsdf_voxel_m']} m voxels): median {out['tsdf_ms_median']:.1f} ms/frame, "
          f"{out['tsdf_blocks']} blocks")
    doc: dict[str, object] = {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}
    doc["scaling"] = scaling
    doc["growth_exponent"] = round(exponent, 3)
    doc["growth_exponent_cpu"] = round(exponent_cpu, 3)
    print(json.dumps(doc))


if __name__ == "__main__":
    main()
