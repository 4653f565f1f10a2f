"""Scene files: load and validate ``scenarios/<name>.yaml`` (or any YAML/JSON path) into a ``Scenario``.

Light on purpose (yaml, numpy-free dataclasses): the launcher imports this module to resolve ``--scenario`` and to
read the vocabulary without pulling in pybullet. The schema is documented in docs/sim.md; every problem raises
``ScenarioError`` naming the file and the field.

Frames: the room is centred on the world origin (x east, y north, z up). Furniture has a position and the yaw of
its FRONT normal. An object rests on (``support:``) a furniture ``level`` (shelf boards from the bottom, 0-based;
tables, cabinets and containers have level 0) at ``offset_m = [lateral_m, depth_m]``: lateral is to the viewer's
right when facing the furniture, depth is towards the front from the furniture's centre; with ``support: floor``,
``offset_m`` is the world position ``[x_m, y_m]``. ``yaw_deg`` turns an object counter-clockwise (seen from above)
away from facing the front: 90 = its front faces the viewer's right; ``roll_deg`` / ``pitch_deg`` tilt it about its
own front / lateral axis first (a book lying on its cover: ``roll_deg: 90``), and it is lowered until its lowest
point rests on the surface. A part (kind ``handle`` or ``knob``) has no support: it is mounted on the front face
of its ``part_of`` furniture at ``offset_m = [lateral_m, z_m]``. Geometry rules (overlaps, support, clearance, walls,
start pose) are checked by ``services.sim.validate`` when a scene is loaded.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

REPO_ROOT = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO_ROOT / "scenarios"

#: Procedural object kinds (services.sim.catalog builds them) plus "urdf" (an ``asset`` file, e.g. from pybullet_data).
OBJECT_KINDS = ("cereal_box", "canister", "clock", "mug", "can", "stapler", "teddy", "book", "bottle", "lamp", "urdf")
PART_KINDS = ("handle", "knob")
FURNITURE_KINDS = ("shelf", "cabinet", "table", "box", "tray")
FLOOR = "floor"  # the support name of things standing on the floor


class ScenarioError(ValueError):
    """A scene file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True, kw_only=True)
class DoorSpec:
    """A gap in an interior wall, ``center_m`` from the wall's start along it."""

    center_m: float
    width_m: float


@dataclass(frozen=True, kw_only=True)
class WallSpec:
    """An interior wall from ``(x0, y0)`` to ``(x1, y1)`` (its centre line), with doorways."""

    x0_m: float
    y0_m: float
    x1_m: float
    y1_m: float
    doors: tuple[DoorSpec, ...] = ()

    @property
    def length_m(self) -> float:
        return math.hypot(self.x1_m - self.x0_m, self.y1_m - self.y0_m)


@dataclass(frozen=True, kw_only=True)
class RoomSpec:
    size_x_m: float = 5.0
    size_y_m: float = 4.0
    wall_height_m: float = 1.2
    wall_thickness_m: float = 0.1
    walls: tuple[WallSpec, ...] = ()


@dataclass(frozen=True, kw_only=True)
class CameraSpec:
    """The robot's RGB-D camera. ``pitch_rad`` > 0 looks down."""

    width: int = 640
    height: int = 480
    fov_y_deg: float = 50.0
    height_m: float = 0.95
    pitch_rad: float = math.radians(12.0)
    near_m: float = 0.05
    far_m: float = 8.0
    max_range_m: float = 3.5


@dataclass(frozen=True, kw_only=True)
class RobotSpec:
    footprint_radius_m: float = 0.25
    start_x_m: float = 0.0
    start_y_m: float = 0.0
    start_yaw_rad: float = 0.0


