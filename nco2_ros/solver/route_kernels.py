"""
Compiled route arithmetic of the team search (numba): insertions and trades.

The team search (:mod:`nco2_ros.solver.team_moves`) prices every insertion and
trade of the unvisited sites many times a round; in numpy each builds a dozen
``m x U`` arrays (0.3 ms at 50 sites, most of a ruin-and-repair round), here it
is a loop (tens of microseconds).  Its routes are shortened by the single
robot's tour moves (:mod:`nco2_ros.search.tsp_moves`).
"""

from __future__ import annotations

import numba
import numpy as np

from nco2_ros.search.tsp_moves import shortened


@numba.njit(cache=True, nogil=True)
def cheapest_insertions(path: np.ndarray, vertices: np.ndarray, d: np.ndarray,
                        service: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Return each vertex's cheapest insertion into ``path``: the cost it adds and the edge.

    Edge e is ``path[e] -> path[e + 1]``; the cost is the detour plus the vertex's
    ``service``.  Shapes (U,) each.
    """
    cheapest = np.full(vertices.size, np.inf)
    edges = np.zeros(vertices.size, dtype=np.int64)
    for u in range(vertices.size):
        v = vertices[u]
        for e in range(path.size - 1):
            added = d[path[e], v] + d[v, path[e + 1]] - d[path[e], path[e + 1]]
            if added < cheapest[u]:
                cheapest[u], edges[u] = added, e
        cheapest[u] += service[v]
    return cheapest, edges


@numba.njit(cache=True, nogil=True)
def traded_costs(path: np.ndarray, vertices: np.ndarray, d: np.ndarray, service: np.ndarray,
                 cost: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Return the cost of ``path`` (of ``cost``) with inner position i's site traded for each vertex.

    The vertex goes where it adds least: into the edge the removal leaves, or
    into another edge.  Shapes (n - 2, U): the cost, and the edge of the path
    without position i's site it goes into (-1: the edge the removal leaves).
    """
    n = path.size
    traded = np.full((n - 2, vertices.size), np.inf)
    edges = np.full((n - 2, vertices.size), -1, dtype=np.int64)
    best = np.empty(3)
    where = np.empty(3, dtype=np.int64)
    for u in range(vertices.size):
        v = vertices[u]
        # The three cheapest edges: one of them is not one of the two a removal takes away.
        best[:] = np.inf
        where[:] = -1
        for e in range(n - 1):
            added = d[path[e], v] + d[v, path[e + 1]] - d[path[e], path[e + 1]]
            if added < best[2]:
                k = 2
                while k > 0 and added < best[k - 1]:
                    best[k], where[k] = best[k - 1], where[k - 1]
                    k -= 1
                best[k], where[k] = added, e
        for i in range(1, n - 1):
            a, x, b = path[i - 1], path[i], path[i + 1]
            saved = d[a, x] + d[x, b] - d[a, b] + service[x]
            into, edge = d[a, v] + d[v, b] - d[a, b], -1
            for k in range(3):
                if where[k] >= 0 and where[k] != i - 1 and where[k] != i:
                    if best[k] < into:
                        # An edge after the removed site is one earlier without it.
                        into, edge = best[k], where[k] - (where[k] > i)
                    break
            traded[i - 1, u] = cost - saved + into + service[v]
            edges[i - 1, u] = edge
    return traded, edges


def warm_up() -> None:
    """Compile (a fresh install) or load (numba's cache) every kernel, on a 4-vertex route."""
    d = np.abs(np.arange(5.0)[:, None] - np.arange(5.0)[None, :])
    path, vertices, service = np.array([0, 2, 1, 4]), np.array([3]), np.zeros(5)
    for table in (d, service):  # read-only, as a Problem's: numba compiles per flag
        table.setflags(write=False)
    shortened(path, d, True)  # the tour moves' kernels, which the team search shortens with
    cheapest_insertions(path, vertices, d, service)
    traded_costs(path, vertices, d, service, 4.0)
