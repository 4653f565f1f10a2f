"""Rendered frames -> the correlated simulated sensor -> the graph core, under both beliefs (issue: robust beliefs).

The world is pybullet's rendering of the shipped ``simple`` scene and the sensor is the ``simulated`` backend with
its default, correlated errors; nothing of the planner is involved. Eight frames from the start pose repeat the
same viewpoint, so their errors are correlated: the paper's update multiplies them into certainty, of a wrong
label for some objects; the Dirichlet belief counts the repeated view once and stays uncertain.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.messages import Frame
from services.graph.core import CameraView, Psgg, Vocab
from services.graph.params import PsggParams
from services.perception.backends import DEFAULT_TAU, build_perceiver
from services.perception.config import PerceptionConfig
from services.perception.text import MiniLMEncoder
from services.sim.scenario import load_scenario
from services.sim.world import World


@pytest.fixture(scope="module")
def beliefs_after_repeated_views() -> dict[str, list[tuple[str, str, float]]]:
    scen = load_scenario("simple")
    world = World.from_scenario(scen)
    try:
        gt = world.ground_truth()
        encoder = MiniLMEncoder()
        vocab = list(scen.vocabulary)
        perceiver = build_perceiver(PerceptionConfig(backend="simulated", vocabulary=vocab), encoder=encoder)
        perceiver.detector.set_ground_truth(gt)  # type: ignore[attr-defined]
        v = Vocab.create(vocabulary_id="v", model_id=encoder.model_id, labels=vocab, embeddings=encoder.encode(vocab),
                         logit_scale=DEFAULT_TAU["simulated"])
        graphs = {b: Psgg(PsggParams(belief=b), v) for b in ("paper", "dirichlet")}
        T = world.camera_pose_for(world.start_pose)
        r = world.render(T)
        for fid in range(8):
            frame = Frame(frame_id=fid, goal_id=0, stamp_s=float(fid), T_world_cam=T, intrinsics=r.intrinsics,
                          rgb=r.rgb, depth=r.depth, segmentation=r.segmentation)
            obs = perceiver.process(frame)
            for g in graphs.values():
                g.integrate(list(obs.observations), frame_id=fid, camera_xy=(float(T[0, 3]), float(T[1, 3])),
                            camera=CameraView(depth=r.depth, intrinsics=r.intrinsics, T_world_cam=T))
        out: dict[str, list[tuple[str, str, float]]] = {}
        for b, g in graphs.items():
            rows = []
            for n in g.to_message(version=1, frame_id=7, stamp_s=0.0).nodes:
                truth = min(gt.objects, key=lambda o: float(np.linalg.norm(
                    (np.asarray(o.box_min) + np.asarray(o.box_max)) / 2.0 - n.center)))
                rows.append((truth.label, n.label, n.entropy))
            out[b] = rows
        return out
    finally:
        world.close()


CERTAIN_NATS = 0.15  # one bar for both beliefs: below it a label is held with P > ~0.97


def test_the_paper_update_becomes_certain_of_wrong_labels(beliefs_after_repeated_views) -> None:
    certain_wrong = [(t, p) for t, p, h in beliefs_after_repeated_views["paper"] if p != t and h < CERTAIN_NATS]
    assert len(certain_wrong) >= 2, beliefs_after_repeated_views["paper"]


def test_the_dirichlet_belief_is_never_certain_of_a_wrong_label(beliefs_after_repeated_views) -> None:
    # one view is worth kappa = 3 draws, so a single sharp view already leans (entropy ~0.5 nats); the eight
    # repeats add nothing to it, where the paper's update multiplies them into certainty
    rows = beliefs_after_repeated_views["dirichlet"]
    assert len(rows) >= 10
    assert all(p == t or h > 2 * CERTAIN_NATS for t, p, h in rows), rows
