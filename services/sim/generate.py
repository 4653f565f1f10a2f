"""Scene generator: valid scene files from a seed and a layout family, and named suites with disjoint seeds.

Families: ``single_shelf`` (a shelf against a wall, an open box with things inside), ``corner_pantry`` (two shelves
at a right angle in a corner, a tray), ``table_room`` (a table in the room with lying objects, a cabinet with
handles and knobs), ``two_rooms`` (an interior wall with a doorway: a shelf in one room, a table and a cabinet in
the other) and ``cluttered_shelf`` (a three-board shelf packed with repeated classes and occluders). Objects come
from the simulator's catalogue with randomised colours; a candidate that breaks a rule of ``validate`` is drawn
again (a new attempt from the same seed), so every scene written is valid and the same seed gives the same scene.

A large family outside the suites (``LARGE_FAMILIES``): ``apartment``, four rooms in a row joined by doorways, each
with two shelves, a table and a cabinet: at least ``MIN_OBJECTS["apartment"]`` (100) objects, for the scale benchmarks
(``bench/room.py``).

Suites: scene ``i`` of suite ``s`` uses family ``FAMILIES[i % 5]`` and seed ``SUITE_SEEDS[s] + i``; the seed ranges
of ``train``, ``val`` and ``test`` are disjoint (at most ``MAX_SUITE`` scenes each).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np

from services.sim import catalog, layout
from services.sim.scenario import ScenarioError, parse_scenario
from services.sim.validate import violations

FAMILIES = ("single_shelf", "corner_pantry", "table_room", "two_rooms", "cluttered_shelf")
LARGE_FAMILIES = ("apartment",)  # not in the suites: the suites' scenes stay what they were
MIN_OBJECTS = {"apartment": 100}  # else 4
SUITE_SEEDS = {"train": 10_000, "val": 20_000, "test": 30_000}
MAX_SUITE = 10_000
SUITE_SIZE = 20

LABELS = {"cereal_box": "cereal box", "canister": "canister", "clock": "clock", "mug": "mug", "can": "can",
          "stapler": "stapler", "teddy": "toy", "book": "book", "bottle": "bottle", "lamp": "lamp"}
#: Kinds that can lie on their side, with the (roll, pitch) in degrees that lays them down on a flat face.
LYING = {"book": (0.0, 90.0), "cereal_box": (0.0, 90.0)}  # a lying stapler rocks on its raised arm
DISTRACTORS = ("bowl", "keyboard", "potted plant", "remote control", "scissors", "laptop", "vase", "banana",
               "plate", "phone", "pen", "glasses case", "candle", "toothbrush")
SMALL = ("mug", "can", "teddy", "clock", "stapler", "canister")  # things that fit in a box or hide behind others


@cache
def _extent(kind: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    V = catalog.OBJECT_KINDS[kind]({}, np.random.default_rng(0)).mesh.vertices()
    return tuple(V.min(axis=0)), tuple(V.max(axis=0))


def footprint(kind: str, *, roll_deg: float = 0.0, pitch_deg: float = 0.0, yaw_deg: float = 0.0,
              scale: float = 1.0) -> tuple[np.ndarray, np.ndarray, float]:
    """(lo, hi) of an object's footprint in its support's frame (depth, lateral) around its anchor, and its height,
    by the placement rule of ``layout`` (``scale``: the object's size factor)."""
    lo, hi = (scale * np.array(v) for v in _extent(kind))
    R = layout.rot_rpy(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]) @ R.T
    rel = corners - R @ np.array([0.0, 0.0, hi[2] / 2.0])
    return rel[:, :2].min(axis=0), rel[:, :2].max(axis=0), float(np.ptp(corners[:, 2]))


