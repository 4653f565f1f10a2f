"""rmw_zenoh's wire conventions, as its design document specifies them (pure: strings and bytes, no Zenoh).

Source: ros2/rmw_zenoh ``docs/design.md`` (sections "Topic and Service name mapping to Zenoh key expressions",
"Graph Cache" and "Publishers"), and ``qos_to_keyexpr`` in ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``:

- a topic's key expression is ``<domain_id>/<fully_qualified_name>/<type_name>/<type_hash>``, the name without its
  leading slash (``0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...``);
- ``<type_name>`` is the DDS name (``std_msgs::msg::dds_::String_``), ``<type_hash>`` the REP-2016 ``RIHS01_<sha256>``
  hash of the type description (here computed by ``rosbags`` for the Jazzy type store);
- each publisher ``put`` carries a 33-byte attachment: int64 sequence number (little-endian), int64 source
  timestamp in ns since the epoch (little-endian), one byte with the GID length (16), the 16-byte GID;
- liveliness tokens: ``@ros2_lv/<domain_id>/<session_id>/<node_id>/<node_id>/NN/<enclave>/<namespace>/<node_name>``
  for a node and ``@ros2_lv/<domain_id>/<session_id>/<node_id>/<entity_id>/<MP|MS>/<enclave>/<namespace>/<node_name>/
  <qualified_name>/<type_name>/<type_hash>/<qos>`` for a publisher or subscription, names mangled (``/`` -> ``%``,
  an empty enclave or namespace is ``%``).
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass
from functools import cache

#: The hermetic admin space of rmw_zenoh's liveliness tokens.
LIVELINESS_PREFIX = "@ros2_lv"
#: Entity kinds in liveliness tokens.
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
GID_BYTES = 16
ATTACHMENT_BYTES = 8 + 8 + 1 + GID_BYTES

#: ROS 2 message types the bridge exchanges (``package/msg/Name``).
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
BRIDGE_TYPES = (IMAGE, CAMERA_INFO, TF_MESSAGE, POSE_STAMPED, OCCUPANCY_GRID, MARKER_ARRAY, STRING)


class RmwNameError(ValueError):
    """A ROS name or key expression that rmw_zenoh would not produce."""


def dds_type_name(ros_type: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs::msg::dds_::Image_`` (the DDS name rmw_zenoh puts in keys)."""
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise RmwNameError(f"not a ROS 2 type name (package/msg/Name): {ros_type!r}")
    package, kind, name = parts
    return f"{package}::{kind}::dds_::{name}_"


@cache
def type_hash(ros_type: str) -> str:
    """The REP-2016 ``RIHS01_...`` hash of a Jazzy message type (computed by rosbags from the type description)."""
    return _typestore().hash_rihs01(ros_type)


@cache
def _typestore():  # type: ignore[no-untyped-def]
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def qualified_name(namespace: str, topic: str) -> str:
    """Fully qualified ROS name of ``topic`` in ``namespace``: ``("/robot1", "camera/image")`` ->
    ``/robot1/camera/image``; an absolute topic (``/map``) ignores the namespace, ``~`` is not supported."""
    if not topic or topic.startswith("~") or "//" in topic or topic.endswith("/"):
        raise RmwNameError(f"unsupported ROS topic name {topic!r}")
    if any(c in topic for c in "*$?# "):
        raise RmwNameError(f"ROS topic name {topic!r} contains a character Zenoh keys do not allow")
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{topic}"


def topic_key(domain_id: int, fq_name: str, ros_type: str, hash_: str | None = None) -> str:
    """``<domain_id>/<name without leading slash>/<dds type>/<type hash>``; ``hash_="*"`` matches any hash."""
    if not 0 <= domain_id <= 232:
        raise RmwNameError(f"ROS_DOMAIN_ID must be within [0, 232], got {domain_id}")
    return f"{domain_id}/{fq_name.strip('/')}/{dds_type_name(ros_type)}/{hash_ or type_hash(ros_type)}"


@dataclass(frozen=True)
class ParsedKey:
    """The parts of a topic key expression."""

    domain_id: int
    fq_name: str
    dds_type: str
    type_hash: str


