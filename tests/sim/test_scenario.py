"""Scene files: the shipped scenes load, and bad files fail with errors naming the file and the field."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import yaml

from services.sim.scenario import SCENARIO_DIR, ScenarioError, load_scenario


def test_import_stays_light() -> None:
    # The launcher imports scenario.py; it must not pull in pybullet or PIL.
    import subprocess

    code = "import sys, services.sim.scenario; print('pybullet' in sys.modules, 'PIL' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2])
    assert out.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("name", ["simple", "challenging"])
def test_paper_scenes_have_13_objects(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.n_entities == 13
    assert [f.label for f in sc.furniture] == ["shelf", "container"]
    assert len(sc.objects) == 11
    assert set(sc.labels()) <= set(sc.vocabulary)
    assert len(sc.vocabulary) > len(set(sc.labels()))  # distractors present
    assert sc.camera.width == 640 and sc.camera.height == 480
    assert math.isclose(sc.camera.pitch_rad, math.radians(12.0))


def test_path_and_name_resolve_to_the_same_scene() -> None:
    assert load_scenario(str(SCENARIO_DIR / "simple.yaml")).objects == load_scenario("simple").objects


def _write(tmp_path: Path, data: object, name: str = "bad.yaml") -> str:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return str(p)


def _base() -> dict:
    return yaml.safe_load((SCENARIO_DIR / "simple.yaml").read_text())


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["objects"][0].update(kind="spaceship"), "objects[0].kind"),
        (lambda d: d["objects"][1].update(support="table"), "objects[1].support"),
        (lambda d: d["objects"][2].update(level=5), "objects[2].level"),
        (lambda d: d["objects"][0].pop("name"), "objects[0].name: missing"),
        (lambda d: d["objects"][0].update(offset_m=[1.0]), "objects[0].offset_m"),
        (lambda d: d["furniture"][0].update(position_m=[9.0, 0.0]), "furniture[0].position_m"),
        (lambda d: d["camera"].update(fov_y_deg=-3), "camera.fov_y_deg"),
        (lambda d: d["camera"].update(zoom=2), "camera: unknown keys ['zoom']"),
        (lambda d: d.update(vocabulary=["shelf"]), "vocabulary: must contain every scene label"),
        (lambda d: d.pop("furniture"), "furniture: missing"),
    ],
)
def test_bad_scene_names_file_and_field(tmp_path: Path, mutate, needle: str) -> None:  # type: ignore[no-untyped-def]
    data = _base()
    mutate(data)
    path = _write(tmp_path, data)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert path in str(err.value)
    assert needle in str(err.value)


def test_unparsable_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(_write(tmp_path, "a: [1, 2\n"))
    with pytest.raises(ScenarioError, match="scene file not found"):
        load_scenario("no_such_scene")
    with pytest.raises(ScenarioError, match="expected a mapping"):
        load_scenario(_write(tmp_path, "- 1\n- 2\n", name="list.yaml"))
