"""``scout bag BAG``: perception and the scene graph over a recorded rosbag2 (MCAP or SQLite, read by rosbags).

The bag's colour, depth, camera info and TF (or camera pose) topics are the bridge's (``services.bridge.config``:
``--ros-config FILE`` with a ``ros:`` section and the sync fields, or ``SCOUT_ROS__*``), decoded and synchronised by
the same core (``services.bridge.ingest``). The frames go onto a local bus, one at a time (each waits for the graph
to integrate it), to the perception and graph services this command starts; with ``--scenario`` the simulator
service runs too, only to serve the scene's ground truth (metrics; the ``simulated`` backend's labels). No planner:
the views are the bag's. Outputs in ``--out``: ``graph.json``, ``summary.json`` (frames read, integrated, refused by
reason), ``entropy.png``, and with a scenario ``ground_truth.json``, ``metrics.json``, ``f1.png``; ``--rerun`` adds
``mission.rrd``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import Node
from common.config import load_config
from common.messages import Frame, GroundTruth, MissionStatus, SceneGraph

#: Longest a frame may wait for the graph to integrate it before the next one goes (perception + graph on a CPU).
FRAME_TIMEOUT_S = 60.0


def add_arguments(sp: argparse.ArgumentParser) -> None:
    """``scout bag``'s options."""
    sp.add_argument("bag", help="rosbag2 folder (metadata.yaml with its .mcap or .db3 files)")
    sp.add_argument("--ros-config", default="", metavar="PATH",
                    help="YAML/JSON with the bridge's fields (ros: topics, frames; sync_tolerance_s ...)")
    sp.add_argument("--scenario", default="", help="the scene the bag shows (ground truth, simulated backend)")
    sp.add_argument("--vocabulary", default="", help="comma-separated labels (default: the scenario's)")
    sp.add_argument("--perception", default="embedded", choices=["embedded", "simulated", "openvocab"])
    sp.add_argument("--min-interval", type=float, default=0.0, metavar="S",
                    help="use at most one frame per S seconds of bag time (default: every synchronised frame)")
    sp.add_argument("--max-frames", type=int, default=0, help="stop after N frames (0: all)")
    sp.add_argument("--frame-timeout", type=float, default=FRAME_TIMEOUT_S, help="seconds per frame at most")
    sp.add_argument("--out", default="", help="output folder (default out/<time>-bag-<name>)")
    sp.add_argument("--namespace", default="", help="Zenoh namespace of the local bus")
    sp.add_argument("--port", type=int, default=0, help="loopback port of the hub (0 = any free)")
    sp.add_argument("--start-timeout", type=float, default=180.0)
    sp.add_argument("--log-level", default="INFO", type=str.upper)
    sp.add_argument("--rerun", action="store_true", help="save a Rerun recording to <out>/mission.rrd")


@dataclass
class BagRead:
    """What reading a bag gave besides frames: message counts, refusals by reason, topics it could not use."""

    messages: int = 0
    frames: int = 0
    skipped_interval: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    unused_topics: list[str] = field(default_factory=list)


def _roles(cfg: Any) -> tuple[dict[str, str], dict[str, str]]:
    """(topic name by role as configured, role by fully qualified topic) of a ``BridgeConfig``."""
    r = cfg.ros
    names = {"colour": r.colour_topic, "depth": r.depth_topic, "camera_info": r.camera_info_topic,
             "tf": r.tf_topic, "tf_static": r.tf_static_topic,
             "pose": r.pose_topic if r.pose_source == "pose" else "", "segmentation": r.segmentation_topic}
    return names, {r.topic(name): role for role, name in names.items() if name}


def _open(path: Path):  # type: ignore[no-untyped-def]
    from rosbags.rosbag2 import Reader
    from rosbags.rosbag2.errors import ReaderError

    try:
        reader = Reader(path)
        reader.open()
    except ReaderError as exc:
        raise ValueError(f"{path}: not a readable rosbag2 recording: {exc}") from exc
    return reader


def bag_connections(reader: Any, path: Path, cfg: Any, read: BagRead) -> list[Any]:
    """The bag's connections the bridge configuration uses; ValueError when a configured topic has another type
    than the bridge reads, or the colour, depth or camera info topic is missing."""
    from services.bridge.ingest import ROLE_TYPES

    names, roles = _roles(cfg)
    conns = []
    for c in reader.connections:
        role = roles.get(c.topic)
        if role is None:
            read.unused_topics.append(c.topic)
        elif c.msgtype != ROLE_TYPES[role]:
            raise ValueError(f"{path}: topic {c.topic} has type {c.msgtype}, the bridge reads {role} as "
                             f"{ROLE_TYPES[role]}")
        else:
            conns.append(c)
    for needed in ("colour", "depth", "camera_info"):
        fq = cfg.ros.topic(names[needed])
        if fq not in {c.topic for c in conns}:
            raise ValueError(f"{path}: no {needed} topic {fq} in the bag (topics: {sorted(read.unused_topics)}); "
                             "set it with --ros-config or SCOUT_ROS__*")
    return conns


