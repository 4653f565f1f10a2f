"""Shared fixtures: an isolated loopback bus with its hub running in the test process."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from common.bus import Node
from common.testing import LoopbackBus, RouterSession


@pytest.fixture
def bus() -> Iterator[LoopbackBus]:
    """A fresh port and namespace with a router session listening on it."""
    lb = LoopbackBus()
    with RouterSession(lb):
        yield lb


@pytest.fixture
def client(bus: LoopbackBus) -> Iterator[Node]:
    """A test-side node on the bus (no signal handlers: pytest owns them)."""
    with Node("test-client", bus.peer_config(), handle_signals=False) as node:
        yield node