class _Scene:
    """A scene under construction: furniture, objects and the ids that name them."""

    def __init__(self, rng: np.random.Generator, *, size_m: tuple[float, float], size_jitter: float = 0.0,
                 size_rng: np.random.Generator | None = None) -> None:
        self.rng = rng
        self.size_m = size_m
        # object sizes come from their own stream, so that without jitter a scene is what it always was
        self.size_jitter = size_jitter
        self.size_rng = size_rng or np.random.default_rng(0)
        self.furniture: list[dict[str, Any]] = []
        self.objects: list[dict[str, Any]] = []
        self.walls: list[dict[str, Any]] = []
        self._count: dict[str, int] = {}

    def name(self, kind: str) -> str:
        self._count[kind] = self._count.get(kind, 0) + 1
        return f"{kind}_{self._count[kind]}"

    def color(self) -> list[int]:
        return [int(c) for c in self.rng.integers(20, 236, size=3)]

    def size_factor(self) -> float:
        """An object's size factor, uniform in 1 +- size_jitter (1 without jitter)."""
        if self.size_jitter <= 0:
            return 1.0
        return round(float(self.size_rng.uniform(1.0 - self.size_jitter, 1.0 + self.size_jitter)), 3)

    def add_furniture(self, kind: str, label: str, x: float, y: float, yaw_deg: float, **params: Any) -> str:
        name = self.name(kind)
        self.furniture.append({"name": name, "kind": kind, "label": label,
                               "position_m": [round(float(x), 3), round(float(y), 3)], "yaw_deg": float(yaw_deg),
                               "params": params})
        return name

    def add_object(self, kind: str, support: str, level: int, lateral: float, depth: float, *, yaw_deg: float = 0.0,
                   roll_deg: float = 0.0, pitch_deg: float = 0.0, scale: float = 1.0) -> None:
        o: dict[str, Any] = {"name": self.name(kind), "kind": kind, "label": LABELS[kind], "support": support,
                             "level": level, "offset_m": [round(float(lateral), 3), round(float(depth), 3)],
                             "params": {"color": self.color()}}
        for key, v in (("yaw_deg", yaw_deg), ("roll_deg", roll_deg), ("pitch_deg", pitch_deg)):
            if v:
                o[key] = float(v)
        if scale != 1.0:
            o["scale"] = scale
        self.objects.append(o)

    def add_part(self, kind: str, whole: str, lateral: float, z: float, **params: Any) -> None:
        self.objects.append({"name": self.name(kind), "kind": kind, "label": kind, "part_of": whole,
                             "offset_m": [round(float(lateral), 3), round(float(z), 3)], "params": params})

    def fill_row(self, support: str, level: int, *, lateral_m: tuple[float, float], depth_m: tuple[float, float],
                 max_height_m: float, n: int, kinds: tuple[str, ...] = tuple(LABELS), lying_p: float = 0.0,
                 hide_p: float = 0.0) -> None:
        """Put up to ``n`` objects left to right along a surface (a front row), some lying, some hiding a smaller
        one behind them (occluders)."""
        y = lateral_m[0] + float(self.rng.uniform(0.01, 0.06))
        for _ in range(n):
            kind = str(self.rng.choice(kinds))
            pose: dict[str, float] = {}
            if kind in LYING and self.rng.random() < lying_p:
                pose = dict(zip(("roll_deg", "pitch_deg"), LYING[kind], strict=True))
            elif self.rng.random() < 0.3:
                pose = {"yaw_deg": float(self.rng.choice([90.0, -90.0, 30.0, -30.0]))}
            s = self.size_factor()
            lo, hi, h = footprint(kind, **pose, scale=s)
            if h > max_height_m - 0.02 or hi[0] - lo[0] > depth_m[1] - depth_m[0]:
                continue
            lateral = y - lo[1]
            if lateral + hi[1] > lateral_m[1] - 0.01:
                break
            front = depth_m[1] - 0.02 - hi[0]
            self.add_object(kind, support, level, lateral, front, **pose, scale=s)
            behind_room = (front + lo[0]) - depth_m[0]
            s_small = self.size_factor()
            hideable = [k for k in SMALL if footprint(k, scale=s_small)[2] <= h + 0.02]
            if self.rng.random() < hide_p and behind_room > 0.05 and hideable:
                small = str(self.rng.choice(hideable))
                slo, shi, sh = footprint(small, scale=s_small)
                back = front + lo[0] - 0.01 - shi[0]
                if sh < max_height_m - 0.02 and back + slo[0] > depth_m[0] + 0.005:
                    self.add_object(small, support, level, lateral, back, scale=s_small)
            y = lateral + hi[1] + float(self.rng.uniform(0.02, 0.10))

    def shelf(self, x: float, y: float, yaw_deg: float, *, levels: list[float], width_m: float,
              n_per_level: tuple[int, int], lying_p: float = 0.2, hide_p: float = 0.25,
              kinds: tuple[str, ...] = tuple(LABELS)) -> str:
        depth = 0.4
        name = self.add_furniture("shelf", "shelf", x, y, yaw_deg, width_m=width_m, depth_m=depth, levels_m=levels,
                                  color=self.color())
        for k, z in enumerate(levels):
            above = levels[k + 1] - 0.02 - z if k + 1 < len(levels) else 0.40
            self.fill_row(name, k, lateral_m=(-width_m / 2 + 0.02, width_m / 2 - 0.02),
                          depth_m=(-depth / 2 + 0.02, depth / 2), max_height_m=above,
                          n=int(self.rng.integers(n_per_level[0], n_per_level[1] + 1)), kinds=kinds,
                          lying_p=lying_p, hide_p=hide_p)
        return name

    def container(self, kind: str, x: float, y: float, yaw_deg: float, *, n: int) -> str:
        label = "box" if kind == "box" else "tray"
        name = self.add_furniture(kind, label, x, y, yaw_deg, color=self.color())
        half_w = 0.2 if kind == "box" else 0.18
        self.fill_row(name, 0, lateral_m=(-half_w, half_w), depth_m=(-0.15, 0.15), max_height_m=0.40, n=n,
                      kinds=SMALL if kind == "box" else tuple(LABELS))
        return name

    def cabinet(self, x: float, y: float, yaw_deg: float, *, width_m: float, n_top: int) -> str:
        drawers = int(self.rng.integers(1, 4))
        h = 0.75
        name = self.add_furniture("cabinet", "cabinet", x, y, yaw_deg, width_m=width_m, depth_m=0.45, height_m=h,
                                  drawers=drawers, color=self.color())
        dh = (h - 0.03 - 0.06 - 0.012 * (drawers + 1)) / drawers
        knobs = self.rng.random() < 0.5
        for k in range(drawers):
            z = 0.06 + 0.012 * (k + 1) + dh * (k + 0.5)
            if knobs:
                for side in (-1, 1):
                    self.add_part("knob", name, side * width_m / 4, z - 0.018)
            else:
                self.add_part("handle", name, 0.0, z - 0.006)
        self.fill_row(name, 0, lateral_m=(-width_m / 2 + 0.02, width_m / 2 - 0.02), depth_m=(-0.2, 0.2),
                      max_height_m=0.45, n=n_top)
        return name

    def table(self, x: float, y: float, yaw_deg: float, *, n: int) -> str:
        lx, wy = float(self.rng.choice([0.7, 0.8])), float(self.rng.choice([1.0, 1.2, 1.4]))
        name = self.add_furniture("table", "table", x, y, yaw_deg, length_m=lx, width_m=wy, color=self.color())
        self.fill_row(name, 0, lateral_m=(-wy / 2 + 0.03, wy / 2 - 0.03), depth_m=(-lx / 2 + 0.05, lx / 2 - 0.03),
                      max_height_m=0.5, n=n, lying_p=0.4, hide_p=0.2)
        return name


