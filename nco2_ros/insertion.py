"""
A first feasible plan fast enough for any time limit: greedy ratio insertion.

Every method spends its first iteration on work that grows as ``N^2 S`` (cost
samples for each edge, the network's heatmap over every edge): about a second
at 500 vertices.  A solve with a time limit therefore builds this plan first,
in milliseconds, and returns it when the limit leaves no time for more.

Vertices are inserted by reward per added length, each at its cheapest
position, while the moment-matched proxy of the path's failure (the least-risk
search's, :mod:`nco2_ros.safest`) stays within ``P_f``.  The proxy is not the
exact check, so the longest prefix of the insertion sequence that the exact
check admits is then found by galloping down from the longest one and
bisecting: a handful of exact checks instead of one per insertion.

Shapes: N vertices, U candidate vertices, m path edges.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from nco2_ros.problem import Problem
from nco2_ros.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.safest import EdgeMoments
from nco2_ros.stop import Deadline

_PROXY_CHUNK = 16  # vertices scored by the proxy at a time, best ratio first
_RESCAN_EDGES = 16  # path edges each side of an insertion that its stale vertices rescan
_INSERTING = 0.8  # share of a deadline's time the insertions may take


def greedy_insertion(
    problem: Problem,
    generator: torch.Generator,
    evaluation_samples: int = EVALUATION_SAMPLES,
    deadline: Deadline | None = None,
) -> tuple[tuple[int, ...], FailureEstimate]:
    """
    Return ``(path, failure)``: the longest exactly feasible prefix of greedy insertion.

    The path is the direct start-goal path when nothing else passes, and then it
    may break ``P_f`` (the caller's least-risk search takes over).  With a
    ``deadline``, insertions stop at ``_INSERTING`` of the way to it and the
    checks at it (the longest prefix checked feasible by then is returned).
    """
    deadline = deadline or Deadline()
    # Insertions stop at _INSERTING of the time left: the exact checks need the rest (on
    # a 2,000-edge path a check takes ~25 ms and the search for the prefix a handful).
    inserting = Deadline(time.perf_counter() + _INSERTING * deadline.left()) \
        if deadline.bounded else deadline
    moments = EdgeMoments(problem, generator)
    d = problem.distances
    start, goal = problem.start, problem.goal
    free = problem.rewards > 0.0  # shape: (N,), the vertices worth inserting
    free[[start, goal]] = False
    # Every vertex's cheapest insertion into the path, kept up to date edge by edge: an
    # insertion replaces one edge by two, so only vertices whose best edge it was rescan.
    tail = np.full(len(free), start)  # shape: (N,)
    head = np.full(len(free), goal)
    # Distances into b: a row when the graph is symmetric (a column is a strided read).
    into = (lambda b: d[b]) if problem.symmetric else (lambda b: d[:, b])
    added = d[start, :] + into(goal) - d[start, goal]  # shape: (N,)
    path = [start, goal]
    sums = [float(value[0]) for value in moments.edges(np.array([start]), np.array([goal]))]
    sequence = [tuple(path)]  # every insertion's path, each one vertex longer
    while free.any() and not inserting.passed():
        unvisited = np.flatnonzero(free)  # shape: (U,)
        ratio = problem.rewards[unvisited] / np.maximum(added[unvisited], 1e-12)
        # Most insertions take one of the best few: rank all only when none of them fits.
        best = np.argpartition(-ratio, _PROXY_CHUNK)[:_PROXY_CHUNK] \
            if ratio.size > _PROXY_CHUNK else np.arange(ratio.size)
        best = best[np.argsort(-ratio[best], kind='stable')]
        chosen = _first_fit(unvisited[best], tail, head, sums, moments, problem.p_f)
        if chosen is None and ratio.size > _PROXY_CHUNK:
            chosen = _first_fit(unvisited[np.argsort(-ratio, kind='stable')], tail, head, sums,
                                moments, problem.p_f)
        if chosen is None:
            break
        vertex, sums = chosen
        before, after = int(tail[vertex]), int(head[vertex])
        k = path.index(after, 1)  # a loop's goal is its start too
        path = path[:k] + [vertex] + path[k:]
        sequence.append(tuple(path))
        free[vertex] = False
        stale = np.flatnonzero(free & (tail == before) & (head == after))
        if stale.size:
            # Their best edge is gone: rescan the edges around it (the stale vertices lie
            # near it, and so do these; a rescan of every edge is O(U' m) per insertion).
            window = np.array(path[max(k - _RESCAN_EDGES, 0):k + _RESCAN_EDGES + 2])
            tails, heads = window[:-1], window[1:]
            # shape: (U', w), the stale vertices against the edges around the insertion
            costs = (d[np.ix_(tails, stale)].T + d[np.ix_(stale, heads)] - d[tails, heads])
            position = costs.argmin(1)
            tail[stale], head[stale] = tails[position], heads[position]
            added[stale] = costs[np.arange(stale.size), position]
        for a, b in ((before, vertex), (vertex, after)):
            through = d[a, :] + into(b) - d[a, b]  # shape: (N,)
            better = free & (through < added)
            tail[better], head[better], added[better] = a, b, through[better]
    checked: dict[int, FailureEstimate] = {}

    def feasible(index: int) -> bool:
        checked[index] = failure_probability(problem, sequence[index], generator,
                                             evaluation_samples)
        return checked[index].probability <= problem.p_f

    # Longer prefixes are riskier almost always: gallop down from the longest (the proxy is
    # nearly right, so the answer is near the end), then bisect; only checked prefixes are
    # returned.  Past the deadline the longest prefix checked feasible stands.
    if not feasible(0) or len(sequence) == 1:
        return sequence[0], checked[0]
    low, high = 0, len(sequence)  # the longest known feasible, the shortest known infeasible
    gap = 1
    while not deadline.passed() and len(sequence) - gap > low:
        probe = len(sequence) - gap
        if feasible(probe):
            low = probe
            break
        high, gap = probe, 2 * gap
    while high - low > 1 and not deadline.passed():
        middle = (low + high) // 2
        if feasible(middle):
            low = middle
        else:
            high = middle
    return sequence[low], checked[low]


def _first_fit(order, tail, head, sums, moments, p_f):
    """Return ``(vertex, path sums)`` of the first vertex in ``order`` the proxy admits."""
    index, inserted = proxy_screen(moments, sums, order, tail[order], head[order], p_f, 1)
    return (int(order[index[0]]), inserted[0]) if index.size else None


def proxy_screen(moments: EdgeMoments, sums, vertices: np.ndarray, tails: np.ndarray,
                 heads: np.ndarray, limit: float, wanted: int) -> tuple[np.ndarray, list]:
    """
    Return the first ``wanted`` candidates, in their order, that the moment proxy admits.

    Candidate i inserts ``vertices[i]`` into the edge ``tails[i] -> heads[i]`` of a path
    whose moment sums are ``sums``; it passes when the proxy failure is <= ``limit``.
    Returns their indices and each one's moment sums after the insertion.
    """
    # The proxy costs a regularized gamma per candidate and budget quantile: chunk by
    # chunk, best first, until enough pass.
    passed, passed_sums = [], []
    for first in range(0, vertices.size, _PROXY_CHUNK):
        chunk = slice(first, first + _PROXY_CHUNK)
        inserted = inserted_sums(moments, sums, tails[chunk], vertices[chunk], heads[chunk])
        fits = np.flatnonzero(moments.tail(*inserted) <= limit)
        passed.extend(first + fits)
        passed_sums.extend([float(values[k]) for values in inserted] for k in fits)
        if len(passed) >= wanted:
            break
    return np.asarray(passed[:wanted], dtype=np.int64), passed_sums[:wanted]


def inserted_sums(moments: EdgeMoments, sums, tails, vertices, heads) -> list[np.ndarray]:
    """Return a path's moment sums with ``vertices[i]`` inserted into ``tails[i] -> heads[i]``."""
    into, out_of, replaced = (moments.edges(tails, vertices), moments.edges(vertices, heads),
                              moments.edges(tails, heads))
    return [total + a + b - c for total, a, b, c in zip(sums, into, out_of, replaced)]
