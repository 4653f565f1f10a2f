"""Static checks of compose.yaml, its overrides under deploy/ and docker/Dockerfile (the real engine run is
`make compose-test`, scripts/compose_test.sh):
commands name real modules, build contexts and dependency groups exist, endpoints agree with the router's,
environment variables name real configuration fields, and the secured profile matches common.security."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import re
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

from common.bus import BusConfig
from common.security import ROLES

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
OVERRIDES = {name: yaml.safe_load((ROOT / "deploy" / f"compose.{name}.yaml").read_text())["services"]
             for name in ("gpu", "openvocab", "secure")}
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
GROUPS = PYPROJECT["project"]["optional-dependencies"]
ROLE_OF = {"mission": "launcher"}  # compose service -> bus identity (Node name); others are their own
BUS_FIELDS = {f.name for f in dataclasses.fields(BusConfig)}
DATA_MOUNT = "/data/out"


def _workers() -> dict[str, dict[str, Any]]:
    return {name: svc for name, svc in SERVICES.items() if name != "router"}


def _router_port() -> str:
    cmd = SERVICES["router"]["command"]
    return cmd[cmd.index("--listen") + 1].rsplit(":", 1)[1]


def _flag(cmd: list[str], flag: str) -> str:
    return cmd[cmd.index(flag) + 1]


def _defaults(text: str) -> str:
    """``${VAR:-default}`` -> ``default``: the value compose uses when the variable is unset."""
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", text)


def _mounts(svc: dict[str, Any]) -> dict[str, str]:
    """Container path -> host path of a service's bind mounts."""
    return {_defaults(v).split(":")[1]: _defaults(v).split(":")[0] for v in svc.get("volumes", [])}


def _mount_targets(svc: dict[str, Any]) -> list[str]:
    return list(_mounts(svc))


def test_router_is_zenohd_with_init_no_multicast_and_an_explicit_listen_endpoint() -> None:
    router = SERVICES["router"]
    assert router["image"].startswith("eclipse/zenoh:")
    # The image's zenohd speaks the wire protocol of the Python package the services use.
    zenoh_pin = next(d for d in PYPROJECT["project"]["dependencies"] if d.startswith("eclipse-zenoh=="))
    assert router["image"].split(":")[1] == zenoh_pin.split("==")[1]
    assert router["init"] is True and router["restart"] == "unless-stopped"
    assert "--no-multicast-scouting" in router["command"]
    assert _flag(router["command"], "--listen") == "tcp/0.0.0.0:7447"
    assert f"{_router_port()}:{_router_port()}" in [_defaults(p) for p in router["ports"]]


@pytest.mark.parametrize("name", sorted(_workers()))
def test_each_service_builds_its_own_group_and_runs_a_real_module(name: str) -> None:
    svc = SERVICES[name]
    build = svc["build"]
    assert (ROOT / build["context"]).is_dir() and (ROOT / build["context"] / build["dockerfile"]).is_file()
    extras = build["args"]["EXTRAS"].split(",")
    assert all(e in GROUPS for e in extras), extras
    cmd = svc["command"]
    if cmd[:2] == ["python", "-m"]:
        module = cmd[2]
        assert module == f"services.{name}"
        assert name in extras, "a service image installs its own dependency group"
        assert importlib.util.find_spec(module) is not None, f"{module} does not exist"
        assert (ROOT / module.replace(".", "/") / "__main__.py").is_file()
    else:
        assert cmd[0] in PYPROJECT["project"]["scripts"], cmd
    assert svc["init"] is True and svc["restart"] in ("on-failure", "no")


