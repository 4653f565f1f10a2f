"""`scout bus status` against a running stack: every service every time, and a clear non-zero exit when no service
(or no hub) answers."""

from __future__ import annotations

import json
import signal
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from common import keys as K
from common.bus import free_port
from common.testing import LoopbackBus
from scout.cli import main
from scout.stack import Stack, StackOptions
from services.sim.scenario import load_scenario


@pytest.fixture(autouse=True)
def _restore_signal_handlers() -> Iterator[None]:
    """``scout bus`` installs SIGINT/SIGTERM handlers (Ctrl-C ends ``echo``); give pytest its own back."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in saved.items():
        signal.signal(sig, handler)


def _status(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict, str]:
    code = main(["bus", *args, "status"])
    out, err = capsys.readouterr()
    return code, json.loads(out), err


def test_status_lists_all_four_services_in_20_of_20_calls(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = load_scenario("simple")
    opts = StackOptions(scenario_path=Path(scenario.path).resolve(), vocabulary=list(scenario.vocabulary),
                        perception="simulated", port=free_port(), namespace=f"t-{uuid.uuid4().hex[:8]}",
                        out_dir=tmp_path / "stack", extra_env={"sim": {"SCOUT_WIDTH": "160", "SCOUT_HEIGHT": "120"}})
    with Stack(opts, handle_signals=False) as stack:
        assert stack.wait_ready(timeout_s=90.0) == set()
        listed = []
        t0 = time.monotonic()
        for _ in range(20):
            code, report, err = _status(capsys, "--connect", f"tcp/127.0.0.1:{opts.port}", "--namespace",
                                        opts.namespace)
            assert code == 0, err
            listed.append(set(report["alive"]) >= set(K.SERVICES) and report["missing"] == [])
        per_call_s = (time.monotonic() - t0) / 20
    assert listed == [True] * 20, listed
    assert "bus-tool" not in report["alive"]  # the tool itself is not a service
    assert set(report["stats"]) >= set(K.SERVICES)
    assert per_call_s < 3.0


def test_status_without_services_or_hub_exits_1_with_a_clear_line(bus: LoopbackBus,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    code, report, err = _status(capsys, "--connect", bus.endpoint, "--namespace", bus.namespace)
    assert code == 1 and report["alive"] == [] and report["missing"] == list(K.SERVICES)
    assert f"no service answered at {bus.endpoint} (namespace {bus.namespace!r}" in err
    t0 = time.monotonic()
    code = main(["bus", "--connect", f"tcp/127.0.0.1:{free_port()}", "status"])  # nothing listens there
    _, err = capsys.readouterr()
    assert code == 1 and "cannot open a Zenoh client session" in err and "--connect" in err
    assert time.monotonic() - t0 < 5.0
