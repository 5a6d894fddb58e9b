"""
The least-risk way to the goal: a search that minimizes ``Pr[C(P) > B]`` over paths.

The direct start-goal edge is not always the safest way home.  With the paper's
shifted-exponential costs one long edge is a single exponential with a heavy
tail, while a chain of shorter edges of about the same total length is a
hypoexponential sum with a much lighter one; a robot part-way through a mission
(replanning with its residual energy) is often in exactly that situation.

Candidates are ranked by a moment-matched proxy and confirmed by the problem's
failure check (exact, or fresh Monte Carlo).  The proxy models the path cost as
``shift + Gamma`` with the path's summed shift, mean and variance; for the
paper's model it is exact for one edge and for equal edges, and it ranks
other paths well.  The search:

1. every path with one or two intermediate vertices is ranked by the proxy;
   on small graphs all of them are checked, otherwise the best few;
2. from the safest path so far, a descent inserts or removes one vertex while
   the checked failure falls, until no move helps or ``stop`` says so.

Shapes: N vertices, U candidate paths or moves, Q budget quantiles.
"""

from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Iterable

import numpy as np
import scipy.special

from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.core.stop import Progress, StoppingCriterion

# Below this many one- and two-vertex paths every one is checked (a few ms each at most).
_EXHAUSTIVE_PATHS = 800
_SEED_CHECKS = 24  # proxy-best short paths checked on larger graphs
_MOVE_CHECKS = 8  # proxy-best moves checked per descent step
_BUDGET_QUANTILES = 64  # the proxy averages over this many budget quantiles at most
_MOMENT_SAMPLES = 256  # per-edge samples when the cost model has no closed-form moments


@dataclass(frozen=True)
class SafestPath:
    path: tuple[int, ...]
    failure: FailureEstimate
    checked: int  # paths whose failure was checked
    runtime: float


class EdgeMoments:
    """
    Per-edge shift, excess mean and variance, and the proxy tail of a path.

    :meth:`edges` computes them for the edges asked (closed-form moments: memory
    as the edges), :attr:`tables` for every edge at once (``N^2``, on first use);
    a cost model without closed-form moments is sampled into the tables.
    """

    def __init__(self, problem: Problem, generator: Seed):
        self.problem = problem
        self.generator = numpy_generator(generator)
        self.closed_form = problem.cost_model.moments(problem.distances[:1, :1]) is not None
        self._tables: tuple[np.ndarray, ...] | None = None
        budget = np.sort(problem.budget)
        if budget.size > _BUDGET_QUANTILES:
            budget = np.quantile(budget, (np.arange(_BUDGET_QUANTILES) + 0.5) / _BUDGET_QUANTILES)
        self.budget = budget  # shape: (Q,)

    def edges(self, tails: np.ndarray, heads: np.ndarray) -> tuple[np.ndarray, ...]:
        """Return ``(shift, excess, variance)`` of the edges ``tails[i] -> heads[i]``."""
        if not self.closed_form:
            return tuple(table[tails, heads] for table in self.tables)
        problem = self.problem
        shift, mean, variance = problem.cost_model.moments(problem.distances[tails, heads])
        # A vertex's service is paid on arrival: deterministic, part of every edge into it.
        return shift + problem.service[heads], mean - shift, variance

    @property
    def tables(self) -> tuple[np.ndarray, ...]:
        """``(shift, excess, variance)`` of every edge, each shape (N, N)."""
        if self._tables is None:
            problem = self.problem
            moments = problem.cost_model.moments(problem.distances)
            if moments is None:
                samples = problem.cost_model.sample(
                    np.array(problem.distances), _MOMENT_SAMPLES,
                    self.generator)  # shape: (N, N, S)
                moments = (np.zeros_like(problem.distances), samples.mean(-1), samples.var(-1))
            shift, mean, variance = moments
            shift = shift + problem.service[None, :]
            mean = mean + problem.service[None, :]
            self._tables = (shift, mean - shift, variance)
        return self._tables

    def tail(self, shift: np.ndarray, excess: np.ndarray, variance: np.ndarray) -> np.ndarray:
        """Proxy ``Pr[shift + Gamma(excess, variance) > B]`` for paths: ``(U,) -> (U,)``."""
        slack = self.budget[None, :] - shift[:, None]  # shape: (U, Q)
        random = variance > 0.0
        shape = np.where(random, excess ** 2 / np.where(random, variance, 1.0), 1.0)
        scale = np.where(random, variance / np.maximum(excess, 1e-300), 1.0)
        gamma_tail = scipy.special.gammaincc(shape[:, None],
                                             np.maximum(slack, 0.0) / scale[:, None])
        # A cost without a random part fails exactly when its mean exceeds the budget.
        fixed = (slack < excess[:, None]).astype(np.float64)
        tail = np.where(random[:, None], gamma_tail, fixed)
        return np.where(slack <= 0.0, 1.0, tail).mean(-1)


