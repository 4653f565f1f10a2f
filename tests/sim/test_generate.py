"""The scene generator: valid, deterministic scenes of every family; disjoint suites whose ground truth holds every
relation type; generated scenes at rest under gravity in pybullet."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from scout.scenes import main as scenes_main
from services.sim import generate, layout
from services.sim.relations import compute_relations, count_by_relation
from services.sim.scenario import load_scenario, parse_scenario
from services.sim.validate import scene_models, violations
from services.sim.world import World


@pytest.mark.parametrize("family", generate.FAMILIES)
def test_every_family_generates_valid_deterministic_scenes(family: str) -> None:
    a = generate.generate_scene(family=family, seed=7)
    assert a == generate.generate_scene(family=family, seed=7)
    assert a != generate.generate_scene(family=family, seed=8)
    sc = parse_scenario(a)
    assert violations(sc) == []
    assert len(sc.objects) >= 4
    assert set(sc.labels()) < set(sc.vocabulary)


def test_suites_use_disjoint_seeds_and_names() -> None:
    seeds = {s: set(range(base, base + generate.MAX_SUITE)) for s, base in generate.SUITE_SEEDS.items()}
    assert not (seeds["train"] & seeds["val"]) and not (seeds["train"] & seeds["test"])
    assert not (seeds["val"] & seeds["test"])
    names = [d["name"] for d in generate.suite("train", size=5)]
    assert names == [f"train-{i:02d}-{f}" for i, f in enumerate(generate.FAMILIES)]


def _truth(data: dict) -> dict[str, int]:
    sc = parse_scenario(data)
    models = scene_models(sc)
    items = layout.relation_items(sc, layout.place_scene(sc, models), models)
    return count_by_relation(compute_relations(items, max_gap_m=sc.next_to_max_gap_m))


def test_test_suite_ground_truth_holds_every_relation_type() -> None:
    totals: dict[str, int] = {}
    for data in generate.suite("test", size=generate.SUITE_SIZE):
        for rel, n in _truth(data).items():
            totals[rel] = totals.get(rel, 0) + n
    assert set(totals) == {"on", "inside", "belong", "next_to"}
    assert min(totals.values()) >= 10


def test_written_suite_loads_from_another_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert scenes_main(["generate", "--suite", "val", "--size", "3", "--out", str(tmp_path / "val")]) == 0
    files = sorted((tmp_path / "val").glob("*.yaml"))
    assert [f.stem for f in files] == [f"val-{i:02d}-{f}" for i, f in enumerate(generate.FAMILIES[:3])]
    monkeypatch.chdir(tmp_path)
    assert load_scenario(str(files[0])).name == files[0].stem
    assert scenes_main(["validate", *map(str, files)]) == 0


def test_validate_command_exits_2_on_a_bad_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.yaml"
    data = generate.generate_scene(family="single_shelf", seed=1)
    x, y = data["furniture"][0]["position_m"]
    data["robot"]["start"] = {"x_m": x, "y_m": y}  # inside the shelf

    bad.write_text(yaml.safe_dump(data))
    assert scenes_main(["validate", str(bad)]) == 2
    assert "robot: start:" in capsys.readouterr().err


@pytest.mark.parametrize("index", [0, 1, 2, 3, 4, 9])
def test_generated_scenes_are_at_rest_in_pybullet(index: int) -> None:
    # Objects become dynamic bodies with gravity: a scene that is physically possible does not move. (bench/scenes.py
    # runs the same check over 100 scenes.)
    data = generate.suite("val", size=index + 1)[index]
    with World(parse_scenario(data), renderer="tiny", width=32, height=24, dynamic_objects=True) as world:
        moved = world.settle(steps=120)
    assert len(moved) >= 4
    worst = max(moved, key=moved.__getitem__)
    assert moved[worst] < 0.01, f"{data['name']}: {worst} moved {moved[worst]:.3f} m"


def test_a_floating_object_is_caught_by_the_physics_check() -> None:
    # The check can fail: raise one object 5 cm above its board and it falls.
    data = generate.generate_scene(family="single_shelf", seed=3)
    sc = parse_scenario(data)
    with World(sc, renderer="tiny", width=32, height=24, dynamic_objects=True) as world:
        import pybullet as p

        e = next(e for e in world.entities if e.kind == "object")
        pos, orn = p.getBasePositionAndOrientation(e.body, physicsClientId=world.client)
        p.resetBasePositionAndOrientation(e.body, [pos[0], pos[1], pos[2] + 0.05], orn, physicsClientId=world.client)
        moved = world.settle(steps=120)
    assert moved[e.name] > 0.03
    assert np.isfinite(list(moved.values())).all()



def test_an_apartment_holds_at_least_100_objects_over_four_rooms() -> None:
    # (bench/room.py builds it in pybullet and runs a mission in it: too slow for a test on 2 cores). Seed 2's first
    # draft is valid: one validation (generate_scene returns only scenes that ``violations`` passes)
    data = generate.generate_scene(family="apartment", seed=2, max_attempts=1)
    sc = parse_scenario(data)
    assert len(sc.objects) >= generate.MIN_OBJECTS["apartment"] >= 100
    assert len(data["room"]["walls"]) == generate.APARTMENT_ROOMS - 1  # interior walls, each with a doorway
    room_w = data["room"]["size_m"][0] / generate.APARTMENT_ROOMS
    rooms = {int((f["position_m"][0] + data["room"]["size_m"][0] / 2) // room_w) for f in data["furniture"]}
    assert rooms == set(range(generate.APARTMENT_ROOMS))  # furniture in every room
    assert "apartment" not in generate.FAMILIES  # the suites do not change


def test_size_jitter_scales_objects_and_leaves_the_suites_as_they_were() -> None:
    """With size jitter every object carries its own size factor and its built model is that much larger or
    smaller (the same kind in several sizes: what a size feature must survive); without it the scene is the one
    the suites always had, so their fitted numbers stay valid."""
    plain = generate.generate_scene(family="single_shelf", seed=30000, name="s")
    assert generate.generate_scene(family="single_shelf", seed=30000, name="s", size_jitter=0.0) == plain
    assert all("scale" not in o for o in plain["objects"])
    sized = generate.generate_scene(family="single_shelf", seed=30000, name="s", size_jitter=0.25)
    scales = [o["scale"] for o in sized["objects"] if "scale" in o]
    assert len(scales) >= 4 and min(scales) >= 0.75 and max(scales) <= 1.25 and np.std(scales) > 0.05
    sc = parse_scenario(sized)
    assert violations(sc) == []
    models = scene_models(sc)
    for o in sc.objects[:4]:
        ref = generate.catalog.OBJECT_KINDS[o.kind](o.params, np.random.default_rng(0)).mesh.vertices()
        got = models[o.name].mesh.vertices()
        assert np.allclose(np.ptp(got, axis=0), o.scale * np.ptp(ref, axis=0), rtol=1e-6)
    with pytest.raises(ValueError, match="size_jitter"):
        generate.generate_scene(family="single_shelf", seed=1, size_jitter=1.0)


def test_a_scene_with_size_jitter_is_at_rest_in_pybullet() -> None:
    data = generate.suite("val", size=5, size_jitter=0.25)[4]
    assert data["name"] == "val-sized-04-cluttered_shelf"
    with World(parse_scenario(data), renderer="tiny", width=32, height=24, dynamic_objects=True) as world:
        moved = world.settle(steps=120)
    worst = max(moved, key=moved.__getitem__)
    assert moved[worst] < 0.01, f"{data['name']}: {worst} moved {moved[worst]:.3f} m"


def test_eval_resolves_a_sized_suite_into_its_own_folder(tmp_path: Path) -> None:
    from scout.scenes import resolve_scenes

    plain = resolve_scenes("val", scenes_dir=tmp_path, suite_size=1)
    sized = resolve_scenes("val", scenes_dir=tmp_path, suite_size=1, size_jitter=0.25)
    assert Path(plain[0]).parent.name == "val" and Path(sized[0]).parent.name == "val-sized"
    assert load_scenario(sized[0]).name == "val-sized-00-single_shelf"
    assert any(o.scale != 1.0 for o in load_scenario(sized[0]).objects)
    assert all(o.scale == 1.0 for o in load_scenario(plain[0]).objects)
