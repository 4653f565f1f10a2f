"""Message contracts: round trips, golden files, and rejection of everything a subscriber must not trust."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common import keys as K
from common import messages as m
from common.samples import sample_errors, sample_messages, sample_requests

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"
SAMPLES = sample_messages()


def assert_same(a: object, b: object, path: str = "") -> None:
    """Deep equality for messages holding numpy arrays."""
    assert type(a) is type(b), f"{path}: {type(a)} != {type(b)}"
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape, path  # type: ignore[union-attr]
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif dataclasses.is_dataclass(a):
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, list):
        assert len(a) == len(b), path  # type: ignore[arg-type]
        for i, (x, y) in enumerate(zip(a, b, strict=True)):  # type: ignore[call-overload]
            assert_same(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_every_key_has_a_sample_and_every_type_is_covered() -> None:
    assert set(SAMPLES) == set(K.KEYS)
    covered = {type(msg) for msg in SAMPLES.values()} | {type(r) for r in sample_requests().values()}
    covered |= {type(e) for e in sample_errors().values()}
    assert covered | {m.ServiceStats} == set(m.ALL_MESSAGES)


@pytest.mark.parametrize("key", sorted(SAMPLES))
def test_round_trip(key: str) -> None:
    msg = SAMPLES[key]
    assert isinstance(msg, K.KEYS[key].message)
    back = m.decode(type(msg), m.encode(msg))
    assert_same(msg, back)


@pytest.mark.parametrize("path", sorted(GOLDEN.glob("*.msgpack")), ids=lambda p: p.stem)
def test_golden_files_decode_and_reencode_byte_for_byte(path: Path) -> None:
    raw = path.read_bytes()
    tag = msgpack.unpackb(raw)["type"]
    cls = next(c for c in m.ALL_MESSAGES if tag == c.TYPE)
    assert m.encode(m.decode(cls, raw)) == raw


@pytest.mark.parametrize(("width", "height"), [(64, 48), (160, 120), (640, 480)])
def test_encode_writes_the_bytes_msgpack_writes(width: int, height: int) -> None:
    """Large arrays are joined into the payload without packb (one copy); the bytes must stay msgpack's own."""
    frame = sample_messages(width=width, height=height)[K.FRAME]
    wire = {f.name: getattr(frame, f.name) for f in dataclasses.fields(frame)}
    reference = {k: ({"dtype": v.dtype.name, "shape": list(v.shape), "data": v.tobytes()}
                     if isinstance(v, np.ndarray) else v) for k, v in wire.items()}
    reference["intrinsics"] = dataclasses.asdict(frame.intrinsics)
    reference.update(schema=m.SCHEMA_VERSION, type=m.Frame.TYPE)
    payload = m.encode(frame)
    assert payload == msgpack.packb(reference, use_bin_type=True)
    assert_same(frame, m.decode(m.Frame, payload))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_depth_is_refused_at_any_position(bad: float) -> None:
    frame = sample_messages(width=640, height=480)[K.FRAME]
    for index in (0, 1234, frame.depth.size - 1):
        depth = frame.depth.copy()
        depth.flat[index] = bad
        with pytest.raises(m.DecodeError, match="NaN or infinite"):
            m.encode(dataclasses.replace(frame, depth=depth))


def test_decoded_arrays_are_read_only_views() -> None:
    frame = m.decode(m.Frame, m.encode(SAMPLES[K.FRAME]))
    with pytest.raises(ValueError):
        frame.depth[0, 0] = 1.0


def _frame_wire(width: int = 640, height: int = 480) -> dict:
    return msgpack.unpackb(m.encode(sample_messages(width=width, height=height)[K.FRAME]))


