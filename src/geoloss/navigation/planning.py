"""Paths on a floor map: Dijkstra (the thesis' point-to-point navigation) and A*, smoothing.

Both search the 8-connected grid of free cells; a step costs its length (1 or √2 cells) times
``1 + clearance_weight / clearance`` (m⁻¹), so with a weight above 0 the path keeps away from
walls where the detour is cheap. Dijkstra is scikit-image's minimum-cost-path search
(:class:`skimage.graph.MCP_Geometric`); A* is networkx's on the same costs with the Euclidean
distance as its (admissible) heuristic. :func:`smooth` shortens a path by line of sight.
"""

from __future__ import annotations

import math

import numpy as np

from geoloss.errors import GeolossError
from geoloss.navigation.floormap import FREE, FloorMap

__all__ = ["METHODS", "NoPath", "path_length", "plan", "smooth"]

METHODS = ("dijkstra", "astar")


class NoPath(GeolossError):
    """No free path joins the start and the goal (or one of them is not on a free cell)."""


def _costs(floor: FloorMap, clearance_weight: float) -> np.ndarray:
    free = floor.cells == FREE
    cost = np.full(floor.shape, np.inf)
    if clearance_weight > 0:
        clearance = np.maximum(floor.clearance(), floor.resolution / 2)
        cost[free] = 1.0 + clearance_weight / clearance[free]
    else:
        cost[free] = 1.0
    return cost


def _check(floor: FloorMap, rc: np.ndarray, what: str) -> tuple[int, int]:
    if not floor.inside(rc) or floor.cells[rc[0], rc[1]] != FREE:
        raise NoPath(f"the {what} {tuple(np.round(floor.to_world(rc), 3))} m is not on a free cell")
    return int(rc[0]), int(rc[1])


def plan(floor: FloorMap, start: np.ndarray, goal: np.ndarray, method: str = "dijkstra",
         clearance_weight: float = 0.0) -> np.ndarray:
    """The cheapest path from ``start`` to ``goal`` (floor points x, z in m) over the map's
    free cells: a K×2 array of cell centres (x, z), start first. Raises :class:`NoPath`."""
    if method not in METHODS:
        raise ValueError(f"unknown planner {method!r}; choose one of {', '.join(METHODS)}")
    s = _check(floor, floor.to_cell(start), "start")
    g = _check(floor, floor.to_cell(goal), "goal")
    cost = _costs(floor, clearance_weight)
    if method == "dijkstra":
        from skimage.graph import MCP_Geometric

        mcp = MCP_Geometric(cost, fully_connected=True)
        cumulative, _ = mcp.find_costs([s], [g])
        if not np.isfinite(cumulative[g]):
            raise NoPath(f"no free path from {tuple(start)} to {tuple(goal)}")
        cells = np.array(mcp.traceback(g))
    else:
        cells = _astar(cost, s, g)
    return floor.to_world(cells)


def _astar(cost: np.ndarray, s: tuple[int, int], g: tuple[int, int]) -> np.ndarray:
    import networkx as nx

    graph = nx.Graph()
    rows, cols = np.nonzero(np.isfinite(cost))
    free = set(zip(rows.tolist(), cols.tolist(), strict=True))
    for r, c in free:
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            n = (r + dr, c + dc)
            if n in free:
                length = math.sqrt(dr * dr + dc * dc)
                # MCP_Geometric's edge cost: the mean of the two cells' costs times the length
                graph.add_edge((r, c), n, weight=length * (cost[r, c] + cost[n]) / 2)
    floor_cost = float(np.min(cost[np.isfinite(cost)]))
    try:
        path = nx.astar_path(graph, s, g, weight="weight",
                             heuristic=lambda a, b: floor_cost * math.dist(a, b))
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        raise NoPath(f"no free path from cell {s} to cell {g}") from None
    return np.array(path)


def path_length(path: np.ndarray) -> float:
    """Length (m) of a polyline of floor points."""
    path = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def smooth(floor: FloorMap, path: np.ndarray) -> np.ndarray:
    """The path shortened by line of sight: from each kept point, jump to the farthest later
    point reachable along a straight segment over free cells only (sampled at a quarter cell).
    Keeps the start and the goal."""
    path = np.asarray(path, dtype=float)
    if len(path) < 3:
        return path
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not _visible(floor, path[i], path[j]):
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)


def _visible(floor: FloorMap, a: np.ndarray, b: np.ndarray) -> bool:
    n = max(int(math.ceil(4 * np.linalg.norm(b - a) / floor.resolution)), 2)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return bool(floor.is_free(a + t * (b - a)).all())