def _single_shelf(sc: _Scene) -> None:
    sx, sy = sc.size_m
    w = float(sc.rng.choice([1.0, 1.2, 1.4]))
    levels = [0.40, 0.80] if sc.rng.random() < 0.5 else [0.35, 0.72, 1.08]
    sc.shelf(float(sc.rng.uniform(-0.6, 0.2)), sy / 2 - 0.25, -90.0, levels=levels, width_m=w, n_per_level=(3, 4))
    sc.container("box", float(sc.rng.uniform(1.0, sx / 2 - 0.5)), sy / 2 - 0.35, -90.0, n=2)


def _corner_pantry(sc: _Scene) -> None:
    sx, sy = sc.size_m
    sc.shelf(sx / 2 - 1.4, sy / 2 - 0.25, -90.0, levels=[0.40, 0.80], width_m=1.2, n_per_level=(3, 4))
    sc.shelf(sx / 2 - 0.25, sy / 2 - 1.5, 180.0, levels=[0.35, 0.72, 1.08], width_m=1.0, n_per_level=(2, 3))
    sc.container("tray", sx / 2 - 2.6, sy / 2 - 0.3, -90.0, n=1)


def _table_room(sc: _Scene) -> None:
    sx, sy = sc.size_m
    sc.table(float(sc.rng.uniform(-0.3, 0.3)), float(sc.rng.uniform(0.2, 0.5)), float(sc.rng.choice([0.0, 90.0])),
             n=int(sc.rng.integers(4, 7)))
    sc.cabinet(-sx / 2 + 0.3, float(sc.rng.uniform(-0.3, 0.5)), 0.0, width_m=0.9, n_top=2)
    sc.container("box", sx / 2 - 0.4, sy / 2 - 0.4, -135.0, n=2)


