"""The simulator on the bus: goals in (``planner/goal``), frames and goal results out, map/GT/robot queryables."""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

from common import keys as K
from common.bus import Mailbox, Node
from common.fileio import atomic_write_bytes
from common.log import kv
from common.memory import node_trimmer
from common.messages import DecodeError, GoalResult
from common.service import service_main
from services.sim.config import SimConfig
from services.sim.core import Simulator
from services.sim.mapio import MapError, load_ros_map
from services.sim.scenario import ScenarioError, load_scenario
from services.sim.world import World

log = logging.getLogger("scout.sim")
STATE_FILE = "sim_state.json"


def save_state(path: Path, sim: Simulator) -> None:
    """Write the sim's resumable state atomically (temp file, fsync, rename): a reader never sees a torn file."""
    atomic_write_bytes(path, json.dumps(sim.state()).encode())


def load_state(path: Path, sim: Simulator) -> bool:
    """Resume ``sim`` from ``path`` if it exists; a corrupt file is logged and ignored (the sim starts afresh)."""
    start = sim.pose
    try:
        state = json.loads(path.read_text())
        sim.restore(state)
    except FileNotFoundError:
        return False
    except (OSError, ValueError) as exc:
        log.error("sim state unreadable, starting from the scenario start", extra=kv(path=str(path), error=str(exc)))
        return False
    problem = sim.nav.start_problem(sim.pose.x_m, sim.pose.y_m)
    if problem:
        # Frame ids still continue (the graph refuses ids it has integrated); only the pose is not trusted.
        log.error("saved pose is inside an obstacle, starting from the scenario start",
                  extra=kv(path=str(path), reason=problem, next_frame_id=sim.next_frame_id))
        sim.pose = start
        return True
    log.info("sim state resumed", extra=kv(path=str(path), next_frame_id=sim.next_frame_id,
                                           x_m=round(sim.pose.x_m, 3), y_m=round(sim.pose.y_m, 3)))
    return True


class _GoalServer:
    """Handles the newest goal, one per call. Called on the main thread: pybullet's EGL context belongs to the
    thread that created it, and rendering from another thread crashes the process (SIGSEGV with Mesa llvmpipe)."""

    def __init__(self, node: Node, sim: Simulator, box: Mailbox, frame_pub, result_pub,  # type: ignore[no-untyped-def]
                 state_file: Path | None = None, drive_time_s: float = 0.0) -> None:
        self.node, self.sim, self.box, self.frame_pub, self.result_pub = node, sim, box, frame_pub, result_pub
        self.state_file = state_file
        self.drive_time_s = drive_time_s
        self.dropped_seen = 0

    def __call__(self) -> None:
        goal = self.box.get(timeout_s=0.2)
        if self.box.dropped != self.dropped_seen:
            # Newest-wins: a goal that arrived while another was being handled replaced an older one.
            log.warning("goals superseded before handling", extra=kv(count=self.box.dropped - self.dropped_seen))
            self.dropped_seen = self.box.dropped
        if goal is None:
            return
        # The base "drives" before it arrives: the frame is rendered (and stamped) after the wait. Waiting on the
        # stop event keeps a SIGTERM during the drive prompt; the goal is then dropped with the process.
        if self.drive_time_s > 0 and self.node.stopping.wait(self.drive_time_s):
            return
        try:
            step = self.sim.handle_goal(goal)
        except Exception as exc:  # a render or planning failure must not end the service: count it, log it, go on
            self.node.count("errors.goal")
            log.exception("goal failed", extra=kv(goal_id=goal.goal_id))
            self._publish_failure(goal.goal_id, f"sim error: {type(exc).__name__}: {exc}"[:500])
            return
        if self.state_file is not None:
            # Before anything is published: a frame id that went out is never handed out again after a restart.
            save_state(self.state_file, self.sim)
        if step.frame is not None:
            # Frame first, though the result (a higher priority, common.keys) may overtake it: readers allow for that.
            self.frame_pub.put(step.frame)
            self.node.count("frames")
        else:
            self.node.count("goals.unreachable")
            log.warning("goal unreachable", extra=kv(goal_id=goal.goal_id, reason=step.result.reason))
        self.result_pub.put(step.result)
        p = step.result.base_pose
        log.info("goal handled", extra=kv(goal_id=goal.goal_id, reached=step.result.reached,
                                          frame_id=step.result.frame_id, x_m=round(p.x_m, 3), y_m=round(p.y_m, 3),
                                          yaw_rad=round(p.yaw_rad, 3),
                                          path_length_m=round(step.result.path_length_m, 3)))

    def _publish_failure(self, goal_id: int, reason: str) -> None:
        """Answer a goal whose handling raised with reached=False at the unchanged pose, so that the planner learns
        at once instead of sitting out its goal timeout. The base did not move: nothing is persisted."""
        result = GoalResult(goal_id=goal_id, reached=False, reason=reason, frame_id=-1, base_pose=self.sim.pose,
                            path_length_m=0.0, stamp_s=time.time())
        try:
            self.result_pub.put(result)
        except DecodeError as exc:  # e.g. a pose restored out of range: the result cannot be sent, say so
            self.node.count("errors.goal_result")
            log.error("goal failure could not be reported", extra=kv(goal_id=goal_id, error=exc.reason))


