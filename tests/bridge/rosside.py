"""The ROS 2 side, emulated for tests: messages built with rosbags' own classes and CDR encoder (never the bridge's
converters), keys written out as rmw_zenoh's design document shows them."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types

#: RIHS01 hashes as ROS 2 Jazzy reports them: String from rmw_zenoh's docs/design.md, Image from `ros2 topic info -v`
#: output on Jazzy; the rest as rosbags computes them (its String and Image hashes match those two).
HASHES = {
    "std_msgs/msg/String": "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "sensor_msgs/msg/Image": "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47",
}
DDS = {"std_msgs/msg/String": "std_msgs::msg::dds_::String_", "sensor_msgs/msg/Image": "sensor_msgs::msg::dds_::Image_",
       "sensor_msgs/msg/CameraInfo": "sensor_msgs::msg::dds_::CameraInfo_",
       "tf2_msgs/msg/TFMessage": "tf2_msgs::msg::dds_::TFMessage_",
       "geometry_msgs/msg/PoseStamped": "geometry_msgs::msg::dds_::PoseStamped_",
       "nav_msgs/msg/OccupancyGrid": "nav_msgs::msg::dds_::OccupancyGrid_",
       "visualization_msgs/msg/MarkerArray": "visualization_msgs::msg::dds_::MarkerArray_"}


def key(domain: int, fq_topic: str, ros_type: str) -> str:
    """``<domain>/<topic>/<dds type>/<hash>`` (design.md)."""
    h = HASHES.get(ros_type) or TS.hash_rihs01(ros_type)
    return f"{domain}/{fq_topic.strip('/')}/{DDS[ros_type]}/{h}"


def attachment(seq: int, stamp_ns: int) -> bytes:
    """rmw_zenoh's publisher attachment (design.md, "Publishers")."""
    return struct.pack("<qqB", seq, stamp_ns, 16) + bytes(range(16))


def header(stamp_s: float, frame_id: str) -> Any:
    sec = math.floor(stamp_s)
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((stamp_s - sec) * 1e9))
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def image(stamp_s: float, frame_id: str, pixels: np.ndarray, encoding: str) -> Any:
    arr = np.ascontiguousarray(pixels)
    h, w = arr.shape[:2]
    return T["sensor_msgs/msg/Image"](header=header(stamp_s, frame_id), height=h, width=w, encoding=encoding,
                                      is_bigendian=0, step=arr.nbytes // h,
                                      data=np.frombuffer(arr.tobytes(), np.uint8))


def camera_info(stamp_s: float, frame_id: str, *, width: int, height: int, fx: float, fy: float, cx: float,
                cy: float) -> Any:
    """CameraInfo with ROS's pixel-centre convention: pass ROS cx, cy (SCOUT's minus 0.5)."""
    k = np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], float)
    p = np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], float)
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(stamp_s, frame_id), height=height, width=width, distortion_model="plumb_bob",
        d=np.zeros(5), k=k, r=np.eye(3).ravel(), p=p, binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def quat(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (written here independently of the bridge's)."""
    w = math.sqrt(max(0.0, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + R[0, 0] - R[1, 1] - R[2, 2])) / 2, R[2, 1] - R[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] + R[1, 1] - R[2, 2])) / 2, R[0, 2] - R[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - R[0, 0] - R[1, 1] + R[2, 2])) / 2, R[1, 0] - R[0, 1])
    return x, y, z, w


def transform(stamp_s: float, parent: str, child: str, M: np.ndarray) -> Any:
    x, y, z, w = quat(M[:3, :3])
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(stamp_s, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(M[0, 3]), y=float(M[1, 3]), z=float(M[2, 3])),
            rotation=T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)))


def tf_message(*transforms: Any) -> Any:
    return T["tf2_msgs/msg/TFMessage"](transforms=list(transforms))


def base_matrix(x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    M = np.eye(4)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    M[:2, :2] = [[c, -s], [s, c]]
    M[:2, 3] = (x_m, y_m)
    return M


def cdr(msg: Any) -> bytes:
    return bytes(TS.serialize_cdr(msg, msg.__msgtype__))


def frame_messages(frame: Any, *, stamp_s: float, T_world_base: np.ndarray, depth_encoding: str = "16UC1",
                   camera_frame: str = "camera_color_optical_frame") -> dict[str, Any]:
    """A SCOUT ``Frame`` (simulator render) as the ROS messages a robot publishes: colour, depth, camera info, TF
    (map -> base_link dynamic, base_link -> camera static) and, for the simulated backend, segmentation."""
    intr = frame.intrinsics
    depth = frame.depth
    if depth_encoding == "16UC1":
        depth_px: np.ndarray = np.round(depth * 1000.0).astype(np.uint16)
    else:
        depth_px = depth.astype(np.float32)
    T_base_cam = np.linalg.inv(T_world_base) @ frame.T_world_cam
    out = {
        "colour": image(stamp_s, camera_frame, frame.rgb, "rgb8"),
        "depth": image(stamp_s, camera_frame, depth_px, depth_encoding),
        "camera_info": camera_info(stamp_s, camera_frame, width=intr.width, height=intr.height, fx=intr.fx,
                                   fy=intr.fy, cx=intr.cx - 0.5, cy=intr.cy - 0.5),
        "tf": tf_message(transform(stamp_s, "map", "base_link", T_world_base)),
        "tf_static": tf_message(transform(stamp_s, "base_link", camera_frame, T_base_cam)),
    }
    if frame.segmentation is not None:
        out["segmentation"] = image(stamp_s, camera_frame, frame.segmentation.astype(np.int32), "32SC1")
    return out
