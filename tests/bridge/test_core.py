"""The bridge's pure core: rmw_zenoh keys and tokens, CDR conversions, TF, synchronisation, goal arrival."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from common.config import load_config
from common.messages import BasePose, Goal
from common.testing import REPO_ROOT
from services.bridge import convert, rmw
from services.bridge.config import BridgeConfig, RosConfig
from services.bridge.convert import RosInputError
from services.bridge.ingest import GoalTracker, RosIngest
from services.bridge.sync import SyncParams
from services.bridge.tf import TfBuffer
from tests.bridge import rosside as R

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_keys_and_tokens_match_the_design_document_examples() -> None:
    # docs/design.md, "Topic and Service name mapping to Zenoh key expressions"
    assert rmw.topic_key(0, "/chatter", rmw.STRING) == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rmw.topic_key(0, rmw.qualified_name("/robot1", "chatter"), rmw.STRING) == (
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}")
    assert rmw.qualified_name("/robot1", "/map") == "/map"
    for ros_type, h in R.HASHES.items():
        assert rmw.type_hash(ros_type) == h
    # "Graph Cache" examples: the listener node and its subscription on chatter
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    assert rmw.node_token(2, zid, 0, namespace="", node_name="listener") == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    assert rmw.entity_token(2, zid, 0, 10, rmw.SUBSCRIPTION, namespace="", node_name="listener", fq_name="/chatter",
                            ros_type=rmw.STRING) == (
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
    assert rmw.qos_keyexpr(rmw.Qos(depth=7)) == "::,7:,:,:,,"
    assert rmw.mangle("/robot1/camera/image") == "%robot1%camera%image"
    parsed = rmw.parse_topic_key(R.key(3, "/ns/camera/image", "sensor_msgs/msg/Image"))
    assert (parsed.domain_id, parsed.fq_name) == (3, "/ns/camera/image")
    assert parsed.dds_type == "sensor_msgs::msg::dds_::Image_"
    with pytest.raises(rmw.RmwNameError):
        rmw.qualified_name("", "camera/*")


def test_attachment_layout() -> None:
    att = rmw.encode_attachment(5, 1_700_000_000_123_456_789, bytes(range(16)))
    assert len(att) == 33 and att == R.attachment(5, 1_700_000_000_123_456_789)
    back = rmw.decode_attachment(att)
    assert (back.sequence_number, back.stamp_ns, back.gid) == (5, 1_700_000_000_123_456_789, bytes(range(16)))
    with pytest.raises(ValueError):
        rmw.decode_attachment(att[:-1])


def _decode(msg: object, ros_type: str) -> object:
    return convert.deserialize(R.cdr(msg), ros_type)


def test_images_depth_units_and_encodings() -> None:
    rgb = np.random.default_rng(0).integers(0, 255, (4, 6, 3), dtype=np.uint8)
    assert np.array_equal(convert.image_to_rgb(_decode(R.image(1.0, "c", rgb, "rgb8"), rmw.IMAGE)), rgb)
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])
    assert np.array_equal(convert.image_to_rgb(_decode(R.image(1.0, "c", bgr, "bgr8"), rmw.IMAGE)), rgb)
    mm = np.array([[0, 1000, 1234]], np.uint16)
    depth = convert.image_to_depth_m(_decode(R.image(1.0, "c", mm, "16UC1"), rmw.IMAGE))
    assert depth.dtype == np.float32 and np.allclose(depth, [[0.0, 1.0, 1.234]])
    metres = np.array([[np.nan, 2.5, -1.0, np.inf]], np.float32)
    assert np.array_equal(convert.image_to_depth_m(_decode(R.image(1.0, "c", metres, "32FC1"), rmw.IMAGE)),
                          [[0.0, 2.5, 0.0, 0.0]])
    with pytest.raises(RosInputError) as err:
        convert.image_to_rgb(_decode(R.image(1.0, "c", rgb[:, :, 0], "mono8"), rmw.IMAGE))
    assert err.value.reason == "wrong_encoding"
    short = R.image(1.0, "c", rgb, "rgb8")
    short.data = short.data[:-3]
    with pytest.raises(RosInputError) as err:
        convert.image_to_rgb(_decode(short, rmw.IMAGE))
    assert err.value.reason == "size_mismatch"
    with pytest.raises(RosInputError) as err:
        convert.deserialize(b"\x00\x01\x00\x00\x01", rmw.IMAGE)
    assert err.value.reason == "bad_cdr"


def test_camera_info_pixel_centre_convention() -> None:
    info = _decode(R.camera_info(0.0, "c", width=320, height=240, fx=300.0, fy=301.0, cx=159.5, cy=119.5),
                   rmw.CAMERA_INFO)
    intr = convert.camera_info_to_intrinsics(info)
    assert (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy) == (320, 240, 300.0, 301.0, 160.0, 120.0)


def test_tf_chain_composition_stale_and_unknown() -> None:
    tf = TfBuffer()
    T_base = R.base_matrix(1.0, 2.0, 0.5)
    T_cam = np.eye(4)
    T_cam[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # optical frame: z forward along the base's x
    T_cam[:3, 3] = (0.1, 0.0, 0.8)
    tf.add_message(_decode(R.tf_message(R.transform(10.0, "map", "base_link", T_base)), rmw.TF_MESSAGE), static=False)
    tf.add_message(_decode(R.tf_message(R.transform(0.0, "base_link", "cam", T_cam)), rmw.TF_MESSAGE), static=True)
    assert np.allclose(tf.lookup("map", "cam", 10.02, tolerance_s=0.05), T_base @ T_cam, atol=1e-9)
    with pytest.raises(RosInputError) as err:
        tf.lookup("map", "cam", 11.0, tolerance_s=0.05)
    assert err.value.reason == "stale_tf"
    # A later sample: stamps between two samples are interpolated (translation linear, rotation slerp).
    T_later = R.base_matrix(3.0, 2.0, 1.5)
    tf.add_message(_decode(R.tf_message(R.transform(12.0, "map", "base_link", T_later)), rmw.TF_MESSAGE), static=False)
    mid = tf.lookup("map", "base_link", 11.0, tolerance_s=0.05)
    assert np.allclose(mid, R.base_matrix(2.0, 2.0, 1.0), atol=1e-9)
    with pytest.raises(RosInputError) as err:
        tf.lookup("map", "cam", 9.9, tolerance_s=0.05)  # before the oldest sample
    assert err.value.reason == "stale_tf"
    with pytest.raises(RosInputError) as err:
        tf.lookup("map", "other_cam", 10.0, tolerance_s=0.05)
    assert err.value.reason == "unknown_tf"


def _feed(ingest: RosIngest, role: str, msg: object) -> tuple[list, list]:
    return ingest.handle(role, R.cdr(msg))


def test_sync_matches_nearest_stamps_and_counts_refusals() -> None:
    ingest = RosIngest(SyncParams(tolerance_s=0.05, max_wait_s=0.5))
    rgb = np.zeros((4, 6, 3), np.uint8)
    mm = np.full((4, 6), 1500, np.uint16)
    # No camera info yet: the colour image waits, then is refused when the clock has moved on.
    _feed(ingest, "tf_static", R.tf_message(R.transform(0.0, "base_link", "cam", np.eye(4))))
    _feed(ingest, "colour", R.image(1.0, "cam", rgb, "rgb8"))
    _feed(ingest, "depth", R.image(1.0, "cam", mm, "16UC1"))
    done, failed = _feed(ingest, "tf", R.tf_message(R.transform(2.0, "map", "base_link", np.eye(4))))
    assert not done and [f.reason for f in failed] == ["missing_camera_info"]
    _feed(ingest, "camera_info", R.camera_info(2.0, "cam", width=6, height=4, fx=5, fy=5, cx=2.5, cy=1.5))
    # Depth 20 ms after colour matches; the pose comes from TF at the colour stamp.
    _feed(ingest, "colour", R.image(3.0, "cam", rgb, "rgb8"))
    _feed(ingest, "tf", R.tf_message(R.transform(3.01, "map", "base_link", R.base_matrix(1.0, 0.0, 0.0))))
    done, failed = _feed(ingest, "depth", R.image(3.02, "cam", mm, "16UC1"))
    assert len(done) == 1 and not failed
    assert done[0].stamp_s == 3.0 and np.allclose(done[0].depth_m, 1.5)
    assert math.isclose(done[0].T_world_cam[0, 3], 1.0 / 1.01)  # TF interpolated between 2.0 (x 0) and 3.01 (x 1)
    frame = ingest.to_frame(done[0], goal_id=4)
    assert (frame.frame_id, frame.goal_id, frame.intrinsics.cx) == (0, 4, 3.0)
    # Depth 0.2 s away: unmatched once the wait is over.
    _feed(ingest, "colour", R.image(5.0, "cam", rgb, "rgb8"))
    _feed(ingest, "depth", R.image(5.2, "cam", mm, "16UC1"))
    done, failed = _feed(ingest, "tf", R.tf_message(R.transform(6.0, "map", "base_link", np.eye(4))))
    assert not done and [f.reason for f in failed] == ["unmatched"]
    # Colour of another size than the camera info: refused at once.
    done, failed = _feed(ingest, "colour", R.image(6.0, "cam", np.zeros((2, 2, 3), np.uint8), "rgb8"))
    assert [f.reason for f in failed] == ["size_mismatch"]
    # A wrong encoding is refused on arrival.
    _, failed = _feed(ingest, "depth", R.image(7.0, "cam", np.zeros((4, 6), np.uint8), "mono8"))
    assert [f.reason for f in failed] == ["wrong_encoding"]
    # An image in a frame TF does not know: waits, then unknown_tf.
    _feed(ingest, "colour", R.image(8.0, "elsewhere", rgb, "rgb8"))
    _feed(ingest, "depth", R.image(8.0, "cam", mm, "16UC1"))
    done, failed = _feed(ingest, "tf", R.tf_message(R.transform(9.0, "map", "base_link", np.eye(4))))
    assert [f.reason for f in failed] == ["unknown_tf"]
    assert ingest.rejected == {"missing_camera_info": 1, "unmatched": 1, "size_mismatch": 1, "wrong_encoding": 1,
                               "unknown_tf": 1, "unmatched_depth": 1}


def test_goal_arrival_and_timeout() -> None:
    tracker = GoalTracker(tolerance_xy_m=0.25, tolerance_yaw_rad=0.25, timeout_s=10.0)
    tracker.start(Goal(goal_id=3, x_m=1.0, y_m=1.0, yaw_rad=math.pi - 0.05), now_s=0.0)
    assert tracker.check(BasePose(x_m=0.0, y_m=0.0, yaw_rad=0.0), 1.0) is None
    hit = tracker.check(BasePose(x_m=1.1, y_m=0.95, yaw_rad=-math.pi + 0.05), 2.0)  # yaw wraps
    assert hit is not None and hit.reached and hit.goal_id == 3
    tracker.start(Goal(goal_id=4, x_m=5.0, y_m=5.0, yaw_rad=0.0), now_s=3.0)
    miss = tracker.check(None, 14.0)
    assert miss is not None and not miss.reached and "no robot pose" in miss.reason


def test_map_goal_and_config() -> None:
    grid = R.T["nav_msgs/msg/OccupancyGrid"](
        header=R.header(1.0, "map"), info=R.T["nav_msgs/msg/MapMetaData"](
            map_load_time=R.T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), resolution=0.05, width=3, height=2,
            origin=R.T["geometry_msgs/msg/Pose"](position=R.T["geometry_msgs/msg/Point"](x=-1.0, y=-2.0, z=0.0),
                                                 orientation=R.T["geometry_msgs/msg/Quaternion"](x=0, y=0, z=0, w=1))),
        data=np.array([0, 100, -1, 0, 0, 50], np.int8))
    occ = convert.occupancy_grid_to_map(_decode(grid, rmw.OCCUPANCY_GRID))
    assert occ.grid.tolist() == [[0, 100, -1], [0, 0, 50]] and (occ.origin_x_m, occ.origin_y_m) == (-1.0, -2.0)
    pose = convert.goal_to_pose_stamped(Goal(goal_id=1, x_m=0.5, y_m=-0.5, yaw_rad=1.0), frame_id="map", stamp=2.5)
    back = R.TS.deserialize_cdr(convert.serialize(pose), rmw.POSE_STAMPED)
    assert back.header.frame_id == "map" and back.pose.position.x == 0.5
    assert math.isclose(2 * math.atan2(back.pose.orientation.z, back.pose.orientation.w), 1.0)
    cfg = BridgeConfig(ros=RosConfig(namespace="/robot1"))
    assert cfg.ros.topic(cfg.ros.goal_topic) == "/robot1/goal_pose" and cfg.ros.topic(cfg.ros.tf_topic) == "/tf"
    with pytest.raises(ValueError):
        RosConfig(pose_source="pose")


def test_camera_pose_from_pose_stamped() -> None:
    ingest = RosIngest(SyncParams(pose_source="pose"))
    rgb = np.zeros((4, 6, 3), np.uint8)
    T_cam = R.base_matrix(2.0, 1.0, 0.3)
    x, y, z, w = R.quat(T_cam[:3, :3])
    pose = R.T["geometry_msgs/msg/PoseStamped"](header=R.header(1.0, "map"), pose=R.T["geometry_msgs/msg/Pose"](
        position=R.T["geometry_msgs/msg/Point"](x=2.0, y=1.0, z=0.0),
        orientation=R.T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)))
    _feed(ingest, "camera_info", R.camera_info(1.0, "cam", width=6, height=4, fx=5, fy=5, cx=2.5, cy=1.5))
    _feed(ingest, "pose", pose)
    _feed(ingest, "colour", R.image(1.01, "cam", rgb, "rgb8"))
    done, _ = _feed(ingest, "depth", R.image(1.01, "cam", np.ones((4, 6), np.float32), "32FC1"))
    assert len(done) == 1 and np.allclose(done[0].T_world_cam, T_cam, atol=1e-9)
    assert convert.matrix_to_quat(T_cam[:3, :3]) == pytest.approx((x, y, z, w))


def test_the_documented_robot_configuration_loads(tmp_path: Path) -> None:
    text = (REPO_ROOT / "docs" / "ros2.md").read_text()
    block = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert block is not None
    (tmp_path / "robot.yaml").write_text(block.group(1))
    cfg = load_config(BridgeConfig, path=tmp_path / "robot.yaml", env={})
    assert cfg.ros.topic(cfg.ros.colour_topic) == "/robot1/camera/camera/color/image_raw"
    assert cfg.ros.topic(cfg.ros.tf_topic) == "/robot1/tf" and cfg.ros.connect == ["tcp/localhost:7447"]
