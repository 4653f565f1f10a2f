"""ROS 2 messages <-> SCOUT data (pure: numpy and rosbags' message classes, no Zenoh).

CDR (de)serialisation is rosbags' (the Jazzy type store, payloads with their 4-byte encapsulation header as rmw_zenoh
and rosbag2 carry them). Every decoder raises ``RosInputError`` with a short reason code (``wrong_encoding``,
``size_mismatch``, ``bad_cdr``, ...) that the node counts, and a one-line detail that it logs.

Conventions: ROS optical frames are SCOUT's camera frame (x right, y down, z forward). ROS puts pixel centres at
integer coordinates, SCOUT (and pybullet) at ``u + 0.5``: ``cx_scout = cx_ros + 0.5`` (same for ``cy``).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from common.geometry import PinholeIntrinsics
from common.messages import Goal, OccupancyMap, SceneGraph
from services.bridge import rmw

#: Colour encodings the bridge reads, and their channel order.
COLOUR_ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)), "bgra8": (4, (2, 1, 0))}
#: Depth encodings: 16-bit unsigned millimetres (RealSense, OAK, Kinect drivers) or 32-bit float metres.
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")
SEGMENTATION_ENCODING = "32SC1"


class RosInputError(ValueError):
    """Input the bridge refuses: ``reason`` is the counted code, ``detail`` the logged line."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail


def typestore():  # type: ignore[no-untyped-def]
    """rosbags' ROS 2 Jazzy type store (message classes and CDR codecs)."""
    return rmw._typestore()


def types() -> Any:
    """The type store's message classes, by ROS name (``types()["sensor_msgs/msg/Image"]``)."""
    return typestore().types


def deserialize(data: bytes, ros_type: str) -> Any:
    """CDR bytes -> rosbags message; ``RosInputError("bad_cdr")`` when they do not parse as ``ros_type``."""
    try:
        return typestore().deserialize_cdr(data, ros_type)
    except Exception as exc:  # rosbags raises struct/index/value errors on truncated or foreign payloads
        raise RosInputError("bad_cdr", f"{ros_type}: {type(exc).__name__}: {exc}"[:300]) from exc


def serialize(msg: Any) -> bytes:
    """rosbags message -> CDR bytes (little-endian, with the encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


# -- time and headers ----------------------------------------------------------------------------------------------
def stamp_s(header: Any) -> float:
    """A header's stamp in seconds."""
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def make_header(stamp: float, frame_id: str) -> Any:
    """A std_msgs/Header at ``stamp`` seconds."""
    t = types()
    sec = math.floor(stamp)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
        sec=int(sec), nanosec=min(999_999_999, round((stamp - sec) * 1e9))), frame_id=frame_id)


# -- images --------------------------------------------------------------------------------------------------------
def _pixels(msg: Any, channels: int, dtype: np.dtype[Any], what: str) -> np.ndarray:
    """(H, W, C) view of an Image's data after checking its layout against its header."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = channels * dtype.itemsize
    if h <= 0 or w <= 0:
        raise RosInputError("size_mismatch", f"{what}: empty image {w}x{h}")
    if step < w * item:
        raise RosInputError("size_mismatch", f"{what}: step {step} is less than {w} pixels x {item} bytes")
    if len(msg.data) != step * h:
        raise RosInputError("size_mismatch", f"{what}: {len(msg.data)} data bytes, header says {h} rows x {step}")
    rows = np.frombuffer(memoryview(msg.data), dtype=np.uint8).reshape(h, step)[:, : w * item]
    wire = dtype.newbyteorder(">") if msg.is_bigendian and dtype.itemsize > 1 else dtype.newbyteorder("<")
    return np.ascontiguousarray(rows).view(wire).reshape(h, w, channels)


def image_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8) -> (H, W, 3) uint8 RGB."""
    if msg.encoding not in COLOUR_ENCODINGS:
        raise RosInputError("wrong_encoding", f"colour image encoding {msg.encoding!r}, expected one of "
                                         f"{sorted(COLOUR_ENCODINGS)}")
    channels, order = COLOUR_ENCODINGS[msg.encoding]
    px = _pixels(msg, channels, np.dtype(np.uint8), "colour")
    return np.ascontiguousarray(px[:, :, list(order)])


