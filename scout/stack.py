"""The running system as the launcher sees it: a hub session, the four service processes, and one mission.

``Stack`` either starts every service on this machine (the launcher's own session is the router they connect to,
over loopback, multicast scouting off), starts them as clients of a router that already runs (``router=...``: a
``deploy/router.py`` or zenohd process that several robots share, each under its own ``robot`` name), or joins
services that already run elsewhere (``connect=...``, as under ``docker compose up``). ``run_mission`` starts a
mission on the planner and follows its status stream.

The services it starts keep their state (for a restart after a crash) in a folder of this run only
(``scout.runstate``): fresh every time, removed on exit unless ``keep_state``, seeded from a kept folder only when
``resume_from`` names one. A service that exits with a configuration error (code 2) ends the stack:
``Stack.poll`` raises ``ServiceConfigError`` with the service's own error line.
"""

from __future__ import annotations

import logging
import os
import queue
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from common import keys as K
from common.bus import BusConfig, Node, free_port
from common.config import load_config
from common.log import kv
from common.messages import CommandReply, MissionCommand, MissionStatus, SceneGraph
from scout import runstate
from scout.launcher import ServiceSpec, Supervisor

log = logging.getLogger("scout.stack")

#: Where a stack that starts its own hub writes the hub's endpoint, in its output folder (one line).
ENDPOINT_FILE = "endpoint.txt"

_SERVICES_DIR = Path(__file__).resolve().parents[1] / "services"
#: Graph parameters fitted for the simulated sensor on training scenes (the file says how).
SIMULATED_GRAPH_PROFILE = _SERVICES_DIR / "graph" / "profiles" / "simulated.yaml"
#: Planner parameters for the simulated sensor: the paper's coverage range (the file says why).
SIMULATED_PLANNER_PROFILE = _SERVICES_DIR / "planner" / "profiles" / "simulated.yaml"


def perception_profiles(perception: str, *, env: Mapping[str, str] | None = None) -> dict[str, dict[str, str]]:
    """Per service, the ``SCOUT_CONFIG`` of the parameters fitted for this perception backend: the graph's and the
    planner's profile for ``simulated``, none otherwise (their defaults are fitted for ``embedded``) and none when
    ``env`` (default: this process's environment) names a ``SCOUT_CONFIG`` of its own, which every service takes."""
    if perception != "simulated" or (os.environ if env is None else env).get("SCOUT_CONFIG"):
        return {}
    return {"graph": {"SCOUT_CONFIG": str(SIMULATED_GRAPH_PROFILE)},
            "planner": {"SCOUT_CONFIG": str(SIMULATED_PLANNER_PROFILE)}}


def bus_limits_env(scenario_path: Path, sim_env: dict[str, str] | None = None) -> dict[str, str]:
    """The services' image payload limits from the camera (``BusConfig.max_image_*``): the scene's, or the sim's
    ``SCOUT_WIDTH``/``SCOUT_HEIGHT`` when given larger; a frame larger than that is refused from its header, before
    anything is copied or decoded."""
    from services.sim.scenario import load_scenario

    cam = load_scenario(str(scenario_path), validate=False).camera
    sim_env = sim_env or {}
    width = max(cam.width, int(sim_env.get("SCOUT_WIDTH", 0) or 0))
    height = max(cam.height, int(sim_env.get("SCOUT_HEIGHT", 0) or 0))
    return {"SCOUT_BUS__MAX_IMAGE_WIDTH": str(width), "SCOUT_BUS__MAX_IMAGE_HEIGHT": str(height)}


@dataclass(kw_only=True)
class LauncherConfig:
    """The launcher's own bus settings when it joins running services (``SCOUT_BUS__*`` apply)."""

    bus: BusConfig = field(default_factory=BusConfig)


