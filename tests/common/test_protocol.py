"""The generated protocol: docs/protocol.md and the JSON Schemas are current, complete, and describe the wire."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import jsonschema
import msgpack
import pytest

from common import keys as K
from common import messages as m
from common.fielddocs import FIELD_DOCS
from common.schema import json_schema, load_shipped_schema
from common.testing import jsonable
from scout import protocol

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "golden"


def _wire_types() -> list[type]:
    """Every message and every nested type a message carries."""
    out: list[type] = list(m.ALL_MESSAGES)
    for cls in out:
        for tp in typing.get_type_hints(cls).values():
            for arg in (tp, *typing.get_args(tp)):
                if dataclasses.is_dataclass(arg) and isinstance(arg, type) and arg not in out:
                    out.append(arg)
    return out


def test_docs_and_schemas_are_current() -> None:
    assert protocol.stale_files() == [], "run `scout protocol --write`"


def test_the_check_fails_on_a_stale_doc(tmp_path: Path) -> None:
    for rel, text in protocol.generated_files().items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert protocol.main(["--check", "--root", str(tmp_path)]) == 0
    (tmp_path / protocol.DOC_PATH).write_text("# edited by hand\n")
    (tmp_path / protocol.SCHEMA_DIR / "old.type.json").write_text("{}")
    assert protocol.stale_files(tmp_path) == ["common/schemas/old.type.json", "docs/protocol.md"]
    assert protocol.main(["--check", "--root", str(tmp_path)]) == 1


def test_every_field_is_documented_and_every_entry_names_a_field() -> None:
    for cls in _wire_types():
        names = {f.name for f in dataclasses.fields(cls)}
        docs = FIELD_DOCS.get(cls.__name__, {})
        assert set(docs) == names, f"{cls.__name__}: undocumented {names - set(docs)}, stale {set(docs) - names}"
        assert all(meaning for _unit, meaning in docs.values()), cls.__name__
    assert set(FIELD_DOCS) == {c.__name__ for c in _wire_types()}


def test_units_follow_the_field_name_suffixes() -> None:
    suffix_units = {"_m": "m", "_s": "s", "_rad": "rad"}
    for cls_name, docs in FIELD_DOCS.items():
        for name, (unit, _meaning) in docs.items():
            for suffix, want in suffix_units.items():
                if name.endswith(suffix):
                    assert unit == want, f"{cls_name}.{name}: unit {unit!r}"


def test_the_doc_lists_every_key_message_and_error_code() -> None:
    text = protocol.render()
    for key in K.KEYS:
        assert f"| `{key}` |" in text
    for cls in m.ALL_MESSAGES:
        assert f"Type tag `{cls.TYPE}`" in text
        assert f"`{cls.__name__}`" in text or f"### {cls.__name__}" in text
    for code in m.ERROR_CODES:
        assert f"| `{code}` |" in text
    assert "C-order" in text and "little-endian" in text and "graph.query" in text




@pytest.mark.parametrize("path", sorted(GOLDEN.glob("*.msgpack")), ids=lambda p: p.stem)
def test_golden_messages_validate_against_their_shipped_schema(path: Path) -> None:
    raw = msgpack.unpackb(path.read_bytes())
    schema = load_shipped_schema(raw["type"])
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.Draft202012Validator(schema).validate(jsonable(raw))


def test_schemas_reject_what_the_decoder_rejects() -> None:
    validator = jsonschema.Draft202012Validator(json_schema(m.MissionCommand))
    good = msgpack.unpackb(m.encode(m.MissionCommand(command="start", mission_id="a", method="scout",
                                                     max_observations=3, seed=1)))
    validator.validate(good)
    for bad in ({**good, "schema": 1}, {**good, "type": "planner.goal"}, {**good, "max_observations": 0},
                {**good, "seed": -1}, {k: v for k, v in good.items() if k != "mission_id"},
                {k: v for k, v in good.items() if k != "seed"}, {**good, "junk": 1}):
        assert not validator.is_valid(bad), bad
        with pytest.raises(m.DecodeError):
            m.decode(m.MissionCommand, msgpack.packb(bad))
    stop = msgpack.unpackb(m.encode(m.MissionCommand(command="stop", mission_id="a")))
    validator.validate({k: stop[k] for k in ("schema", "type", "command", "mission_id")})  # a stop may be short
    query = jsonschema.Draft202012Validator(json_schema(m.GraphQuery))
    assert not query.is_valid({**msgpack.unpackb(m.encode(m.GraphQuery(text="mug"))), "top_k": 0})