def image_to_depth_m(msg: Any) -> np.ndarray:
    """sensor_msgs/Image (16UC1/mono16 millimetres, 32FC1 metres) -> (H, W) float32 metres; no measurement
    (0, NaN, infinite, negative) becomes 0, SCOUT's "no depth"."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise RosInputError("wrong_encoding", f"depth image encoding {msg.encoding!r}, expected one of "
                                         f"{list(DEPTH_ENCODINGS)}")
    if msg.encoding == "32FC1":
        depth = _pixels(msg, 1, np.dtype(np.float32), "depth")[:, :, 0].astype(np.float32)
        depth[~np.isfinite(depth) | (depth < 0)] = 0.0
        return depth
    mm = _pixels(msg, 1, np.dtype(np.uint16), "depth")[:, :, 0]
    return mm.astype(np.float32) * np.float32(0.001)


def image_to_segmentation(msg: Any) -> np.ndarray:
    """sensor_msgs/Image 32SC1 (object id per pixel, -1 none; simulator bags only) -> (H, W) int32."""
    if msg.encoding != SEGMENTATION_ENCODING:
        raise RosInputError("wrong_encoding", f"segmentation encoding {msg.encoding!r}, expected 32SC1")
    return _pixels(msg, 1, np.dtype(np.int32), "segmentation")[:, :, 0].astype(np.int32)


def camera_info_to_intrinsics(msg: Any) -> PinholeIntrinsics:
    """sensor_msgs/CameraInfo -> SCOUT intrinsics (K of the image as published; distortion must be zero or
    absent: rectified images)."""
    k = np.asarray(msg.k, dtype=float)
    if k.shape != (9,) or not np.isfinite(k).all():
        raise RosInputError("bad_camera_info", f"K has shape {k.shape} or is not finite")
    d = np.asarray(msg.d, dtype=float)
    if d.size and np.any(np.abs(d) > 1e-9):
        raise RosInputError("bad_camera_info", f"distortion {d.tolist()[:5]} is not zero: publish the rectified image "
                                          "(image_rect) and its camera info")
    try:
        return PinholeIntrinsics(width=int(msg.width), height=int(msg.height), fx=float(k[0]), fy=float(k[4]),
                                 cx=float(k[2]) + 0.5, cy=float(k[5]) + 0.5)
    except ValueError as exc:
        raise RosInputError("bad_camera_info", str(exc)) from exc


# -- poses ---------------------------------------------------------------------------------------------------------
def quat_to_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """3x3 rotation of a quaternion (normalised first; a zero quaternion is refused)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or n < 1e-9:
        raise RosInputError("bad_pose", f"quaternion ({x}, {y}, {z}, {w}) has no rotation")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a 3x3 rotation (Shepperd's method)."""
    tr = float(np.trace(R))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(R)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k]) * 2
    q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
    q[i] = 0.25 * s
    q[j] = (R[j, i] + R[i, j]) / s
    q[k] = (R[k, i] + R[i, k]) / s
    return q[0], q[1], q[2], q[3]


def transform_to_matrix(t: Any) -> np.ndarray:
    """geometry_msgs/Transform -> 4x4."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
    T[:3, 3] = (t.translation.x, t.translation.y, t.translation.z)
    if not np.isfinite(T).all():
        raise RosInputError("bad_pose", "transform is not finite")
    return T


def pose_to_matrix(p: Any) -> np.ndarray:
    """geometry_msgs/Pose -> 4x4."""
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
    T[:3, 3] = (p.position.x, p.position.y, p.position.z)
    if not np.isfinite(T).all():
        raise RosInputError("bad_pose", "pose is not finite")
    return T


def planar_pose(T: np.ndarray) -> tuple[float, float, float]:
    """(x_m, y_m, yaw_rad) of a 4x4 base pose."""
    return float(T[0, 3]), float(T[1, 3]), math.atan2(float(T[1, 0]), float(T[0, 0]))


def make_pose(T: np.ndarray) -> Any:
    """4x4 -> geometry_msgs/Pose."""
    t = types()
    qx, qy, qz, qw = matrix_to_quat(T[:3, :3])
    return t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=float(T[0, 3]), y=float(T[1, 3]),
                                                                           z=float(T[2, 3])),
                                       orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def goal_to_pose_stamped(goal: Goal, *, frame_id: str, stamp: float) -> Any:
    """A planner goal (x, y, yaw on the floor) -> geometry_msgs/PoseStamped for Nav2's ``goal_pose``."""
    c, s = math.cos(goal.yaw_rad), math.sin(goal.yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:2, 3] = (goal.x_m, goal.y_m)
    return types()["geometry_msgs/msg/PoseStamped"](header=make_header(stamp, frame_id), pose=make_pose(T))


