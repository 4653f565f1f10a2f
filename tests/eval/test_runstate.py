"""Run state folders (scout.runstate): fresh per run, resumed only on request and only for the same scene."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import pytest

from scout import runstate
from scout.runstate import RunMeta, StateError


def _kept(out: Path, *, scene: str, created: str, perception: str = "simulated", nodes: int = 0) -> Path:
    path = out / runstate.STATE_ROOT / f"{scene}-{created}"
    runstate.write_meta(path, RunMeta(scene=scene, perception=perception, seed=0, created=created,
                                      run_id=path.name))
    if nodes:
        graph = {"graph": {"nodes": [{}] * nodes, "frames_integrated": nodes + 1}}
        (path / "graph").mkdir()
        (path / "graph" / runstate.GRAPH_STATE_FILE).write_bytes(msgpack.packb(graph))
        (path / "sim").mkdir()
        (path / "sim" / runstate.SIM_STATE_FILE).write_text(json.dumps(
            {"x_m": 0.5, "y_m": -1.0, "yaw_rad": 1.5, "next_frame_id": nodes + 1}))
        (path / "planner").mkdir()
        (path / "planner" / "mission_state.json").write_text("{}")
    return path


def test_new_state_dirs_are_unique_and_named_by_scene(tmp_path: Path) -> None:
    a = runstate.new_state_dir(tmp_path, scene="simple")
    b = runstate.new_state_dir(tmp_path, scene="simple")
    assert a != b and a.parent == b.parent == tmp_path / "state"
    assert a.name.startswith("simple-") and not a.exists()
    assert runstate.new_state_dir(tmp_path, scene="a/b c").name.startswith("a_b_c-")


def test_resume_latest_takes_the_newest_of_the_same_scene(tmp_path: Path) -> None:
    _kept(tmp_path, scene="simple", created="2026-01-01T10:00:00")
    newest = _kept(tmp_path, scene="simple", created="2026-01-02T10:00:00")
    _kept(tmp_path, scene="challenging", created="2026-01-03T10:00:00")  # newer, but another scene
    (tmp_path / "state" / "simple-killed-before-meta").mkdir()  # a run killed early: no run.json, skipped
    path, meta = runstate.find_resumable(tmp_path, which="latest", scene="simple", perception="simulated")
    assert path == newest and meta.scene == "simple"


def test_another_scenes_or_backends_state_is_refused(tmp_path: Path) -> None:
    challenging = _kept(tmp_path, scene="challenging", created="2026-01-03T10:00:00")
    with pytest.raises(StateError, match=r"no kept state for scene 'simple'.*challenging"):
        runstate.find_resumable(tmp_path, which="latest", scene="simple", perception="simulated")
    with pytest.raises(StateError, match="holds the state of scene 'challenging', not 'simple'"):
        runstate.find_resumable(tmp_path, which=str(challenging), scene="simple", perception="simulated")
    with pytest.raises(StateError, match="made with 'simulated' perception, not 'embedded'"):
        runstate.find_resumable(tmp_path, which=str(challenging), scene="challenging", perception="embedded")
    with pytest.raises(StateError, match="not a kept run state"):
        runstate.find_resumable(tmp_path, which=str(tmp_path), scene="simple", perception="simulated")


def test_resume_copies_graph_and_sim_but_not_the_planners_mission(tmp_path: Path) -> None:
    source = _kept(tmp_path, scene="simple", created="2026-01-01T10:00:00", nodes=4)
    assert runstate.describe(source) == ("graph with 4 nodes from 5 frames; robot at (0.50, -1.00, +1.50 rad), "
                                         "next frame 5")
    target = tmp_path / "state" / "simple-new"
    target.mkdir()
    runstate.copy_resumed(source, target)
    assert (target / "graph" / runstate.GRAPH_STATE_FILE).read_bytes() == \
        (source / "graph" / runstate.GRAPH_STATE_FILE).read_bytes()
    assert (target / "sim" / runstate.SIM_STATE_FILE).is_file()
    assert not (target / "planner").exists()  # a resumed run starts a new mission
    empty = tmp_path / "empty"
    empty.mkdir()
    assert runstate.describe(empty) == "no graph (empty); robot at the scene's start"


def test_export_and_remove(tmp_path: Path) -> None:
    state = _kept(tmp_path, scene="simple", created="2026-01-01T10:00:00", nodes=2)
    mission = tmp_path / "mission"
    copy = runstate.export_final_graph(state, mission)
    assert copy == mission / "graph-state" / "graph_state.msgpack" and copy.is_file()
    assert runstate.export_final_graph(tmp_path / "nothing", mission) is None
    runstate.remove_state_dir(state)
    assert not (tmp_path / "state").exists()  # the last run's folder gone: so is state/