def _two_rooms(sc: _Scene) -> None:
    sx, sy = sc.size_m
    door = float(sc.rng.uniform(0.8, sy - 0.8))
    sc.walls.append({"from_m": [0.0, -sy / 2], "to_m": [0.0, sy / 2], "doors": [{"center_m": round(door, 2),
                                                                               "width_m": 0.9}]})
    sc.shelf(sx / 4, sy / 2 - 0.25, -90.0, levels=[0.40, 0.80], width_m=1.2, n_per_level=(3, 4))
    sc.cabinet(-sx / 4, sy / 2 - 0.28, -90.0, width_m=0.9, n_top=2)
    sc.container("box", -sx / 2 + 0.35, -sy / 2 + 0.45, 45.0, n=2)


def _cluttered_shelf(sc: _Scene) -> None:
    sx, sy = sc.size_m
    repeated = tuple(str(k) for k in sc.rng.choice(list(LABELS), size=3, replace=False))
    kinds = (*repeated, *repeated, *repeated, "mug", "can")  # a few classes many times over
    sc.shelf(float(sc.rng.uniform(-0.3, 0.3)), sy / 2 - 0.25, -90.0, levels=[0.35, 0.72, 1.08], width_m=1.4,
             n_per_level=(4, 6), kinds=kinds, lying_p=0.3, hide_p=0.5)
    sc.container("tray", float(sc.rng.uniform(1.2, sx / 2 - 0.4)), sy / 2 - 0.3, -90.0, n=2)


APARTMENT_ROOMS = 4


def _apartment(sc: _Scene) -> None:
    sx, sy = sc.size_m
    room_w = sx / APARTMENT_ROOMS
    for r in range(APARTMENT_ROOMS):
        x0 = -sx / 2 + r * room_w  # the room's left side
        if r > 0:  # an interior wall with a doorway in its front half (the furniture stands at the back)
            door = float(sc.rng.uniform(0.8, sy / 2 - 0.6))
            sc.walls.append({"from_m": [round(x0, 3), -sy / 2], "to_m": [round(x0, 3), sy / 2],
                             "doors": [{"center_m": round(door, 2), "width_m": 0.9}]})
        xc = x0 + room_w / 2
        sc.shelf(xc - 0.55, sy / 2 - 0.25, -90.0, levels=[0.35, 0.72, 1.08], width_m=1.4, n_per_level=(4, 5))
        sc.shelf(xc + 0.7, sy / 2 - 1.3, 180.0, levels=[0.40, 0.80], width_m=1.0, n_per_level=(3, 4))
        sc.table(xc - 0.3, 0.2, 90.0, n=int(sc.rng.integers(4, 7)))
        sc.cabinet(xc + 0.5, -sy / 2 + 0.3, 90.0, width_m=0.9, n_top=2)


BUILDERS: dict[str, Callable[[_Scene], None]] = {
    "single_shelf": _single_shelf, "corner_pantry": _corner_pantry, "table_room": _table_room,
    "two_rooms": _two_rooms, "cluttered_shelf": _cluttered_shelf, "apartment": _apartment,
}
ROOM_M = {"single_shelf": (5.0, 4.0), "corner_pantry": (5.0, 4.5), "table_room": (5.0, 4.5),
          "two_rooms": (7.0, 4.0), "cluttered_shelf": (5.0, 4.0), "apartment": (14.0, 5.0)}


