"""
Moves that shorten a start-goal path without changing its vertices: Or-opt.

An orienteering path is filled until its length (or its risk) is at the
budget; every unit of length a tour move saves is room for one more site.
2-opt reversals (:func:`nco2_ros.search.local_search.two_opt`) miss the
moves that carry a short run of vertices to another part of the path; Or-opt
moves a segment of one to ``MAX_SEGMENT`` consecutive vertices between two
other neighbours, reversed where that is shorter (symmetric distances only).

The path's ends stay fixed, its vertex set too (so its reward and service),
and these moves know only the distances: the caller checks the chance
constraint of what they return.

Shapes: m path edges (m + 1 vertices), C segments, P candidate moves, K
nearest neighbours per vertex.
"""

from __future__ import annotations

import numpy as np

from nco2_ros.core.stop import Deadline

MAX_SEGMENT = 3  # Or-opt's longest segment: longer ones rarely gain and cost O(m) more each
# Relative to the path's longest edge: gains below it are rounding, not shortening (a move
# and its undoing could otherwise alternate).
_TOLERANCE = 1e-9


def or_opt(nodes: np.ndarray, distances: np.ndarray, symmetric: bool,
           nearest: np.ndarray | None = None, deadline: Deadline | None = None) -> np.ndarray:
    """
    Return ``nodes`` (shape (m + 1,)) after best-improvement Or-opt moves until none gains.

    ``nearest`` (shape (N, K)): only moves that put a segment beside one of its
    ends' nearest neighbours are tried, O(m K) per move instead of O(m^2) (large
    graphs); ``deadline`` ends the descent early, with the path it reached.
    """
    nodes = np.asarray(nodes, dtype=np.int64).copy()
    deadline = deadline or Deadline()
    while not deadline.passed():
        move = best_or_move(nodes, distances, symmetric, nearest)
        if move is None:
            break
        nodes = moved_segment(nodes, *move)
    return nodes


def best_or_move(nodes: np.ndarray, distances: np.ndarray, symmetric: bool,
                 nearest: np.ndarray | None = None) -> tuple[int, int, int, bool] | None:
    """
    Return the best shortening Or-opt move ``(first, count, edge, reverse)``, or None.

    The segment ``nodes[first:first + count]`` (interior vertices only) moves into
    the edge ``nodes[edge] -> nodes[edge + 1]``, reversed when ``reverse``.
    """
    d = distances
    edges = nodes.size - 1
    tails, heads = nodes[:-1], nodes[1:]
    best, chosen = _TOLERANCE * max(float(d[tails, heads].max(initial=0.0)), 1.0), None
    if nearest is not None:
        position = np.full(nearest.shape[0], -1)
        position[nodes] = np.arange(nodes.size)
        near_at = position[nearest[nodes]]  # shape: (m + 1, K), -1: the neighbour is off the path
    for count in range(1, MAX_SEGMENT + 1):
        first = np.arange(1, edges - count + 1)  # shape: (C,), segments of interior vertices
        if first.size == 0:
            break
        start, end = nodes[first], nodes[first + count - 1]
        before, after = nodes[first - 1], nodes[first + count]
        removed = d[before, start] + d[end, after] - d[before, after]  # shape: (C,)
        if nearest is None:
            segment, edge = np.divmod(np.arange(first.size * edges), edges)
        else:
            # The edges into and out of each neighbour of the segment's ends on the path.
            at = np.concatenate([near_at[first], near_at[first + count - 1]], 1)  # (C, 2K)
            on = at >= 0
            segment = np.broadcast_to(np.arange(first.size)[:, None], at.shape)[on]
            edge = at[on]
            segment, edge = np.concatenate([segment, segment]), np.concatenate([edge, edge - 1])
        # Not into the edges that touch the segment, nor past the path's ends.
        place = first[segment]
        keep = ((edge < place - 1) | (edge > place + count - 1)) & (edge >= 0) & (edge < edges)
        segment, edge = segment[keep], edge[keep]
        if edge.size == 0:
            continue
        a, b = tails[edge], heads[edge]
        s, e = start[segment], end[segment]
        added = d[a, s] + d[e, b] - d[a, b]  # shape: (P,)
        reverse = np.zeros(added.size, dtype=bool)
        if symmetric and count > 1:
            flipped = d[a, e] + d[s, b] - d[a, b]
            reverse = flipped < added
            added = np.where(reverse, flipped, added)
        gain = removed[segment] - added
        k = int(gain.argmax())
        if gain[k] > best:
            best = float(gain[k])
            chosen = (int(first[segment[k]]), count, int(edge[k]), bool(reverse[k]))
    return chosen


def moved_segment(nodes: np.ndarray, first: int, count: int, edge: int,
                  reverse: bool) -> np.ndarray:
    """Return ``nodes`` with ``nodes[first:first + count]`` moved into edge ``edge``."""
    segment = nodes[first:first + count]
    segment = segment[::-1] if reverse else segment
    if edge < first:
        return np.concatenate([nodes[:edge + 1], segment, nodes[edge + 1:first],
                               nodes[first + count:]])
    return np.concatenate([nodes[:first], nodes[first + count:edge + 1], segment,
                           nodes[edge + 1:]])
