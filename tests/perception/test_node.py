"""Integration: the real ``python -m services.perception`` process on the loopback bus."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from common import keys as K
from common.bus import Node
from common.messages import Observations, Vocabulary
from common.testing import LoopbackBus, start_service, wait_until
from services.perception.backends import DEFAULT_TAU
from services.perception.synthetic import synthetic_frame

VOCAB = "cereal box,mug,clock,table,stapler"


def _stats(client: Node) -> dict[str, int]:
    stats = client.get_stats("perception", timeout_s=3.0)
    return stats.counters if stats is not None else {}


@pytest.mark.parametrize("backend", ["simulated", "embedded"])
def test_service_answers_frames_and_vocabulary(bus: LoopbackBus, client: Node, backend: str) -> None:
    frame, gt = synthetic_frame(frame_id=5, width=160, height=120)
    gt_queries = []
    client.queryable(K.GROUND_TRUTH, lambda _req: gt_queries.append(1) or gt)
    received: list[Observations] = []
    got = threading.Event()

    def on_obs(msg: Observations) -> None:
        received.append(msg)
        got.set()

    client.subscribe(K.OBSERVATIONS, on_obs)
    frames = client.publisher(K.FRAME, block=True)
    proc = start_service("services.perception", env={**bus.env(), "SCOUT_BACKEND": backend, "SCOUT_VOCABULARY": VOCAB,
                                                     "SCOUT_MIN_MASK_PIXELS": "40", "SCOUT_MIN_POINTS": "5"})
    try:
        assert not client.wait_for_services(["perception"], timeout_s=40), proc.log_text()
        voc = client.get(K.VOCABULARY, timeout_s=5.0)
        assert isinstance(voc, Vocabulary), proc.log_text()
        assert voc.labels == VOCAB.split(",")
        assert voc.logit_scale == pytest.approx(DEFAULT_TAU[backend])  # the tau its label_scores use
        assert np.allclose(np.linalg.norm(voc.embeddings, axis=1), 1.0, atol=1e-4)

        # A bad frame (no depth at all) is rejected and counted; no observations are sent for it.
        bad = dataclasses.replace(frame, frame_id=4, depth=np.zeros_like(frame.depth))
        frames.put(bad)
        assert wait_until(lambda: _stats(client).get(f"rejected.{K.FRAME}", 0) >= 1, timeout_s=15), proc.log_text()

        # Frames may be lost before the subscription matches: resend until observations for frame 5 arrive.
        assert wait_until(lambda: got.is_set() or frames.put(frame), timeout_s=30, period_s=1.0), proc.log_text()
        msg = next(m for m in received if m.frame_id == 5)
        assert msg.backend == backend
        assert msg.vocabulary_id == voc.vocabulary_id
        assert len(msg.observations) >= 3
        assert all(o.f_vis.shape == (voc.embeddings.shape[1],) for o in msg.observations)
        assert not any(m.frame_id == 4 for m in received)
        if backend == "simulated":
            assert gt_queries, "the simulated backend must fetch the ground-truth labels"
            assert {o.label for o in msg.observations} <= set(VOCAB.split(","))
    finally:
        code = proc.stop()
    assert code == 0, proc.log_text()
