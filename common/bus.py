"""The SCOUT bus: Zenoh session configuration and a ``Node`` that gives each service typed, guarded pub/sub.

A ``Node`` owns one Zenoh session and closes it on exit (a session left open with callbacks hangs the process at
interpreter exit). It declares the service's liveliness token ``scout/<robot>/alive/<service>``, turns
SIGTERM/SIGINT into ``node.stopping``, and wraps every subscriber and queryable so that a payload that is too big
or fails to decode is logged with its key and reason, counted, and dropped: nothing raised by bad input or by a
handler ever escapes into Zenoh's threads.
"""

from __future__ import annotations

import json
import logging
import random
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, TypeVar

import zenoh

from common import keys as K
from common.limits import PayloadLimit as PayloadLimit
from common.limits import check_declared_shapes as check_declared_shapes
from common.limits import payload_limits as payload_limits
from common.log import kv
from common.messages import (
    ERROR_CODES,
    CommandReply,
    DecodeError,
    ErrorReply,
    Message,
    ServiceStats,
    decode,
    encode,
)

M = TypeVar("M", bound=Message)
log = logging.getLogger("scout.bus")

_ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


@dataclass(kw_only=True)
class BusConfig:
    """How a service joins the bus. Environment: ``SCOUT_BUS__<FIELD>`` (see ``common.config``)."""

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    robot: str = "robot0"
    namespace: str = ""  # Zenoh namespace: isolates test runs or fleets sharing a router
    multicast_scouting: bool = False
    shared_memory: bool = True
    lease_ms: int = 0  # liveliness lease; 0 keeps Zenoh's default
    open_timeout_s: float = 15.0  # how long to retry opening a client session while the router comes up
    tls_root_ca: str = ""
    tls_cert: str = ""
    tls_key: str = ""
    mtls: bool = False
    user: str = ""
    password: str = ""
    auth_dictionary_file: str = ""  # router side of user/password authentication
    access_control_file: str = ""  # router side: JSON/JSON5 file with Zenoh's access_control section
    extra: dict[str, Any] = field(default_factory=dict)  # raw Zenoh config keys, for what is not covered here
    # Fault injection for tests (a lossy link): drop this share of received messages on these keys, seeded.
    drop_rate: float = 0.0
    drop_keys: list[str] = field(default_factory=list)
    drop_seed: int = 0
    # What this node accepts, from the deployment's configuration (``payload_limits``): the camera's resolution
    # bounds frames and observation masks, the vocabulary bounds label lists and embeddings. The defaults are the
    # largest the services accept (the sim renders at most 4096x4096); set them to the real camera and vocabulary
    # (SCOUT_BUS__MAX_IMAGE_WIDTH=640 ...) and a bigger declared array is refused before it is copied.
    max_image_width: int = 4096
    max_image_height: int = 4096
    max_labels: int = 1024
    max_embedding_dim: int = 4096

    def __post_init__(self) -> None:
        K.full_key(self.robot, "x")  # validates the robot name
        for ep in [*self.listen, *self.connect]:
            proto, sep, addr = ep.partition("/")
            if not sep or proto not in _ENDPOINT_PROTOCOLS or not addr:
                raise ValueError(f"bad endpoint {ep!r}: expected PROTO/ADDRESS with PROTO in {_ENDPOINT_PROTOCOLS}")
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("tls_cert and tls_key must be given together")
        if bool(self.user) != bool(self.password):
            raise ValueError("user and password must be given together")
        if self.open_timeout_s < 0:
            raise ValueError("open_timeout_s must be >= 0")
        if not 0.0 <= self.drop_rate < 1.0:
            raise ValueError(f"drop_rate must be in [0, 1), got {self.drop_rate}")
        for name in ("max_image_width", "max_image_height", "max_labels", "max_embedding_dim"):
            if not 1 <= getattr(self, name) <= 1 << 16:
                raise ValueError(f"{name} must be within [1, 65536], got {getattr(self, name)}")
        unknown = [k for k in self.drop_keys if k not in K.KEYS]
        if unknown:
            raise ValueError(f"drop_keys {unknown} are not SCOUT keys")

    def zenoh_config(self) -> zenoh.Config:
        """The ``zenoh.Config`` this bus configuration stands for."""
        conf = zenoh.Config()

        def put(key: str, value: Any) -> None:
            conf.insert_json5(key, json.dumps(value))

        put("mode", self.mode)
        if self.listen:
            put("listen/endpoints", self.listen)
        if self.connect:
            put("connect/endpoints", self.connect)
        if self.namespace:
            put("namespace", self.namespace)
        put("scouting/multicast/enabled", self.multicast_scouting)
        put("transport/shared_memory/enabled", self.shared_memory)
        if self.lease_ms > 0:
            put("transport/link/tx/lease", self.lease_ms)
            put("transport/link/tx/keep_alive", 4)
        if self.tls_root_ca:
            put("transport/link/tls/root_ca_certificate", self.tls_root_ca)
        if self.tls_cert:
            side = "listen" if self.mode == "router" or self.listen else "connect"
            put(f"transport/link/tls/{side}_certificate", self.tls_cert)
            put(f"transport/link/tls/{side}_private_key", self.tls_key)
            if self.mode != "router" and self.listen and self.connect:
                put("transport/link/tls/connect_certificate", self.tls_cert)
                put("transport/link/tls/connect_private_key", self.tls_key)
        if self.mtls:
            put("transport/link/tls/enable_mtls", True)
        if self.user:
            put("transport/auth/usrpwd/user", self.user)
            put("transport/auth/usrpwd/password", self.password)
        if self.auth_dictionary_file:
            put("transport/auth/usrpwd/dictionary_file", self.auth_dictionary_file)
        if self.access_control_file:
            from common.config import read_file

            put("access_control", read_file(self.access_control_file))
        for key, value in self.extra.items():
            put(key, value)
        return conf


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (for a hub that must listen somewhere)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


