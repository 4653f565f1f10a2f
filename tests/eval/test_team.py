"""Two robots in one scene over real processes: one graph integrates both robots' frames, and each planner claims
its teammate's pending view (scout.team; the rule itself is tested in tests/planner/test_team.py)."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest

from scout.cli import _scenario
from scout.stack import SIMULATED_GRAPH_PROFILE, SIMULATED_PLANNER_PROFILE
from scout.team import TeamOptions, distinct_views, run_team, team_specs, team_starts
from services.sim.scenario import load_scenario


def test_team_starts_are_apart_and_the_first_is_the_scenes() -> None:
    path, _ = _scenario("simple")
    robot = load_scenario(str(path)).robot
    three = team_starts(path, 3)
    assert three[0] == (robot.start_x_m, robot.start_y_m, robot.start_yaw_rad)
    xy = [(x, y) for x, y, _ in three]
    assert all(((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2) ** 0.5 > 1.0 for i, a in enumerate(xy) for b in xy[i + 1:])


def test_a_simulated_team_gets_the_parameters_fitted_for_the_simulated_sensor(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("SCOUT_CONFIG", raising=False)
    path, vocabulary = _scenario("simple")

    def configs(perception: str) -> dict[str, str | None]:
        opts = TeamOptions(scenario_path=path, vocabulary=vocabulary, robots=2, perception=perception)
        specs = team_specs(opts, "tcp/127.0.0.1:7447", team_starts(path, 2))
        return {s.name: s.env.get("SCOUT_CONFIG") for s in specs if not s.name.startswith(("sim", "perception"))}

    assert configs("simulated") == {"graph": str(SIMULATED_GRAPH_PROFILE),
                                    "planner-robot0": str(SIMULATED_PLANNER_PROFILE),
                                    "planner-robot1": str(SIMULATED_PLANNER_PROFILE)}
    assert configs("embedded") == {"graph": None, "planner-robot0": None, "planner-robot1": None}
    monkeypatch.setenv("SCOUT_CONFIG", "own.yaml")  # a config of one's own: every service reads it, no profile
    assert configs("simulated") == {"graph": None, "planner-robot0": None, "planner-robot1": None}


def test_two_robots_feed_one_graph_and_take_different_views(tmp_path: Path) -> None:
    path, vocabulary = _scenario("simple")
    opts = TeamOptions(scenario_path=path, vocabulary=vocabulary, robots=2, max_observations=3,
                       namespace=f"t-{uuid.uuid4().hex[:8]}", out_dir=tmp_path, log_level="INFO")
    res = run_team(opts, start_timeout_s=150.0, idle_timeout_s=60.0)
    obs = res.observations()
    assert set(obs) == {"robot0", "robot1"}
    assert all(st is not None and st.done for st in res.final.values()), res.final
    assert all(n >= 1 for n in obs.values()), obs
    # one graph holds every frame of both robots (robot0's frame ids are even, robot1's odd: none collided)
    assert res.graph is not None and res.graph.frames_integrated == sum(obs.values()), (res.graph, obs)
    log = (tmp_path / "logs" / "graph.log").read_text()
    integrated = [int(w.split("=", 1)[1]) for w in log.split() if w.startswith("frame_id=")]
    assert {f % 2 for f in integrated} == {0, 1}
    # the planner that decided last had heard of its teammate's views by then: the teammate's first result came
    # before its own last decision, and so before the later one. (Whether the earlier planner heard any depends on
    # how far apart the two started under load; when a claim was pending at a decision is up to timing too: the
    # claim rule itself is tested in tests/planner/test_team.py.)
    goals = res.goals
    assert all(goals[r] for r in goals), goals
    last = max(goals, key=lambda r: goals[r][-1].stamp_s)
    assert goals[last][-1].scores.get("team_views_taken", 0.0) >= 1.0, goals
    assert distinct_views(goals["robot0"], goals["robot1"])
    # neither planner took its teammate's frames for foreign ones
    for r in ("robot0", "robot1"):
        assert "answer no goal" not in (tmp_path / "logs" / f"planner-{r}.log").read_text()