def parse_topic_key(key: str) -> ParsedKey:
    """Split a received topic key (the domain, the name with its leading slash, the DDS type, the hash)."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit():
        raise RmwNameError(f"not an rmw_zenoh topic key: {key!r}")
    return ParsedKey(int(parts[0]), "/" + "/".join(parts[1:-2]), parts[-2], parts[-1])


def mangle(name: str) -> str:
    """rmw_zenoh's mangling for liveliness tokens: every ``/`` becomes ``%``; an empty name is ``%``."""
    return name.replace("/", "%") if name else "%"


@dataclass(frozen=True)
class Qos:
    """The QoS fields a liveliness token encodes; defaults are rmw_zenoh's (reliable, volatile, keep last)."""

    depth: int = 10
    reliability: int = 0  # 0 = default; 1 RELIABLE, 2 BEST_EFFORT (rmw_qos_reliability_policy_e)
    durability: int = 0  # 0 = default; 1 TRANSIENT_LOCAL, 2 VOLATILE
    history: int = 0  # 0 = default; 1 KEEP_LAST, 2 KEEP_ALL


def qos_keyexpr(qos: Qos) -> str:
    """``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,
    <ns>`` with default values left empty, as ``qos_to_keyexpr`` writes it (depth 10: ``::,10:,:,:,,``)."""

    def opt(v: int) -> str:
        return str(v) if v else ""

    return f"{opt(qos.reliability)}:{opt(qos.durability)}:{opt(qos.history)},{qos.depth}:,:,:,,"


def node_token(domain_id: int, session_id: str, node_id: int, *, namespace: str, node_name: str,
               enclave: str = "") -> str:
    """Liveliness token of a ROS node."""
    return (f"{LIVELINESS_PREFIX}/{domain_id}/{session_id}/{node_id}/{node_id}/{NODE}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node_name}")


def entity_token(domain_id: int, session_id: str, node_id: int, entity_id: int, kind: str, *, namespace: str,
                 node_name: str, fq_name: str, ros_type: str, qos: Qos = Qos(), enclave: str = "") -> str:
    """Liveliness token of a publisher (``MP``) or subscription (``MS``) of ``ros_type`` on topic ``fq_name``."""
    if kind not in (PUBLISHER, SUBSCRIPTION):
        raise RmwNameError(f"entity kind must be MP or MS, got {kind!r}")
    return (f"{LIVELINESS_PREFIX}/{domain_id}/{session_id}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
            f"{mangle(namespace)}/{node_name}/{mangle(fq_name)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/"
            f"{qos_keyexpr(qos)}")


def gid_for(token: str) -> bytes:
    """A 16-byte publisher GID derived from its liveliness token (rmw_zenoh hashes the token with XXH3-128; any
    stable 16 bytes serve a receiver, which only compares GIDs)."""
    return hashlib.blake2b(token.encode(), digest_size=GID_BYTES).digest()


def encode_attachment(sequence_number: int, stamp_ns: int, gid: bytes) -> bytes:
    """The publisher attachment: int64 LE sequence number, int64 LE timestamp (ns), GID length byte, GID."""
    if len(gid) != GID_BYTES:
        raise ValueError(f"a GID has {GID_BYTES} bytes, got {len(gid)}")
    return struct.pack("<qqB", sequence_number, stamp_ns, GID_BYTES) + gid


@dataclass(frozen=True)
class Attachment:
    """A decoded publisher attachment."""

    sequence_number: int
    stamp_ns: int
    gid: bytes


def decode_attachment(data: bytes) -> Attachment:
    """Inverse of ``encode_attachment``; raises ValueError on any other layout."""
    if len(data) != ATTACHMENT_BYTES:
        raise ValueError(f"attachment has {len(data)} bytes, expected {ATTACHMENT_BYTES}")
    seq, stamp_ns, n = struct.unpack_from("<qqB", data)
    if n != GID_BYTES:
        raise ValueError(f"attachment GID length {n}, expected {GID_BYTES}")
    return Attachment(seq, stamp_ns, bytes(data[17:]))
