"""
A first feasible plan fast enough for any time limit: greedy ratio insertion.

Every method spends its first iteration on work that grows as ``N^2 S`` (cost
samples for each edge, the network's heatmap over every edge): about a second
at 500 vertices.  A solve with a time limit therefore builds this plan first,
in milliseconds, and returns it when the limit leaves no time for more.

Vertices are inserted by reward per added length, each at its cheapest
position, while the moment-matched proxy of the path's failure (the least-risk
search's, :mod:`nco2_ros.search.safest`) stays within ``P_f``.  The proxy is not the
exact check, so the longest prefix of the insertion sequence that the exact
check admits is then found by galloping down from the longest one and
bisecting: a handful of exact checks instead of one per insertion.

Shapes: N vertices, U candidate vertices, m path edges.
"""

from __future__ import annotations

import math
import time
from typing import Sequence

import numba
import numpy as np

from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.search.safest import EdgeMoments
from nco2_ros.core.stop import Deadline

_PROXY_CHUNK = 16  # vertices scored by the proxy at a time, best ratio first
_RESCAN_EDGES = 16  # path edges each side of an insertion that its stale vertices rescan
_INSERTION_SHARE = 0.8  # share of a deadline's time the insertions may take
_DROPPED_PROXY = 0.5  # of P_f: a repair drops vertices until the proxy is this far below
_BLIND_DROPS = 16  # drops tried at a time where the proxy sees no risk at all


def greedy_insertion(
    problem: Problem,
    generator: Seed,
    evaluation_samples: int = EVALUATION_SAMPLES,
    deadline: Deadline | None = None,
    initial: Sequence[int] | None = None,
) -> tuple[tuple[int, ...], FailureEstimate]:
    """
    Return ``(path, failure)``: the longest exactly feasible prefix of greedy insertion.

    The path is the direct start-goal path when nothing else passes, and then it
    may break ``P_f`` (the caller's least-risk search takes over).  With a
    ``deadline``, insertions stop at ``_INSERTION_SHARE`` of the way to it and the
    checks at it (the longest prefix checked feasible by then is returned).

    ``initial`` (a start-goal path, e.g. the plan being followed) is where the
    insertions start instead of the direct path; when it breaks ``P_f``, its
    vertices of least reward per length saved are dropped instead, as few as the
    exact check allows.
    """
    deadline = deadline or Deadline()
    generator = numpy_generator(generator)
    # Insertions stop at _INSERTION_SHARE of the time left: the exact checks need the rest (on
    # a 2,000-edge path a check takes ~25 ms and the search for the prefix a handful).
    inserting = Deadline(time.perf_counter() + _INSERTION_SHARE * deadline.left()) \
        if deadline.bounded else deadline
    moments = EdgeMoments(problem, generator)
    checked: dict[tuple[int, ...], FailureEstimate] = {}

    def failure(path: tuple[int, ...]) -> float:
        if path not in checked:
            checked[path] = failure_probability(problem, path, generator, evaluation_samples)
        return checked[path].probability

    def check(path: tuple[int, ...]) -> bool:
        return failure(path) <= problem.p_f

    base = (problem.start, problem.goal) if initial is None else \
        _repaired(problem, tuple(initial), moments, failure, deadline)
    if not check(base) or deadline.passed():
        return base, checked[base]
    sequence = _insertions(problem, base, moments, inserting,
                           None if initial is None else checked[base].probability)

    def feasible(index: int) -> bool:
        return check(sequence[index])

    index = _longest_feasible(len(sequence), feasible, len(sequence) - 1, deadline, low=0)
    return sequence[index], checked[sequence[index]]


