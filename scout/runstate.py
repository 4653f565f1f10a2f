"""Where the services keep their state during one run, apart from the run's results.

The sim (pose, frame counter), the graph (every integrated frame) and the planner (the running mission) persist
their state so that a service the launcher restarts after a crash resumes where it was. That state belongs to one
run: each run gets its own folder ``<out>/state/<scene>-<time>-<id>/`` (``sim/``, ``graph/``, ``planner/`` and
``run.json``, which names the scene, perception and seed it was made with), removed when the run ends unless it is
kept (``--keep-state``). A new run therefore always starts fresh, whatever an earlier run left in its output folder.

Resuming is explicit (``--resume``): the newest kept folder of the same scene (or a named one) is copied into the
new run's folder, the graph and the sim's pose and frame counter, never the planner's mission (a resumed run starts
a new mission on the resumed graph). A folder made for another scene or perception backend is refused.
"""

from __future__ import annotations

import json
import logging
import secrets
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import msgpack

from common.log import kv

log = logging.getLogger("scout.runstate")
STATE_ROOT = "state"  # under the run's output folder
META_FILE = "run.json"
META_FORMAT = "scout-run-state"
RESUMED_SERVICES = ("graph", "sim")  # what --resume carries over; the planner starts a new mission
GRAPH_STATE_FILE = "graph_state.msgpack"  # services.graph.persist.STATE_FILE (not imported: it pulls in the core)
SIM_STATE_FILE = "sim_state.json"  # services.sim.node.STATE_FILE
FINAL_GRAPH_DIR = "graph-state"  # <mission>/graph-state/graph_state.msgpack: the final graph, read by bench/


class StateError(ValueError):
    """A state folder that cannot be resumed; the message says why and what to do instead."""


@dataclass(kw_only=True)
class RunMeta:
    """What a state folder was made for (``run.json``)."""

    scene: str
    perception: str
    seed: int
    created: str
    run_id: str
    format: str = META_FORMAT
    resumed_from: str = ""


def new_state_dir(out_dir: Path, *, scene: str) -> Path:
    """A new, not yet existing state folder for one run of ``scene`` under ``<out_dir>/state/``."""
    run_id = f"{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(3)}"
    return out_dir / STATE_ROOT / f"{_safe(scene)}-{run_id}"


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name) or "scene"


def write_meta(state_dir: Path, meta: RunMeta) -> None:
    """Write ``run.json`` into ``state_dir`` (created if needed)."""
    state_dir.mkdir(parents=True, exist_ok=True)
    (state_dir / META_FILE).write_text(json.dumps(asdict(meta), indent=1) + "\n")


