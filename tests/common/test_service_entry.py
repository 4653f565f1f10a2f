"""The shared service entry point and crash-safe writes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from common.fileio import atomic_write_bytes
from common.service import service_main


@dataclass(kw_only=True)
class DemoConfig:
    rate_hz: float = 1.0
    log_level: str = "INFO"


class BadSceneError(ValueError):
    pass


def test_runs_with_the_loaded_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("rate_hz: 4\n")
    seen: list[DemoConfig] = []
    monkeypatch.delenv("SCOUT_RATE_HZ", raising=False)
    service_main("demo", DemoConfig, seen.append, argv=["--config", str(f)])
    assert seen == [DemoConfig(rate_hz=4.0)]


def test_bad_config_and_fatal_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("rate_hz: fast\n")
    with pytest.raises(SystemExit) as info:
        service_main("demo", DemoConfig, lambda cfg: None, argv=["--config", str(f)])
    assert info.value.code == 2
    assert "demo: bad configuration: rate_hz: expected float" in capsys.readouterr().err

    def run(_cfg: DemoConfig) -> None:
        raise BadSceneError("scenarios/x.yaml: objects[2].support: unknown furniture 'desk'")

    with pytest.raises(SystemExit) as info:
        service_main("demo", DemoConfig, run, argv=[], fatal=(BadSceneError,))
    assert info.value.code == 2
    assert "unknown furniture 'desk'" in capsys.readouterr().err


def test_atomic_write_replaces_whole_files(tmp_path: Path) -> None:
    target = tmp_path / "state" / "graph.msgpack"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in target.parent.iterdir()] == ["graph.msgpack"]  # no temp files left behind
