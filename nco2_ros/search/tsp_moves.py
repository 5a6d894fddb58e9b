"""
Moves that shorten a start-goal path without changing its vertices: 2-opt and Or-opt.

An orienteering path is filled until its length (or its risk) is at the
budget; every unit of length a tour move saves is room for one more site.
2-opt reverses a stretch of the path (symmetric distances only); it misses the
moves that carry a short run of vertices to another part of the path, which
Or-opt makes: it moves a segment of one to ``MAX_SEGMENT`` consecutive vertices
between two other neighbours, reversed where that is shorter (symmetric
distances only).  Both descend by best improvement, compiled (numba): in numpy
each move built a dozen arrays, and shortening took a third of a descent.

The path's ends stay fixed, its vertex set too (so its reward and service),
and these moves know only the distances: the caller checks the chance
constraint of what they return.

Shapes: N vertices, m path edges (m + 1 vertices), K nearest neighbours per
vertex (``nearest``: shape (N, K); shape (0, 0) to try every move).
"""

from __future__ import annotations

import numba
import numpy as np

from nco2_ros.core.stop import Deadline

OR_OPT_NEIGHBOURS = 10  # Or-opt moves a segment only beside its ends' this many nearest
MAX_SEGMENT = 3  # Or-opt's longest segment: longer ones rarely gain and cost O(m) more each
# Relative to the path's longest edge: gains below it are rounding, not shortening (a move
# and its undoing could otherwise alternate).
_TOLERANCE = 1e-9
# Moves per compiled call between deadline checks: a few milliseconds of the largest paths.
_MOVES_PER_CALL = 32
_EVERY_MOVE = np.zeros((0, 0), dtype=np.int64)


def or_opt(nodes: np.ndarray, distances: np.ndarray, symmetric: bool,
           nearest: np.ndarray | None = None, deadline: Deadline | None = None) -> np.ndarray:
    """
    Return ``nodes`` (shape (m + 1,)) after best-improvement Or-opt moves until none gains.

    ``nearest`` (shape (N, K)): only moves that put a segment beside one of its
    ends' nearest neighbours are tried, O(m K) per move instead of O(m^2) (large
    graphs); ``deadline`` ends the descent early, with the path it reached.
    """
    return _descended(_or_opt_moves, nodes, distances, symmetric, nearest, deadline)


def two_opt(nodes: np.ndarray, distances: np.ndarray, nearest: np.ndarray | None = None,
            deadline: Deadline | None = None) -> np.ndarray:
    """
    Return ``nodes`` (shape (m + 1,)) after best-improvement 2-opt reversals until none gains.

    Symmetric distances only.  ``nearest`` (shape (N, K)): only reversals whose
    new edge joins a vertex to one of its nearest neighbours, O(m K) per move
    instead of O(m^2): on large graphs a shortening reversal almost always does.
    """
    return _descended(_two_opt_moves, nodes, distances, True, nearest, deadline)


def shortened(nodes: np.ndarray, distances: np.ndarray, symmetric: bool,
              or_opt_nearest: np.ndarray | None = None,
              two_opt_nearest: np.ndarray | None = None,
              deadline: Deadline | None = None) -> np.ndarray:
    """
    Return ``nodes`` (shape (m + 1,)) after 2-opt and Or-opt rounds until one gains nothing.

    2-opt only where ``symmetric``; each move set on its own neighbour lists.
    """
    deadline = deadline or Deadline()
    length = path_length(distances, nodes)
    tolerance = 1e-9 * max(length, 1.0)
    while not deadline.passed():
        if symmetric:
            nodes = two_opt(nodes, distances, two_opt_nearest, deadline)
        nodes = or_opt(nodes, distances, symmetric, or_opt_nearest, deadline)
        # Or-opt's moves can open reversals again; stop when a round gains nothing.
        shorter, length = length, path_length(distances, nodes)
        if length >= shorter - tolerance:
            break
    return nodes


def path_length(distances: np.ndarray, nodes: np.ndarray) -> float:
    """Return the length of the path ``nodes`` (shape (m + 1,))."""
    return float(distances[nodes[:-1], nodes[1:]].sum())


def _descended(moves, nodes, distances, symmetric, nearest, deadline) -> np.ndarray:
    nodes = np.array(nodes, dtype=np.int64)  # a copy: the caller's path stays as it was
    distances = np.ascontiguousarray(distances, dtype=np.float64)
    nearest = _EVERY_MOVE if nearest is None else np.ascontiguousarray(nearest, dtype=np.int64)
    deadline = deadline or Deadline()
    while not deadline.passed():
        nodes, settled = moves(nodes, distances, symmetric, nearest, _MOVES_PER_CALL)
        if settled:
            break
    return nodes


def best_or_move(nodes: np.ndarray, distances: np.ndarray, symmetric: bool,
                 nearest: np.ndarray | None = None) -> tuple[int, int, int, bool] | None:
    """
    Return the best shortening Or-opt move ``(first, count, edge, reverse)``, or None.

    The segment ``nodes[first:first + count]`` (interior vertices only) moves into
    the edge ``nodes[edge] -> nodes[edge + 1]``, reversed when ``reverse``.
    """
    nodes = np.ascontiguousarray(nodes, dtype=np.int64)
    nearest = _EVERY_MOVE if nearest is None else np.ascontiguousarray(nearest, dtype=np.int64)
    first, count, edge, reverse = _best_or_move(
        nodes, np.ascontiguousarray(distances, dtype=np.float64), symmetric, nearest,
        _positions(nodes, distances.shape[0]))
    return None if count == 0 else (int(first), int(count), int(edge), bool(reverse))