def _insertions(problem: Problem, base: tuple[int, ...], moments: EdgeMoments,
                inserting: Deadline, failure: float | None = None) -> list[tuple[int, ...]]:
    """
    Return greedy insertion's paths from ``base`` on, each one vertex longer.

    With ``failure``, the exact failure of ``base``, the proxy is held to ``P_f``
    corrected by its error there (on a long path the proxy is off by about as
    much for one more vertex: fewer insertions that the exact check turns down).
    """
    d = problem.distances
    free = problem.rewards > 0.0  # shape: (N,), the vertices worth inserting
    free[list(base)] = False
    # Every vertex's cheapest insertion into the path, kept up to date edge by edge: an
    # insertion replaces one edge by two, so only vertices whose best edge it was rescan.
    tails, heads = np.array(base[:-1]), np.array(base[1:])
    tail, head, added = cheapest_edges(d, tails, heads)  # each shape: (N,)
    # Distances into b: a row when the graph is symmetric (a column is a strided read).
    into = (lambda b: d[b]) if problem.symmetric else (lambda b: d[:, b])
    path = list(base)
    sums = [float(value.sum()) for value in moments.edges(tails, heads)]
    limit = problem.p_f
    if failure is not None:
        proxy = float(moments.tail(*(np.array([value]) for value in sums))[0])
        limit = max(problem.p_f + proxy - failure, 0.0)
    sequence = [tuple(path)]
    while free.any() and not inserting.passed():
        unvisited = np.flatnonzero(free)  # shape: (U,)
        ratio = problem.rewards[unvisited] / np.maximum(added[unvisited], 1e-12)
        # Most insertions take one of the best few: rank all only when none of them fits.
        best = np.argpartition(-ratio, _PROXY_CHUNK)[:_PROXY_CHUNK] \
            if ratio.size > _PROXY_CHUNK else np.arange(ratio.size)
        best = best[np.argsort(-ratio[best], kind='stable')]
        chosen = _first_fit(unvisited[best], tail, head, sums, moments, limit)
        if chosen is None and ratio.size > _PROXY_CHUNK:
            # The proxy grows with the length added: when the shortest insertions fail, all
            # do, and the end of the insertions costs one chunk instead of a screen of all.
            shortest = np.argpartition(added[unvisited], _PROXY_CHUNK)[:_PROXY_CHUNK]
            if _first_fit(unvisited[shortest], tail, head, sums, moments, limit):
                chosen = _first_fit(unvisited[np.argsort(-ratio, kind='stable')], tail, head,
                                    sums, moments, limit)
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
            tail[stale], head[stale], added[stale] = cheapest_edges(d, window[:-1], window[1:],
                                                                    stale)
        for a, b in ((before, vertex), (vertex, after)):
            through = d[a, :] + into(b) - d[a, b]  # shape: (N,)
            better = free & (through < added)
            tail[better], head[better], added[better] = a, b, through[better]
    return sequence