class RequestError(Exception):
    """Raised by a queryable or command handler to answer with a structured error instead of a reply: ``code`` one
    of ``common.messages.ERROR_CODES``, ``field`` the request's offending field path (``""``: none)."""

    def __init__(self, code: str, reason: str, *, field: str = "") -> None:
        if code not in ERROR_CODES:
            raise ValueError(f"unknown error code {code!r}")
        super().__init__(reason)
        self.code, self.reason, self.field = code, reason, field


class ServiceStopped(BaseException):
    """A stop (SIGTERM/SIGINT) arrived before the service was serving: start-up is abandoned and the process exits 0
    (``common.service.service_main``). A BaseException, so that no ``except Exception`` in start-up code eats it."""


def open_session(bus: BusConfig, *, stop: threading.Event | None = None) -> zenoh.Session:
    """Open a Zenoh session, retrying a client's connection until ``open_timeout_s`` (the router may start later).

    ``stop`` set while retrying (the service got SIGTERM) ends the wait at once with ``ServiceStopped``: without it
    a client asked to stop kept waiting for the router for the whole timeout, then failed with exit code 1."""
    deadline = time.monotonic() + bus.open_timeout_s
    delay_s = 0.1
    while True:
        if stop is not None and stop.is_set():
            raise ServiceStopped("stopped while waiting for the router")
        try:
            return zenoh.open(bus.zenoh_config())
        except zenoh.ZError as exc:
            if bus.mode != "client" or time.monotonic() + delay_s > deadline:
                raise ConnectionError(
                    f"cannot open a Zenoh {bus.mode} session ({bus.connect or bus.listen}): {exc}"
                ) from exc
            log.info("router not reachable yet, retrying", extra=kv(connect=bus.connect, delay_s=delay_s))
            if stop is not None:
                stop.wait(delay_s)
            else:
                time.sleep(delay_s)
            delay_s = min(delay_s * 2, 2.0)


_PRIORITIES = {"interactive_high": zenoh.Priority.INTERACTIVE_HIGH, "data": zenoh.Priority.DATA}


