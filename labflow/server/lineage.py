"""A record's ancestry as a layered graph for an SVG: raw inputs on the left, the record on the right.

Each ancestor's column is its generation (0 for a record without parents, else one more than its
latest parent's), so every edge runs left to right; within a column records are in the order they
were made. Read from the catalog only.
"""

from __future__ import annotations

from dataclasses import dataclass

from labflow.store.store import Store

MAX_NODES = 400
BOX_W, BOX_H, GAP_X, GAP_Y = 210, 34, 70, 16


@dataclass(frozen=True)
class Node:
    """One box: the record's id, label (its ref, or a note where the store lacks it), place (px)."""

    id: str
    label: str
    kind: str
    x: int
    y: int
    missing: bool


@dataclass(frozen=True)
class Graph:
    """Boxes, edges (parent box to child box, as pixel coordinates), the drawing's size, and whether
    the ancestry was cut at :data:`MAX_NODES`."""

    nodes: list[Node]
    edges: list[tuple[int, int, int, int]]
    width: int
    height: int
    truncated: bool


def ancestry(store: Store, rid: str) -> Graph:
    """The graph of ``rid`` and its ancestors (at most :data:`MAX_NODES`, the nearest first)."""
    parents: dict[str, tuple[str, ...]] = {}
    info: dict[str, tuple[str, str, str]] = {}  # id -> (label, kind, created)
    queue, truncated = [rid], False
    while queue:
        here = queue.pop(0)
        if here in parents:
            continue
        if len(parents) >= MAX_NODES:
            truncated = True
            break
        found = store.catalog.query("id=?", (here,))
        if found:
            rec = found[0]
            parents[here] = rec.parents
            info[here] = (rec.ref, rec.kind, rec.created)
        else:
            parents[here] = ()
            info[here] = (f"{here[:12]} (not in this store)", "", "")
        queue += [p for p in parents[here] if p not in parents]
    for kept in parents:  # edges only among the records drawn
        parents[kept] = tuple(p for p in parents[kept] if p in parents)

    generation: dict[str, int] = {}

    def gen(node: str) -> int:
        if node not in generation:
            generation[node] = 1 + max((gen(p) for p in parents[node]), default=-1)
        return generation[node]

    for node in parents:
        gen(node)
    columns: dict[int, list[str]] = {}
    for node in sorted(parents, key=lambda n: (info[n][2], n)):
        columns.setdefault(generation[node], []).append(node)
    place: dict[str, tuple[int, int]] = {}
    for col, members in columns.items():
        for row, node in enumerate(members):
            place[node] = (col * (BOX_W + GAP_X), row * (BOX_H + GAP_Y))
    nodes = [Node(n, info[n][0], info[n][1], *place[n], missing=not info[n][1]) for n in parents]
    edges = [(place[p][0] + BOX_W, place[p][1] + BOX_H // 2, place[c][0], place[c][1] + BOX_H // 2)
             for c in parents for p in parents[c]]
    width = (max(columns) + 1) * (BOX_W + GAP_X) - GAP_X
    height = max(len(m) for m in columns.values()) * (BOX_H + GAP_Y) - GAP_Y
    return Graph(nodes, edges, width, height, truncated)