def least_risk_path(
    problem: Problem,
    generator: Seed | None = None,
    stop: StoppingCriterion | None = None,
    candidates: Iterable[tuple[int, ...]] = (),
    evaluation_samples: int = EVALUATION_SAMPLES,
    known: dict[tuple[int, ...], FailureEstimate] | None = None,
) -> SafestPath:
    """
    Search for the start-to-goal path with the lowest failure probability.

    ``candidates`` (paths another method built) join the starting points;
    ``known`` holds failures already checked, and receives the new ones.
    ``stop`` counts descent steps (default: descend to a local minimum, at most
    one step per vertex insertion or removal that lowers the failure).
    """
    started = time.perf_counter()
    generator = numpy_generator(0 if generator is None else generator)
    known = {} if known is None else known
    moments = EdgeMoments(problem, generator)

    def check(path: tuple[int, ...]) -> float:
        if path not in known:
            known[path] = failure_probability(problem, path, generator, evaluation_samples)
        return known[path].probability

    start, goal = problem.start, problem.goal
    best = (start, goal)
    for path in [best, *_short_paths(problem, moments), *candidates]:
        if check(tuple(path)) < check(best):
            best = tuple(path)
    steps = 0
    while check(best) > 0.0:
        moved = _best_move(problem, moments, best, check)
        if moved is None:
            break
        best = moved
        steps += 1
        if stop is not None and stop(Progress(steps, time.perf_counter() - started)):
            break
    return SafestPath(best, known[best], len(known), time.perf_counter() - started)


def _short_paths(problem: Problem, moments: EdgeMoments) -> list[tuple[int, ...]]:
    """Return the one- and two-vertex paths worth checking, safest by the proxy first."""
    start, goal = problem.start, problem.goal
    inner = np.array([v for v in range(problem.num_vertices) if v not in (start, goal)])
    if inner.size == 0:
        return []
    sums = []
    for table in moments.tables:
        one = table[start, inner] + table[inner, goal]  # shape: (I,)
        # Two vertices u then w: shape (I, I); u == w is no path and is ranked last below.
        two = table[start, inner][:, None] + table[np.ix_(inner, inner)] + table[inner, goal][None]
        sums.append(np.concatenate([one, two.ravel()]))
    proxy = moments.tail(*sums)
    size = inner.size
    first = np.concatenate([inner, np.repeat(inner, size)])
    second = np.concatenate([np.full(size, -1), np.tile(inner, size)])
    proxy[first == second] = np.inf
    order = np.argsort(proxy, kind='stable')
    count = int(np.isfinite(proxy).sum())
    order = order[:count if count <= _EXHAUSTIVE_PATHS else _SEED_CHECKS]
    return [(start, int(first[k]), goal) if second[k] < 0
            else (start, int(first[k]), int(second[k]), goal) for k in order]


def _best_move(problem, moments, path, check) -> tuple[int, ...] | None:
    """Return the checked-safest proxy-best insertion or removal, or None if none helps."""
    nodes = np.asarray(path)
    tails, heads = nodes[:-1], nodes[1:]
    tables = moments.tables
    # The goal may close a loop onto the start: the start is never inserted again.
    outside = np.setdiff1d(np.arange(problem.num_vertices), nodes)
    edges = len(path) - 1
    sums = []
    for table in tables:
        total = table[tails, heads].sum()
        # Inserting outside[u] into edge k: shape (U, m), flattened row by row.
        inserted = (total - table[tails, heads][None, :] + table[tails][:, outside].T
                    + table[outside][:, heads]).ravel()
        # Removing the vertex at position k + 1: shape (m - 1,)
        removed = (total - table[nodes[:-2], nodes[1:-1]] - table[nodes[1:-1], nodes[2:]]
                   + table[nodes[:-2], nodes[2:]])
        sums.append(np.concatenate([inserted, removed]))
    if sums[0].size == 0:
        return None
    proxy = moments.tail(*sums)
    failure = check(path)
    chosen = None
    for index in np.argsort(proxy, kind='stable')[:_MOVE_CHECKS]:
        if index < outside.size * edges:
            u, k = divmod(int(index), edges)
            move = (*path[:k + 1], int(outside[u]), *path[k + 1:])
        else:
            k = int(index) - outside.size * edges + 1
            move = path[:k] + path[k + 1:]
        if check(move) < failure:
            chosen, failure = move, check(move)
    return chosen