@pytest.mark.parametrize("name", sorted(_workers()))
def test_each_service_is_a_client_of_the_router_and_names_real_config_fields(name: str) -> None:
    env = SERVICES[name]["environment"]
    assert env["SCOUT_BUS__CONNECT"] == f"tcp/router:{_router_port()}"
    assert env["SCOUT_BUS__MODE"] == "client"  # all traffic through the router (and its ACL in the secured profile)
    for var in env:
        if var.startswith("SCOUT_BUS__"):
            assert var.removeprefix("SCOUT_BUS__").lower() in BUS_FIELDS, var
    BusConfig(mode="client", connect=[env["SCOUT_BUS__CONNECT"]], robot="robot0")  # valid endpoint
    cfg_module = f"services.{name}.config"
    if name in GROUPS and importlib.util.find_spec(cfg_module) is not None:
        module = importlib.import_module(cfg_module)
        (cfg_cls,) = [c for n, c in vars(module).items()
                      if n.lower() == f"{name}config" and dataclasses.is_dataclass(c)]
        fields = {f.name for f in dataclasses.fields(cfg_cls)}
        for var in env:
            # SCOUT_CONFIG names the config file (common.config), not a field
            if not var.startswith("SCOUT_BUS__") and var != "SCOUT_CONFIG":
                assert var.removeprefix("SCOUT_").lower() in fields, f"{name}: {var} is not a {cfg_cls.__name__} field"
    if name == "mission":
        cmd = SERVICES[name]["command"]
        assert _flag(cmd, "--connect") == env["SCOUT_BUS__CONNECT"]


def test_healthchecks_use_the_services_own_liveliness_token_and_the_mission_waits_for_them() -> None:
    for name, svc in _workers().items():
        if name == "mission":
            continue
        test = svc["healthcheck"]["test"]
        assert test[0] == "CMD" and test[1] == "python" and (ROOT / test[2]).is_file(), test
        assert test[3:] == [name]
    waits = SERVICES["mission"]["depends_on"]
    assert {n for n, d in waits.items() if d["condition"] == "service_healthy"} == set(_workers()) - {"mission"}
    for svc in SERVICES.values():
        for dep in svc.get("depends_on", {}):
            assert dep in SERVICES


def test_graph_state_and_mission_outputs_share_the_mounted_folder() -> None:
    assert DATA_MOUNT in _mount_targets(SERVICES["graph"]) and DATA_MOUNT in _mount_targets(SERVICES["mission"])
    assert SERVICES["graph"]["environment"]["SCOUT_STATE_DIR"].startswith(DATA_MOUNT + "/")
    assert _flag(SERVICES["mission"]["command"], "--out").startswith(DATA_MOUNT + "/")
    assert SERVICES["graph"]["volumes"] == SERVICES["mission"]["volumes"]


def test_overrides_only_touch_existing_services() -> None:
    for name, services in OVERRIDES.items():
        assert set(services) <= set(SERVICES), name


def test_gpu_override_reserves_an_nvidia_gpu_for_perception_only() -> None:
    gpu = OVERRIDES["gpu"]
    assert set(gpu) == {"perception"}
    (device,) = gpu["perception"]["deploy"]["resources"]["reservations"]["devices"]
    assert device["driver"] == "nvidia" and "gpu" in device["capabilities"]
    assert "deploy" not in SERVICES["perception"], "compose.yaml itself must start on a host without a GPU"


def test_openvocab_override_installs_the_group_and_mounts_the_model_cache() -> None:
    perception = OVERRIDES["openvocab"]["perception"]
    assert set(perception["build"]["args"]["EXTRAS"].split(",")) == {"perception", "openvocab"}
    env = perception["environment"]
    assert env["SCOUT_BACKEND"] == "openvocab"
    (mount,) = perception["volumes"]
    target = _defaults(mount).split(":")[1]
    assert mount.endswith(":ro") and env["HF_HOME"].startswith(target + "/")
    assert env["HF_HUB_OFFLINE"] == "1"
    assert _flag(OVERRIDES["openvocab"]["mission"]["command"], "--perception") == "openvocab"
    if importlib.util.find_spec("services.perception.config") is not None:
        from services.perception.config import PerceptionConfig

        fields = {f.name for f in dataclasses.fields(PerceptionConfig)}
        for var in env:
            if var.startswith("SCOUT_"):
                assert var.removeprefix("SCOUT_").lower() in fields, var


def _secure_router_config() -> dict[str, Any]:
    text = (ROOT / "deploy" / "zenoh" / "router-secure.json5").read_text()
    return json.loads("\n".join(ln for ln in text.splitlines() if not ln.startswith("//")))