# -- map -----------------------------------------------------------------------------------------------------------
def occupancy_grid_to_map(msg: Any) -> OccupancyMap:
    """nav_msgs/OccupancyGrid -> OccupancyMap (same cell layout: row-major from the lower-left origin); a rotated
    origin is refused (SCOUT's maps are axis-aligned)."""
    info = msg.info
    w, h = int(info.width), int(info.height)
    data = np.asarray(msg.data, dtype=np.int8)
    if w <= 0 or h <= 0 or data.size != w * h:
        raise RosInputError("size_mismatch", f"map of {w}x{h} cells carries {data.size} values")
    x, y, yaw = planar_pose(pose_to_matrix(info.origin))
    if abs(yaw) > 1e-6:
        raise RosInputError("bad_map", f"map origin is rotated by {yaw:.4f} rad; only axis-aligned maps are supported")
    grid = data.reshape(h, w).copy()
    grid[(grid < -1) | (grid > 100)] = -1
    # resolution is a float32 on the wire: its shortest decimal (0.05, not 0.05000000074505806)
    return OccupancyMap(resolution_m=float(str(np.float32(info.resolution))), origin_x_m=x, origin_y_m=y, grid=grid,
                        stamp_s=stamp_s(msg.header))


# -- scene graph out -----------------------------------------------------------------------------------------------
RELATION_COLOURS = {"on": (0.1, 0.6, 1.0), "inside": (1.0, 0.5, 0.0), "belong": (0.6, 0.2, 0.9),
                    "next_to": (0.5, 0.5, 0.5)}


def _marker(t: Any, header: Any, ns: str, marker_id: int, kind: int, *, action: int = 0, pose: Any = None,
            scale: tuple[float, float, float] = (1.0, 1.0, 1.0), rgba: tuple[float, float, float, float] = (1, 1, 1, 1),
            points: list[Any] | None = None, text: str = "") -> Any:
    return t["visualization_msgs/msg/Marker"](
        header=header, ns=ns, id=marker_id, type=kind, action=action, pose=pose or make_pose(np.eye(4)),
        scale=t["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
        color=t["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=t["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False, points=points or [],
        colors=[], texture_resource="", texture=t["sensor_msgs/msg/CompressedImage"](
            header=header, format="", data=np.zeros(0, np.uint8)), uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)


def graph_to_marker_array(graph: SceneGraph, *, frame_id: str, stamp: float) -> Any:
    """visualization_msgs/MarkerArray for RViz: a DELETEALL, then per node a CUBE (``scout_objects``, id = node id,
    colour from certainty) and a TEXT_VIEW_FACING ``label belief`` (``scout_labels``), and per relation type one
    LINE_LIST between node centres (``scout_relations``, ids in ``RELATION_COLOURS`` order)."""
    t = types()
    M = t["visualization_msgs/msg/Marker"]
    header = make_header(stamp, frame_id)
    markers = [_marker(t, header, "", 0, M.CUBE, action=M.DELETEALL)]
    centres: dict[int, np.ndarray] = {}
    label_index = {label: i for i, label in enumerate(graph.labels)}
    h_max = math.log(max(2, len(graph.labels)))
    for n in graph.nodes:
        centre = (n.box_min + n.box_max) / 2.0
        centres[n.node_id] = centre
        size = np.maximum(n.box_max - n.box_min, 0.01)
        T = np.eye(4)
        T[:3, 3] = centre
        certainty = 1.0 - min(1.0, n.entropy / h_max)
        markers.append(_marker(t, header, "scout_objects", n.node_id, M.CUBE, pose=make_pose(T),
                               scale=(float(size[0]), float(size[1]), float(size[2])),
                               rgba=(1.0 - certainty, certainty, 0.2, 0.5)))
        belief = float(n.belief[label_index[n.label]]) if n.label in label_index else float(np.max(n.belief))
        T[2, 3] = float(n.box_max[2]) + 0.08
        markers.append(_marker(t, header, "scout_labels", n.node_id, M.TEXT_VIEW_FACING, pose=make_pose(T),
                               scale=(0.0, 0.0, 0.08), text=f"{n.label} {belief:.2f}"))
    P = t["geometry_msgs/msg/Point"]
    for k, (relation, rgb) in enumerate(RELATION_COLOURS.items()):
        points = []
        for e in graph.edges:
            if e.relation == relation:
                for node_id in (e.source, e.target):
                    c = centres[node_id]
                    points.append(P(x=float(c[0]), y=float(c[1]), z=float(c[2])))
        if points:
            markers.append(_marker(t, header, "scout_relations", k, M.LINE_LIST, scale=(0.01, 0.0, 0.0),
                                   rgba=(*rgb, 0.9), points=points, text=relation))
    return t["visualization_msgs/msg/MarkerArray"](markers=markers)


def graph_to_json_string(graph: SceneGraph) -> Any:
    """std_msgs/String holding the graph as networkx node-link JSON (the same as a mission's ``graph.json``)."""
    from services.graph.export import scene_graph_to_node_link

    return types()["std_msgs/msg/String"](data=json.dumps(scene_graph_to_node_link(graph)))