def cheapest_edges(d: np.ndarray, tails: np.ndarray, heads: np.ndarray,
                   vertices: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Return each vertex's cheapest edge ``tails[i] -> heads[i]`` to be inserted into.

    For ``vertices`` (default: all), shape (V,) each: the edge's tail, head and
    the length the insertion adds (the first edge of equal cost).  Compiled: the
    search asks for it after most insertions, a dozen arrays each in numpy.
    """
    vertices = np.arange(d.shape[0]) if vertices is None else vertices
    return _cheapest_edges(np.ascontiguousarray(d, dtype=np.float64),
                           np.ascontiguousarray(tails, dtype=np.int64),
                           np.ascontiguousarray(heads, dtype=np.int64),
                           np.ascontiguousarray(vertices, dtype=np.int64))


@numba.njit(cache=True, nogil=True)
def _cheapest_edges(d, tails, heads, vertices):
    added = np.full(vertices.size, np.inf)
    position = np.zeros(vertices.size, dtype=np.int64)
    for e in range(tails.size):  # edge by edge: a row of d at a time
        a, b = tails[e], heads[e]
        for i in range(vertices.size):
            v = vertices[i]
            cost = d[a, v] + d[v, b] - d[a, b]
            if cost < added[i]:
                added[i], position[i] = cost, e
    return tails[position], heads[position], added


def _repaired(problem: Problem, initial: tuple[int, ...], moments: EdgeMoments, failure,
              deadline: Deadline) -> tuple[int, ...]:
    """
    Return ``initial``, or it with the fewest drops the exact ``failure`` admits.

    Vertices go by least reward per length saved, the path's ends never; the
    result is the direct path when no drop is few enough.  The proxy says when
    to stop dropping, corrected by its error on the path dropped from (for a
    mixture cost model it can be off by more than ``P_f``); when it stopped too
    early, dropping goes on from the most dropped path.
    """
    if len(initial) < 2 or initial[0] != problem.start or initial[-1] != problem.goal:
        raise ValueError(f'initial path must run from start {problem.start} to goal '
                         f'{problem.goal}, got {initial}')
    problem.check_path(initial)  # vertex indices in range, no revisits
    path = initial
    while len(path) > 2 and failure(path) > problem.p_f and not deadline.passed():
        growing, guess = _drops(problem, path, moments, failure(path), deadline)
        # Grown back from the most dropped: the longest feasible one has the fewest drops.
        index = _longest_feasible(len(growing), lambda i: failure(growing[i]) <= problem.p_f,
                                  guess, deadline)
        if index >= 0:
            return growing[index]
        path = growing[0] if growing else (problem.start, problem.goal)
    return path


def _drops(problem: Problem, path: tuple[int, ...], moments: EdgeMoments, failure: float,
           deadline: Deadline) -> tuple[list[tuple[int, ...]], int]:
    """
    Return successive drops from ``path`` (of exact ``failure``), most dropped first.

    They end where the corrected proxy is ``_DROPPED_PROXY`` of ``P_f``; also
    returned, the index of the longest one the corrected proxy admits (the
    fewest drops when it admits none).
    """
    d, rewards = problem.distances, problem.rewards
    path = list(path)
    sums = [value.sum() for value in moments.edges(np.array(path[:-1]), np.array(path[1:]))]
    proxy = moments.tail(*(np.array([value]) for value in sums))[0]
    # The proxy's error is about proportional along the drops (its additive error is not);
    # where the proxy sees no risk at all, up to _BLIND_DROPS are tried.
    scale = failure / proxy if proxy > 1e-12 else None
    shrinking, proxies = [], []  # each path one vertex shorter than the one before
    while len(path) > 2 and not deadline.passed() and (
            scale is not None or len(shrinking) < _BLIND_DROPS):
        k = int(np.argmin(drop_ratios(path, d, rewards)))
        a, v, b = path[k], path[k + 1], path[k + 2]
        into, out_of, bridge = (moments.edges(np.array([p]), np.array([q]))
                                for p, q in ((a, v), (v, b), (a, b)))
        sums = [total - x[0] - y[0] + z[0] for total, x, y, z in zip(sums, into, out_of, bridge)]
        del path[k + 1]
        shrinking.append(tuple(path))
        proxies.append(moments.tail(*(np.array([value]) for value in sums))[0]
                       * (scale if scale is not None else math.inf))
        if proxies[-1] <= _DROPPED_PROXY * problem.p_f:
            break
    admitted = np.flatnonzero(np.array(proxies[::-1]) <= problem.p_f)
    guess = int(admitted[-1]) if admitted.size else len(shrinking) - 1
    return shrinking[::-1], max(guess, 0)


def _longest_feasible(count: int, feasible, guess: int, deadline: Deadline,
                      low: int = -1) -> int:
    """
    Return the index of the longest feasible path of ``count`` growing ones (-1: none).

    Longer paths are riskier almost always: gallop from ``guess`` (the proxy's answer,
    nearly right), then bisect; only checked paths are returned, ``low`` is known
    feasible.  Past the deadline the longest one checked feasible stands.
    """
    high = count  # the shortest known infeasible
    gap = 1
    probe = guess
    if probe > low and not deadline.passed():
        if feasible(probe):
            low = probe
            while low + gap < high and not deadline.passed():  # longer ones, doubling
                if not feasible(low + gap):
                    high = low + gap
                    break
                low, gap = low + gap, 2 * gap
        else:
            high = probe
            while high - gap > low and not deadline.passed():  # shorter ones, doubling
                if feasible(high - gap):
                    low = high - gap
                    break
                high, gap = high - gap, 2 * gap
    while high - low > 1 and not deadline.passed():
        middle = (low + high) // 2
        if feasible(middle):
            low = middle
        else:
            high = middle
    return low


def _first_fit(order, tail, head, sums, moments, p_f):
    """Return ``(vertex, path sums)`` of the first vertex in ``order`` the proxy admits."""
    index, inserted = proxy_screen(moments, sums, order, tail[order], head[order], p_f, 1)
    return (int(order[index[0]]), inserted[0]) if index.size else None


def proxy_screen(moments: EdgeMoments, sums, vertices: np.ndarray, tails: np.ndarray,
                 heads: np.ndarray, limit: float, wanted: int,
                 growth: int = 1) -> tuple[np.ndarray, list]:
    """
    Return the first ``wanted`` candidates, in their order, that the moment proxy admits.

    Candidate i inserts ``vertices[i]`` into the edge ``tails[i] -> heads[i]`` of a path
    whose moment sums are ``sums``; it passes when the proxy failure is <= ``limit``.
    Returns their indices and each one's moment sums after the insertion.  Candidates
    are screened ``_PROXY_CHUNK`` at a time, each chunk ``growth`` times the one before.
    """
    # The proxy costs a regularized gamma per candidate and budget quantile: chunk by
    # chunk, best first, until enough pass.
    passed, passed_sums = [], []
    first, size = 0, _PROXY_CHUNK
    while first < vertices.size and len(passed) < wanted:
        chunk = slice(first, first + size)
        inserted = inserted_sums(moments, sums, tails[chunk], vertices[chunk], heads[chunk])
        fits = np.flatnonzero(moments.tail(*inserted) <= limit)[:wanted - len(passed)]
        passed.extend(first + fits)
        passed_sums.extend([float(values[k]) for values in inserted] for k in fits)
        first, size = first + size, size * growth
    return np.asarray(passed, dtype=np.int64), passed_sums


def inserted_sums(moments: EdgeMoments, sums, tails, vertices, heads) -> list[np.ndarray]:
    """Return a path's moment sums with ``vertices[i]`` inserted into ``tails[i] -> heads[i]``."""
    into, out_of, replaced = (moments.edges(tails, vertices), moments.edges(vertices, heads),
                              moments.edges(tails, heads))
    return [total + a + b - c for total, a, b, c in zip(sums, into, out_of, replaced)]


def cheapest_position(d: np.ndarray, path: list[int], vertex: int) -> int:
    """Return where in ``path`` inserting ``vertex`` adds the least length."""
    added = d[path[:-1], vertex] + d[vertex, path[1:]] - d[path[:-1], path[1:]]
    return int(added.argmin()) + 1


def drop_ratios(path: Sequence[int], distances: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """Reward per length saved by dropping each interior vertex of ``path``: shape (m - 1,)."""
    path = np.asarray(path)
    before, inner, after = path[:-2], path[1:-1], path[2:]
    saving = distances[before, inner] + distances[inner, after] - distances[before, after]
    return rewards[inner] / np.maximum(saving, 1e-12)
