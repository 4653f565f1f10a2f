"""Physical validity of a scene, checked at load time with oriented boxes from the exact placement rule.

Rules (each violation names the file, the thing and the rule):

- ``inside-room``: everything lies within the room's walls.
- ``walls``: no furniture or object reaches into an outer or interior wall.
- ``furniture-overlap``: furniture pieces do not interpenetrate.
- ``object-overlap``: objects and parts do not interpenetrate by more than ``OVERLAP_TOL_M`` (their oriented boxes,
  so a turned object is not checked with its world-aligned box).
- ``object-furniture``: an object does not reach into furniture other than its own support (floor objects: any).
- ``support``: an object's footprint lies on its support's free surface (inside side panels, container walls),
  within ``SUPPORT_TOL_M`` (1 mm): it rests on what it claims.
- ``clearance``: an object fits under whatever hangs above its surface (the next shelf board).
- ``part-mount``: a part lies on its whole's front face.
- ``start``: the robot's footprint disc at the start pose is inside the room and clear of walls, furniture and
  floor objects (else every goal fails with "no collision-free path").

urdf objects are placed by pybullet and are not checked here.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from services.sim import layout
from services.sim.catalog import Model
from services.sim.scenario import FLOOR, Scenario, ScenarioError

OVERLAP_TOL_M = 0.005
SUPPORT_TOL_M = 0.001  # an overhang into a side panel or a container wall is a real collision
CONTACT_M = 0.001  # boxes are shrunk by this much so that things that merely touch are not an overlap


@dataclass(frozen=True, kw_only=True)
class Violation:
    """One broken rule: ``thing`` is the scene-file name of the offending furniture or object."""

    thing: str
    rule: str
    detail: str

    def __str__(self) -> str:
        return f"{self.thing}: {self.rule}: {self.detail}"


def scene_models(scenario: Scenario) -> dict[str, Model]:
    """The scene's models with the same texture seeds the simulator uses (geometry does not depend on them)."""
    return layout.build_models(scenario, lambda name: np.random.default_rng(zlib.crc32(name.encode())))


def violations(scenario: Scenario, models: dict[str, Model] | None = None) -> list[Violation]:
    """Every rule the scene breaks (empty when it is physically valid)."""
    models = models if models is not None else scene_models(scenario)
    placed = layout.place_scene(scenario, models)
    by_name = {pl.name: pl for pl in placed}
    walls = layout.wall_boxes(scenario)
    out: list[Violation] = []
    room = scenario.room
    hx, hy = room.size_x_m / 2 + 1e-3, room.size_y_m / 2 + 1e-3
    for pl in placed:
        if np.any(np.abs(pl.world_min[:2]) > (hx, hy)) or np.any(np.abs(pl.world_max[:2]) > (hx, hy)):
            span = f"{pl.world_min[:2].round(3).tolist()}..{pl.world_max[:2].round(3).tolist()}"
            out.append(Violation(thing=pl.name, rule="inside-room",
                                 detail=f"reaches {span} outside the {room.size_x_m} x {room.size_y_m} m room"))
        depth = max((layout.penetration_m(pl.obb.shrunk(CONTACT_M), w) for w in walls), default=0.0)
        if depth > 0:
            out.append(Violation(thing=pl.name, rule="walls", detail=f"reaches {1000 * depth:.0f} mm into a wall"))
    furn = [pl for pl in placed if pl.role == "furniture"]
    for i, a in enumerate(furn):
        for b in furn[i + 1 :]:
            depth = layout.penetration_m(a.obb.shrunk(CONTACT_M), b.obb.shrunk(CONTACT_M))
            if depth > 0:
                out.append(Violation(thing=a.name, rule="furniture-overlap",
                                     detail=f"interpenetrates {b.name!r} by {1000 * depth:.0f} mm"))
    things = [pl for pl in placed if pl.role != "furniture"]
    for i, a in enumerate(things):
        for b in things[i + 1 :]:
            depth = layout.penetration_m(a.obb, b.obb)
            if depth > OVERLAP_TOL_M:
                out.append(Violation(thing=a.name, rule="object-overlap",
                                     detail=f"interpenetrates {b.name!r} by {1000 * depth:.0f} mm"))
    spec = {o.name: o for o in scenario.objects}
    for pl in things:
        o = spec[pl.name]
        own = o.on if o.on and o.on != FLOOR else o.part_of
        for f in furn:
            if f.name == own:
                continue
            depth = layout.penetration_m(pl.obb, f.obb.shrunk(CONTACT_M))
            if depth > OVERLAP_TOL_M:
                out.append(Violation(thing=pl.name, rule="object-furniture",
                                     detail=f"reaches {1000 * depth:.0f} mm into {f.name!r}"))
        if pl.role == "part":
            out += _mount(pl, by_name[o.part_of])
        elif o.on != FLOOR:
            out += _support(pl, by_name[o.on], models[o.on])
    out += _start(scenario, walls, [pl for pl in placed if pl.role == "furniture" or pl.support == FLOOR])
    return out


