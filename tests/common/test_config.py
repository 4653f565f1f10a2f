"""Typed configuration: defaults < file < environment < overrides, with clear errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from common.bus import BusConfig
from common.config import ConfigError, load_config


@dataclass(kw_only=True)
class DemoConfig:
    bus: BusConfig = field(default_factory=BusConfig)
    rate_hz: float = 2.0
    labels: list[str] = field(default_factory=lambda: ["mug"])
    enabled: bool = False

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ValueError("rate_hz must be positive")


def test_precedence(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("rate_hz: 5\nbus:\n  robot: r7\n  connect: [tcp/127.0.0.1:7000]\n")
    env = {"SCOUT_RATE_HZ": "7.5", "SCOUT_BUS__NAMESPACE": "ns", "SCOUT_LABELS": "mug, clock", "SCOUT_ENABLED": "yes"}
    cfg = load_config(DemoConfig, path=f, env=env, overrides={"bus": {"robot": "r8"}})
    assert cfg.rate_hz == 7.5
    assert cfg.labels == ["mug", "clock"]
    assert cfg.enabled is True
    assert cfg.bus.robot == "r8"
    assert cfg.bus.namespace == "ns"
    assert cfg.bus.connect == ["tcp/127.0.0.1:7000"]
    assert load_config(DemoConfig, env={}).rate_hz == 2.0


def test_scout_config_env_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "c.json"
    f.write_text('{"rate_hz": 9}')
    assert load_config(DemoConfig, env={"SCOUT_CONFIG": str(f)}).rate_hz == 9.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("rate_hz: fast\n", "rate_hz: expected float"),
        ("rate_hz: -1\n", "rate_hz must be positive"),
        ("rat_hz: 1\n", "unknown keys ['rat_hz']"),
        ("bus:\n  mode: satellite\n", "'satellite' is not one of"),
        ("bus:\n  connect: [localhost:7447]\n", "bad endpoint"),
        ("- just\n- a list\n", "top level must be a mapping"),
        ("rate_hz: [\n", "not valid YAML"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(DemoConfig, path=f, env={})
    assert needle in str(info.value)


def test_bad_env_value() -> None:
    with pytest.raises(ConfigError, match=r"enabled: expected a boolean"):
        load_config(DemoConfig, env={"SCOUT_ENABLED": "maybe"})


def test_missing_file() -> None:
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(DemoConfig, path="/nonexistent/scout.yaml", env={})


def test_bus_config_builds_a_zenoh_config() -> None:
    bus = BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], namespace="t1", user="u", password="p",
                    lease_ms=3000)
    conf = bus.zenoh_config()
    assert conf.get_json("mode") == '"client"'
    assert conf.get_json("namespace") == '"t1"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/link/tx/lease") == "3000"
    assert conf.get_json("transport/auth/usrpwd/user") == '"u"'
    with pytest.raises(ValueError, match="together"):
        BusConfig(user="u")


@dataclass(kw_only=True)
class ToolLikeConfig:
    bus: BusConfig = field(default_factory=lambda: BusConfig(connect=["tcp/127.0.0.1:7447"], robot="r1"))


def test_a_partly_given_section_keeps_the_parents_default_for_the_rest() -> None:
    cfg = load_config(ToolLikeConfig, env={"SCOUT_BUS__NAMESPACE": "ns"}, overrides={"bus": {}})
    assert cfg.bus.connect == ["tcp/127.0.0.1:7447"] and cfg.bus.robot == "r1" and cfg.bus.namespace == "ns"
    assert load_config(ToolLikeConfig, env={}).bus.connect == ["tcp/127.0.0.1:7447"]
    assert load_config(ToolLikeConfig, env={"SCOUT_BUS__CONNECT": "tcp/10.0.0.2:7447"}).bus.connect == [
        "tcp/10.0.0.2:7447"]
