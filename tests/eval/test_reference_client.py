"""The wire protocol from the outside: `scout up` on loopback, and the reference client (docs/examples/client.py,
eclipse-zenoh and msgpack only) exchanging every message type with the running services, each error reply included.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from common import messages as m
from common.testing import REPO_ROOT, wait_until

CLIENT = REPO_ROOT / "docs" / "examples" / "client.py"
LOOPBACK_V4 = "0100007F"  # 127.0.0.1 as /proc/net/tcp writes it
LOOPBACK_V6 = "00000000000000000000000001000000"  # ::1


@dataclass
class Up:
    proc: subprocess.Popen[str]
    out: Path
    namespace: str
    endpoint: str

    def output(self) -> str:
        log = self.out / "up.log"
        return log.read_text(errors="replace") if log.exists() else ""


@pytest.fixture(scope="module")
def up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Up]:
    out = tmp_path_factory.mktemp("up")
    namespace = f"t-{uuid.uuid4().hex[:8]}"
    cmd = [sys.executable, "-m", "scout", "up", "--scenario", "simple", "--perception", "simulated", "--port", "0",
           "--namespace", namespace, "--out", str(out)]
    with open(out / "up.log", "w") as log:
        proc = subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT, text=True,
                                env={"OPENBLAS_NUM_THREADS": "1", **os.environ, "PYTHONUNBUFFERED": "1"})
    stack = Up(proc, out, namespace, "")
    try:
        assert wait_until(lambda: "services alive" in stack.output() or proc.poll() is not None, timeout_s=90.0)
        assert "services alive" in stack.output(), stack.output()[-3000:]
        stack.endpoint = (out / "endpoint.txt").read_text().strip()
        yield stack
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def test_scout_up_prints_and_writes_a_loopback_endpoint(up: Up) -> None:
    assert up.endpoint.startswith("tcp/127.0.0.1:"), up.endpoint
    assert f"hub listening on {up.endpoint}" in up.output()


def _descendants(pid: int) -> list[int]:
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # the process ended meanwhile
        parents[int(stat.parent.name)] = int(fields[1])
    out, frontier = [pid], [pid]
    while frontier:
        children = [p for p, ppid in parents.items() if ppid in frontier]
        out += children
        frontier = children
    return out


def _socket_inodes(pid: int) -> set[str]:
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def _bound_sockets(inodes: set[str]) -> list[tuple[str, str]]:
    """(table, local address) of every listening TCP socket and every bound UDP socket among ``inodes``."""
    found = []
    for table in ("tcp", "tcp6", "udp", "udp6"):
        lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        for line in lines:
            cols = line.split()
            local, state, inode = cols[1], cols[3], cols[9]
            if inode in inodes and (state == "0A" or table.startswith("udp")):
                found.append((table, local))
    return found


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_no_service_socket_listens_on_a_non_loopback_address(up: Up) -> None:
    pids = _descendants(up.proc.pid)
    assert len(pids) >= 5, pids  # scout up and its four services
    inodes = set().union(*(_socket_inodes(p) for p in pids))
    bound = _bound_sockets(inodes)
    assert bound, "the hub listens somewhere"
    port = f"{int(up.endpoint.rsplit(':', 1)[1]):04X}"
    assert bound == [("tcp", f"{LOOPBACK_V4}:{port}")], bound  # only the hub, on loopback
    assert all(addr.split(":")[0] in (LOOPBACK_V4, LOOPBACK_V6) for _table, addr in bound)


def test_the_reference_client_imports_only_zenoh_and_msgpack() -> None:
    text = CLIENT.read_text()
    imports = {line.split()[1].split(".")[0] for line in text.splitlines()
               if line.startswith(("import ", "from ")) and not line.startswith("from __future__")}
    assert imports - set(sys.stdlib_module_names) == {"msgpack", "zenoh"}


def test_the_reference_client_exchanges_every_message_type(up: Up, tmp_path: Path) -> None:
    cmd = [sys.executable, str(CLIENT), "--connect", up.endpoint, "--namespace", up.namespace,
           "--schemas", str(REPO_ROOT / "common" / "schemas"), "--max-observations", "2", "--mission-timeout", "60"]
    # Within the suite's 120 s per test, the fixture's start-up included.
    proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=100,
                          env={**os.environ, "PYTHONPATH": ""})  # nothing of this repository importable
    assert proc.stdout, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["problems"] == [], json.dumps(out, indent=1)
    assert proc.returncode == 0
    assert out["start"]["accepted"] is True and out["mission"]["done"]
    assert out["mission"]["steps"] == 2 and out["mission"]["graph_updates"] >= 1
    assert out["query"]["kind"] == "ok" and out["query"]["matches"] >= 1
    for case, err in out["errors"].items():
        code = case.rsplit(" ", 1)[-1]
        assert err["code"] == code and err["reason"], case
        want = m.CommandReply.TYPE if case.startswith("mission/command") else m.ErrorReply.TYPE
        assert err["type"] == want, case
    assert out["errors"]["graph/query invalid_field"]["field"] == "top_k"
    assert out["errors"]["graph/query rejected"]["field"] == "embedding"
    assert out["errors"]["mission/command query invalid_field"]["field"] == "seed"
    # Every message type a service sends or answers with crossed the client's session (it sent the requests).
    sent_by_client = {m.GraphQuery.TYPE, m.MissionCommand.TYPE}
    assert set(out["types_seen"]) | sent_by_client == {c.TYPE for c in m.ALL_MESSAGES}, out["types_seen"]


def test_bus_status_lists_every_service_every_time(up: Up) -> None:
    for _ in range(3):
        proc = subprocess.run([sys.executable, "-m", "scout", "bus", "--connect", up.endpoint, "--namespace",
                               up.namespace, "status"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr[-2000:]
        report = json.loads(proc.stdout)
        assert report["missing"] == [] and {"sim", "perception", "graph", "planner"} <= set(report["alive"])
