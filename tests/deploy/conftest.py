"""Fixtures of the deployment tests: processes started by path (router, healthcheck, stand-in services), a test CA
made once per session by scripts/make_certs.sh, and bus settings for client sessions with or without credentials."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path

import pytest

from common.bus import BusConfig
from common.testing import REPO_ROOT, ServiceProcess, free_port

ROUTER = REPO_ROOT / "deploy" / "router.py"
HEALTHCHECK = REPO_ROOT / "deploy" / "healthcheck.py"
FAKE = Path(__file__).resolve().parent / "fake_service.py"
SECURE_CONFIG = REPO_ROOT / "deploy" / "zenoh" / "router-secure.json5"


def child_env(extra: Mapping[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCOUT_")}  # the parent's settings must not leak
    env.update({"PYTHONUNBUFFERED": "1", **extra})
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO_ROOT), os.environ.get("PYTHONPATH", "")]))
    return env


def spawn(argv: list[str], *, name: str, log_dir: Path, env: Mapping[str, str] | None = None) -> ServiceProcess:
    """Start ``python ARGV...`` from the repository root, output to a log file."""
    log_path = log_dir / f"{name}-{uuid.uuid4().hex[:6]}.log"
    with open(log_path, "wb") as out:
        popen = subprocess.Popen([sys.executable, *argv], env=child_env(env or {}), stdout=out,
                                 stderr=subprocess.STDOUT, cwd=REPO_ROOT)
    return ServiceProcess(name, popen, log_path)


def run_tool(argv: list[str], *, env: Mapping[str, str], timeout_s: float = 30.0) -> subprocess.CompletedProcess[str]:
    """Run a short-lived tool (healthcheck, ``scout bus ...``) to completion."""
    return subprocess.run([sys.executable, *argv], env=child_env(env), cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=timeout_s, check=False)


def bus_env(endpoint: str, *, robot: str = "robot0", namespace: str = "", **fields: str) -> dict[str, str]:
    """Environment of a client-mode process on ``endpoint`` (``fields``: more SCOUT_BUS__<FIELD> values)."""
    env = {"SCOUT_BUS__MODE": "client", "SCOUT_BUS__CONNECT": endpoint, "SCOUT_BUS__ROBOT": robot,
           "SCOUT_BUS__NAMESPACE": namespace}
    env.update({f"SCOUT_BUS__{k.upper()}": v for k, v in fields.items()})
    return env


class RouterProcess:
    """``deploy/router.py`` as a separate process, stopped on exit."""

    def __init__(self, args: list[str], *, log_dir: Path, endpoint: str) -> None:
        self.args, self.log_dir, self.endpoint = args, log_dir, endpoint
        self.proc: ServiceProcess | None = None

    def __enter__(self) -> RouterProcess:
        self.proc = spawn([str(ROUTER), *self.args], name="router", log_dir=self.log_dir)
        if not self.proc.wait_for_log("router up", timeout_s=20):
            text = self.proc.log_text()
            self.proc.stop()
            raise RuntimeError(f"router did not start:\n{text}")
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc is not None
        code = self.proc.stop()
        assert code == 0, f"router exit code {code}:\n{self.proc.log_text()}"


@pytest.fixture
def plain_router(tmp_path: Path) -> Iterator[RouterProcess]:
    """A router process on a free loopback TCP port."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with RouterProcess(["--listen", endpoint], log_dir=tmp_path, endpoint=endpoint) as router:
        yield router


@pytest.fixture(scope="session")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """CA, router and per-role certificates and passwords from scripts/make_certs.sh (once per session)."""
    out = tmp_path_factory.mktemp("certs")
    subprocess.run([str(REPO_ROOT / "scripts" / "make_certs.sh"), str(out)], check=True, capture_output=True)
    return out


def passwords(certs_dir: Path) -> dict[str, str]:
    return dict(line.split(":", 1) for line in (certs_dir / "users.txt").read_text().split())


def secure_router_args(certs_dir: Path, endpoint: str, *, mtls: bool = True) -> list[str]:
    """The committed secured router configuration, with this test's certificate paths and endpoint."""
    import json

    from common.security import access_control

    args = ["--config", str(SECURE_CONFIG), "--cfg", f"listen/endpoints={json.dumps([endpoint])}"]
    for key, file in (("root_ca_certificate", "ca.pem"), ("listen_certificate", "router.pem"),
                      ("listen_private_key", "router.key")):
        args += ["--cfg", f"transport/link/tls/{key}={json.dumps(str(certs_dir / file))}"]
    args += ["--cfg", f"transport/auth/usrpwd/dictionary_file={json.dumps(str(certs_dir / 'users.txt'))}"]
    if not mtls:
        args += ["--cfg", "transport/link/tls/enable_mtls=false",
                 "--cfg", f"access_control={json.dumps(access_control(mtls=False))}"]
    return args


def secure_bus(certs_dir: Path, endpoint: str, role: str, *, mtls: bool = True, **changes: object) -> BusConfig:
    """Client settings of ``role`` (certificate + password); ``changes`` remove or falsify parts of them."""
    fields: dict[str, object] = {
        "mode": "client", "connect": [endpoint], "tls_root_ca": str(certs_dir / "ca.pem"), "mtls": mtls,
        "user": role, "password": passwords(certs_dir)[role], "open_timeout_s": 0.0,
        "tls_cert": str(certs_dir / f"{role}.pem") if mtls else "",
        "tls_key": str(certs_dir / f"{role}.key") if mtls else "",
    }
    fields.update(changes)
    return BusConfig(**fields)  # type: ignore[arg-type]


def secure_env(certs_dir: Path, endpoint: str, role: str) -> dict[str, str]:
    """SCOUT_BUS__* of ``role`` on the secured router, as compose.secure.yaml sets them."""
    return bus_env(endpoint, tls_root_ca=str(certs_dir / "ca.pem"), tls_cert=str(certs_dir / f"{role}.pem"),
                   tls_key=str(certs_dir / f"{role}.key"), mtls="true", user=role,
                   password=passwords(certs_dir)[role])


@pytest.fixture(scope="session")
def kit() -> object:
    """This module's helpers for the test files (conftest modules cannot be imported under importlib mode)."""
    return sys.modules[__name__]
