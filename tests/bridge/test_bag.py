"""``scout bag``: a rosbag2 written by rosbags from 30 simulator frames of the challenging scene gives the graph that
the same frames give over the bus (node and edge precision/recall within 0.05).

Both runs use the ``simulated`` perception backend (privileged segmentation, carried in the bag as a 32SC1 image
topic) for speed; the numbers say nothing about real perception."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from common import keys as K
from common.messages import Frame, GroundTruth
from common.testing import REPO_ROOT
from scout.bag import BagRead, feed_frames, iter_bag_frames
from scout.evaluation.metrics import score_graph
from services.bridge.config import BridgeConfig, RosConfig
from tests.bridge import rosside as R

N_FRAMES = 30
TOPICS = {"colour": "/camera/color/image_raw", "depth": "/camera/aligned_depth_to_color/image_raw",
          "camera_info": "/camera/color/camera_info", "segmentation": "/camera/segmentation", "tf": "/tf",
          "tf_static": "/tf_static"}
TYPES = {"colour": "sensor_msgs/msg/Image", "depth": "sensor_msgs/msg/Image", "segmentation": "sensor_msgs/msg/Image",
         "camera_info": "sensor_msgs/msg/CameraInfo", "tf": "tf2_msgs/msg/TFMessage",
         "tf_static": "tf2_msgs/msg/TFMessage"}
ROS_YAML = "ros:\n  segmentation_topic: camera/segmentation\n"


def _views(world: object, n: int) -> list[tuple[float, float, float]]:
    """``n`` reachable base poses spread over the room, each looking at the objects' centre (deterministic)."""
    from services.sim.motion import Navigator

    occ = world.occupancy_map(0.05)  # type: ignore[attr-defined]
    nav = Navigator(occ, footprint_radius_m=world.scenario.robot.footprint_radius_m)  # type: ignore[attr-defined]
    truth = world.ground_truth()  # type: ignore[attr-defined]
    centre = np.mean([(o.box_min + o.box_max)[:2] / 2 for o in truth.objects], axis=0)
    x0, y0, x1, y1 = nav.bounds_m
    poses = []
    for x in np.arange(x0 + 0.3, x1 - 0.3, 0.35):
        for y in np.arange(y0 + 0.3, y1 - 0.3, 0.35):
            if not nav.start_problem(float(x), float(y)):
                base = math.atan2(centre[1] - y, centre[0] - x)
                poses += [(float(x), float(y), base + d) for d in (-0.5, 0.0, 0.5)]
    idx = np.linspace(0, len(poses) - 1, n).round().astype(int)
    return [poses[i] for i in idx]


@pytest.fixture(scope="module")
def rendered() -> Iterator[tuple[list[Frame], list[tuple[float, float, float]], GroundTruth]]:
    from services.sim.scenario import load_scenario
    from services.sim.world import World

    with World.from_scenario(load_scenario("challenging"), renderer="tiny", width=320, height=240) as world:
        from common.messages import BasePose

        poses = _views(world, N_FRAMES)
        frames = []
        for i, (x, y, yaw) in enumerate(poses):
            r = world.render(world.camera_pose_for(BasePose(x_m=x, y_m=y, yaw_rad=yaw)))
            frames.append(Frame(frame_id=i, goal_id=i, stamp_s=1000.0 + i, T_world_cam=r.T_world_cam,
                                intrinsics=r.intrinsics, rgb=r.rgb, depth=r.depth, segmentation=r.segmentation))
        yield frames, poses, world.ground_truth()