def read_meta(state_dir: Path) -> RunMeta:
    """``run.json`` of a state folder; raises ``StateError`` when it is missing or not one of ours."""
    path = state_dir / META_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError as exc:
        raise StateError(f"{state_dir} is not a kept run state (no {META_FILE})") from exc
    except (OSError, ValueError) as exc:
        raise StateError(f"{path} is unreadable ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != META_FORMAT:
        raise StateError(f"{path} is not a {META_FORMAT} file")
    try:
        return RunMeta(scene=str(data["scene"]), perception=str(data["perception"]), seed=int(data["seed"]),
                       created=str(data["created"]), run_id=str(data["run_id"]),
                       resumed_from=str(data.get("resumed_from", "")))
    except (KeyError, TypeError, ValueError) as exc:
        raise StateError(f"{path} is damaged ({type(exc).__name__}: {exc})") from exc


def kept_states(out_dir: Path) -> list[tuple[Path, RunMeta]]:
    """Every readable kept state folder under ``<out_dir>/state/``, oldest first."""
    root = out_dir / STATE_ROOT
    found = []
    for path in sorted(root.iterdir()) if root.is_dir() else []:
        try:
            found.append((path, read_meta(path)))
        except StateError:
            continue  # a folder of a run still going, or one killed before it wrote run.json: not resumable
    found.sort(key=lambda item: (item[1].created, item[0].name))
    return found


def find_resumable(out_dir: Path, *, which: str, scene: str, perception: str) -> tuple[Path, RunMeta]:
    """The state folder ``--resume [which]`` asks for: ``latest`` = the newest kept one of ``scene`` under
    ``<out_dir>/state/``, else a folder path. Raises ``StateError`` when there is none or it does not match."""
    if which == "latest":
        kept = kept_states(out_dir)
        mine = [(p, m) for p, m in kept if m.scene == scene]
        if not mine:
            others = ", ".join(sorted({m.scene for _, m in kept})) or "none"
            raise StateError(f"--resume: no kept state for scene {scene!r} under {out_dir / STATE_ROOT} (kept "
                             f"states are for: {others}); a run keeps its state only with --keep-state")
        path, meta = mine[-1]
    else:
        path = Path(which)
        meta = read_meta(path)
    if meta.scene != scene:
        raise StateError(f"--resume: {path} holds the state of scene {meta.scene!r}, not {scene!r}: refusing to "
                         f"load it; run {scene!r} without --resume, or resume it with --scenario {meta.scene}")
    if meta.perception != perception:
        raise StateError(f"--resume: {path} was made with {meta.perception!r} perception, not {perception!r}: "
                         f"its graph holds that backend's labels and features; use --perception {meta.perception}")
    return path, meta


def copy_resumed(source: Path, target: Path) -> None:
    """Copy the resumable parts of ``source`` (graph, sim) into the new run's ``target`` folder."""
    for service in RESUMED_SERVICES:
        if (source / service).is_dir():
            shutil.copytree(source / service, target / service, dirs_exist_ok=True)


def describe(state_dir: Path) -> str:
    """One line on what a state folder holds: graph nodes and frames, the sim's pose and next frame id."""
    parts = []
    graph_file = state_dir / "graph" / GRAPH_STATE_FILE
    try:
        graph = msgpack.unpackb(graph_file.read_bytes(), raw=False, strict_map_key=True)["graph"]
        parts.append(f"graph with {len(graph['nodes'])} nodes from {graph['frames_integrated']} frames")
    except FileNotFoundError:
        parts.append("no graph (empty)")
    except (OSError, ValueError, KeyError, TypeError, msgpack.exceptions.UnpackException) as exc:
        parts.append(f"graph state unreadable ({type(exc).__name__}; the graph service will say more)")
    sim_file = state_dir / "sim" / SIM_STATE_FILE
    try:
        sim: dict[str, Any] = json.loads(sim_file.read_text())
        parts.append(f"robot at ({float(sim['x_m']):.2f}, {float(sim['y_m']):.2f}, {float(sim['yaw_rad']):+.2f} "
                     f"rad), next frame {int(sim['next_frame_id'])}")
    except FileNotFoundError:
        parts.append("robot at the scene's start")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        parts.append(f"sim state unreadable ({type(exc).__name__}; the sim starts at the scene's start)")
    return "; ".join(parts)


def export_final_graph(state_dir: Path, out_dir: Path) -> Path | None:
    """Copy the graph service's state file into ``<out_dir>/graph-state/`` (the final graph in its reloadable form,
    read by ``bench/fit_edges.py`` and ``bench/graph.py``); returns the copy, or None when there is no graph."""
    source = state_dir / "graph" / GRAPH_STATE_FILE
    if not source.is_file():
        return None
    target = out_dir / FINAL_GRAPH_DIR / GRAPH_STATE_FILE
    target.parent.mkdir(parents=True, exist_ok=True)
    # The graph writes its state atomically (os.replace), so this copy reads one whole version of the file.
    shutil.copyfile(source, target)
    return target


def remove_state_dir(state_dir: Path) -> None:
    """Delete a run's state folder, and ``<out>/state/`` too when nothing else is left in it."""
    def report(_fn: Any, path: str, exc_info: Any) -> None:
        # A file the user holds open or a permission problem must not turn a finished run into a failed one.
        log.warning("state not fully removed", extra=kv(path=path, error=str(exc_info[1])))

    shutil.rmtree(state_dir, onerror=report)
    root = state_dir.parent
    if root.name == STATE_ROOT and root.is_dir() and not any(root.iterdir()):
        root.rmdir()
