"""Secured transport on loopback, against the committed router configuration (deploy/zenoh/router-secure.json5) run
by a separate router process: TLS with client certificates, user/password, and the access-control policy."""

from __future__ import annotations

import subprocess
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from common import keys as K
from common.bus import BusConfig, Node
from common.samples import sample_messages
from common.testing import free_port, wait_until

SAMPLES = sample_messages()


@pytest.fixture(scope="module")
def secure_router(certs: Path, kit: Any, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with kit.RouterProcess(kit.secure_router_args(certs, endpoint), log_dir=tmp_path_factory.mktemp("router"),
                           endpoint=endpoint) as router:
        yield router


def _opens(bus: BusConfig) -> bool:
    node = Node("sim", bus, handle_signals=False)
    try:
        node.open()
    except ConnectionError:
        return False
    node.close()
    return True


def test_valid_credentials_open_and_anything_less_is_refused(secure_router: Any, certs: Path, kit: Any,
                                                              tmp_path: Path) -> None:
    ep = secure_router.endpoint
    assert _opens(kit.secure_bus(certs, ep, "sim"))
    assert not _opens(kit.secure_bus(certs, ep, "sim", user="", password="")), "no password"
    assert not _opens(kit.secure_bus(certs, ep, "sim", password="wrong")), "wrong password"
    assert not _opens(kit.secure_bus(certs, ep, "sim", user="intruder", password="x")), "unknown user"
    assert not _opens(kit.secure_bus(certs, ep, "sim", tls_cert="", tls_key="")), "no client certificate"
    assert not _opens(kit.secure_bus(certs, ep, "sim", mtls=False)), "certificate configured but mTLS off"
    assert not _opens(kit.secure_bus(certs, ep, "sim", connect=[ep.replace("tls/", "tcp/")])), "plain TCP"
    # A certificate from another CA (same names) is refused too.
    rogue = tmp_path / "rogue"
    subprocess.run([str(kit.REPO_ROOT / "scripts" / "make_certs.sh"), str(rogue), "sim"], check=True,
                   capture_output=True)
    assert not _opens(kit.secure_bus(certs, ep, "sim", tls_cert=str(rogue / "sim.pem"),
                                     tls_key=str(rogue / "sim.key")))


def test_each_service_writes_only_its_own_keys(secure_router: Any, certs: Path, kit: Any) -> None:
    ep = secure_router.endpoint
    got: Counter[str] = Counter()
    arrived: list[str] = []  # every key, in arrival order: one subscriber, so one callback thread, in link order
    with (Node("bus-tool", kit.secure_bus(certs, ep, "bus-tool"), handle_signals=False) as reader,
          Node("perception", kit.secure_bus(certs, ep, "perception"), handle_signals=False) as perception,
          Node("sim", kit.secure_bus(certs, ep, "sim"), handle_signals=False) as sim):
        for key in (K.GOAL, K.OBSERVATIONS, K.FRAME):
            reader.subscribe(key, lambda _msg, key=key: got.update([key]))
        reader.subscribe_raw("**", lambda key, _payload: arrived.append(key))
        sim.queryable(K.OCCUPANCY, lambda _req: SAMPLES[K.OCCUPANCY])
        perception.queryable(K.GRAPH_STATE, lambda _req: SAMPLES[K.GRAPH_STATE])  # graph's queryable: denied
        perception.session.liveliness().declare_token(K.alive_key("robot0", "planner"))  # impersonation: denied
        goal, obs, frame = (perception.publisher(K.GOAL), perception.publisher(K.OBSERVATIONS),
                            sim.publisher(K.FRAME, block=True))
        assert wait_until(lambda: obs.has_subscribers and frame.has_subscribers, timeout_s=10)
        for _ in range(5):
            goal.put(SAMPLES[K.GOAL])  # sent first on the same link as the observations that must arrive
            obs.put(SAMPLES[K.OBSERVATIONS])
            frame.put(SAMPLES[K.FRAME])
        assert wait_until(lambda: got[K.OBSERVATIONS] >= 5 and got[K.FRAME] >= 5, timeout_s=10), got
        assert reader.get(K.OCCUPANCY, timeout_s=5) is not None
        assert reader.get(K.GRAPH_STATE, timeout_s=1) is None
        assert reader.alive_services() == {"bus-tool", "perception", "sim"}
        stats = reader.get_stats("sim")
        assert stats is not None and stats.counters["tx.sim/frame"] == 5
        # No wait needed: each goal went out on the perception session before an observation that has arrived, and
        # the router forwards one link's messages in order, so a goal that passed would be ahead of them in arrived.
        assert wait_until(lambda: arrived.count(K.OBSERVATIONS) >= 5, timeout_s=10), arrived
        assert K.GOAL not in arrived and got[K.GOAL] == 0
        assert perception.counters["tx.planner/goal"] == 5  # they were sent: the router dropped them


def test_a_password_does_not_work_with_another_services_certificate(secure_router: Any, certs: Path,
                                                                    kit: Any) -> None:
    ep = secure_router.endpoint
    got: list[str] = []
    with (Node("bus-tool", kit.secure_bus(certs, ep, "bus-tool"), handle_signals=False) as reader,
          Node("perception", kit.secure_bus(certs, ep, "perception"), handle_signals=False) as control,
          Node("mixed", kit.secure_bus(certs, ep, "perception", tls_cert=str(certs / "sim.pem"),
                                       tls_key=str(certs / "sim.key")), handle_signals=False) as mixed):
        reader.subscribe(K.OBSERVATIONS, lambda msg: got.append(msg.backend))
        reader.subscribe(K.FRAME, lambda _msg: got.append("frame"))
        ok = control.publisher(K.OBSERVATIONS)
        obs, frame = mixed.publisher(K.OBSERVATIONS), mixed.publisher(K.FRAME)
        assert wait_until(lambda: ok.has_subscribers, timeout_s=10)
        for _ in range(3):
            obs.put(SAMPLES[K.OBSERVATIONS])
            frame.put(SAMPLES[K.FRAME])
        time.sleep(0.2)
        ok.put(replace(SAMPLES[K.OBSERVATIONS], backend="control"))
        assert wait_until(lambda: "control" in got, timeout_s=10)
        # The one negative check here that still rests on a quiet period: the router drops everything the mixed
        # session sends (publications, queries, declarations), so nothing on its link can serve as a barrier, and
        # messages of two sessions have no order between them.
        time.sleep(0.2)
        # Neither role's policy matches user=perception with CN=sim: nothing of the mixed session passes.
        assert got == ["control"]


def test_healthcheck_runs_with_the_services_credentials(secure_router: Any, certs: Path, kit: Any) -> None:
    ep = secure_router.endpoint
    with Node("graph", kit.secure_bus(certs, ep, "graph"), handle_signals=False):
        ok = kit.run_tool([str(kit.HEALTHCHECK), "graph"], env=kit.secure_env(certs, ep, "graph"))
        assert ok.returncode == 0, ok.stderr
        env = kit.secure_env(certs, ep, "graph")
        env["SCOUT_BUS__PASSWORD"] = "wrong"
        refused = kit.run_tool([str(kit.HEALTHCHECK), "graph"], env=env)
        assert refused.returncode == 1 and "unhealthy" in refused.stderr


def test_tls_without_client_certificates(certs: Path, kit: Any, tmp_path: Path) -> None:
    """The lighter variant: server-side TLS and passwords; the ACL then matches user names only."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    with kit.RouterProcess(kit.secure_router_args(certs, endpoint, mtls=False), log_dir=tmp_path, endpoint=endpoint):
        assert not _opens(kit.secure_bus(certs, endpoint, "planner", mtls=False, user="", password=""))
        got: list[Any] = []
        with (Node("bus-tool", kit.secure_bus(certs, endpoint, "bus-tool", mtls=False), handle_signals=False) as r,
              Node("planner", kit.secure_bus(certs, endpoint, "planner", mtls=False), handle_signals=False) as p):
            # One subscriber for both keys: its callback sees the planner link's messages in the order sent, so
            # once the third goal is in, a graph update that passed (each was sent before a goal) would be too.
            r.subscribe_raw("**", lambda key, _payload: got.append(key))
            pub, bad = p.publisher(K.GOAL), p.publisher(K.GRAPH_UPDATE)
            assert wait_until(lambda: pub.has_subscribers, timeout_s=10)
            for _ in range(3):
                bad.put(SAMPLES[K.GRAPH_UPDATE])
                pub.put(SAMPLES[K.GOAL])
            assert wait_until(lambda: got.count(K.GOAL) >= 3, timeout_s=10), got
            assert got == [K.GOAL] * 3
