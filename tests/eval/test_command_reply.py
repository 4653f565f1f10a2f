"""The launcher hears the planner's refusal of its start command (mission/command_reply) and stops waiting."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from common import keys as K
from common import messages as m
from common.bus import Node, RequestError
from common.testing import LoopbackBus
from scout.stack import run_mission


@dataclass
class FakeStack:
    node: Node
    events: list[str] = field(default_factory=list)

    def poll(self) -> None:
        """No supervised services here."""

    def on_event(self, text: str) -> None:
        self.events.append(text)


def test_a_refused_start_ends_the_wait_with_the_reason(bus: LoopbackBus, client: Node) -> None:
    def refuse(cmd: m.MissionCommand) -> m.CommandReply:
        raise RequestError("rejected", "the robot is docked", field="command")

    with Node("planner", bus.peer_config(), handle_signals=False) as planner:
        planner.command(K.MISSION_COMMAND, refuse)
        stack = FakeStack(client)
        started = time.monotonic()
        record = run_mission(stack, method="scout", max_observations=3, seed=0,  # type: ignore[arg-type]
                             idle_timeout_s=30.0)
    assert record.rejected is not None and record.rejected.code == "rejected"
    assert record.statuses == [] and time.monotonic() - started < 20.0
    assert stack.events == ["the planner refused the start command: rejected (command): the robot is docked"]
