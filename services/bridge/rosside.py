"""The bridge's ROS 2 endpoints on Zenoh, as rmw_zenoh declares them (thin: the key and token strings are
``services.bridge.rmw``'s).

``RosEndpoint`` owns the node's liveliness token and, per publisher or subscription, the entity's token, so that
``ros2 node list`` / ``ros2 topic list`` on the robot would show the bridge (not checked here: no ROS 2 installation).
Subscriptions match any type hash (``*``) and refuse, counted, a payload whose key names another hash than the Jazzy
one; publishers put CDR with rmw_zenoh's 33-byte attachment.
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Callable
from typing import Any

import zenoh
import zenoh.ext as zenoh_ext

from common.log import kv
from services.bridge import convert, rmw

log = logging.getLogger("scout.bridge")


class RosPublisher:
    """One ROS publisher: CDR payloads with the sequence/timestamp/GID attachment."""

    def __init__(self, session: zenoh.Session, key: str, gid: bytes, *, transient_local: bool) -> None:
        self.key, self.gid = key, gid
        self._seq = itertools.count(1)
        if transient_local:  # late joiners (RViz, a restarted Nav2) get the last sample, as with rmw_zenoh's cache
            self._pub: Any = zenoh_ext.declare_advanced_publisher(
                session, key, cache=zenoh_ext.CacheConfig(1), publisher_detection=True)
        else:
            self._pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        self.sent = 0

    def put_msg(self, msg: Any) -> None:
        """Serialise a rosbags message and publish it."""
        self._pub.put(convert.serialize(msg),
                      attachment=rmw.encode_attachment(next(self._seq), time.time_ns(), self.gid))
        self.sent += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


class RosEndpoint:
    """A ROS node on a Zenoh session: its token, its publishers and subscriptions (with theirs)."""

    def __init__(self, session: zenoh.Session, *, domain_id: int, namespace: str, node_name: str,
                 on_reject: Callable[[str, str, str], None] | None = None) -> None:
        self.session, self.domain_id = session, domain_id
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.node_name = node_name
        self.on_reject = on_reject or self._log_reject
        self.session_id = str(session.info.zid())
        self.node_id = 0
        self._entity_ids = itertools.count(1)
        self._entities: list[Any] = []
        token = rmw.node_token(domain_id, self.session_id, self.node_id, namespace=self.namespace,
                               node_name=node_name)
        self._entities.append(session.liveliness().declare_token(token))
        self.tokens = [token]

    @staticmethod
    def _log_reject(topic: str, reason: str, detail: str) -> None:
        log.warning("ROS input rejected", extra=kv(topic=topic, reason=reason, detail=detail))

    def _token(self, kind: str, fq_name: str, ros_type: str, qos: rmw.Qos) -> str:
        token = rmw.entity_token(self.domain_id, self.session_id, self.node_id, next(self._entity_ids), kind,
                                 namespace=self.namespace, node_name=self.node_name, fq_name=fq_name,
                                 ros_type=ros_type, qos=qos)
        self._entities.append(self.session.liveliness().declare_token(token))
        self.tokens.append(token)
        return token

    def publisher(self, fq_name: str, ros_type: str, *, transient_local: bool = False) -> RosPublisher:
        """Declare a publisher of ``ros_type`` on ``fq_name`` (and its ``MP`` token)."""
        qos = rmw.Qos(durability=1 if transient_local else 0)
        token = self._token(rmw.PUBLISHER, fq_name, ros_type, qos)
        pub = RosPublisher(self.session, rmw.topic_key(self.domain_id, fq_name, ros_type), rmw.gid_for(token),
                           transient_local=transient_local)
        self._entities.append(pub)
        return pub

    def subscribe(self, fq_name: str, ros_type: str, callback: Callable[[bytes], None], *,
                  transient_local: bool = False) -> None:
        """Call ``callback(cdr_bytes)`` for every sample on ``fq_name``; a foreign type hash is refused."""
        self._token(rmw.SUBSCRIPTION, fq_name, ros_type, rmw.Qos(durability=1 if transient_local else 0))
        want = rmw.type_hash(ros_type)

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind != zenoh.SampleKind.PUT:
                return
            got = str(sample.key_expr).rsplit("/", 1)[-1]
            if got != want:
                self.on_reject(fq_name, "type_hash_mismatch",
                               f"{ros_type}: key names {got}, this bridge reads the Jazzy definition {want}")
                return
            callback(sample.payload.to_bytes())

        key = rmw.topic_key(self.domain_id, fq_name, ros_type, "*")
        if transient_local:  # a map_server publishes /map once, TRANSIENT_LOCAL: ask the publishers' caches
            sub: Any = zenoh_ext.declare_advanced_subscriber(
                self.session, key, on_sample, history=zenoh_ext.HistoryConfig(detect_late_publishers=True))
        else:
            sub = self.session.declare_subscriber(key, on_sample)
        self._entities.append(sub)

    def close(self) -> None:
        """Undeclare everything (tokens last, so that the graph sees the node leave after its endpoints)."""
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare failed", extra=kv(error=str(exc)))
        self._entities.clear()