@dataclass(kw_only=True)
class StackOptions:
    """What to start: the scenario, the perception backend, and where the bus lives."""

    scenario_path: Path
    vocabulary: list[str]
    perception: str = "embedded"
    seed: int = 0
    robot: str = "robot0"
    namespace: str = ""
    port: int = 0  # 0 = pick a free port on 127.0.0.1
    connect: str = ""  # join running services at this endpoint instead of starting them
    # Start the services, but as clients of the router at this endpoint (shared with other robots) instead of a hub
    # of the launcher's own; the launcher is a client there too. Excludes ``connect``; ``port`` is then unused.
    router: str = ""
    out_dir: Path = Path("out")
    log_level: str = "INFO"
    publish_segmentation: bool = False
    services: tuple[str, ...] = K.SERVICES
    extra_env: dict[str, dict[str, str]] = field(default_factory=dict)  # per-service environment additions
    scene_name: str = ""  # recorded with the state, so that a resume can refuse another scene's; default: file stem
    # Service state: None = a new folder under <out_dir>/state/ for this run only (see scout.runstate); a path =
    # the caller's folder, used as it is and never removed.
    state_dir: Path | None = None
    keep_state: bool = False  # keep this run's state folder on exit (for a later resume_from)
    resume_from: Path | None = None  # a kept state folder to start from (its graph and sim state are copied)

    def __post_init__(self) -> None:
        if self.perception not in ("embedded", "simulated", "openvocab"):
            raise ValueError(f"perception must be embedded, simulated or openvocab, got {self.perception!r}")
        if self.connect and self.router:
            raise ValueError("connect (join running services) and router (start services on a running router) "
                             "exclude each other")
        if not self.scene_name:
            self.scene_name = Path(self.scenario_path).stem


class ServiceConfigError(RuntimeError):
    """A service exited with code 2 (bad configuration or input file): final, it was not restarted."""

    def __init__(self, errors: dict[str, str], *, log_dir: Path) -> None:
        self.errors = dict(errors)
        self.log_dir = log_dir
        lines = "; ".join(f"{line or f'{name} exited with code 2'}" for name, line in sorted(errors.items()))
        super().__init__(f"configuration error, not restarted: {lines} (logs in {log_dir})")