@pytest.mark.parametrize("frame_id", [0, 200, 70_000, 2**40])  # 1, 2, 3 and 9 bytes: the images' offsets shift
def test_large_arrays_are_decoded_as_aligned_views_of_the_payload(frame_id: int) -> None:
    """A 640x480 frame's images are not copied out of the payload (unpackb would copy 2 MB) where their offset lets
    them be aligned arrays (Open3D refuses unaligned ones); they equal the sent ones."""
    frame = dataclasses.replace(sample_messages(width=640, height=480)[K.FRAME], frame_id=frame_id)
    payload = m.encode(frame)
    back = m.decode(m.Frame, payload)
    whole = np.frombuffer(payload, dtype=np.uint8)
    assert back.depth.flags.aligned and back.rgb.flags.aligned
    assert np.shares_memory(back.rgb, whole)  # uint8: aligned at any offset
    depth_at = payload.index(frame.depth.tobytes()[:256])
    assert np.shares_memory(back.depth, whole) == ((whole.ctypes.data + depth_at) % 4 == 0)
    assert not np.shares_memory(back.T_world_cam, whole)  # small arrays go through unpackb as before
    assert_same(frame, back)
    with pytest.raises(ValueError):
        back.rgb[0, 0, 0] = 1
    mutable = bytearray(payload)
    from_mutable = m.decode(m.Frame, mutable)
    mutable[depth_at:depth_at + 64] = bytes(64)  # the caller reuses its buffer: the message must not change
    assert_same(frame, from_mutable)


def test_large_array_decoding_refuses_what_the_copying_decoder_refuses() -> None:
    wire = _frame_wire()
    depth = np.frombuffer(wire["depth"]["data"], dtype=np.float32).copy()
    depth[12345] = np.nan
    _reject(m.Frame, {**wire, "depth": {**wire["depth"], "data": depth.tobytes()}}, "NaN or infinite")
    _reject(m.Frame, {**wire, "depth": {**wire["depth"], "shape": [480, 641]}}, "needs")
    payload = msgpack.packb(wire, use_bin_type=True)
    body = payload.index(wire["depth"]["data"][:64])
    for end in (body - 3, body + 10, body + len(wire["depth"]["data"]) - 1):  # in the header, in the body
        with pytest.raises(m.DecodeError):
            m.decode(m.Frame, payload[:end])


def test_a_repeated_key_decodes_as_msgpack_reads_it() -> None:
    """msgpack keeps the last of repeated keys; the view-cutting walk must not pick the first instead."""
    wire = _frame_wire()
    other = np.full((480, 640), 2.5, dtype=np.float32)
    rest = msgpack.packb({k: v for k, v in wire.items() if k != "depth"}, use_bin_type=True)
    assert len(wire) + 1 < 16  # so that every map header here is a one-byte fixmap
    packer = msgpack.Packer(use_bin_type=True)

    def twice(last: object) -> bytes:
        return (bytes([0x80 | (len(wire) + 1)]) + packer.pack("depth") + packer.pack(wire["depth"]) + rest[1:]
                + packer.pack("depth") + packer.pack(last))

    np.testing.assert_array_equal(m.decode(m.Frame, twice({**wire["depth"], "data": other.tobytes()})).depth, other)
    with pytest.raises(m.DecodeError, match="expected an array map"):
        m.decode(m.Frame, twice(7))


def _wire(msg: m.Message) -> dict:
    return msgpack.unpackb(m.encode(msg))


def _reject(cls: type, wire: object, needle: str) -> None:
    with pytest.raises(m.DecodeError) as info:
        m.decode(cls, msgpack.packb(wire, use_bin_type=True))
    assert needle in info.value.reason


