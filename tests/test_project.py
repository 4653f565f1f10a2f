"""Static checks of the project's own files: README commands, CI entry point, dependency pins, compose file."""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    first_block = re.search(r"```(?:sh|bash)?\n(.*?)```", text, re.S)
    assert first_block, "README.md must open with a command block"
    return [ln.strip() for ln in first_block.group(1).splitlines() if ln.strip() and not ln.strip().startswith("#")]


def test_readme_starts_with_exactly_the_two_commands() -> None:
    assert _readme_commands() == ["make run", "make test"]


def test_ci_runs_the_readme_test_command_unchanged() -> None:
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _readme_commands()[1] in [ln.strip() for ln in ci]


def test_torch_is_pinned_everywhere() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"]) + [r for group in project["optional-dependencies"].values() for r in group]
    torch = [r for r in reqs if re.match(r"torch\b", r)]
    assert torch and all(r == "torch==2.13.0" for r in torch), torch


def test_every_service_group_exists_and_each_service_module_starts() -> None:
    groups = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for name in ("sim", "perception", "graph", "planner"):
        assert name in groups
        assert (ROOT / "services" / name / "__main__.py").exists(), f"python -m services.{name} needs __main__.py"


def test_compose_services_name_real_modules_and_groups() -> None:
    compose = yaml.safe_load((ROOT / "compose.yaml").read_text())
    groups = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    router = compose["services"]["router"]
    assert router["init"] is True and "--no-multicast-scouting" in router["command"]
    listen = router["command"][router["command"].index("--listen") + 1]
    port = listen.rsplit(":", 1)[1]
    for name, svc in compose["services"].items():
        if name == "router":
            continue
        build = svc["build"]
        assert (ROOT / build["context"] / build["dockerfile"]).exists()
        for extra in build["args"]["EXTRAS"].split(","):
            assert extra in groups, (name, extra)
        assert svc["environment"]["SCOUT_BUS__CONNECT"] == f"tcp/router:{port}", name
        cmd = svc["command"]
        if cmd[:2] == ["python", "-m"]:
            assert importlib.util.find_spec(cmd[2]) is not None, cmd
        else:
            assert cmd[0] == "scout"


def test_compose_can_give_graph_and_planner_the_simulated_profiles() -> None:
    """compose passes SCOUT_GRAPH_CONFIG / SCOUT_PLANNER_CONFIG through (docs/deployment.md); unset, the services
    read an empty SCOUT_CONFIG as none and keep their defaults."""
    from common.config import load_config
    from scout.stack import SIMULATED_GRAPH_PROFILE, SIMULATED_PLANNER_PROFILE
    from services.graph.config import GraphConfig
    from services.planner.config import PlannerConfig

    services = yaml.safe_load((ROOT / "compose.yaml").read_text())["services"]
    assert services["graph"]["environment"]["SCOUT_CONFIG"] == "${SCOUT_GRAPH_CONFIG:-}"
    assert services["planner"]["environment"]["SCOUT_CONFIG"] == "${SCOUT_PLANNER_CONFIG:-}"
    deployment = (ROOT / "docs" / "deployment.md").read_text()
    for profile in (SIMULATED_GRAPH_PROFILE, SIMULATED_PLANNER_PROFILE):
        assert str(profile.relative_to(ROOT)) in deployment  # the path the docs give, inside the image's /app
    assert load_config(PlannerConfig, env={"SCOUT_CONFIG": ""}) == PlannerConfig()
    assert load_config(GraphConfig, env={"SCOUT_CONFIG": ""}) == GraphConfig()
    assert load_config(PlannerConfig, env={"SCOUT_CONFIG": str(SIMULATED_PLANNER_PROFILE)}).coverage_range_m == 0.0