def run(cfg: SimConfig) -> None:
    """Build the world and serve it until SIGTERM/SIGINT. Raises ScenarioError/MapError on bad input files."""
    scenario = load_scenario(cfg.scenario)
    if cfg.start_x_m is not None and cfg.start_y_m is not None and cfg.start_yaw_rad is not None:
        # a teammate's own start in the same scene; checked against the map below like the scene's
        robot_spec = dataclasses.replace(scenario.robot, start_x_m=cfg.start_x_m, start_y_m=cfg.start_y_m,
                                         start_yaw_rad=cfg.start_yaw_rad)
        scenario = dataclasses.replace(scenario, robot=robot_spec)
    occupancy = load_ros_map(cfg.map_file) if cfg.map_file else None
    world = World.from_scenario(scenario, renderer=cfg.renderer, width=cfg.width, height=cfg.height)  # type: ignore[arg-type]
    try:
        limit = (cfg.bus.max_image_width, cfg.bus.max_image_height)
        if world.width > limit[0] or world.height > limit[1]:
            # Every receiver derives its frame limit from the same bus settings: it would refuse every frame.
            raise ScenarioError(f"the camera renders {world.width}x{world.height}, larger than the bus limit "
                                f"{limit[0]}x{limit[1]} (bus.max_image_width/max_image_height): every service "
                                "would refuse its frames")
        if occupancy is None:
            occupancy = world.occupancy_map(cfg.map_resolution_m)
        sim = Simulator(world, occupancy, tolerance_xy_m=cfg.tolerance_xy_m, tolerance_yaw_rad=cfg.tolerance_yaw_rad,
                        seed=cfg.seed, publish_segmentation=cfg.publish_segmentation,
                        frame_id_offset=cfg.frame_id_offset, frame_id_stride=cfg.frame_id_stride)
        start = world.start_pose
        problem = sim.nav.start_problem(start.x_m, start.y_m)
        if problem:
            # The scene's own validation (rule "start") checks the footprint against its furniture; this checks the
            # map the robot actually navigates on (computed, or a map file that may disagree with the scene).
            source = f"map file {cfg.map_file}" if cfg.map_file else "the map computed from the scene"
            raise ScenarioError(f"{scenario.path}: robot: start: the start pose {problem} ({source})")
        state_file = Path(cfg.state_dir) / STATE_FILE if cfg.state_dir else None
        if state_file is not None:
            load_state(state_file, sim)
        ground_truth = world.ground_truth()
        robot = world.robot_description()
        log.info("world ready", extra=kv(scenario=scenario.name, renderer=world.renderer_name,
                                         size=f"{world.width}x{world.height}", objects=len(ground_truth.objects),
                                         relations=len(ground_truth.relations),
                                         map="file" if cfg.map_file else "computed"))
        with Node("sim", cfg.bus) as node:
            frame_pub = node.publisher(K.FRAME, block=True)
            result_pub = node.publisher(K.GOAL_RESULT)
            node.queryable(K.OCCUPANCY, lambda _req: occupancy)
            node.queryable(K.GROUND_TRUTH, lambda _req: ground_truth)
            node.queryable(K.ROBOT, lambda _req: robot)
            box = node.subscribe_latest(K.GOAL)
            log.info("sim ready", extra=kv(renderer=world.renderer_name, drive_time_s=cfg.drive_time_s))
            serve_goal = _GoalServer(node, sim, box, frame_pub, result_pub, state_file, drive_time_s=cfg.drive_time_s)
            # After a burst (an oversized payload on a goal key) the freed receive buffers go back to the OS.
            trimmer = node_trimmer(node)

            def tick() -> None:
                serve_goal()
                trimmer.tick()

            node.spin(tick=tick, period_s=0.001)
    finally:
        world.close()


def main(argv: list[str] | None = None) -> None:
    """``python -m services.sim [--config PATH]``: exit code 2 on a bad configuration or input file."""
    service_main("sim", SimConfig, run, argv=argv, description="SCOUT simulator service",
                 fatal=(ScenarioError, MapError))
