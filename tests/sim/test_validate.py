"""Scene validation: each rule refuses a crafted bad scene with a message naming the file, the thing and the rule;
valid scenes with rotated, lying, floor-standing objects, parts and interior walls pass."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

import pybullet_data
import pytest
import yaml

from services.sim.scenario import ScenarioError, load_scenario, parse_scenario
from services.sim.validate import violations

BASE = {
    "name": "base",
    "room": {"size_m": [5.0, 4.0], "wall_height_m": 2.0},
    "robot": {"footprint_radius_m": 0.25, "start": {"x_m": 0.0, "y_m": -0.6, "yaw_deg": 90}},
    "furniture": [
        {"name": "shelf", "kind": "shelf", "label": "shelf", "position_m": [0.0, 1.75], "yaw_deg": -90,
         "params": {"width_m": 1.2, "levels_m": [0.40, 0.80]}},
        {"name": "cab", "kind": "cabinet", "label": "cabinet", "position_m": [-2.2, 0.0], "yaw_deg": 0},
        {"name": "box", "kind": "box", "label": "box", "position_m": [1.5, 1.6], "yaw_deg": -90},
    ],
    "objects": [
        {"name": "mug_a", "kind": "mug", "label": "mug", "support": "shelf", "level": 0, "offset_m": [-0.3, 0.05]},
        {"name": "can_a", "kind": "can", "label": "can", "support": "box", "offset_m": [0.0, 0.0]},
        {"name": "handle_a", "kind": "handle", "label": "handle", "part_of": "cab", "offset_m": [0.0, 0.5]},
    ],
    "vocabulary": ["shelf", "cabinet", "box", "mug", "can", "handle", "book", "bowl"],
}


def scene(**changes: object) -> dict:
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


def with_objects(*extra: dict) -> dict:
    data = scene()
    data["objects"] += list(extra)
    return data


def load(tmp_path: Path, data: dict, name: str = "bad.yaml") -> object:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return load_scenario(str(path))


def test_base_scene_is_valid(tmp_path: Path) -> None:
    sc = load(tmp_path, scene(), "good.yaml")
    assert [o.on for o in sc.objects] == ["shelf", "box", ""]


@pytest.mark.parametrize(("data", "thing", "rule"), [
    (with_objects({"name": "mug_b", "kind": "mug", "label": "mug", "support": "shelf", "offset_m": [-0.29, 0.06]}),
     "mug_a", "object-overlap"),
    (with_objects({"name": "mug_b", "kind": "mug", "label": "mug", "support": "shelf", "offset_m": [0.62, 0.0]}),
     "mug_b", "support"),
    (with_objects({"name": "book", "kind": "book", "label": "book", "support": "shelf", "level": 0,
                   "offset_m": [0.3, 0.0], "params": {"height_m": 0.45}}), "book", "clearance"),
    (scene(furniture=[*BASE["furniture"][:2], {"name": "box", "kind": "box", "label": "box",
                                                "position_m": [2.45, 1.6], "yaw_deg": 0}]), "box", "inside-room"),
    (scene(furniture=[*BASE["furniture"][:2], {"name": "box", "kind": "box", "label": "box",
                                                "position_m": [0.3, 1.6], "yaw_deg": 0}]),
     "shelf", "furniture-overlap"),
    (with_objects({"name": "bowl", "kind": "can", "label": "bowl", "support": "floor", "offset_m": [0.3, 1.75]}),
     "bowl", "object-furniture"),
    (scene(objects=[*BASE["objects"][:2], {"name": "handle_a", "kind": "handle", "label": "handle", "part_of": "cab",
                                          "offset_m": [0.9, 0.5]}]), "handle_a", "part-mount"),
    (scene(robot={"footprint_radius_m": 0.25, "start": {"x_m": -2.2, "y_m": 0.0}}), "robot", "start"),
    (scene(robot={"footprint_radius_m": 0.25, "start": {"x_m": 0.0, "y_m": 1.75}}), "robot", "start"),  # in the shelf
    (scene(room={"size_m": [5.0, 4.0], "walls": [{"from_m": [-1.5, -2.0], "to_m": [-1.5, 2.0]}]}), "robot", "start"),
    (scene(room={"size_m": [5.0, 4.0], "walls": [{"from_m": [0.5, -2.0], "to_m": [0.5, 2.0],
                                                  "doors": [{"center_m": 1.0, "width_m": 0.9}]}]}), "shelf", "walls"),
])
def test_each_rule_refuses_a_bad_scene(tmp_path: Path, data: dict, thing: str, rule: str) -> None:
    if rule == "start" and "walls" in data["room"]:
        data["robot"] = {"footprint_radius_m": 0.25, "start": {"x_m": -1.4, "y_m": -0.6}}
    with pytest.raises(ScenarioError) as err:
        load(tmp_path, data)
    msg = str(err.value)
    assert str(tmp_path / "bad.yaml") in msg
    assert f"{thing}: {rule}:" in msg


def test_rotated_neighbours_are_no_false_alarm() -> None:
    # A cereal box turned 45 degrees beside a mug: their world-aligned boxes overlap, their oriented boxes do not.
    data = with_objects({"name": "cereal", "kind": "cereal_box", "label": "book", "support": "shelf",
                         "offset_m": [-0.42, 0.0], "yaw_deg": 45})
    sc = parse_scenario(data)
    assert [str(v) for v in violations(sc)] == []
    from services.sim import layout
    from services.sim.validate import scene_models

    placed = {pl.name: pl for pl in layout.place_scene(sc, scene_models(sc))}
    a, b = placed["cereal"], placed["mug_a"]
    aabb_overlap = (a.world_max > b.world_min) & (b.world_max > a.world_min)
    assert aabb_overlap.all()


def test_lying_and_floor_objects_rest_on_their_surface() -> None:
    data = with_objects(
        {"name": "book", "kind": "book", "label": "book", "support": "shelf", "level": 1, "offset_m": [0.2, 0.0],
         "pitch_deg": 90},
        {"name": "can_f", "kind": "can", "label": "can", "support": "floor", "offset_m": [0.8, 0.5]})
    sc = parse_scenario(data)
    assert violations(sc) == []
    from services.sim import layout
    from services.sim.validate import scene_models

    placed = {pl.name: pl for pl in layout.place_scene(sc, scene_models(sc))}
    book = placed["book"]
    assert book.world_min[2] == pytest.approx(0.80, abs=1e-6)
    assert book.world_max[2] - book.world_min[2] == pytest.approx(0.03, abs=1e-3)  # lying on its cover
    assert placed["can_f"].world_min[2] == pytest.approx(0.0, abs=1e-6)
    assert ((placed["can_f"].world_min + placed["can_f"].world_max) / 2)[:2] == pytest.approx([0.8, 0.5], abs=1e-3)


def test_asset_resolves_relative_to_the_scene_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "scenes"
    folder.mkdir()
    shutil.copy(Path(pybullet_data.getDataPath()) / "duck_vhacd.urdf", folder / "duck.urdf")
    data = with_objects({"name": "duck", "kind": "urdf", "label": "bowl", "support": "floor", "offset_m": [1, 0],
                         "asset": "duck.urdf"})
    (folder / "s.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.chdir(tmp_path)  # somewhere else than the scene's folder
    sc = load_scenario(str(folder / "s.yaml"))
    assert Path(sc.objects[-1].asset) == (folder / "duck.urdf").resolve()


def test_schema_errors_for_parts_and_walls() -> None:
    bad_part = scene(objects=[{"name": "k", "kind": "knob", "label": "handle", "support": "shelf", "part_of": "cab"}])
    with pytest.raises(ScenarioError, match=r"objects\[0\]\.support: a knob is mounted"):
        parse_scenario(bad_part)
    bad_door = scene(room={"size_m": [5.0, 4.0], "walls": [{"from_m": [0.0, -2.0], "to_m": [0.0, 0.0],
                                                            "doors": [{"center_m": 1.9, "width_m": 0.9}]}]})
    with pytest.raises(ScenarioError, match=r"room\.walls\[0\]\.doors\[0\]: the doorway does not fit"):
        parse_scenario(bad_door)
