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
check admits is then found by bisection: a handful of exact checks instead of
one per insertion.

Shapes: N vertices, U candidate vertices, m path edges.
"""

from __future__ import annotations

import numpy as np
import torch

from nco2_ros.problem import Problem
from nco2_ros.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.safest import EdgeMoments
from nco2_ros.stop import Deadline

_PROXY_CHUNK = 16  # vertices scored by the proxy at a time, best ratio first


def greedy_insertion(
    problem: Problem,
    generator: torch.Generator,
    evaluation_samples: int = EVALUATION_SAMPLES,
    deadline: Deadline | None = None,
) -> tuple[tuple[int, ...], FailureEstimate]:
    """
    Return ``(path, failure)``: the longest exactly feasible prefix of greedy insertion.

    The path is the direct start-goal path when nothing else passes, and then it
    may break ``P_f`` (the caller's least-risk search takes over).  A ``deadline``
    that passes ends the insertions early; the exact checks still run.
    """
    deadline = deadline or Deadline()
    moments = EdgeMoments(problem, generator)
    tables = (moments.shift, moments.excess, moments.variance)  # each shape: (N, N)
    d = problem.distances
    start, goal = problem.start, problem.goal
    free = problem.rewards > 0.0  # shape: (N,), the vertices worth inserting
    free[[start, goal]] = False
    # Every vertex's cheapest insertion into the path, kept up to date edge by edge: an
    # insertion replaces one edge by two, so only vertices whose best edge it was rescan.
    tail = np.full(len(free), start)  # shape: (N,)
    head = np.full(len(free), goal)
    added = d[start, :] + d[:, goal] - d[start, goal]  # shape: (N,)
    path = [start, goal]
    sums = [float(table[start, goal]) for table in tables]
    sequence = [tuple(path)]  # every insertion's path, each one vertex longer
    while free.any() and not deadline.passed():
        unvisited = np.flatnonzero(free)  # shape: (U,)
        ratio = problem.rewards[unvisited] / np.maximum(added[unvisited], 1e-12)
        chosen = _best_fit(unvisited[np.argsort(-ratio, kind='stable')], tail, head, sums,
                           tables, moments, problem.p_f)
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
            tails, heads = np.array(path[:-1]), np.array(path[1:])
            # shape: (U', m), the stale vertices against every edge
            costs = (d[np.ix_(tails, stale)].T + d[np.ix_(stale, heads)] - d[tails, heads])
            position = costs.argmin(1)
            tail[stale], head[stale] = tails[position], heads[position]
            added[stale] = costs[np.arange(stale.size), position]
        for a, b in ((before, vertex), (vertex, after)):
            through = d[a, :] + d[:, b] - d[a, b]  # shape: (N,)
            better = free & (through < added)
            tail[better], head[better], added[better] = a, b, through[better]
    checked: dict[int, FailureEstimate] = {}

    def feasible(index: int) -> bool:
        checked[index] = failure_probability(problem, sequence[index], generator,
                                             evaluation_samples)
        return checked[index].probability <= problem.p_f

    # Longer prefixes are riskier almost always; the bisection trusts that, and returns
    # only a prefix it checked.
    low, high = -1, len(sequence)  # largest known feasible, smallest known infeasible
    if feasible(len(sequence) - 1):
        low = len(sequence) - 1
    else:
        high = len(sequence) - 1
    while high - low > 1:
        middle = (low + high) // 2
        if feasible(middle):
            low = middle
        else:
            high = middle
    chosen = max(low, 0)
    if chosen not in checked:
        feasible(chosen)
    return sequence[chosen], checked[chosen]


def _best_fit(order, tail, head, sums, tables, moments, p_f):
    """Return ``(vertex, path sums)`` of the first vertex in ``order`` the proxy admits."""
    # The proxy costs a regularized gamma per vertex and budget quantile: chunk by chunk.
    for first in range(0, order.size, _PROXY_CHUNK):
        chunk = order[first:first + _PROXY_CHUNK]  # shape: (U',)
        t, h = tail[chunk], head[chunk]
        inserted = [total + table[t, chunk] + table[chunk, h] - table[t, h]
                    for total, table in zip(sums, tables)]  # each shape: (U',)
        fits = np.flatnonzero(moments.tail(*inserted) <= p_f)
        if fits.size:
            best = int(fits[0])
            return int(chunk[best]), [float(values[best]) for values in inserted]
    return None