def check_bag(path: Path, cfg: Any) -> None:
    """Open the bag and check its topics against the configuration (before any service starts)."""
    reader = _open(path)
    try:
        bag_connections(reader, path, cfg, BagRead())
    finally:
        reader.close()


def iter_bag_frames(path: Path, cfg: Any, *, read: BagRead | None = None, min_interval_s: float = 0.0,
                    max_frames: int = 0, on_reject: Callable[[str, str], None] | None = None) -> Iterator[Frame]:
    """Frames of a rosbag2 recording, in bag order, through the bridge's decode/sync core (``cfg``: a
    ``BridgeConfig``). Raises ValueError on a bag the configuration cannot read (``bag_connections``)."""
    from services.bridge.ingest import RosIngest

    read = read if read is not None else BagRead()
    _names, roles = _roles(cfg)
    ingest = RosIngest(cfg.sync_params())
    last_s = -float("inf")
    reader = _open(path)
    try:
        conns = bag_connections(reader, path, cfg, read)
        for conn, _t_ns, raw in reader.messages(connections=conns):
            read.messages += 1
            done, failed = ingest.handle(roles[conn.topic], bytes(raw))
            for exc in failed:
                if on_reject is not None:
                    on_reject(exc.reason, exc.detail)
            for a in done:
                if a.stamp_s - last_s < min_interval_s:
                    read.skipped_interval += 1
                    continue
                frame = ingest.to_frame(a)
                last_s = a.stamp_s
                read.frames += 1
                yield frame
                if max_frames and read.frames >= max_frames:
                    read.rejected.update(ingest.rejected)
                    return
    finally:
        reader.close()
    for exc in ingest.flush():
        if on_reject is not None:
            on_reject(exc.reason, exc.detail)
    read.rejected.update(ingest.rejected)


@dataclass
class Fed:
    """What feeding frames gave: the graph after each integrated frame, and the frames that got none in time."""

    graphs: list[tuple[int, SceneGraph]] = field(default_factory=list)
    missing: list[int] = field(default_factory=list)
    published: int = 0


def feed_frames(node: Node, frames: Iterable[Frame], *, timeout_s: float = FRAME_TIMEOUT_S) -> Fed:
    """Publish each frame on ``sim/frame`` and wait (up to ``timeout_s``) for the graph update that integrates it
    before the next: perception keeps only the newest frame, so a burst would lose frames."""
    updates: queue.Queue[SceneGraph] = queue.Queue()
    node.subscribe(K.GRAPH_UPDATE, updates.put)
    pub = node.publisher(K.FRAME, block=True)
    deadline = time.monotonic() + timeout_s
    while not pub.has_subscribers and time.monotonic() < deadline and not node.stopping.is_set():
        node.stopping.wait(0.05)
    fed = Fed()
    for frame in frames:
        if node.stopping.is_set():
            break
        pub.put(frame)
        fed.published += 1
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                graph = updates.get(timeout=max(0.01, min(0.2, deadline - time.monotonic())))
            except queue.Empty:
                if time.monotonic() >= deadline or node.stopping.is_set():
                    fed.missing.append(frame.frame_id)
                    break
                continue
            if graph.frame_id == frame.frame_id:
                fed.graphs.append((frame.frame_id, graph))
                break
    return fed


def _statuses(graphs: list[tuple[int, SceneGraph]]) -> list[MissionStatus]:
    """Per-frame entropy statistics in the shape of a mission's status stream (for the entropy plot)."""
    out = []
    for step, (_fid, g) in enumerate(graphs, start=1):
        h = [n.entropy for n in g.nodes] or [0.0]
        out.append(MissionStatus(mission_id="bag", method="bag", step=step, max_steps=len(graphs), coverage=0.0,
                                 mean_entropy=float(sum(h) / len(h)), max_entropy=float(max(h)), n_nodes=len(g.nodes),
                                 n_edges=len(g.edges), converged=False, done=step == len(graphs)))
    return out