@dataclass(frozen=True, kw_only=True)
class FurnitureSpec:
    name: str
    kind: str
    label: str
    x_m: float
    y_m: float
    yaw_rad: float
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, kw_only=True)
class ObjectSpec:
    name: str
    kind: str
    label: str
    on: str  # name of the furniture it rests on (``support:`` in the file), FLOOR, or "" for a part
    level: int
    lateral_m: float  # floor: world x; part: lateral on the front face
    depth_m: float  # floor: world y; part: height above the floor
    yaw_rad: float = 0.0
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)
    asset: str = ""  # kind "urdf": a path, or "pybullet_data:<relative path>"
    scale: float = 1.0
    part_of: str = ""  # name of the object or furniture this is a part of (a ``belong`` relation)


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A validated scene. Object ids: furniture first (file order), then objects (file order)."""

    name: str
    path: str
    description: str
    room: RoomSpec
    camera: CameraSpec
    robot: RobotSpec
    furniture: list[FurnitureSpec]
    objects: list[ObjectSpec]
    vocabulary: list[str]
    next_to_max_gap_m: float | None = None  # None: the paper's rule (no third object between, any distance)
    on_tolerance_m: float = 0.02

    @property
    def n_entities(self) -> int:
        return len(self.furniture) + len(self.objects)

    def labels(self) -> list[str]:
        """Labels by object id."""
        return [f.label for f in self.furniture] + [o.label for o in self.objects]


# ---------------------------------------------------------------------------------------------------------------


class _Reader:
    """Typed access to one mapping of the scene file, with errors that name the file and the field path."""

    def __init__(self, src: str, data: Any, where: str) -> None:
        self.src, self.where = src, where
        if not isinstance(data, dict):
            self.fail(f"expected a mapping, got {type(data).__name__}")
        self.data: dict[str, Any] = data
        self.used: set[str] = set()

    def fail(self, msg: str, key: str | None = None) -> None:
        at = f"{self.where}.{key}" if key and self.where else (key or self.where or "<top>")
        raise ScenarioError(f"{self.src}: {at}: {msg}")

    def get(self, key: str, default: Any = ..., *, required: bool = False) -> Any:
        self.used.add(key)
        if key not in self.data or self.data[key] is None:
            if required or default is ...:
                self.fail("missing (required)", key)
            return default
        return self.data[key]

    def num(self, key: str, default: Any = ..., *, positive: bool = False, min_value: float | None = None) -> float:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            self.fail(f"expected a finite number, got {v!r}", key)
        if positive and v <= 0:
            self.fail(f"must be positive, got {v}", key)
        if min_value is not None and v < min_value:
            self.fail(f"must be >= {min_value}, got {v}", key)
        return float(v)

    def int_(self, key: str, default: Any = ..., *, min_value: int = 0) -> int:
        v = self.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < min_value:
            self.fail(f"expected an integer >= {min_value}, got {v!r}", key)
        return int(v)

    def str_(self, key: str, default: Any = ...) -> str:
        v = self.get(key, default)
        if not isinstance(v, str) or (default is ... and not v.strip()):
            self.fail(f"expected a non-empty string, got {v!r}", key)
        return v

    def pair(self, key: str, default: Any = ...) -> tuple[float, float]:
        v = self.get(key, default)
        if (not isinstance(v, (list, tuple)) or len(v) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c) for c in v)):
            self.fail(f"expected a list of two numbers, got {v!r}", key)
        return float(v[0]), float(v[1])

    def sub(self, key: str, *, required: bool = False) -> _Reader:
        return _Reader(self.src, self.get(key, {}, required=required), f"{self.where}.{key}" if self.where else key)

    def item(self, key: str, index: int, data: Any) -> _Reader:
        return _Reader(self.src, data, f"{key}[{index}]")

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(f"unknown keys {unknown}")


def _walls(r: _Reader, sx: float, sy: float) -> tuple[WallSpec, ...]:
    raw = r.get("walls", [])
    if not isinstance(raw, list):
        r.fail("expected a list of walls", "walls")
    out = []
    for i, item in enumerate(raw):
        w = _Reader(r.src, item, f"room.walls[{i}]")
        (x0, y0), (x1, y1) = w.pair("from_m"), w.pair("to_m")
        for x, y in ((x0, y0), (x1, y1)):
            if abs(x) > sx / 2 + 1e-9 or abs(y) > sy / 2 + 1e-9:
                w.fail(f"end ({x}, {y}) is outside the {sx} x {sy} m room")
        doors = []
        raw_d = w.get("doors", [])
        if not isinstance(raw_d, list):
            w.fail("expected a list", "doors")
        spec = WallSpec(x0_m=x0, y0_m=y0, x1_m=x1, y1_m=y1)
        if spec.length_m <= 0:
            w.fail("a wall needs two different ends")
        for j, d in enumerate(raw_d):
            dr = _Reader(r.src, d, f"room.walls[{i}].doors[{j}]")
            door = DoorSpec(center_m=dr.num("center_m"), width_m=dr.num("width_m", 0.9, positive=True))
            if door.center_m - door.width_m / 2 < 0 or door.center_m + door.width_m / 2 > spec.length_m:
                dr.fail(f"the doorway does not fit in the {spec.length_m:.2f} m wall")
            dr.done()
            doors.append(door)
        w.done()
        out.append(WallSpec(x0_m=x0, y0_m=y0, x1_m=x1, y1_m=y1, doors=tuple(sorted(doors, key=lambda d: d.center_m))))
    return tuple(out)


def _resolve_asset(asset: str, base_dir: Path | None) -> str:
    """A relative asset path is relative to the scene file, not to wherever the simulator was started."""
    if not asset or asset.startswith("pybullet_data:") or Path(asset).is_absolute() or base_dir is None:
        return asset
    return str((base_dir / asset).resolve())


def resolve_path(name_or_path: str) -> Path:
    """A bare name resolves to ``scenarios/<name>.yaml``; anything else is a path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml", ".json") or p.parent != Path(".") or p.exists():
        return p
    return SCENARIO_DIR / f"{name_or_path}.yaml"


