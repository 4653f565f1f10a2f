"""The Rerun view logs frames, graphs and statuses from the bus into an .rrd file that Rerun can read back."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from common import keys as K
from common.bus import Node
from common.samples import sample_messages
from common.testing import LoopbackBus, wait_until
from scout.viewer import RerunView, entropy_colour

SAMPLES = sample_messages()


def test_entropy_colour_runs_green_to_red() -> None:
    assert entropy_colour(0.0, 1.0)[1] > entropy_colour(1.0, 1.0)[1]
    assert entropy_colour(1.0, 1.0)[0] > entropy_colour(0.0, 1.0)[0]


def test_view_writes_a_readable_recording(bus: LoopbackBus, client: Node, tmp_path: Path) -> None:
    rrd = tmp_path / "mission.rrd"
    with Node("viewer", bus.peer_config(), handle_signals=False) as vnode, RerunView(vnode, rrd_path=rrd) as view:
        pubs = {k: client.publisher(k, block=True) for k in (K.FRAME, K.GRAPH_UPDATE, K.MISSION_STATUS)}
        assert wait_until(lambda: all(p.has_subscribers for p in pubs.values()), timeout_s=10.0)
        for k, p in pubs.items():
            p.put(SAMPLES[k])
        assert wait_until(lambda: view.logged == 3, timeout_s=10.0)
    # Read the file back with the Rerun CLI that ships with rerun-sdk.
    rerun_cli = Path(sys.executable).with_name("rerun")
    out = subprocess.run([str(rerun_cli), "rrd", "print", str(rrd)], capture_output=True, text=True, timeout=60,
                         env={**os.environ, "HOME": str(tmp_path)}, check=True).stdout
    for entity in ("/world/graph/nodes", "/world/graph/edges", "/world/camera/rgb", "/world/trajectory",
                   "/plots/entropy/mean", "/world/scans/frame_0009"):
        assert f"- {entity} -" in out, entity
