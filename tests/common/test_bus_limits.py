"""Payload limits derived from the configuration (camera resolution, vocabulary size), checked on the declared
shapes before the bus copies or the decoder allocates anything (issue 16)."""

from __future__ import annotations

import dataclasses
import logging
import tracemalloc

import numpy as np
import pytest

import common.bus as bus_mod
from common import keys as K
from common import messages as m
from common.bus import BusConfig, Node, PayloadLimit, check_declared_shapes, payload_limits
from common.samples import sample_messages
from common.testing import REPO_ROOT, LoopbackBus, wait_until

CAMERA = {"image_width": 320, "image_height": 240, "labels": 3, "embedding_dim": 8}


def _frame(width: int, height: int, frame_id: int = 1) -> m.Frame:
    sample = sample_messages(width=width, height=height)[K.FRAME]
    assert isinstance(sample, m.Frame)
    return dataclasses.replace(sample, frame_id=frame_id)


def _limit(rel: str) -> PayloadLimit:
    return payload_limits(**CAMERA)[rel]


def test_frame_within_the_camera_passes_and_a_bigger_one_is_named() -> None:
    assert check_declared_shapes(m.encode(_frame(320, 240)), _limit(K.FRAME)) is None
    assert check_declared_shapes(m.encode(_frame(160, 120)), _limit(K.FRAME)) is None
    reason = check_declared_shapes(m.encode(_frame(480, 160)), _limit(K.FRAME))  # as many pixels, too wide
    assert reason is not None
    assert reason.startswith("rgb: declared shape [160, 480, 3]") and "camera 320x240" in reason


def test_every_valid_sample_passes_its_limits() -> None:
    samples = sample_messages(width=64, height=48)
    for rel, limit in payload_limits(**CAMERA).items():
        msg = samples.get(rel)
        if msg is not None and K.KEYS[rel].message is type(msg):
            assert check_declared_shapes(m.encode(msg), limit) is None, rel


def test_vocabulary_and_observations_are_bounded_by_labels_and_camera() -> None:
    samples = sample_messages()
    vocab = samples[K.VOCABULARY]
    assert isinstance(vocab, m.Vocabulary)
    tight = payload_limits(image_width=320, image_height=240, labels=2, embedding_dim=8)
    reason = check_declared_shapes(m.encode(vocab), tight[K.VOCABULARY])
    assert reason is not None and reason.startswith("labels: declares 3 items, more than 2")
    obs = samples[K.OBSERVATIONS]
    assert isinstance(obs, m.Observations)
    small_camera = payload_limits(image_width=8, image_height=4, labels=3, embedding_dim=8)
    reason = check_declared_shapes(m.encode(obs), small_camera[K.OBSERVATIONS])
    assert reason is not None and reason.startswith("observations[].mask: declared shape [6, 10]")


def _forged_frame(shape: list[int]) -> bytes:
    """A frame whose rgb declares ``shape`` but carries 16 bytes: the decoder would read the whole message first."""
    import msgpack

    wire = msgpack.unpackb(m.encode(_frame(64, 48)), raw=False)
    wire["rgb"] = {"dtype": "uint8", "shape": shape, "data": b"\x00" * 16}
    return msgpack.packb(wire, use_bin_type=True)


def test_scan_reads_headers_only() -> None:
    big = m.encode(_frame(1280, 960))  # 13.5 MB
    tracemalloc.start()
    try:
        reason = check_declared_shapes(big, _limit(K.FRAME))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert reason is not None and "rgb" in reason
    assert peak < 256 * 1024, peak  # nothing of the payload's size was allocated
    assert "2147483648" in (check_declared_shapes(_forged_frame([2**31, 2**31, 3]), _limit(K.FRAME)) or "")
    # Truncated or non-msgpack input is left to the decoder, which names it.
    assert check_declared_shapes(big[:1000], _limit(K.FRAME)) is None
    assert check_declared_shapes(b"\xc1junk", _limit(K.FRAME)) is None


def test_bus_config_bounds_are_checked() -> None:
    with pytest.raises(ValueError, match="max_image_width"):
        BusConfig(max_image_width=0)