def available() -> list[str]:
    """Names of the scenes shipped under ``scenarios/``."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(name_or_path: str, *, validate: bool = True) -> Scenario:
    """Load and validate a scene by name (``scenarios/<name>.yaml``) or by path; raises ``ScenarioError``.

    ``validate`` also checks the geometry (``services.sim.validate``: overlaps, support, clearance, walls, start)."""
    path = resolve_path(name_or_path)
    src = str(path)
    if not path.is_file():
        raise ScenarioError(f"{src}: scene file not found (shipped scenes: {', '.join(available()) or 'none'})")
    try:
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{src}: cannot read: {exc}") from exc
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ScenarioError(f"{src}: not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {exc}") from exc
    scenario = parse_scenario(data, src=src, default_name=path.stem, base_dir=path.resolve().parent)
    if validate:
        from services.sim.validate import validate_scenario  # numpy and the model catalogue: only when asked

        validate_scenario(scenario)
    return scenario


def parse_scenario(data: Any, *, src: str = "<scene>", default_name: str = "scene",
                   base_dir: Path | None = None) -> Scenario:
    """Check the schema of an already-parsed scene mapping (see ``load_scenario``; geometry rules are not checked
    here). Relative ``asset`` paths resolve against ``base_dir`` (the scene file's folder)."""
    top = _Reader(src, data, "")
    name = top.str_("name", default_name)
    description = top.str_("description", "")

    r = top.sub("room")
    sx, sy = r.pair("size_m", (5.0, 4.0))
    if sx <= 0 or sy <= 0:
        r.fail(f"room size must be positive, got {[sx, sy]}", "size_m")
    walls = _walls(r, sx, sy)
    room = RoomSpec(size_x_m=sx, size_y_m=sy, wall_height_m=r.num("wall_height_m", 1.2, positive=True),
                    wall_thickness_m=r.num("wall_thickness_m", 0.1, positive=True), walls=walls)
    r.done()

    c = top.sub("camera")
    camera = CameraSpec(
        width=c.int_("width", 640, min_value=16), height=c.int_("height", 480, min_value=16),
        fov_y_deg=c.num("fov_y_deg", 50.0, positive=True), height_m=c.num("height_m", 0.95, positive=True),
        pitch_rad=math.radians(c.num("pitch_deg", 12.0)), near_m=c.num("near_m", 0.05, positive=True),
        far_m=c.num("far_m", 8.0, positive=True), max_range_m=c.num("max_range_m", 3.5, positive=True))
    if not camera.fov_y_deg < 170:
        c.fail("must be below 170 degrees", "fov_y_deg")
    if camera.far_m <= camera.near_m:
        c.fail(f"far_m ({camera.far_m}) must exceed near_m ({camera.near_m})", "far_m")
    if abs(math.degrees(camera.pitch_rad)) >= 89:
        c.fail("pitch must be within +-89 degrees", "pitch_deg")
    c.done()

    rb = top.sub("robot")
    st = rb.sub("start")
    robot = RobotSpec(footprint_radius_m=rb.num("footprint_radius_m", 0.25, positive=True),
                      start_x_m=st.num("x_m", 0.0), start_y_m=st.num("y_m", 0.0),
                      start_yaw_rad=math.radians(st.num("yaw_deg", 0.0)))
    st.done()
    rb.done()
    half_x, half_y = sx / 2, sy / 2
    if not (abs(robot.start_x_m) < half_x and abs(robot.start_y_m) < half_y):
        rb.fail(f"start ({robot.start_x_m}, {robot.start_y_m}) is outside the room", "start")

    rel = top.sub("relations")
    # Unset: the paper's rule. A number bounds next-to to local adjacency (earlier versions of this project).
    next_to_gap = (rel.num("next_to_max_gap_m", min_value=0.0) if rel.get("next_to_max_gap_m", None) is not None
                   else None)
    on_tol = rel.num("on_tolerance_m", 0.02, positive=True)
    rel.done()

    furniture: list[FurnitureSpec] = []
    raw_f = top.get("furniture", required=True)
    if not isinstance(raw_f, list) or not raw_f:
        top.fail("expected a non-empty list", "furniture")
    for i, item in enumerate(raw_f):
        f = top.item("furniture", i, item)
        kind = f.str_("kind")
        if kind not in FURNITURE_KINDS:
            f.fail(f"unknown furniture kind {kind!r}; known: {list(FURNITURE_KINDS)}", "kind")
        x, y = f.pair("position_m")
        if not (abs(x) < half_x and abs(y) < half_y):
            f.fail(f"({x}, {y}) is outside the {sx} x {sy} m room", "position_m")
        params = f.get("params", {})
        if not isinstance(params, dict):
            f.fail("expected a mapping", "params")
        levels = params.get("levels_m")
        if levels is not None and (not isinstance(levels, list) or not levels
                                   or not all(isinstance(z, (int, float)) and z > 0 for z in levels)):
            f.fail(f"levels_m must be a list of positive heights, got {levels!r}", "params.levels_m")
        if levels is not None and kind != "shelf":
            f.fail(f"only a shelf has levels_m (a {kind} has one surface)", "params.levels_m")
        furniture.append(FurnitureSpec(name=f.str_("name"), kind=kind, label=f.str_("label", kind),
                                       x_m=x, y_m=y, yaw_rad=math.radians(f.num("yaw_deg", 0.0)), params=params))
        f.done()
    f_names = [f.name for f in furniture]
    if len(set(f_names)) != len(f_names):
        top.fail(f"furniture names must be unique, got {f_names}", "furniture")

    objects: list[ObjectSpec] = []
    raw_o = top.get("objects", [])
    if not isinstance(raw_o, list):
        top.fail("expected a list", "objects")
    by_name = {f.name: f for f in furniture}
    for i, item in enumerate(raw_o):
        o = top.item("objects", i, item)
        kind = o.str_("kind")
        if kind not in OBJECT_KINDS and kind not in PART_KINDS:
            o.fail(f"unknown object kind {kind!r}; known: {list(OBJECT_KINDS + PART_KINDS)}", "kind")
        part_of = o.str_("part_of", "")
        level = o.int_("level", 0)
        if kind in PART_KINDS:
            # A part hangs on its whole's front face: it rests on nothing.
            if o.get("support", None) is not None:
                o.fail(f"a {kind} is mounted on its part_of furniture and has no support", "support")
            if part_of not in by_name:
                o.fail(f"a {kind} needs part_of naming furniture, got {part_of!r} (furniture: {f_names})", "part_of")
            on = ""
        else:
            on = o.str_("support")  # not "on": YAML 1.1 reads a bare ``on`` key as the boolean True
            if on != FLOOR and on not in by_name:
                o.fail(f"names no furniture: {on!r} (furniture: {f_names}, or {FLOOR!r})", "support")
            n_levels = 1
            if on != FLOOR and by_name[on].kind == "shelf":
                n_levels = len(by_name[on].params.get("levels_m", [0.40, 0.80]))
            if level >= n_levels:
                o.fail(f"{on!r} has {n_levels} level(s); level {level} does not exist", "level")
        lateral, depth = o.pair("offset_m", (0.0, 0.0))
        params = o.get("params", {})
        if not isinstance(params, dict):
            o.fail("expected a mapping", "params")
        asset = o.str_("asset", "")
        if kind == "urdf" and not asset:
            o.fail("kind 'urdf' needs an asset path", "asset")
        asset = _resolve_asset(asset, base_dir)
        objects.append(ObjectSpec(
            name=o.str_("name"), kind=kind, label=o.str_("label", kind.replace("_", " ")), on=on, level=level,
            lateral_m=lateral, depth_m=depth, yaw_rad=math.radians(o.num("yaw_deg", 0.0)),
            roll_rad=math.radians(o.num("roll_deg", 0.0)), pitch_rad=math.radians(o.num("pitch_deg", 0.0)),
            params=params, asset=asset, scale=o.num("scale", 1.0, positive=True), part_of=part_of))
        o.done()
    names = f_names + [o.name for o in objects]
    if len(set(names)) != len(names):
        top.fail(f"object and furniture names must be unique, got {names}", "objects")
    for i, ob in enumerate(objects):
        if ob.part_of and ob.part_of not in names:
            raise ScenarioError(f"{src}: objects[{i}].part_of: names nothing: {ob.part_of!r}")

    vocab = top.get("vocabulary", required=True)
    if not isinstance(vocab, list) or not all(isinstance(v, str) and v.strip() for v in vocab):
        top.fail("expected a list of non-empty strings", "vocabulary")
    if len(set(vocab)) != len(vocab):
        top.fail("labels must be unique", "vocabulary")
    missing = sorted({lbl for lbl in [f.label for f in furniture] + [o.label for o in objects]} - set(vocab))
    if missing:
        top.fail(f"must contain every scene label; missing {missing}", "vocabulary")
    top.done()
    return Scenario(name=name, path=src, description=description, room=room, camera=camera, robot=robot,
                    furniture=furniture, objects=objects, vocabulary=list(vocab), next_to_max_gap_m=next_to_gap,
                    on_tolerance_m=on_tol)
