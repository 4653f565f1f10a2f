"""The same interface tests for all three backends: simulated, embedded and openvocab (tiny random models)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.messages import Observations, Vocabulary, decode, encode
from services.perception.backends import pipeline_params
from services.perception.config import PerceptionConfig
from services.perception.core import Perceiver
from services.perception.embedded import ConSEEmbedder, DepthProposer
from services.perception.simulated import SimulatedSensor
from services.perception.synthetic import Box, shelf_scene, synthetic_frame

LABELS = ["cereal box", "mug", "clock", "table", "stapler"]
BACKENDS = ["simulated", "embedded", "openvocab"]


@pytest.fixture(scope="module", params=BACKENDS)
def perceiver(request, encoder) -> Perceiver:  # type: ignore[no-untyped-def]
    params = pipeline_params(PerceptionConfig(min_mask_pixels=40, min_points=5))
    if request.param == "simulated":
        sensor = SimulatedSensor(encoder=encoder, seed=0)
        sensor.set_ground_truth(synthetic_frame(width=32, height=24)[1])
        return Perceiver(backend="simulated", labels=LABELS, detector=sensor, segmenter=sensor, embedder=sensor,
                         params=params)
    if request.param == "embedded":
        prop = DepthProposer(min_mask_pixels=40, max_instance_extent_m=0.9, max_depth_m=8.0)
        return Perceiver(backend="embedded", labels=LABELS, detector=prop, segmenter=prop,
                         embedder=ConSEEmbedder(encoder=encoder), params=params)
    det, seg, emb = request.getfixturevalue("tiny_openvocab_stack")
    return Perceiver(backend="openvocab", labels=LABELS, detector=det, segmenter=seg, embedder=emb, params=params)


def test_vocabulary_message(perceiver: Perceiver) -> None:
    voc = decode(Vocabulary, encode(perceiver.vocabulary()))
    assert voc.labels == LABELS
    assert voc.embeddings.shape == (len(LABELS), perceiver.embedder.dim)
    assert np.allclose(np.linalg.norm(voc.embeddings, axis=1), 1.0, atol=1e-4)
    assert voc.vocabulary_id == perceiver.vocabulary_id
    assert voc.model_id == perceiver.embedder.model_id
    assert voc.logit_scale == pytest.approx(perceiver.params.tau)


def test_observations_of_a_frame(perceiver: Perceiver) -> None:
    frame, _ = synthetic_frame(frame_id=42, width=160, height=120)
    msg = decode(Observations, encode(perceiver.process(frame)))  # wire round trip validates every field
    assert msg.frame_id == 42 and msg.backend == perceiver.backend
    assert msg.vocabulary_id == perceiver.vocabulary_id
    assert np.allclose(msg.T_world_cam, frame.T_world_cam)
    assert msg.observations, "the synthetic shelf has three objects and a table in view"
    depth_pts_max_x = 3.06  # nothing in the scene lies beyond the back wall
    for o in msg.observations:
        x0, y0, x1, y1 = o.bbox_xyxy.tolist()
        assert 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120
        assert o.mask.shape == (y1 - y0, x1 - x0) and o.mask.dtype == bool
        assert o.points.dtype == np.float32 and o.points.shape[1] == 3
        assert (o.points[:, 0] > 0.4).all() and (o.points[:, 0] < depth_pts_max_x).all()  # world frame, in front
        assert o.f_vis.shape == (perceiver.embedder.dim,) and o.f_text.shape == (perceiver.embedder.dim,)
        assert np.linalg.norm(o.f_vis) == pytest.approx(1.0, abs=1e-4)
        assert o.label in LABELS
        assert o.label_scores is not None and o.label_scores.shape == (len(LABELS),)
        assert float(o.label_scores.sum()) == pytest.approx(1.0, abs=1e-4)
        assert np.allclose(o.f_text, perceiver.label_embeddings[LABELS.index(o.label)], atol=1e-4)


def test_every_backend_publishes_the_view_quality_of_its_masks(perceiver: Perceiver) -> None:
    """view_quality comes from the core for every backend (simulated included): the value of the observation's
    own mask in the frame (the factors themselves: test_core.test_view_quality_border_area_and_occlusion)."""
    from services.perception.core import view_quality

    frame, _ = synthetic_frame(frame_id=3, width=160, height=120)
    msg = decode(Observations, encode(perceiver.process(frame)))
    assert msg.observations
    for o in msg.observations:
        full = np.zeros(frame.depth.shape, bool)
        x0, y0, x1, y1 = o.bbox_xyxy.tolist()
        full[y0:y1, x0:x1] = o.mask
        assert o.view_quality == pytest.approx(view_quality(full, frame.depth), abs=1e-6)
        assert 0.0 < o.view_quality <= 1.0


def test_frame_with_nothing_gives_empty_observations(perceiver: Perceiver) -> None:
    floor_only = [Box((-1.0, -3.0, -0.02), (4.0, 3.0, 0.0), -1, (120, 120, 120))]
    frame, _ = synthetic_frame(frame_id=7, width=160, height=120, boxes=floor_only)
    if perceiver.backend == "openvocab":  # random weights see boxes anywhere: raise the bar instead
        perceiver.params = dataclasses.replace(perceiver.params, min_confidence=1.0)
    try:
        msg = perceiver.process(frame)
    finally:
        perceiver.params = dataclasses.replace(perceiver.params, min_confidence=0.0)
    assert msg.frame_id == 7 and msg.observations == []
    encode(msg)


def test_support_points_lie_on_the_objects() -> None:
    """With privileged masks the denoised points of each object must fall inside its box (2 cm slack)."""
    from services.perception.text import MiniLMEncoder

    enc = MiniLMEncoder()
    sensor = SimulatedSensor(encoder=enc)
    frame, gt = synthetic_frame(width=160, height=120)
    sensor.set_ground_truth(gt)
    p = Perceiver(backend="simulated", labels=LABELS, detector=sensor, segmenter=sensor, embedder=sensor,
                  params=pipeline_params(PerceptionConfig(min_mask_pixels=20, min_points=5)))
    boxes = {b.object_id: b for b in shelf_scene()}
    obs = p.process(frame).observations
    assert len(obs) == 4
    for o in obs:
        centre = o.points.mean(axis=0)
        hit = [b for b in boxes.values() if b.object_id >= 0
               and np.all(centre >= np.array(b.box_min) - 0.02) and np.all(centre <= np.array(b.box_max) + 0.02)]
        assert len(hit) == 1
        b = hit[0]
        assert np.all(o.points >= np.array(b.box_min) - 0.02) and np.all(o.points <= np.array(b.box_max) + 0.02)