def test_rejects_garbage_and_truncation() -> None:
    with pytest.raises(m.DecodeError, match="not valid msgpack"):
        m.decode(m.Goal, b"\xc1\xff\x00garbage")
    payload = m.encode(SAMPLES[K.FRAME])
    with pytest.raises(m.DecodeError):
        m.decode(m.Frame, payload[: len(payload) // 2])
    with pytest.raises(m.DecodeError, match="top level"):
        m.decode(m.Goal, msgpack.packb([1, 2, 3]))


def test_rejects_unknown_schema_version_with_advice() -> None:
    wire = _wire(SAMPLES[K.GOAL])
    wire["schema"] = 99
    _reject(m.Goal, wire, "schema version 99 is not supported")


def test_rejects_wrong_type_tag() -> None:
    _reject(m.Goal, _wire(SAMPLES[K.MISSION_COMMAND]), "expected message type")


def test_rejects_extension_types() -> None:
    wire = _wire(SAMPLES[K.GOAL])
    raw = msgpack.packb({**wire, "reason": msgpack.ExtType(1, b"os.system")}, use_bin_type=True)
    with pytest.raises(m.DecodeError, match="extension type"):
        m.decode(m.Goal, raw)


def test_rejects_wrong_field_types() -> None:
    wire = _wire(SAMPLES[K.GOAL])
    _reject(m.Goal, {**wire, "goal_id": "four"}, "goal_id: expected int")
    _reject(m.Goal, {**wire, "goal_id": True}, "goal_id: expected int")
    _reject(m.Goal, {**wire, "x_m": float("nan")}, "x_m: must be finite")
    _reject(m.Goal, {**wire, "scores": [1, 2]}, "scores: expected a map")
    missing = dict(wire)
    del missing["yaw_rad"]
    _reject(m.Goal, missing, "yaw_rad: missing")


def test_rejects_bad_arrays() -> None:
    wire = _wire(SAMPLES[K.FRAME])
    depth = wire["depth"]
    _reject(m.Frame, {**wire, "depth": {**depth, "dtype": "float64"}}, "needs")  # byte count no longer matches
    _reject(m.Frame, {**wire, "depth": {**depth, "dtype": "object"}}, "not allowed")
    _reject(m.Frame, {**wire, "depth": {**depth, "shape": [48, 63]}}, "needs")
    _reject(m.Frame, {**wire, "depth": {**depth, "shape": [1 << 20, 1 << 20]}}, "exceeds the limit")
    _reject(m.Frame, {**wire, "depth": {**depth, "shape": [48 * 64]}}, "expected 2 dimensions")
    bad = np.frombuffer(depth["data"], dtype=np.float32).copy()
    bad[5] = np.nan
    _reject(m.Frame, {**wire, "depth": {**depth, "data": bad.tobytes()}}, "NaN")
    bad[5] = -1.0
    _reject(m.Frame, {**wire, "depth": {**depth, "data": bad.tobytes()}}, "below 0")
    rgb = wire["rgb"]
    _reject(m.Frame, {**wire, "rgb": {**rgb, "shape": [48, 64 * 3, 1]}}, "axis 2 has size 1")


def test_rejects_inconsistent_frames() -> None:
    frame = SAMPLES[K.FRAME]
    wire = _wire(frame)
    T = frame.T_world_cam.copy()
    T[:3, :3] *= 2.0
    _reject(m.Frame, {**wire, "T_world_cam": {**wire["T_world_cam"], "data": T.tobytes()}}, "not a rigid")
    intr = {**wire["intrinsics"], "width": 32}
    _reject(m.Frame, {**wire, "intrinsics": intr}, "do not match intrinsics")
    _reject(m.Frame, {**wire, "intrinsics": {**wire["intrinsics"], "fx": -1.0}}, "focal lengths must be positive")


def test_rejects_graphs_with_dangling_edges_and_bad_beliefs() -> None:
    wire = _wire(SAMPLES[K.GRAPH_UPDATE])
    _reject(m.SceneGraph, {**wire, "edges": [{"source": 2, "target": 77, "relation": "on"}]}, "unknown node")
    _reject(m.SceneGraph, {**wire, "edges": [{"source": 2, "target": 5, "relation": "under"}]}, "relation 'under'")
    _reject(m.SceneGraph, {**wire, "labels": ["mug"]}, "belief has 3 entries for 1 labels")


def test_rejects_observation_mask_not_matching_bbox() -> None:
    wire = _wire(SAMPLES[K.OBSERVATIONS])
    obs = dict(wire["observations"][0])
    obs["bbox_xyxy"] = {**obs["bbox_xyxy"], "data": np.array([3, 4, 14, 10], np.int32).tobytes()}
    _reject(m.Observations, {**wire, "observations": [obs]}, "does not match bbox size")


def test_encode_refuses_invalid_messages() -> None:
    bad = dataclasses.replace(SAMPLES[K.GOAL_RESULT], T_world_cam=np.zeros((4, 4)))
    with pytest.raises(m.DecodeError, match="rigid"):
        m.encode(bad)
    with pytest.raises(m.DecodeError, match="dtype"):
        m.encode(dataclasses.replace(SAMPLES[K.VOCABULARY], embeddings=np.zeros((3, 8), np.float64)))


# ---------------------------------------------------------------------------------------------------------------
# Ranges checked at decode (issue 16): each rejection names the field.

@pytest.mark.parametrize("value", [-5, -(2**63), 2**64 - 1])
@pytest.mark.parametrize(("key", "name"), [(K.FRAME, "frame_id"), (K.FRAME, "goal_id"), (K.GOAL, "goal_id"),
                                           (K.GOAL_RESULT, "goal_id"), (K.OBSERVATIONS, "frame_id")])
def test_ids_outside_zero_to_two_to_the_63_are_rejected(key: str, name: str, value: int) -> None:
    msg = SAMPLES[key]
    _reject(type(msg), {**_wire(msg), name: value}, f"{name}:")


def test_ids_at_the_ends_of_the_range_are_accepted() -> None:
    for value in (0, 2**63 - 1):
        frame = m.decode(m.Frame, msgpack.packb({**_wire(SAMPLES[K.FRAME]), "frame_id": value}, use_bin_type=True))
        assert frame.frame_id == value
    # -1 means "no frame" in a goal result and in an empty graph; -2 means nothing.
    result = _wire(SAMPLES[K.GOAL_RESULT])
    assert m.decode(m.GoalResult, msgpack.packb({**result, "frame_id": -1}, use_bin_type=True)).frame_id == -1
    _reject(m.GoalResult, {**result, "frame_id": -2}, "frame_id:")
    _reject(m.SceneGraph, {**_wire(SAMPLES[K.GRAPH_UPDATE]), "frame_id": -2}, "frame_id:")


def test_encode_refuses_out_of_range_ids() -> None:
    with pytest.raises(m.DecodeError, match="goal_id"):
        m.encode(dataclasses.replace(SAMPLES[K.GOAL], goal_id=-1))


@pytest.mark.parametrize("schema", [2.0, True, "2", None])
def test_schema_must_be_exactly_the_int_version(schema: object) -> None:
    wire = {**_wire(SAMPLES[K.GOAL]), "schema": schema}
    _reject(m.Goal, wire, "schema:")


def test_poses_are_bounded_and_goals_only_finite() -> None:
    result = _wire(SAMPLES[K.GOAL_RESULT])
    _reject(m.GoalResult, {**result, "base_pose": {**result["base_pose"], "x_m": 1e300}}, "base_pose.x_m:")
    _reject(m.GoalResult, {**result, "base_pose": {**result["base_pose"], "yaw_rad": -1e9}}, "base_pose.yaw_rad:")
    # A far goal decodes: the sim, which knows the map, answers it with reached=False (tests/reliability).
    goal = m.decode(m.Goal, msgpack.packb({**_wire(SAMPLES[K.GOAL]), "x_m": 1e308}, use_bin_type=True))
    assert goal.x_m == 1e308


@pytest.mark.parametrize(("name", "value"), [("max_observations", 2**63 - 1), ("max_observations", 0),
                                             ("max_observations", 10_001), ("seed", -1),
                                             ("seed", 2**40), ("method", "junk"), ("mission_id", ""),
                                             ("mission_id", "x" * 500), ("mission_id", "a\nb"),
                                             ("command", "begin")])
def test_start_commands_with_out_of_range_fields_are_rejected(name: str, value: object) -> None:
    _reject(m.MissionCommand, {**_wire(SAMPLES[K.MISSION_COMMAND]), name: value}, f"{name}:")


@pytest.mark.parametrize("name", ["method", "max_observations", "seed"])
def test_start_command_with_a_missing_field_is_rejected(name: str) -> None:
    wire = _wire(SAMPLES[K.MISSION_COMMAND])
    del wire[name]
    _reject(m.MissionCommand, wire, f"{name}: missing")


def test_start_command_with_an_unknown_field_is_rejected() -> None:
    _reject(m.MissionCommand, {**_wire(SAMPLES[K.MISSION_COMMAND]), "junk": 1}, "'junk': unknown field")


def test_a_stop_command_may_omit_the_start_fields() -> None:
    raw = msgpack.packb({"schema": m.SCHEMA_VERSION, "type": m.MissionCommand.TYPE, "command": "stop",
                         "mission_id": "m1"},
                        use_bin_type=True)
    assert m.decode(m.MissionCommand, raw).command == "stop"
    cap = m.decode(m.MissionCommand, m.encode(dataclasses.replace(SAMPLES[K.MISSION_COMMAND],
                                                                  max_observations=10_000)))
    assert cap.max_observations == 10_000