@numba.njit(cache=True, nogil=True)
def _positions(nodes: np.ndarray, num_vertices: int) -> np.ndarray:
    """Where each vertex stands on the path (shape (N,); -1 off it; a loop's start: its end)."""
    position = np.full(num_vertices, -1, dtype=np.int64)
    for i in range(nodes.size):
        position[nodes[i]] = i
    return position


@numba.njit(cache=True, nogil=True)
def _longest_edge(nodes: np.ndarray, d: np.ndarray) -> float:
    longest = 0.0
    for i in range(nodes.size - 1):
        longest = max(longest, d[nodes[i], nodes[i + 1]])
    return longest


@numba.njit(cache=True, nogil=True)
def _best_or_move(nodes, d, symmetric, nearest, position):
    """Return ``(first, count, edge, reverse)``, count 0 when no move saves length."""
    edges = nodes.size - 1
    near = nearest.shape[0] > 0
    best = _TOLERANCE * max(_longest_edge(nodes, d), 1.0)
    chosen = (0, 0, 0, False)
    for count in range(1, MAX_SEGMENT + 1):
        if edges - count < 1:
            break
        # Candidates in a fixed order (into the edge after each near neighbour, then the one
        # before it), the first of equal gains kept: the same path on every platform.
        for side in range(2 if near else 1):
            for place in range(1, edges - count + 1):
                start, end = nodes[place], nodes[place + count - 1]
                before, after = nodes[place - 1], nodes[place + count]
                removed = d[before, start] + d[end, after] - d[before, after]
                tries = 2 * nearest.shape[1] if near else edges
                for t in range(tries):
                    if near:
                        owner = start if t < nearest.shape[1] else end
                        edge = position[nearest[owner, t % nearest.shape[1]]]
                        if edge < 0:
                            continue
                        edge -= side
                    else:
                        edge = t
                    if not (edge < place - 1 or edge > place + count - 1) or edge < 0 \
                            or edge >= edges:
                        continue
                    a, b = nodes[edge], nodes[edge + 1]
                    added = d[a, start] + d[end, b] - d[a, b]
                    reverse = False
                    if symmetric and count > 1:
                        flipped = d[a, end] + d[start, b] - d[a, b]
                        if flipped < added:
                            added, reverse = flipped, True
                    gain = removed - added
                    if gain > best:
                        best, chosen = gain, (place, count, edge, reverse)
    return chosen


@numba.njit(cache=True, nogil=True)
def moved_segment(nodes: np.ndarray, first: int, count: int, edge: int,
                  reverse: bool) -> np.ndarray:
    """Return ``nodes`` with ``nodes[first:first + count]`` moved into edge ``edge``."""
    segment = nodes[first:first + count].copy()
    if reverse:
        segment = segment[::-1].copy()
    if edge < first:
        return np.concatenate((nodes[:edge + 1], segment, nodes[edge + 1:first],
                               nodes[first + count:]))
    return np.concatenate((nodes[:first], nodes[first + count:edge + 1], segment,
                           nodes[edge + 1:]))


@numba.njit(cache=True, nogil=True)
def _or_opt_moves(nodes, d, symmetric, nearest, moves):
    """Return ``(nodes, settled)`` after at most ``moves`` Or-opt moves; settled: none gains."""
    for _ in range(moves):
        first, count, edge, reverse = _best_or_move(
            nodes, d, symmetric, nearest, _positions(nodes, d.shape[0]))
        if count == 0:
            return nodes, True
        nodes = moved_segment(nodes, first, count, edge, reverse)
    return nodes, False


@numba.njit(cache=True, nogil=True)
def _two_opt_moves(nodes, d, symmetric, nearest, moves):
    """Return ``(nodes, settled)`` after at most ``moves`` 2-opt reversals; settled: none gains."""
    nodes = nodes.copy()
    edges = nodes.size - 1
    near = nearest.shape[0] > 0
    position = _positions(nodes, d.shape[0])
    for _ in range(moves):
        # Reversing nodes[a+1..b] swaps edges (a, a+1), (b, b+1) for (a, b), (a+1, b+1).
        best, first, last = 0.0, 0, 0
        for a in range(edges):
            tail, head = nodes[a], nodes[a + 1]
            if near:
                for k in range(nearest.shape[1]):
                    b = position[nearest[tail, k]]
                    if b <= a or b >= edges:
                        continue
                    gain = (d[tail, head] + d[nodes[b], nodes[b + 1]]
                            - d[tail, nodes[b]] - d[head, nodes[b + 1]])
                    if gain > best:
                        best, first, last = gain, a, b
            else:
                for b in range(a + 1, edges):
                    gain = (d[tail, head] + d[nodes[b], nodes[b + 1]]
                            - d[tail, nodes[b]] - d[head, nodes[b + 1]])
                    if gain > best:
                        best, first, last = gain, a, b
        if best <= _TOLERANCE * max(_longest_edge(nodes, d), 1.0):
            return nodes, True
        nodes[first + 1:last + 1] = nodes[first + 1:last + 1][::-1].copy()
        if near:
            for i in range(first + 1, last + 1):
                position[nodes[i]] = i
    return nodes, False