class Stack:
    """Context manager: start (or join) the services, wait until they are alive, stop them on exit."""

    def __init__(self, opts: StackOptions, *, on_event: Callable[[str], None] | None = None,
                 handle_signals: bool = True, stop_timeout_s: float = 8.0) -> None:
        """``handle_signals=False``: the caller handles SIGINT/SIGTERM (``scout.interrupts``) and sets
        ``node.stopping`` itself. ``stop_timeout_s``: how long services get to exit on SIGTERM at the end before
        they are killed (the caller may shorten it, e.g. after an interrupt)."""
        self.opts = opts
        self.on_event = on_event or (lambda msg: log.info(msg))
        self.supervisor: Supervisor | None = None
        self.node: Node | None = None
        self.handle_signals = handle_signals
        self.stop_timeout_s = stop_timeout_s
        self.state_dir: Path | None = None  # the services' state folder of this run (None when joining)
        self.endpoint = opts.connect  # the hub this launcher talks to (its own listener when it starts one)
        self._owns_state_dir = False

    def _service_specs(self, endpoint: str, state_dir: Path) -> list[ServiceSpec]:
        o = self.opts
        bus_env = {
            **bus_limits_env(o.scenario_path, o.extra_env.get("sim")),
            # Client mode, as in compose: every service talks only through the launcher's hub on loopback and
            # listens on no socket of its own (peers listened on every interface at a random port and meshed over
            # the host's external address).
            "SCOUT_BUS__MODE": "client",
            "SCOUT_BUS__CONNECT": endpoint,
            "SCOUT_BUS__ROBOT": o.robot,
            "SCOUT_BUS__NAMESPACE": o.namespace,
            "SCOUT_LOG_LEVEL": o.log_level,
            # Four services share a few cores: BLAS thread pools per process only contend (measured ~15 ms per
            # small matrix product in the graph service with the default pool on 2 cores).
            "OPENBLAS_NUM_THREADS": "1",
        }
        segmentation = o.publish_segmentation or o.perception == "simulated"
        per_service = {
            "sim": {"SCOUT_SCENARIO": str(o.scenario_path), "SCOUT_SEED": str(o.seed),
                    "SCOUT_PUBLISH_SEGMENTATION": "true" if segmentation else "false",
                    "SCOUT_STATE_DIR": str((state_dir / "sim").resolve())},
            "perception": {"SCOUT_BACKEND": o.perception, "SCOUT_VOCABULARY": ",".join(o.vocabulary),
                           "SCOUT_SEED": str(o.seed)},
            "graph": {"SCOUT_STATE_DIR": str((state_dir / "graph").resolve())},
            "planner": {"SCOUT_STATE_DIR": str((state_dir / "planner").resolve())},
        }
        return [
            ServiceSpec(name=name, module=f"services.{name}",
                        env={**bus_env, **per_service.get(name, {}), **o.extra_env.get(name, {})})
            for name in o.services
        ]

    def __enter__(self) -> Stack:
        o = self.opts
        o.out_dir.mkdir(parents=True, exist_ok=True)
        if o.connect or o.router:
            # Joining a deployed system or router: credentials and certificates come from SCOUT_BUS__* like any
            # service's.
            bus = load_config(LauncherConfig, overrides={"bus": {"mode": "client", "connect": [o.connect or o.router],
                                                                 "robot": o.robot, "namespace": o.namespace}}).bus
        else:
            endpoint = f"tcp/127.0.0.1:{o.port or free_port()}"
            bus = BusConfig(mode="router", listen=[endpoint], robot=o.robot, namespace=o.namespace)
        self.node = Node("launcher", bus, handle_signals=self.handle_signals)
        self.node.open()
        if not o.connect:
            ns = f" --namespace {o.namespace}" if o.namespace else ""
            if o.router:
                self.endpoint = o.router
                self.on_event(f"services of {o.robot} join the router at {self.endpoint} "
                              f"(other tools: --connect {self.endpoint} --robot {o.robot}{ns})")
            else:
                self.endpoint = bus.listen[0]
                self.on_event(f"hub listening on {self.endpoint} (other tools: --connect {self.endpoint}{ns})")
            (o.out_dir / ENDPOINT_FILE).write_text(self.endpoint + "\n")
            try:
                self.state_dir = self._prepare_state_dir()
                self.supervisor = Supervisor(self._service_specs(self.endpoint, self.state_dir),
                                             log_dir=o.out_dir / "logs", on_event=self.on_event)
                self.supervisor.start()
            except BaseException:
                self.__exit__()  # __exit__ is not called when __enter__ raises: release the session and folder
                raise
        return self

    def _prepare_state_dir(self) -> Path:
        o = self.opts
        if o.state_dir is not None:
            state_dir = o.state_dir
        else:
            state_dir = runstate.new_state_dir(o.out_dir, scene=o.scene_name)
            self._owns_state_dir = True
        state_dir.mkdir(parents=True, exist_ok=True)
        if o.resume_from is not None:
            runstate.copy_resumed(o.resume_from, state_dir)
        runstate.write_meta(state_dir, runstate.RunMeta(
            scene=o.scene_name, perception=o.perception, seed=o.seed, created=time.strftime("%Y-%m-%dT%H:%M:%S"),
            run_id=state_dir.name, resumed_from=str(o.resume_from or "")))
        return state_dir

    def __exit__(self, *exc: object) -> None:
        try:
            if self.supervisor is not None:
                codes = self.supervisor.stop(timeout_s=self.stop_timeout_s)
                log.info("services stopped", extra=kv(exit_codes=codes))
        finally:
            if self.node is not None:
                self.node.close()
            if self.state_dir is not None and self._owns_state_dir and not self.opts.keep_state:
                runstate.remove_state_dir(self.state_dir)

    def poll(self) -> None:
        """Restart crashed services (per the supervisor's policy); raises ``ServiceConfigError`` when one exited
        with a configuration error, which no restart can fix."""
        if self.supervisor is not None:
            self.supervisor.poll()
            if self.supervisor.config_errors:
                raise ServiceConfigError(self.supervisor.config_errors, log_dir=self.supervisor.log_dir)

    def wait_ready(self, *, timeout_s: float) -> set[str]:
        """Wait for every service's liveliness token; returns the missing ones at the deadline."""
        assert self.node is not None
        deadline = time.monotonic() + timeout_s
        missing = set(self.opts.services)
        while missing and time.monotonic() < deadline and not self.node.stopping.is_set():
            self.poll()
            missing = set(self.opts.services) - self.node.alive_services(timeout_s=0.5)
        return missing


