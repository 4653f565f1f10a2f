"""Services in separate processes that meet only through a router process, as they would across hosts; several
robots on one router under their own scout/<robot>/ prefixes."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from common import keys as K
from common.bus import BusConfig, Node
from common.messages import Goal, OccupancyMap
from common.testing import ServiceProcess, wait_until


def _echoed(proc: ServiceProcess) -> list[dict]:
    return [json.loads(line) for line in proc.log_text().splitlines() if line.startswith('{"key"')]


def _stop_all(procs: list[ServiceProcess]) -> None:
    for proc in procs:
        proc.stop()


def test_processes_talk_only_through_the_router_process(plain_router: Any, tmp_path: Path, kit: Any) -> None:
    ep = plain_router.endpoint
    env = kit.bus_env(ep, robot="robot0")
    procs: list[ServiceProcess] = []
    try:
        sim = kit.spawn([str(kit.FAKE), "--name", "sim", "--publish", K.GOAL_RESULT, "--serve", K.OCCUPANCY],
                    name="fake-sim", log_dir=tmp_path, env=env)
        procs.append(sim)
        echo = kit.spawn(["-m", "scout", "bus", "echo", K.GOAL_RESULT, "--count", "3", "--timeout", "30"],
                     name="echo", log_dir=tmp_path, env=env)
        procs.append(echo)
        assert sim.wait_for_log("fake sim up", timeout_s=20), sim.log_text()
        # A third process queries the queryable of the second one; a fourth is the container healthcheck.
        got = kit.run_tool(["-m", "scout", "bus", "get", K.OCCUPANCY, "--timeout", "10"], env=env)
        assert got.returncode == 0, got.stderr
        assert json.loads(got.stdout)["type"] == OccupancyMap.TYPE
        assert kit.run_tool([str(kit.HEALTHCHECK), "sim"], env=env).returncode == 0
        missing = kit.run_tool([str(kit.HEALTHCHECK), "sim", "graph"], env=env)
        assert missing.returncode == 1 and "graph" in missing.stderr
        assert wait_until(lambda: len(_echoed(echo)) >= 3 or not echo.alive(), timeout_s=30)
        lines = _echoed(echo)
        assert len(lines) >= 3 and {ln["key"] for ln in lines} == {K.GOAL_RESULT}, echo.log_text()
    finally:
        _stop_all(procs)


def test_healthcheck_fails_without_a_router(kit: Any) -> None:
    from common.testing import free_port

    res = kit.run_tool([str(kit.HEALTHCHECK), "sim"], env=kit.bus_env(f"tcp/127.0.0.1:{free_port()}"))
    assert res.returncode == 1 and "unhealthy" in res.stderr


def test_two_robots_on_one_router_never_see_each_other(plain_router: Any, tmp_path: Path, kit: Any) -> None:
    ep = plain_router.endpoint
    procs: list[ServiceProcess] = []
    try:
        # robot0 runs a "sim" and robot1 a "planner"; both publish planner/goal tagged with their robot.
        for robot, name in (("robot0", "sim"), ("robot1", "planner")):
            procs.append(kit.spawn([str(kit.FAKE), "--name", name, "--publish", K.GOAL, "--tag", robot],
                               name=f"fake-{robot}", log_dir=tmp_path, env=kit.bus_env(ep, robot=robot)))
        echoes = {robot: kit.spawn(["-m", "scout", "bus", "echo", K.GOAL, "--count", "5", "--timeout", "30"],
                               name=f"echo-{robot}", log_dir=tmp_path, env=kit.bus_env(ep, robot=robot))
                  for robot in ("robot0", "robot1")}
        procs.extend(echoes.values())
        seen: dict[str, list[Goal]] = {"robot0": [], "robot1": []}
        watchers = [Node("watcher", BusConfig(mode="client", connect=[ep], robot=robot), handle_signals=False)
                    for robot in ("robot0", "robot1")]
        try:
            for node in watchers:
                node.open()
                node.subscribe(K.GOAL, seen[node.bus.robot].append)
            assert wait_until(lambda: all(len(v) >= 5 for v in seen.values()), timeout_s=30), procs[0].log_text()
            assert {g.reason for g in seen["robot0"]} == {"robot0"}
            assert {g.reason for g in seen["robot1"]} == {"robot1"}
            # Each robot's own `scout bus echo` (a "bus-tool" token) may still be running or gone by now, depending on
            # how fast it started (a fresh clone compiles its bytecode first: that made this test fail once).
            # What matters is that no service of the other robot is visible.
            assert watchers[0].alive_services() - {"bus-tool"} == {"sim", "watcher"}
            assert watchers[1].alive_services() - {"bus-tool"} == {"planner", "watcher"}
        finally:
            for node in watchers:
                node.close()
        for robot, echo in echoes.items():
            assert wait_until(lambda echo=echo: len(_echoed(echo)) >= 5 or not echo.alive(), timeout_s=30)
            reasons = {ln["msg"]["reason"] for ln in _echoed(echo)}
            assert reasons == {robot}, echo.log_text()
        assert kit.run_tool([str(kit.HEALTHCHECK), "planner"], env=kit.bus_env(ep, robot="robot1")).returncode == 0
        assert kit.run_tool([str(kit.HEALTHCHECK), "planner"], env=kit.bus_env(ep, robot="robot0")).returncode == 1
    finally:
        _stop_all(procs)


def test_stacks_of_two_robots_start_their_services_on_one_running_router(plain_router: Any, tmp_path: Path) -> None:
    """``StackOptions.router`` (``scout run --router``): the launcher starts its services as clients of a router that
    already runs instead of a hub of its own; two robots share it and see only their own services."""
    from scout.cli import _scenario
    from scout.stack import ENDPOINT_FILE, Stack, StackOptions

    ep = plain_router.endpoint
    scenario_path, vocabulary = _scenario("simple")
    sim_env = {"SCOUT_RENDERER": "tiny", "SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"}
    opts = [StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, perception="simulated", robot=robot,
                         router=ep, out_dir=tmp_path / robot, log_level="WARNING", services=("sim",),
                         extra_env={"sim": sim_env}) for robot in ("fleet-a", "fleet-b")]
    with Stack(opts[0], handle_signals=False) as a, Stack(opts[1], handle_signals=False) as b:
        assert a.node is not None and b.node is not None
        assert not a.wait_ready(timeout_s=60) and not b.wait_ready(timeout_s=60)
        for stack in (a, b):
            assert stack.endpoint == ep and stack.node.bus.mode == "client" and not stack.node.bus.listen
            assert (stack.opts.out_dir / ENDPOINT_FILE).read_text().strip() == ep
            assert stack.node.alive_services() == {"sim", "launcher"}  # its own robot's only
            assert isinstance(stack.node.get(K.OCCUPANCY, timeout_s=10), OccupancyMap)
    # Stopping the stacks leaves the shared router running (the fixture checks its clean exit afterwards).
    assert plain_router.proc.alive()


def test_router_and_connect_exclude_each_other() -> None:
    import pytest

    from scout.cli import _scenario, build_parser
    from scout.stack import StackOptions

    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--router", "tcp/127.0.0.1:7447", "--connect", "tcp/127.0.0.1:7448"])
    scenario_path, vocabulary = _scenario("simple")
    with pytest.raises(ValueError, match="exclude each other"):
        StackOptions(scenario_path=scenario_path, vocabulary=vocabulary, router="tcp/127.0.0.1:1",
                     connect="tcp/127.0.0.1:2")