def _draft(family: str, seed: int, attempt: int, name: str, size_jitter: float = 0.0) -> dict[str, Any]:
    rng = np.random.default_rng([zlib.crc32(family.encode()), seed, attempt])
    size = ROOM_M[family]
    sc = _Scene(rng, size_m=size, size_jitter=size_jitter,
                size_rng=np.random.default_rng([zlib.crc32(family.encode()), seed, attempt, 1]))
    BUILDERS[family](sc)
    labels = sorted({f["label"] for f in sc.furniture} | {o["label"] for o in sc.objects})
    extra = [str(d) for d in rng.choice(DISTRACTORS, size=6, replace=False)]
    start_x = {"two_rooms": size[0] / 4, "apartment": -size[0] / 2 + size[0] / APARTMENT_ROOMS / 2
               }.get(family, float(rng.uniform(-0.5, 0.5)))
    room: dict[str, Any] = {"size_m": list(size), "wall_height_m": 2.0, "wall_thickness_m": 0.1}
    if sc.walls:
        room["walls"] = sc.walls
    return {
        "name": name,
        "description": f"generated: family {family}, seed {seed}"
                       + (f", object sizes x U[{1 - size_jitter:g}, {1 + size_jitter:g}]" if size_jitter > 0 else ""),
        "room": room,
        "robot": {"footprint_radius_m": 0.25, "start": {"x_m": round(start_x, 2), "y_m": -0.6, "yaw_deg": 90.0}},
        "furniture": sc.furniture, "objects": sc.objects, "vocabulary": labels + [d for d in extra if d not in labels],
    }


def generate_scene(*, family: str, seed: int, name: str = "", max_attempts: int = 50,
                   size_jitter: float = 0.0) -> dict[str, Any]:
    """A valid scene mapping (as a scene file holds it) of ``family`` from ``seed``; deterministic. With
    ``size_jitter`` j > 0 every object's size is scaled by its own factor, uniform in [1 - j, 1 + j] (the same
    kind then comes in several sizes, as real mugs do; the suites have one size per kind)."""
    if family not in BUILDERS:
        raise ValueError(f"unknown family {family!r}; known: {list(FAMILIES + LARGE_FAMILIES)}")
    if not 0.0 <= size_jitter < 1.0:
        raise ValueError(f"size_jitter must be in [0, 1), got {size_jitter}")
    name = name or f"{family}-{seed}"
    last: list[str] = []
    for attempt in range(max_attempts):
        data = _draft(family, seed, attempt, name, size_jitter)
        scenario = parse_scenario(data, src=f"<generated {name}>")
        found = violations(scenario)
        if not found and len(scenario.objects) >= MIN_OBJECTS.get(family, 4):
            return data
        last = [str(v) for v in found]
    raise ScenarioError(f"no valid {family} scene from seed {seed} in {max_attempts} attempts; last: {last[:3]}")


def suite(name: str, *, size: int = SUITE_SIZE, size_jitter: float = 0.0) -> list[dict[str, Any]]:
    """The scenes of a named suite (``train``, ``val``, ``test``), each named ``<suite>-<index>-<family>``
    (``size_jitter``: see ``generate_scene``; the scenes are then named ``<suite>-sized-<index>-<family>``)."""
    if name not in SUITE_SEEDS:
        raise ValueError(f"unknown suite {name!r}; known: {list(SUITE_SEEDS)}")
    if not 0 < size <= MAX_SUITE:
        raise ValueError(f"suite size must be 1..{MAX_SUITE}, got {size}")
    out = []
    for i in range(size):
        family = FAMILIES[i % len(FAMILIES)]
        label = f"{name}-sized" if size_jitter > 0 else name
        out.append(generate_scene(family=family, seed=SUITE_SEEDS[name] + i, name=f"{label}-{i:02d}-{family}",
                                  size_jitter=size_jitter))
    return out