def write_bag(path: Path, frames: list[Frame], poses: list[tuple[float, float, float]], *,
              storage: StoragePlugin) -> None:
    """The frames as a robot would have recorded them: one rosbags connection per topic, CDR from rosbags."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {role: w.add_connection(TOPICS[role], TYPES[role], typestore=R.TS) for role in TOPICS}
        for frame, (x, y, yaw) in zip(frames, poses, strict=True):
            msgs = R.frame_messages(frame, stamp_s=frame.stamp_s, T_world_base=R.base_matrix(x, y, yaw))
            t_ns = round(frame.stamp_s * 1e9)
            for k, role in enumerate(("tf_static", "tf", "camera_info", "segmentation", "depth", "colour")):
                w.write(conns[role], t_ns + k * 1000, R.cdr(msgs[role]))


def test_bag_reader_sqlite_and_refusals(tmp_path: Path,
                                        rendered: tuple[list[Frame], list[tuple[float, float, float]],
                                                        GroundTruth]) -> None:
    frames, poses, _truth = rendered
    write_bag(tmp_path / "bag", frames[:3], poses[:3], storage=StoragePlugin.SQLITE3)
    cfg = BridgeConfig(ros=RosConfig(segmentation_topic="camera/segmentation"))
    read = BagRead()
    got = list(iter_bag_frames(tmp_path / "bag", cfg, read=read))
    assert len(got) == 3 and read.messages == 18 and not read.rejected
    for a, b in zip(got, frames[:3], strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.segmentation, b.segmentation)
        assert np.allclose(a.T_world_cam, b.T_world_cam, atol=1e-9) and a.intrinsics == b.intrinsics
        assert np.abs(a.depth - b.depth).max() <= 0.0005 + 1e-6  # 16UC1 millimetres
    with pytest.raises(ValueError, match="no colour topic"):
        list(iter_bag_frames(tmp_path / "bag", BridgeConfig(ros=RosConfig(colour_topic="elsewhere")), read=BagRead()))
    # The command refuses such a bag before it starts any service (exit code 2, one line).
    (tmp_path / "wrong.yaml").write_text("ros:\n  colour_topic: elsewhere\n")
    proc = subprocess.run([sys.executable, "-m", "scout", "bag", str(tmp_path / "bag"), "--vocabulary", "cup",
                           "--ros-config", str(tmp_path / "wrong.yaml"), "--out", str(tmp_path / "o")],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "no colour topic /elsewhere" in proc.stderr, proc.stderr
    assert not (tmp_path / "o").exists()


def _score(graph: object, truth: GroundTruth) -> dict[str, float]:
    s = score_graph(graph, truth)  # type: ignore[arg-type]
    return {"node_precision": s.nodes.precision, "node_recall": s.nodes.recall,
            "edge_precision": s.edges.precision, "edge_recall": s.edges.recall}


def test_scout_bag_matches_the_same_frames_over_the_bus(
        tmp_path: Path, rendered: tuple[list[Frame], list[tuple[float, float, float]], GroundTruth]) -> None:
    from scout.stack import Stack, StackOptions
    from services.sim.scenario import load_scenario

    frames, poses, truth = rendered
    bag = tmp_path / "challenging-30"
    write_bag(bag, frames, poses, storage=StoragePlugin.MCAP)
    scenario = load_scenario("challenging")

    # The same frames over the bus, to the same services.
    opts = StackOptions(scenario_path=Path(scenario.path).resolve(), vocabulary=list(scenario.vocabulary),
                        perception="simulated", namespace=f"bus-{os.getpid()}", out_dir=tmp_path / "bus",
                        services=("sim", "perception", "graph"), extra_env={"sim": {"SCOUT_RENDERER": "tiny"}})
    with Stack(opts, handle_signals=False) as stack:
        assert not stack.wait_ready(timeout_s=90)
        assert stack.node is not None
        fed = feed_frames(stack.node, frames, timeout_s=30)
        bus_graph = stack.node.get(K.GRAPH_STATE, timeout_s=10)
    assert len(fed.graphs) == N_FRAMES and not fed.missing
    bus = _score(bus_graph, truth)

    (tmp_path / "ros.yaml").write_text(ROS_YAML)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "scout", "bag", str(bag), "--scenario", "challenging", "--perception", "simulated",
           "--ros-config", str(tmp_path / "ros.yaml"), "--out", str(out), "--namespace", f"bag-{os.getpid()}",
           "--frame-timeout", "30"]
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    try:
        text, _ = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
    assert proc.returncode == 0, text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames_read"] == N_FRAMES and summary["frames_integrated"] == N_FRAMES, summary
    assert not summary["rejected"], summary
    assert (out / "graph.json").is_file() and (out / "metrics.json").is_file() and (out / "f1.png").is_file()
    bag_scores = {k: summary[k] for k in bus}
    print(f"bus {bus}\nbag {bag_scores}")
    for k, v in bus.items():
        assert abs(bag_scores[k] - v) <= 0.05, (k, bag_scores, bus)
    assert bus["node_recall"] > 0.3  # the comparison is between real graphs