def _qos(spec: K.KeySpec, *, block: bool | None = None) -> dict[str, Any]:
    """Zenoh put options of a key: its congestion control (``block`` overrides the key's) and priority."""
    blocking = spec.block if block is None else block
    return {"congestion_control": zenoh.CongestionControl.BLOCK if blocking else zenoh.CongestionControl.DROP,
            "priority": _PRIORITIES[spec.priority]}


def _payload_bytes(payload: zenoh.ZBytes) -> bytes:
    """The one copy of a received payload into Python memory (a function, so that tests can count the copies)."""
    return payload.to_bytes()


def error_of_reply(reply: zenoh.Reply) -> ErrorReply:
    """The ``ErrorReply`` of a Zenoh error reply; Zenoh's own errors (``Timeout``) and undecodable payloads become
    an ``unavailable`` one with the text as its reason."""
    raw = reply.err.payload.to_bytes() if reply.err is not None else b""
    try:
        return decode(ErrorReply, raw)
    except DecodeError:
        return ErrorReply(key="", code="unavailable", reason=raw[:200].decode("utf-8", "replace") or "error reply")


class Mailbox(Generic[M]):
    """A one-slot, newest-wins queue between a subscriber callback and a worker thread; counts overwritten items."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: M | None = None
        self.received = 0
        self.dropped = 0

    def put(self, item: M) -> None:
        with self._cond:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self.received += 1
            self._cond.notify_all()

    def get(self, timeout_s: float) -> M | None:
        """Take the newest item, waiting up to ``timeout_s``; None when nothing arrived."""
        with self._cond:
            if self._item is None:
                self._cond.wait(timeout_s)
            item, self._item = self._item, None
            return item


class TypedPublisher(Generic[M]):
    """Publisher of one message type on one key."""

    def __init__(self, node: Node, key: str, msg_type: type[M], pub: zenoh.Publisher) -> None:
        self._node, self.key, self.msg_type, self._pub = node, key, msg_type, pub

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.msg_type):
            raise TypeError(f"{self.key} carries {self.msg_type.__name__}, not {type(msg).__name__}")
        self._pub.put(encode(msg))
        self._node.count(f"tx.{self.key}")

    @property
    def has_subscribers(self) -> bool:
        # The stub types matching_status as bool; at run time it is a MatchingStatus (always truthy) with .matching.
        return bool(self._pub.matching_status.matching)  # type: ignore[attr-defined]


class Node:
    """A service on the bus. Use as ``with Node("graph", bus) as node: ...; node.spin()``."""

    def __init__(self, service: str, bus: BusConfig, *, handle_signals: bool = True) -> None:
        self.service = service
        self.bus = bus
        self.stopping = threading.Event()
        self.counters: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._handle_signals = handle_signals
        self._started = time.monotonic()
        self.log = logging.getLogger(f"scout.{service}")
        self._drop_rng = random.Random(bus.drop_seed)
        self.limits: dict[str, PayloadLimit] = payload_limits(
            image_width=bus.max_image_width, image_height=bus.max_image_height, labels=bus.max_labels,
            embedding_dim=bus.max_embedding_dim)

    def limit_payloads(self, *, image_width: int | None = None, image_height: int | None = None,
                       labels: int | None = None, embedding_dim: int | None = None) -> None:
        """Tighten what this node accepts to what the service's own configuration says (its camera, its
        vocabulary); an argument left out keeps the bus configuration's value. Applies to messages received from
        now on, subscriptions declared earlier included."""
        b = self.bus
        self.limits = payload_limits(
            image_width=min(image_width or b.max_image_width, b.max_image_width),
            image_height=min(image_height or b.max_image_height, b.max_image_height),
            labels=min(labels or b.max_labels, b.max_labels),
            embedding_dim=min(embedding_dim or b.max_embedding_dim, b.max_embedding_dim))

    # -- lifecycle ------------------------------------------------------------------------------------------------
    def __enter__(self) -> Node:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, self._on_signal)
        # A service's own stop ends a wait for the router (service_main exits 0 on ServiceStopped); a caller that
        # handles signals itself (the launcher) keeps the plain timeout and its ConnectionError.
        self._session = open_session(self.bus, stop=self.stopping if self._handle_signals else None)
        try:
            self._entities.append(self.session.liveliness().declare_token(K.alive_key(self.bus.robot, self.service)))
            self._entities.append(self.session.declare_queryable(K.diag_key(self.bus.robot, self.service),
                                                                 self._on_diag))
        except BaseException:
            self.close()  # __exit__ does not run when __enter__ raises: the session must not outlive this call
            raise
        self.log.info("service up", extra=kv(robot=self.bus.robot, mode=self.bus.mode, connect=self.bus.connect,
                                              listen=self.bus.listen, namespace=self.bus.namespace))

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        self.stopping.set()
        session, self._session = self._session, None
        if session is None:
            return
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except zenoh.ZError as exc:  # already gone with a closing session: nothing left to release
                self.log.debug("undeclare failed", extra=kv(error=str(exc)))
        self._entities.clear()
        session.close()
        self.log.info("service down", extra=kv(counters=dict(self.counters)))

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.log.info("signal received, stopping", extra=kv(signal=signal.Signals(signum).name))
        self.stopping.set()

    def spin(self, *, tick: Callable[[], None] | None = None, period_s: float = 0.1) -> None:
        """Block until stopped (SIGTERM/SIGINT or ``stopping.set()``), calling ``tick`` every ``period_s``."""
        while not self.stopping.wait(period_s):
            if tick is not None:
                self._guarded("tick", tick)

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError(f"{self.service}: bus session is not open")
        return self._session

    # -- helpers --------------------------------------------------------------------------------------------------
    def key(self, rel: str, robot: str | None = None) -> str:
        """``scout/<robot>/<rel>``: this node's robot, or ``robot`` (a teammate's keys, for a shared graph)."""
        return K.full_key(robot or self.bus.robot, rel)

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    def reject(self, key: str, reason: str) -> None:
        """Log and count one dropped message."""
        self.count(f"rejected.{key}")
        self.log.warning("message rejected", extra=kv(key=key, reason=reason))

    def _guarded(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        # The one place where any exception from service code is caught: it must never reach Zenoh's threads or
        # kill the service loop. It is logged with its traceback and counted, never swallowed silently.
        try:
            return fn(*args)
        except Exception:
            self.count(f"errors.{what}")
            self.log.exception("handler failed", extra=kv(where=what))
            return None

    def _receive(self, key: str, msg_type: type[M], payload: zenoh.ZBytes, max_bytes: int) -> M | None:
        """Check a received payload against the key's limits and decode it; None (rejected, logged) when it fails."""
        got = self._receive_or_error(key, msg_type, payload, max_bytes)
        return None if isinstance(got, ErrorReply) else got

    def _error(self, key: str, code: str, reason: str, field: str = "") -> ErrorReply:
        return ErrorReply(key=key, code=code, field=field, reason=reason[:1000], service=self.service,
                          stamp_s=time.time())

    def _receive_or_error(self, key: str, msg_type: type[M], payload: zenoh.ZBytes,
                          max_bytes: int) -> M | ErrorReply:
        """Check a received payload against the key's limits and decode it; the ``ErrorReply`` saying why (the
        rejection logged and counted) when it fails.

        Order matters for memory: the length is read from Zenoh's buffer before it is copied into Python
        (``len`` of a ``ZBytes`` copies nothing), and the declared array shapes and list lengths are read from the
        msgpack headers before the decoder allocates anything."""
        limit = self.limits.get(key)
        size = len(payload)
        self.count("rx_bytes", size)  # common.memory.RX_BYTES: drives the heap trimmer under unbroken traffic
        reason: str | None = None
        if size > max_bytes:
            reason = f"payload of {size} bytes exceeds the {max_bytes}-byte limit"
        elif limit is not None and size > limit.max_bytes:
            reason = f"payload of {size} bytes exceeds the {limit.max_bytes}-byte limit for {limit.source}"
        if reason is not None:
            self.reject(key, reason)
            return self._error(key, "too_large", reason)
        data = _payload_bytes(payload)
        if limit is not None:
            reason = check_declared_shapes(data, limit)
            if reason is not None:
                self.reject(key, reason)
                return self._error(key, "too_large", reason, field=reason.split(":", 1)[0])
        try:
            return decode(msg_type, data)
        except DecodeError as exc:
            self.reject(key, exc.reason)
            return self._error(key, exc.code, exc.reason, exc.field)

    def _answer(self, rel: str, handler: Callable[[Any], Message | None], request: Any) -> Message:
        """The handler's reply, or the ``ErrorReply`` that stands for it: ``RequestError`` raised by the handler
        (counted as a rejection), None (``unavailable``) or any other exception (``internal``, logged with its
        traceback and counted: it never reaches Zenoh's threads)."""
        try:
            reply = handler(request)
        except RequestError as exc:
            self.reject(rel, exc.reason)
            return self._error(rel, exc.code, exc.reason, exc.field)
        except Exception as exc:
            self.count(f"errors.query.{rel}")
            self.log.exception("handler failed", extra=kv(where=f"query.{rel}"))
            return self._error(rel, "internal", f"{self.service} failed answering {rel}: {type(exc).__name__}")
        if reply is None:
            return self._error(rel, "unavailable", f"{self.service} has no {rel} to answer with yet")
        return reply

    # -- pub/sub --------------------------------------------------------------------------------------------------
    def publisher(self, rel: str, *, block: bool | None = None, robot: str | None = None) -> TypedPublisher[Any]:
        """Typed publisher on ``scout/<robot>/<rel>`` (another robot's key with ``robot``) with the key's QoS
        (``KeySpec.block`` and ``priority``); ``block`` overrides the congestion control."""
        spec = K.KEYS[rel]
        pub = self.session.declare_publisher(self.key(rel, robot), **_qos(spec, block=block))
        self._entities.append(pub)
        return TypedPublisher(self, rel, spec.message, pub)

    def subscribe(self, rel: str, callback: Callable[[Any], None], *, robot: str | None = None) -> None:
        """Call ``callback(msg)`` on Zenoh's thread for every valid message on ``rel`` (keep it short); ``robot``:
        on that robot's key instead of this node's (a teammate's goals, a shared graph's inputs)."""
        spec = K.KEYS[rel]

        lossy = self.bus.drop_rate > 0 and rel in self.bus.drop_keys

        def on_sample(sample: zenoh.Sample) -> None:
            self.count(f"rx.{rel}")
            if lossy and self._drop_rng.random() < self.bus.drop_rate:
                self.count(f"fault_dropped.{rel}")
                return
            msg = self._receive(rel, spec.message, sample.payload, spec.max_bytes)
            if msg is not None:
                self._guarded(f"sub.{rel}", callback, msg)

        self._entities.append(self.session.declare_subscriber(self.key(rel, robot), on_sample))

    def subscribe_raw(self, rel_expr: str, callback: Callable[[str, bytes], None]) -> None:
        """Tap undecoded payloads on a robot-relative key expression (``**`` = everything): for recorders."""
        prefix = self.key("")

        def on_sample(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                key = str(sample.key_expr)
                self._guarded("raw", callback, key[len(prefix):] if key.startswith(prefix) else key,
                              sample.payload.to_bytes())

        self._entities.append(self.session.declare_subscriber(self.key(rel_expr), on_sample))

    def put_raw(self, rel: str, payload: bytes) -> None:
        """Publish already-encoded bytes on a robot-relative key (replay) with the key's priority; blocks rather than
        drop them."""
        spec = K.KEYS.get(rel)
        qos = _qos(spec, block=True) if spec is not None else {"congestion_control": zenoh.CongestionControl.BLOCK}
        self.session.put(self.key(rel), payload, **qos)
        self.count(f"tx.{rel}")

    def subscribe_latest(self, rel: str) -> Mailbox[Any]:
        """Subscribe into a newest-wins ``Mailbox`` for a worker thread; overwritten messages are counted."""
        box: Mailbox[Any] = Mailbox()

        def put(msg: Any) -> None:
            before = box.dropped
            box.put(msg)
            if box.dropped != before:
                self.count(f"dropped.{rel}")

        self.subscribe(rel, put)
        return box

    def queryable(self, rel: str, handler: Callable[[Any], Message | None], *, robot: str | None = None) -> None:
        """Answer queries on ``rel`` (on ``robot``'s key when given); ``handler(request_or_None)`` returns the reply
        message, None if unavailable, or raises ``RequestError``. Every error is answered with an ``ErrorReply`` as
        the error reply's payload: an undecodable or oversized request (its code, field and reason),
        ``unavailable``, ``rejected``, ``internal``."""
        spec = K.KEYS[rel]

        def on_query(query: zenoh.Query) -> None:
            self.count(f"query.{rel}")
            request = None
            if spec.request is not None:
                payload = query.payload if query.payload is not None else zenoh.ZBytes(b"")
                request = self._receive_or_error(rel, spec.request, payload, spec.max_bytes)
                if isinstance(request, ErrorReply):
                    query.reply_err(encode(request))
                    return
            reply = self._answer(rel, handler, request)
            if isinstance(reply, ErrorReply):
                query.reply_err(encode(reply))
            else:
                query.reply(query.key_expr, encode(reply))

        self._entities.append(self.session.declare_queryable(self.key(rel, robot), on_query))

    def command(self, rel: str, handler: Callable[[Any], CommandReply]) -> None:
        """Take commands on a command key (``KeySpec.answers``) both ways, and answer every one of them with a
        ``CommandReply``: a query carrying the command gets it as its reply; a put gets it published on
        ``<rel>_reply``. A command that does not decode is rejected without calling ``handler``; ``handler``
        returns the reply (accepted or not) or raises ``RequestError``."""
        spec = K.KEYS[rel]
        if spec.answers is not CommandReply:
            raise ValueError(f"{rel} is not a command key")
        reply_pub = self.publisher(K.reply_key(rel))

        def answer(payload: zenoh.ZBytes) -> CommandReply:
            cmd = self._receive_or_error(rel, spec.message, payload, spec.max_bytes)
            if isinstance(cmd, ErrorReply):
                return CommandReply(mission_id="", command="", accepted=False, code=cmd.code, field=cmd.field,
                                    reason=cmd.reason, stamp_s=cmd.stamp_s)
            reply = self._answer(rel, handler, cmd)
            if isinstance(reply, ErrorReply):
                return CommandReply(mission_id=getattr(cmd, "mission_id", ""), command=getattr(cmd, "command", ""),
                                    accepted=False, code=reply.code, field=reply.field, reason=reply.reason,
                                    stamp_s=reply.stamp_s)
            if not isinstance(reply, CommandReply):
                raise TypeError(f"{rel}: the handler returned {type(reply).__name__}, not CommandReply")
            return reply

        def on_sample(sample: zenoh.Sample) -> None:
            self.count(f"rx.{rel}")
            reply = self._guarded(f"sub.{rel}", answer, sample.payload)
            if reply is not None:
                reply_pub.put(reply)

        def on_query(query: zenoh.Query) -> None:
            self.count(f"query.{rel}")
            payload = query.payload if query.payload is not None else zenoh.ZBytes(b"")
            reply = self._guarded(f"query.{rel}", answer, payload)
            if reply is None:
                query.reply_err(encode(self._error(rel, "internal", f"{self.service} failed answering {rel}")))
            else:
                query.reply(query.key_expr, encode(reply))

        self._entities.append(self.session.declare_subscriber(self.key(rel), on_sample))
        self._entities.append(self.session.declare_queryable(self.key(rel), on_query))

    def get(self, rel: str, *, timeout_s: float, request: Message | None = None, robot: str | None = None) -> Any:
        """Query ``rel`` (``robot``'s key when given) and return the first valid reply, or None (logged) on timeout,
        error or no queryable."""
        reply = self.query(rel, timeout_s=timeout_s, request=request, robot=robot)
        return None if isinstance(reply, ErrorReply) else reply

    def query(self, rel: str, *, timeout_s: float, request: Message | None = None, robot: str | None = None) -> Any:
        """Query ``rel``: the first valid reply, else the service's ``ErrorReply`` when it answered with one (logged),
        else None (timeout, no queryable)."""
        spec = K.KEYS[rel]
        error: ErrorReply | None = None
        payload = encode(request) if request is not None else None
        deadline = time.monotonic() + timeout_s
        while True:
            answered = False
            remaining = max(0.05, deadline - time.monotonic())
            for reply in self.session.get(self.key(rel, robot), payload=payload, timeout=remaining):
                answered = True
                if reply.ok is None:
                    err = error_of_reply(reply)
                    self.log.info("query got an error reply", extra=kv(key=rel, code=err.code, field=err.field,
                                                                       error=err.reason, service=err.service))
                    if err.key:  # the service's own ErrorReply (not Zenoh's "Timeout")
                        error = err
                    continue
                msg = self._receive(rel, spec.message, reply.ok.payload, spec.max_bytes)
                if msg is not None:
                    return msg
            # No replier at all: a session that has just joined may not know the route yet, so retry until the
            # deadline. A replier that answered with an error is final.
            if answered or time.monotonic() + 0.1 >= deadline or self.stopping.is_set():
                break
            time.sleep(0.1)
        if error is not None:
            return error
        self.log.info("query returned nothing", extra=kv(key=rel, timeout_s=timeout_s))
        return None

    # -- liveliness -----------------------------------------------------------------------------------------------
    def declare_alive_for(self, robot: str) -> None:
        """Also declare this service's liveliness token under another robot (a graph shared by a team serves each
        robot's planner, which watches its own robot's tokens)."""
        self._entities.append(self.session.liveliness().declare_token(K.alive_key(robot, self.service)))

    def alive_services(self, *, timeout_s: float = 1.0) -> set[str]:
        """Services whose liveliness token is present now."""
        prefix = K.alive_key(self.bus.robot, "")
        found: set[str] = set()
        for reply in self.session.liveliness().get(K.alive_key(self.bus.robot, "*"), timeout=timeout_s):
            if reply.ok is not None:
                found.add(str(reply.ok.key_expr)[len(prefix):])
        return found

    def watch_alive(self, callback: Callable[[str, bool], None]) -> None:
        """Call ``callback(service, alive)`` when a token appears or disappears (present ones are reported first)."""
        prefix = K.alive_key(self.bus.robot, "")

        def on_sample(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)[len(prefix):]
            self._guarded("liveliness", callback, name, sample.kind == zenoh.SampleKind.PUT)

        self._entities.append(
            self.session.liveliness().declare_subscriber(K.alive_key(self.bus.robot, "*"), on_sample, history=True)
        )

    def wait_for_services(self, services: Iterable[str], *, timeout_s: float) -> set[str]:
        """Wait until every named service is alive; returns the ones still missing at the deadline."""
        wanted = set(services)
        deadline = time.monotonic() + timeout_s
        while True:
            missing = wanted - self.alive_services(timeout_s=0.5)
            if not missing or time.monotonic() >= deadline or self.stopping.is_set():
                return missing
            self.stopping.wait(0.1)

    def stats(self) -> ServiceStats:
        with self._lock:
            counters = dict(self.counters)
        return ServiceStats(service=self.service, uptime_s=time.monotonic() - self._started, counters=counters)

    def _on_diag(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, encode(self.stats()))

    def get_stats(self, service: str, *, timeout_s: float = 2.0) -> ServiceStats | None:
        """Counters of another service (None when it does not answer in time)."""
        for reply in self.session.get(K.diag_key(self.bus.robot, service), timeout=timeout_s):
            if reply.ok is not None:
                try:
                    return decode(ServiceStats, reply.ok.payload.to_bytes())
                except DecodeError as exc:
                    self.reject(f"diag/{service}", exc.reason)
        return None
