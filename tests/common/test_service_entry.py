"""The shared service entry point and crash-safe writes."""

from __future__ import annotations

import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from common.fileio import atomic_write_bytes
from common.service import service_main
from common.testing import REPO_ROOT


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


STOPPED_DURING_START_UP = """
import os, signal, time
from dataclasses import dataclass
from common.service import service_main

@dataclass(kw_only=True)
class Cfg:
    log_level: str = "INFO"

def run(_cfg):
    os.kill(os.getpid(), signal.SIGTERM)  # e.g. docker compose down while the world or the models load
    time.sleep(30)
    raise SystemExit(3)  # not reached: start-up is abandoned at the signal

service_main("demo", Cfg, run, argv=[])
print("returned", signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)
"""


def test_sigterm_during_start_up_exits_0_at_once() -> None:
    proc = subprocess.run([sys.executable, "-c", STOPPED_DURING_START_UP], capture_output=True, text=True,
                          timeout=20, cwd=REPO_ROOT, env={"PYTHONPATH": str(REPO_ROOT), "PATH": ""})
    assert proc.returncode == 0, proc.stderr
    assert "demo: stopped before serving (SIGTERM during start-up)" in proc.stderr
    assert proc.stdout.strip() == "returned True"  # the default handlers are back once it returns


def test_handlers_are_restored_in_process() -> None:
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    service_main("demo", DemoConfig, lambda cfg: None, argv=[])
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
