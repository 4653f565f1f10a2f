"""The incremental edge refresh on the nodes near what changed, found through the spatial index.

``edges.compute_edges`` with a ``dirty`` mask recomputes the edges of the dirty nodes (those within
``edges.dirty_radius_m`` of a changed node) against every node. A dirty node's edges can only involve nodes within
``reach_m`` of it (``on``/``inside``/``belong`` need meeting boxes, ``next_to`` a gap up to next_to_max_gap_m), the
boxes between it and those (``next_to``'s blocking test: they meet the box that holds both), and the supporters of those
nodes (``next_to`` compares supports). ``refresh_near`` runs ``compute_edges`` on a superset of that neighbourhood
(the nodes meeting the box that holds all dirty nodes and their partners), so the result is the one of the scan
over all nodes at a cost that follows the nodes near the frame.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING

import numpy as np

from services.graph import edges as edge_rules
from services.graph.index import BoxIndex
from services.graph.params import PsggParams

if TYPE_CHECKING:
    from services.graph.objects import ObjectNode

Edge = tuple[int, int, str]


class EdgeSet:
    """E_t with the edges of each node at hand (the refresh reads a few nodes' edges) and the sorted list built only
    when read (a frame changes few edges)."""

    def __init__(self) -> None:
        self._all: set[Edge] = set()
        self._by_node: dict[int, set[Edge]] = {}
        self._sorted: list[Edge] | None = []

    def sorted(self) -> list[Edge]:
        """Every edge, sorted by relation then ids."""
        if self._sorted is None:
            self._sorted = sorted(self._all, key=lambda e: (e[2], e[0], e[1]))
        return self._sorted

    def replace(self, edges: list[Edge]) -> None:
        """Hold exactly ``edges``."""
        self._all, self._by_node = set(), {}
        self.change(set(), set(edges))

    def change(self, remove: set[Edge], add: set[Edge]) -> None:
        """Remove ``remove`` and add ``add`` (an edge in both stays)."""
        for e in remove - add:
            if e in self._all:
                self._all.discard(e)
                for i in e[:2]:
                    self._by_node[i].discard(e)
        for e in add - self._all:
            self._all.add(e)
            for i in e[:2]:
                self._by_node.setdefault(i, set()).add(e)
        self._sorted = None

    def of(self, node_id: int) -> set[Edge]:
        """The edges with ``node_id`` at either end (a copy)."""
        return set(self._by_node.get(node_id, ()))


def applies(p: PsggParams) -> bool:
    """Whether the strong relations need meeting boxes (positive overlap thresholds); else every node is a
    candidate and only the scan is right."""
    return p.on_min_xy_overlap > 0 and p.inside_min_ratio > 0


def reach_m(p: PsggParams) -> float:
    """Largest box-to-box distance at which two nodes can share an edge."""
    return max(p.next_to_max_gap_m, p.belong_margin_m, p.on_max_gap_m + p.on_max_drop_m)


def refresh_near(*, touched: list[int], dropped: list[int], nodes: Mapping[int, ObjectNode],
                 visible: Callable[[ObjectNode], bool], index: BoxIndex, edges_of: Callable[[int], set[Edge]],
                 p: PsggParams) -> tuple[set[Edge], set[Edge]]:
    """(edges to remove, edges to add) after the nodes ``touched`` changed and ``dropped`` were removed (merged),
    given the current edges by node (``edges_of``). Node ids ascend in ``nodes`` order (as ``compute_edges``
    orders next_to pairs)."""
    remove: set[Edge] = set()
    for i in dropped:
        remove |= edges_of(i)

    def shown(i: int) -> bool:
        return i in nodes and visible(nodes[i])

    radius_m = edge_rules.dirty_radius_m(p)
    dirty: set[int] = set()
    for t in touched:
        if not shown(t):
            continue
        a = nodes[t]
        cand = sorted(i for i in index.query_grown(a.box_min, a.box_max, radius_m) if shown(i))
        bmin = np.array([nodes[i].box_min for i in cand]).reshape(-1, 3)
        bmax = np.array([nodes[i].box_max for i in cand]).reshape(-1, 3)
        gap = np.maximum(bmin - a.box_max[None, :], a.box_min[None, :] - bmax)
        dist = np.linalg.norm(np.clip(gap, 0.0, None), axis=1)
        dirty.update(cand[k] for k in np.nonzero(dist <= radius_m)[0])
    if not dirty:
        return remove, set()

    # the partners of a dirty node lie within reach_m of it; the boxes that can block a next_to segment meet the
    # box holding a dirty node and its partners: one query covers both, a second one the supporters
    dmin = np.min([nodes[d].box_min for d in dirty], axis=0)
    dmax = np.max([nodes[d].box_max for d in dirty], axis=0)
    partners = [i for i in index.query_grown(dmin, dmax, reach_m(p)) if shown(i)]
    lo = np.min([nodes[i].box_min for i in partners], axis=0)
    hi = np.max([nodes[i].box_max for i in partners], axis=0)
    local = {i for i in index.query_grown(lo, hi, 0.0) if shown(i)}
    for b in partners:  # their supporters: next_to asks whether two nodes rest on the same one
        local.update(e[1] for e in edges_of(b) - remove if e[2] != "next_to" and e[0] == b and shown(e[1]))
    ids = sorted(local)
    pos = {i: k for k, i in enumerate(ids)}
    previous = {e for i in ids for e in edges_of(i) - remove if e[0] in pos and e[1] in pos}
    bmin = np.array([nodes[i].box_min for i in ids]).reshape(-1, 3)
    bmax = np.array([nodes[i].box_max for i in ids]).reshape(-1, 3)
    mask = np.array([i in dirty for i in ids], dtype=bool)
    found = edge_rules.compute_edges(bmin, bmax, [nodes[i].points for i in ids], p, dirty=mask,
                                     previous=[(pos[s], pos[t], r) for s, t, r in sorted(previous)])
    add: set[Edge] = set()
    for i, j, rel in found:
        s, t = ids[i], ids[j]
        if rel == "next_to" and (s in dirty or t in dirty):
            add.add((min(s, t), max(s, t), rel))
        elif rel != "next_to" and s in dirty:
            add.add((s, t, rel))
    for d in dirty:
        remove.update(e for e in edges_of(d) if e[2] == "next_to" or e[0] == d)
    return remove, add