def test_committed_router_config_is_the_generated_one() -> None:
    sys.path.insert(0, str(ROOT / "deploy"))
    try:
        import make_router_config
    finally:
        sys.path.remove(str(ROOT / "deploy"))
    assert (ROOT / "deploy" / "zenoh" / "router-secure.json5").read_text() == make_router_config.render(), (
        "run: python deploy/make_router_config.py")


def test_secured_profile_matches_the_router_and_the_roles() -> None:
    secure = OVERRIDES["secure"]
    conf = _secure_router_config()
    router = secure["router"]
    config_path = _flag(router["command"], "-c")
    mounts = _mounts(router)
    assert (ROOT / mounts[config_path]).resolve() == (ROOT / "deploy" / "zenoh" / "router-secure.json5").resolve()
    certs_dir = str(Path(conf["transport"]["link"]["tls"]["root_ca_certificate"]).parent)
    assert certs_dir in mounts and conf["transport"]["auth"]["usrpwd"]["dictionary_file"].startswith(certs_dir)
    (listen,) = conf["listen"]["endpoints"]
    assert listen.startswith("tls/") and listen.rsplit(":", 1)[1] == _router_port()
    assert conf["transport"]["link"]["tls"]["enable_mtls"] is True
    assert set(secure) == set(SERVICES), "every service must authenticate"
    for name, svc in secure.items():
        if name == "router":
            continue
        role = ROLE_OF.get(name, name)
        assert role in ROLES
        env = svc["environment"]
        assert env["SCOUT_BUS__CONNECT"] == f"tls/router:{listen.rsplit(':', 1)[1]}"
        assert env["SCOUT_BUS__TLS_CERT"] == f"{certs_dir}/{role}.pem"
        assert env["SCOUT_BUS__TLS_KEY"] == f"{certs_dir}/{role}.key"
        assert env["SCOUT_BUS__TLS_ROOT_CA"] == f"{certs_dir}/ca.pem" and env["SCOUT_BUS__MTLS"] == "true"
        assert all(v.removeprefix("SCOUT_BUS__").lower() in BUS_FIELDS for v in env if v.startswith("SCOUT_BUS__"))
        (env_file,) = svc["env_file"]
        assert env_file.endswith(f"/{role}.env")
        assert certs_dir in _mount_targets(svc)
        if "command" in svc:
            assert _flag(svc["command"], "--connect") == env["SCOUT_BUS__CONNECT"]
    # make_certs.sh issues a certificate and a password for every role by default.
    script = (ROOT / "scripts" / "make_certs.sh").read_text()
    defaults = re.search(r"\|\| names=\(([^)]*)\)", script)
    assert defaults is not None and set(defaults.group(1).split()) == set(ROLES)


def test_dockerfile_installs_the_chosen_group_from_files_that_exist() -> None:
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert re.search(r"^ARG EXTRAS=", text, re.M)
    flat = text.replace("\\\n", " ")
    install = re.search(r"requirements\.py [^\n]*\"\$\{EXTRAS\}\"[^\n]*pip --python /opt/venv/bin/python install", flat)
    assert install, "the dependency layer installs the EXTRAS groups, from pyproject.toml"
    for line in re.findall(r"^COPY (.+)$", text, re.M):
        if line.startswith("--from="):
            continue
        *sources, _dest = line.split()
        for src in sources:
            assert (ROOT / src).exists(), f"COPY source {src} missing"
    copies = [ln for ln in re.findall(r"^COPY (.+)$", text, re.M) if not ln.startswith("--from=")]
    copied = {ln.split()[0] for ln in copies}
    for name, svc in _workers().items():
        if "healthcheck" in svc:
            assert svc["healthcheck"]["test"][2] in copied, name
    # Layer order for caching: the dependency install reads pyproject.toml and docker/ only; the code comes after it.
    deps_at = flat.index("requirements.py /tmp/build/pyproject.toml")
    for code in ("common", "services", "scout", "scenarios"):
        assert flat.index(f"COPY {code} {code}") > deps_at, code
    assert not re.search(r"^COPY (common|services|scout|scenarios) ", text[:text.index("FROM scratch")], re.M)
    # The legacy builder (Engine 20.10) reads only the context's .dockerignore, BuildKit the Dockerfile's own.
    lists = [[ln for ln in (ROOT / f).read_text().splitlines() if ln and not ln.startswith("#")]
             for f in (".dockerignore", "docker/Dockerfile.dockerignore")]
    assert lists[0] == lists[1]
    assert {".venv", "out", "models"} <= set(lists[0]), "keys, passwords and weights must stay out of images"