def write_outputs(out_dir: Path, *, graph: SceneGraph | None, truth: GroundTruth | None, fed: Fed, read: BagRead,
                  labels: dict[str, Any]) -> dict[str, Any]:
    """graph.json, summary.json, metrics.json / ground_truth.json / f1.png (with truth), entropy.png."""
    from scout.evaluation import plots
    from scout.evaluation.metrics import score_graph
    from scout.report import summarize_truth
    from services.graph.export import scene_graph_to_node_link

    out_dir.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {**labels, "messages": read.messages, "frames_read": read.frames,
                               "frames_skipped_interval": read.skipped_interval, "frames_published": fed.published,
                               "frames_integrated": len(fed.graphs), "frames_missing": fed.missing,
                               "rejected": dict(read.rejected), "unused_topics": sorted(set(read.unused_topics))}
    if graph is not None:
        (out_dir / "graph.json").write_text(json.dumps(scene_graph_to_node_link(graph), indent=1))
        summary.update(nodes=len(graph.nodes), edges=len(graph.edges), belief=graph.belief_model)
    if truth is not None:
        (out_dir / "ground_truth.json").write_text(json.dumps(summarize_truth(truth), indent=1))
        f1 = []
        for step, (_fid, g) in enumerate(fed.graphs, start=1):
            s = score_graph(g, truth)
            f1.append((step, round(s.nodes.f1, 4), round(s.edges.f1, 4)))
        metrics: dict[str, Any] = {"f1_over_frames": f1}
        if graph is not None:
            score = score_graph(graph, truth)
            metrics["final"] = score.as_dict()
            summary.update(node_precision=round(score.nodes.precision, 4), node_recall=round(score.nodes.recall, 4),
                           edge_precision=round(score.edges.precision, 4), edge_recall=round(score.edges.recall, 4),
                           node_f1=round(score.nodes.f1, 4), edge_f1=round(score.edges.f1, 4))
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=1))
        plots.plot_f1({"bag": f1}, out_dir / "f1.png", title="F1 against frames", scene=str(labels.get("scenario", "")),
                      perception=str(labels.get("perception", "")))
    statuses = _statuses(fed.graphs)
    if statuses:
        plots.plot_entropy({"bag": statuses}, out_dir / "entropy.png", title=f"bag {labels.get('bag', '')}",
                           perception=str(labels.get("perception", "")))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def cmd_bag(args: argparse.Namespace) -> int:
    """Run perception and the graph over a bag; 0 when at least one frame was integrated, 1 otherwise."""
    from scout.stack import Stack, StackOptions
    from services.bridge.config import BridgeConfig

    bag = Path(args.bag)
    if not bag.exists():
        raise FileNotFoundError(f"no such bag: {bag}")
    cfg = load_config(BridgeConfig, path=args.ros_config or None, env=_ros_env())
    vocabulary = [v.strip() for v in args.vocabulary.split(",") if v.strip()]
    scenario_path = Path()
    if args.scenario:
        from services.sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        scenario_path = Path(scenario.path).resolve()
        vocabulary = vocabulary or list(scenario.vocabulary)
    if not vocabulary:
        raise ValueError("give --vocabulary LABELS (or --scenario, whose vocabulary is used)")
    if args.perception == "simulated" and not (args.scenario and cfg.ros.segmentation_topic):
        raise ValueError("the simulated backend needs --scenario and a segmentation topic (simulator bags only)")
    check_bag(bag, cfg)  # a bag the configuration cannot read fails here, before any service starts
    out_dir = Path(args.out or f"out/{time.strftime('%Y%m%d-%H%M%S')}-bag-{bag.stem}")
    services = ("sim", "perception", "graph") if args.scenario else ("perception", "graph")
    opts = StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception=args.perception,
                        namespace=args.namespace, port=args.port, out_dir=out_dir, log_level=args.log_level,
                        services=services, extra_env={"sim": {"SCOUT_RENDERER": "tiny"}},
                        scene_name=Path(args.scenario).stem if args.scenario else bag.stem)
    print(f"scout bag: {bag} with {args.perception} perception; outputs in {out_dir}", flush=True)
    read = BagRead()
    refusals: Counter[str] = Counter()

    def on_reject(reason: str, detail: str) -> None:
        refusals[reason] += 1
        if refusals[reason] <= 3:
            print(f"  refused ({reason}): {detail}", flush=True)

    with contextlib.ExitStack() as extras, Stack(opts, on_event=lambda m: print(f"  [launcher] {m}", flush=True)) \
            as stack:
        missing = stack.wait_ready(timeout_s=args.start_timeout)
        if missing:
            print(f"scout bag: services not alive: {sorted(missing)}; see {out_dir / 'logs'}", flush=True)
            return 1
        assert stack.node is not None
        if args.rerun:
            from scout.viewer import RerunView

            extras.enter_context(RerunView(stack.node, rrd_path=out_dir / "mission.rrd"))
        frames = iter_bag_frames(bag, cfg, read=read, min_interval_s=args.min_interval, max_frames=args.max_frames,
                                 on_reject=on_reject)
        fed = feed_frames(stack.node, frames, timeout_s=args.frame_timeout)
        graph = stack.node.get(K.GRAPH_STATE, timeout_s=10.0)
        truth = stack.node.get(K.GROUND_TRUTH, timeout_s=10.0) if args.scenario else None
        summary = write_outputs(out_dir, graph=graph, truth=truth, fed=fed, read=read,
                                labels={"bag": str(bag), "scenario": args.scenario, "perception": args.perception})
    keys = ("frames_read", "frames_integrated", "nodes", "edges", "node_precision", "node_recall", "edge_precision",
            "edge_recall", "rejected")
    print(json.dumps({k: summary[k] for k in keys if k in summary}), flush=True)
    return 0 if fed.graphs else 1


def _ros_env() -> dict[str, str]:
    """The environment for the bridge configuration: only ``SCOUT_ROS__*`` and the sync fields (the other
    ``SCOUT_*`` variables belong to the services this command starts)."""
    import os

    keep = ("SCOUT_ROS__", "SCOUT_SYNC_")
    return {k: v for k, v in os.environ.items() if k.startswith(keep)}