@dataclass
class MissionRecord:
    """What the launcher saw of one mission: the status stream and the graph as it stood at each step."""

    mission_id: str
    statuses: list[MissionStatus] = field(default_factory=list)
    graphs: list[SceneGraph | None] = field(default_factory=list)  # graphs[i]: latest graph/update at statuses[i]
    rejected: CommandReply | None = None  # the planner's reply when it refused the start command

    @property
    def finished(self) -> bool:
        return bool(self.statuses) and self.statuses[-1].done


def run_mission(
    stack: Stack,
    *,
    method: str,
    max_observations: int,
    seed: int,
    idle_timeout_s: float = 120.0,
    on_status: Callable[[MissionStatus], None] | None = None,
) -> MissionRecord:
    """Start a mission and follow its status stream until ``done``, a stop signal, or ``idle_timeout_s`` of silence."""
    node = stack.node
    assert node is not None
    record = MissionRecord(mission_id=uuid.uuid4().hex[:8])
    inbox: queue.Queue[MissionStatus] = queue.Queue()
    latest_graph: list[SceneGraph] = []

    def keep(msg: MissionStatus) -> None:
        if msg.mission_id == record.mission_id:
            inbox.put(msg)

    def keep_graph(msg: SceneGraph) -> None:
        latest_graph[:] = [msg]

    def keep_reply(msg: CommandReply) -> None:
        if msg.mission_id == record.mission_id and not msg.accepted:
            refusals.put(msg)

    refusals: queue.Queue[CommandReply] = queue.Queue()
    node.subscribe(K.GRAPH_UPDATE, keep_graph)
    node.subscribe(K.MISSION_STATUS, keep)
    node.subscribe(K.MISSION_COMMAND_REPLY, keep_reply)
    pub = node.publisher(K.MISSION_COMMAND)
    # The planner may have just come up: send the command once its subscription is routed to us, so it is not
    # lost, and only once, so that a mission is never started twice.
    command = MissionCommand(command="start", mission_id=record.mission_id, method=method,
                             max_observations=max_observations, seed=seed)
    deadline = time.monotonic() + idle_timeout_s
    while not pub.has_subscribers and time.monotonic() < deadline and not node.stopping.is_set():
        stack.poll()
        time.sleep(0.05)
    if node.stopping.is_set():
        return record  # stopped before the mission began: nothing to start, nothing to stop
    pub.put(command)
    last_activity = time.monotonic()
    while not node.stopping.is_set() and not record.finished:
        stack.poll()
        if not refusals.empty():
            record.rejected = refusals.get()
            r = record.rejected
            stack.on_event(f"the planner refused the start command: {r.code} ({r.field or '-'}): {r.reason}")
            break
        try:
            msg = inbox.get(timeout=0.2)
        except queue.Empty:
            if time.monotonic() - last_activity > idle_timeout_s:
                stack.on_event(f"no mission status for {idle_timeout_s:.0f} s; giving up")
                break
            continue
        last_activity = time.monotonic()
        record.statuses.append(msg)
        record.graphs.append(latest_graph[0] if latest_graph else None)
        if on_status is not None:
            on_status(msg)
    if not record.finished and record.rejected is None:
        pub.put(MissionCommand(command="stop", mission_id=record.mission_id))
    return record