def test_compose_files_use_no_key_that_docker_engine_20_10_refuses() -> None:
    """Engine 20.10 (the development machines') refuses healthcheck.start_interval (Engine >= 25)."""
    def keys(node: Any) -> set[str]:
        if isinstance(node, dict):
            return set(map(str, node)) | {k for v in node.values() for k in keys(v)}
        return {k for v in node for k in keys(v)} if isinstance(node, list) else set()

    for path in [ROOT / "compose.yaml", *sorted((ROOT / "deploy").glob("compose.*.yaml"))]:
        assert "start_interval" not in keys(yaml.safe_load(path.read_text())), path.name


def _requirements(extras: str, exclude: str = "") -> tuple[list[str], list[str]]:
    sys.path.insert(0, str(ROOT / "docker"))
    try:
        import requirements
    finally:
        sys.path.remove(str(ROOT / "docker"))
    reqs = requirements.expand(PYPROJECT["project"], extras.split(","))
    drop = requirements._names(exclude)
    names = [requirements._name(r) for r in reqs if requirements._name(r) not in drop]
    return reqs, names


DEEP_LEARNING = {"torch", "torchvision", "tensorflow", "tensorflow-cpu", "jax", "transformers", "keras"}


@pytest.mark.parametrize("name", sorted(_workers()))
def test_each_image_installs_only_its_group_and_no_deep_learning_framework(name: str) -> None:
    args = SERVICES[name]["build"]["args"]
    _reqs, names = _requirements(args["EXTRAS"], args.get("EXCLUDE", ""))
    assert not DEEP_LEARNING & set(names), f"{name}: {DEEP_LEARNING & set(names)}"
    base = [d.split("=")[0].split(">")[0].lower() for d in PYPROJECT["project"]["dependencies"]]
    assert all(b in names for b in base)
    if name == "mission":
        assert "rerun-sdk" not in names and "pybullet" not in names and "open3d-cpu" not in names
    # openvocab (torch) only through its own override
    assert "openvocab" not in args["EXTRAS"].split(",")
    _reqs, ov = _requirements(OVERRIDES["openvocab"]["perception"]["build"]["args"]["EXTRAS"])
    assert "torch" in ov


def test_requirements_expand_self_references_and_split_no_deps(tmp_path: Path) -> None:
    import subprocess

    subprocess.run([sys.executable, str(ROOT / "docker" / "requirements.py"), str(ROOT / "pyproject.toml"),
                    "graph,planner", str(tmp_path)], check=True, capture_output=True)
    reqs = (tmp_path / "requirements.txt").read_text().splitlines()
    nodeps = (tmp_path / "nodeps.txt").read_text().splitlines()
    assert any(r.startswith("scipy") for r in reqs) and any(r.startswith("networkx") for r in reqs)
    assert nodeps and all(r.startswith("open3d") for r in nodeps) and not any(r.startswith("open3d") for r in reqs)
    assert len(reqs) == len(set(reqs))
    _reqs, names = _requirements("all")
    assert "torch" in names and "pybullet" in names  # scout[...] inside "all" is expanded


def test_services_restart_on_failure_and_keep_the_policy_after_docker_kill_with_a_signal() -> None:
    """compose-test kills each service with `docker kill --signal SIGUSR1`; Docker keeps the restart policy only
    when the container has a stop signal set (else every `docker kill` counts as a manual stop)."""
    for name, svc in _workers().items():
        if name == "mission":
            assert svc["restart"] == "no"
            continue
        assert svc["restart"] == "on-failure" and svc["stop_signal"] == "SIGTERM", name
        assert svc["environment"].get("SCOUT_STATE_DIR", "").startswith(DATA_MOUNT + "/") or name == "perception", (
            f"{name}: a restarted {name} resumes from its state folder")