def _support(pl: layout.Placed, sup: layout.Placed, model: Model) -> list[Violation]:
    out = []
    if model.support_rect_m is not None:
        x0, y0, x1, y1 = model.support_rect_m
        local = (pl.obb.corners() - sup.position) @ sup.R  # into the support's frame
        lo, hi = local[:, :2].min(axis=0), local[:, :2].max(axis=0)
        over = max(x0 - lo[0], y0 - lo[1], hi[0] - x1, hi[1] - y1)
        if over > SUPPORT_TOL_M:
            out.append(Violation(thing=pl.name, rule="support",
                                 detail=f"overhangs the free surface of {sup.name!r} (level {pl.level}) by "
                                        f"{1000 * over:.0f} mm"))
    ceilings = model.ceilings_m
    ceiling = ceilings[pl.level] if pl.level < len(ceilings) else None
    if ceiling is not None:
        room_m = float(sup.position[2] + ceiling) - float(pl.world_max[2])
        if room_m < 0.0:
            out.append(Violation(thing=pl.name, rule="clearance",
                                 detail=f"is {1000 * -room_m:.0f} mm taller than the gap under the board above "
                                        f"(level {pl.level} of {sup.name!r})"))
    return out


def _mount(pl: layout.Placed, whole: layout.Placed) -> list[Violation]:
    local = (pl.obb.corners() - whole.position) @ whole.R
    lo, hi = local.min(axis=0), local.max(axis=0)
    wl, wh = whole.local_min, whole.local_max
    if lo[1] < wl[1] - SUPPORT_TOL_M or hi[1] > wh[1] + SUPPORT_TOL_M or lo[2] < wl[2] or hi[2] > wh[2]:
        return [Violation(thing=pl.name, rule="part-mount", detail=f"is not on the front face of {whole.name!r}")]
    return []


def _start(scenario: Scenario, walls: list[layout.OrientedBox], standing: list[layout.Placed]) -> list[Violation]:
    rb, room = scenario.robot, scenario.room
    x, y, r = rb.start_x_m, rb.start_y_m, rb.footprint_radius_m
    where = f"the start pose ({x:.2f}, {y:.2f}) with the {r:.2f} m footprint"
    if abs(x) + r > room.size_x_m / 2 or abs(y) + r > room.size_y_m / 2:
        return [Violation(thing="robot", rule="start", detail=f"{where} reaches outside the room")]
    hits = [w for w in walls if layout.disc_hits_box(x, y, r, w)]
    if hits:
        return [Violation(thing="robot", rule="start", detail=f"{where} overlaps a wall")]
    out = []
    for pl in standing:
        box = layout.OrientedBox(center=pl.obb.center, R=layout.rot_z(pl.yaw_rad), half=pl.obb.half)
        if pl.role == "object":  # a lying object's box is not z-aligned: use its world footprint
            c = (pl.world_min + pl.world_max) / 2
            box = layout.OrientedBox(center=c, R=np.eye(3), half=(pl.world_max - pl.world_min) / 2)
        if layout.disc_hits_box(x, y, r, box):
            out.append(Violation(thing="robot", rule="start", detail=f"{where} overlaps {pl.name!r}"))
    return out


def validate_scenario(scenario: Scenario, models: dict[str, Model] | None = None) -> None:
    """Raise ``ScenarioError`` naming the file, each offending thing and its rule, if any rule is broken."""
    found = violations(scenario, models)
    if found:
        lines = "\n  ".join(str(v) for v in found)
        raise ScenarioError(f"{scenario.path}: {len(found)} physical problem(s):\n  {lines}")
