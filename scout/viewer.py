"""A live Rerun view of a mission: camera image and depth, fused points, node boxes coloured by entropy, edges,
the robot's trajectory, the chosen viewpoint with its score terms, and entropy/coverage plots.

``scout run --rerun FILE.rrd`` saves the recording; open it with ``rerun FILE.rrd`` (the viewer ships with
rerun-sdk). The view is fed from the bus only, so it works the same for a live mission and for a replay.
"""

from __future__ import annotations

import logging
import math
import threading
from pathlib import Path

import numpy as np
import rerun as rr

from common import keys as K
from common.bus import Node
from common.geometry import backproject
from common.log import kv
from common.messages import Frame, MissionStatus, SceneGraph

log = logging.getLogger("scout.viewer")

RELATION_COLOURS = {"on": (230, 120, 30), "inside": (200, 40, 160), "belong": (40, 160, 200), "next_to": (90, 90, 90)}


def entropy_colour(h: float, h_max: float) -> tuple[int, int, int]:
    """Green when certain, red when as uncertain as a uniform belief."""
    t = 0.0 if h_max <= 0 else min(1.0, max(0.0, h / h_max))
    return (int(40 + 215 * t), int(200 - 160 * t), 60)


class RerunView:
    """Subscribes to frames, graph updates and mission status and logs them into a Rerun recording."""

    def __init__(self, node: Node, *, rrd_path: Path, points_stride: int = 8) -> None:
        self.node, self.rrd_path, self.stride = node, rrd_path, points_stride
        self.rec = rr.RecordingStream("scout")
        self._lock = threading.Lock()
        self._trajectory: list[list[float]] = []
        self.logged = 0

    def __enter__(self) -> RerunView:
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.rec.save(str(self.rrd_path))
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.node.subscribe(K.FRAME, self.on_frame)
        self.node.subscribe(K.GRAPH_UPDATE, self.on_graph)
        self.node.subscribe(K.MISSION_STATUS, self.on_status)
        return self

    def __exit__(self, *exc: object) -> None:
        self.rec.flush()
        log.info("rerun recording written", extra=kv(path=str(self.rrd_path), messages=self.logged))

    def on_frame(self, frame: Frame) -> None:
        intr = frame.intrinsics
        with self._lock:
            self.rec.set_time("frame", sequence=frame.frame_id)
            T = frame.T_world_cam
            self.rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self.rec.log("world/camera", rr.Pinhole(image_from_camera=intr.K, resolution=[intr.width, intr.height],
                                                    camera_xyz=rr.ViewCoordinates.RDF))
            self.rec.log("world/camera/rgb", rr.Image(frame.rgb).compress(jpeg_quality=80))
            self.rec.log("world/camera/depth", rr.DepthImage(frame.depth[::2, ::2], meter=1.0))
            pts = backproject(frame.depth, intr, T_world_cam=T, stride=self.stride)
            colours = frame.rgb[self.stride // 2 :: self.stride, self.stride // 2 :: self.stride]
            valid = (frame.depth[self.stride // 2 :: self.stride, self.stride // 2 :: self.stride] > 0)
            self.rec.log(f"world/scans/frame_{frame.frame_id:04d}",
                         rr.Points3D(pts, colors=colours[valid], radii=0.004))
            self.logged += 1

    def on_graph(self, graph: SceneGraph) -> None:
        h_max = math.log(max(2, len(graph.labels)))
        with self._lock:
            self.rec.set_time("frame", sequence=graph.frame_id)
            if graph.nodes:
                centres = np.array([(n.box_min + n.box_max) / 2 for n in graph.nodes])
                halves = np.array([(n.box_max - n.box_min) / 2 for n in graph.nodes])
                self.rec.log("world/graph/nodes", rr.Boxes3D(
                    centers=centres, half_sizes=np.maximum(halves, 0.005),
                    colors=[entropy_colour(n.entropy, h_max) for n in graph.nodes],
                    labels=[f"{n.node_id}:{n.label} H={n.entropy:.2f}" for n in graph.nodes]))
            else:
                self.rec.log("world/graph/nodes", rr.Clear(recursive=False))
            by_id = {n.node_id: n for n in graph.nodes}
            strips = [[by_id[e.source].center, by_id[e.target].center] for e in graph.edges]
            colours = [RELATION_COLOURS[e.relation] for e in graph.edges]
            self.rec.log("world/graph/edges", rr.LineStrips3D(strips, colors=colours, radii=0.003,
                                                              labels=[e.relation for e in graph.edges]))
            self.logged += 1

    def on_status(self, st: MissionStatus) -> None:
        with self._lock:
            self.rec.set_time("step", sequence=st.step)
            self.rec.log("plots/entropy/mean", rr.Scalars(st.mean_entropy))
            self.rec.log("plots/entropy/max", rr.Scalars(st.max_entropy))
            self.rec.log("plots/coverage", rr.Scalars(st.coverage))
            if st.achieved_pose is not None:
                self._trajectory.append([st.achieved_pose.x_m, st.achieved_pose.y_m, 0.02])
                self.rec.log("world/trajectory", rr.LineStrips3D([self._trajectory], colors=[(30, 110, 220)]))
            if st.goal is not None:
                g = st.goal
                terms = " ".join(f"{k}={v:.3f}" for k, v in g.scores.items())
                self.rec.log("world/goal", rr.Points3D([[g.x_m, g.y_m, 0.02]], colors=[(220, 30, 30)], radii=0.04,
                                                       labels=[f"{g.kind} {terms}"]))
                self.rec.log("log", rr.TextLog(f"step {st.step}: {g.kind} goal {g.reason} {terms}"))
            for ev in st.events:
                self.rec.log("log", rr.TextLog(ev, level=rr.TextLogLevel.WARN))
            self.logged += 1