def test_node_refuses_frames_beyond_its_configured_camera_before_copying_them(
    bus: LoopbackBus, client: Node, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    copies: list[int] = []
    decoded: list[str] = []
    real_copy, real_decode = bus_mod._payload_bytes, bus_mod.decode

    def counting_copy(payload: object) -> bytes:
        data = real_copy(payload)  # type: ignore[arg-type]
        copies.append(len(data))
        return data

    def counting_decode(cls: type[m.Message], payload: bytes) -> m.Message:
        decoded.append(cls.__name__)
        return real_decode(cls, payload)

    monkeypatch.setattr(bus_mod, "_payload_bytes", counting_copy)
    monkeypatch.setattr(bus_mod, "decode", counting_decode)
    got: list[int] = []
    cfg = dataclasses.replace(bus.peer_config(), max_image_width=320, max_image_height=240)
    with Node("svc", cfg, handle_signals=False) as svc:
        svc.subscribe(K.FRAME, lambda f: got.append(f.frame_id))
        pub = client.publisher(K.FRAME, block=True)
        assert wait_until(lambda: pub.has_subscribers, timeout_s=5.0)
        with caplog.at_level(logging.WARNING, logger="scout.svc"):
            pub.put(_frame(640, 480, frame_id=1))  # 3.4 MB: well under the key's 64 MiB, over this camera
            pub.put(_frame(480, 160, frame_id=2))  # the camera's byte budget, but wider than it
            pub.put(_frame(320, 240, frame_id=3))
            assert wait_until(lambda: got == [3] and svc.counters[f"rejected.{K.FRAME}"] == 2, timeout_s=10.0)
        reasons = [r.fields["reason"] for r in caplog.records  # type: ignore[attr-defined]
                   if r.getMessage() == "message rejected"]
        assert "camera 320x240" in reasons[0] and "-byte limit" in reasons[0]
        assert reasons[1].startswith("rgb: declared shape [160, 480, 3]")
        # The 640x480 frame was never copied out of Zenoh; the too-wide one was copied but never decoded.
        assert len(copies) == 2 and max(copies) < 640 * 480 * 11
        assert decoded == ["Frame"]
        # A service may tighten its limits further from its own configuration (never loosen them).
        svc.limit_payloads(image_width=160, image_height=120, labels=99_999)
        assert svc.limits[K.FRAME].max_axes["rgb"] == (120, 160, 3)
        assert svc.limits[K.VOCABULARY].max_items["labels"] == cfg.max_labels
        pub.put(_frame(320, 240, frame_id=4))
        assert wait_until(lambda: svc.counters[f"rejected.{K.FRAME}"] == 3, timeout_s=10.0)
        assert got == [3]


def test_a_vocabulary_reply_beyond_the_configured_size_is_refused(bus: LoopbackBus, client: Node) -> None:
    labels = [f"label {i}" for i in range(40)]
    emb = np.eye(40, 64, dtype=np.float32)
    vocab = m.Vocabulary(vocabulary_id="v", model_id="test", labels=labels, embeddings=emb)
    with Node("perception", bus.peer_config(), handle_signals=False) as server:
        server.queryable(K.VOCABULARY, lambda _req: vocab)
        assert wait_until(lambda: client.get(K.VOCABULARY, timeout_s=1.0) is not None, timeout_s=10.0)
        client.limit_payloads(labels=32)
        assert client.get(K.VOCABULARY, timeout_s=1.0) is None
        assert client.counters[f"rejected.{K.VOCABULARY}"] >= 1


def test_the_launcher_limits_images_to_the_scenes_camera(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from scout.stack import bus_limits_env

    scene = tmp_path / "scene.yaml"
    scene.write_text((REPO_ROOT / "scenarios" / "simple.yaml").read_text().replace("width: 640,", "width: 320,")
                     .replace("height: 480,", "height: 200,"))
    assert bus_limits_env(scene) == {"SCOUT_BUS__MAX_IMAGE_WIDTH": "320", "SCOUT_BUS__MAX_IMAGE_HEIGHT": "200"}
    # a sim told to render larger than the scene's camera gets its frames through
    assert bus_limits_env(scene, {"SCOUT_WIDTH": "800"})["SCOUT_BUS__MAX_IMAGE_WIDTH"] == "800"
