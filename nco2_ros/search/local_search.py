"""
A practitioner's heuristic for SOPCC: ratio insertion, 2-opt, Or-opt and drop/add moves.

The kind of local search one writes without learning anything: insert the
vertex with the best reward per added length, shorten the path with 2-opt and
Or-opt (:mod:`nco2_ros.search.tsp_moves`) and insert again while that frees
room, then try to trade one visited vertex for more reward; repeat from
perturbed paths (:mod:`nco2_ros.search.restarts`) while the stopping rule
allows (iterated local search).

Every kept path meets the chance constraint exactly (or by fresh Monte Carlo
when the cost model has no closed form); candidate moves are screened first
(:mod:`nco2_ros.search.checker`).

Shapes: N vertices, U candidate vertices, m path edges.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import time

import numpy as np

from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import FailureEstimate
from nco2_ros.core.stop import Deadline, MaxIterations, MaxRuntime, Progress, StoppingCriterion
from nco2_ros.search import tsp_moves
from nco2_ros.search.checker import (CHECKS_PER_STEP, LocalSearchParams, NEIGHBOURS, PathChecker,
                                     screening_samples, screens_with_samples)
from nco2_ros.search.insertion import cheapest_edges, cheapest_position, drop_ratios
from nco2_ros.search.restarts import perturbed
from nco2_ros.search.safest import least_risk_path
from nco2_ros.search.tsp_moves import path_length

# A restart's local optimum this much below the chain's best is left for the best: a walk from
# any optimum drifted down (OPLib gen2, 150-300 sites, 2 s: 0.960 of EA4OP's score, 0.965 with
# this; under uncertainty measured only together with the other moves).
_WORSE_SHARE = 0.02
# Drop/add trades tried per step, least reward per saved length first.  Every descent ends
# with a sweep that finds none, a refill per try: with 10 tries drop/add took more than half of
# a descent.  With 2 a clock-bound search makes 1.5 times as many descents and still trades
# where the least-ratio vertices pay: OPLib gen1-3 (96 instances, seed 0), geometric mean of
# EA4OP's score at 2 s / 5 s 0.994 / 0.999 with 2 tries, 0.993 / 0.998 with 10, 0.993 / 0.997
# without drop/add; worst at 5 s 0.944, 0.817, 0.939 (benchmarks/results/oplib/drop_add.md).
# Per descent it is weaker: kroB100-gen2, 30 descents, median 0.967 (0.996 with 10 tries).
_DROP_TRIES = 2
_TRAILER_SHARE = 3  # hedged search: leader's descents per descent of the other chain
# An equal-reward swap scores every (visited, free) pair up to this many pairs (N <= 500:
# every OPLib graph); beyond, the _SWAP_SIDE biggest savings against as many cheapest
# insertions (field-scale paths meet thousands of free sites near them).
_SWAP_PAIRS = 250_000
_SWAP_SIDE = 64
# A bold restart's path walks on this many descents (ordinary restarts, the trial) before it is
# judged against the chain's best: one descent from a rebuilt path rarely beats a best that
# hundreds of descents polished, though its basin may hold a better one.  OPLib gen1-3 at 5 s,
# seed 0: worst 0.983 of EA4OP's score with 10 (0.958, kroB200-gen1, judged after one), the
# geometric mean level (1.0042 / 1.0041); 30 was worse on the weakest instances.
BOLD_TRIAL = 10


@dataclass(frozen=True)
class LocalSearchResult:
    path: tuple[int, ...]
    reward: float
    failure: FailureEstimate  # the check that admitted the path (exact, or fresh Monte Carlo)
    descents: int  # local-search descents of all chains (first descents plus restarts)
    exact_checks: int
    # Where the search started: 'initial', 'direct', or 'least_risk' when the direct
    # edge broke P_f (the path then breaks P_f only if even the safest path found does).
    origin: str = 'direct'


@dataclass
class SearchChain:
    """One iterated-search trajectory: where it stands, the best path it found, its descents."""

    current: list[int]
    best: list[int] = field(init=False)
    descents: int = 0
    stale: int = 0  # descents since the best path last improved
    trial: int = 0  # descents left to a bold restart's path before it is judged
    returns_to: list[int] | None = None  # where the chain goes back if the trial finds nothing

    def __post_init__(self) -> None:
        self.best = self.current

    def step(self, checker: PathChecker, generator: np.random.Generator,
             weights: np.ndarray | None) -> None:
        bold = False
        if self.descents > 0:
            # Walk on from the latest local optimum, not only the best: restarts from the best
            # tend to fall back into it (optima far below it are left, see _WORSE_SHARE).
            previous = self.current
            # A trial walks on by ordinary restarts: another rebuild would end it unjudged.
            self.current, bold = perturbed(self.current, checker, generator, weights,
                                           0 if self.trial else self.stale)
        if checker.feasible(self.current):
            self.current = _descend(self.current, checker)
            reward = checker.problem.path_reward
            self.stale += 1
            if reward(self.current) > reward(self.best) + 1e-12:
                self.best, self.stale, self.trial = self.current, 0, 0
            elif bold:
                # Walk on from the rebuilt path; undone unless the trial beats the best.
                self.trial, self.returns_to = BOLD_TRIAL, previous
            elif self.trial:
                self.trial -= 1
                if self.trial == 0:
                    self.current = self.returns_to
            elif reward(self.current) < (1.0 - _WORSE_SHARE) * reward(self.best):
                self.current = self.best
        else:
            # Dropping vertices can make a path riskier: restart from the best instead.
            self.current = self.best
            self.stale += 1
        self.descents += 1


def local_search(
    problem: Problem,
    params: LocalSearchParams | None = None,
    stop: StoppingCriterion | None = None,
    generator: Seed | None = None,
    initial: tuple[int, ...] | None = None,
    insertion_weights: np.ndarray | None = None,
    hedge_direct: bool = False,
    deadline: Deadline | None = None,
) -> LocalSearchResult:
    """
    Improve ``initial`` (default: the direct start-goal path) until ``stop``.

    ``hedge_direct``: run a second chain from the direct path (when it meets
    ``P_f``) beside the one from ``initial`` and share the descents: the chain
    whose best path collects less gets one descent for every
    ``_TRAILER_SHARE`` of the leader's.  A given ``initial`` can lie in a
    poorer basin than the search's own start, and which one is poorer often
    shows only after several descents.

    ``insertion_weights`` (shape (N,), >= 0) make the vertices a restart inserts
    random in proportion to them (default: uniform), e.g. how often a learned
    heatmap's walks visit each vertex.

    ``stop`` counts descents (default: one, which is deterministic given the
    generator); each later descent of a chain starts from its previous local
    optimum with a random share of its vertices dropped and a few random
    vertices inserted.  When ``initial`` is missing or breaks ``P_f`` and so
    does the direct path, the search starts from the least-risk path
    (:func:`nco2_ros.search.safest.least_risk_path`).  A path that breaks ``P_f`` is
    returned only when even that one breaks it.  A ``deadline`` that passes
    ends the search inside a descent, with the best path found by then.
    """
    params = params or LocalSearchParams()
    stop = stop or MaxIterations(1)
    generator = numpy_generator(0 if generator is None else generator)
    deadline = deadline or Deadline()
    if params.screen == 'auto':
        params = dataclasses.replace(
            params, screen='samples' if screens_with_samples(problem, params) else 'proxy')
    params = dataclasses.replace(params, num_samples=screening_samples(problem, params))
    checker = PathChecker(problem, params, generator, deadline)
    direct, origin = [problem.start, problem.goal], 'direct'
    chains = [SearchChain(direct)]
    if initial is not None and checker.feasible(list(initial)):
        origin = 'initial'
        chains = [SearchChain(list(initial))]
        if hedge_direct and checker.feasible(direct):
            chains.append(SearchChain(direct))
    elif not checker.feasible(direct):
        # Paths through sites can be safer than the direct edge: start from the safest.
        safest = least_risk_path(problem, generator,
                                 MaxRuntime(max(deadline.left(), 0.0)) if deadline.bounded
                                 else None,
                                 evaluation_samples=params.evaluation_samples,
                                 known=checker.failures)
        chains, origin = [SearchChain(list(safest.path))], 'least_risk'
    started = time.perf_counter()
    descents = 0
    # Moves near the path need the neighbour lists: on a large graph they may not fit at all.
    fits = not (checker.near_only and deadline.bounded
                and problem.nearest_cost(NEIGHBOURS) > deadline.left())
    while fits:
        next_chain(chains, problem).step(checker, generator, insertion_weights)
        descents += 1
        if stop(Progress(descents, time.perf_counter() - started)) or deadline.passed():
            break
    best = max((chain.best for chain in chains), key=problem.path_reward)  # first on ties
    return LocalSearchResult(
        path=tuple(best), reward=problem.path_reward(best), failure=checker.failure(best),
        descents=descents, exact_checks=len(checker.failures), origin=origin,
    )


def next_chain(chains: list[SearchChain], problem: Problem) -> SearchChain:
    if len(chains) == 1:
        return chains[0]
    # Stable sort: on equal rewards the chain from the given start leads.
    leader, trailer = sorted(chains, key=lambda chain: -problem.path_reward(chain.best))
    return trailer if _TRAILER_SHARE * trailer.descents < leader.descents else leader


def _descend(path: list[int], checker: PathChecker) -> list[int]:
    problem = checker.problem
    while not checker.deadline.passed():
        path = _fill_shortened(path, checker)
        traded = _drop_add(path, checker)
        if problem.path_reward(traded) <= problem.path_reward(path) + 1e-12:
            return path
        path = traded
    return path


def _fill_shortened(path: list[int], checker: PathChecker) -> list[int]:
    """Insert vertices, shorten the path by tour moves, and insert again while that frees room."""
    while not checker.deadline.passed():
        path = _fill(path, checker)
        shorter = shorten(path, checker)
        if shorter is path:
            shorter = exchanged(path, checker)
            if shorter is path:
                break
        path = shorter
    return path


def exchanged(path: list[int], checker: PathChecker) -> list[int]:
    """
    Swap visited sites for free ones of at least their reward while that shortens the path.

    Returns ``path`` itself when no swap shortens it.  Where every site is worth
    as much (OPLib's gen1), which sites are visited decides how short the tour
    can be, and neither insertion (which adds) nor drop/add (which must gain
    reward at once) moves the visited set at equal reward; the length a swap
    saves is room for the next insertion.
    """
    problem = checker.problem
    d, rewards = problem.distances, problem.rewards
    while len(path) > 2 and not checker.deadline.passed():
        nodes = np.asarray(path)
        before, inner, after = nodes[:-2], nodes[1:-1], nodes[2:]
        saving = d[before, inner] + d[inner, after] - d[before, after]  # shape: (m - 1,)
        if checker.nearest is None:
            free = checker.outside(path)
            _, _, added = cheapest_edges(d, nodes[:-1], nodes[1:], free)
        else:
            free, _, added = _near_insertions(path, checker)
        if free.size == 0:
            break
        drops, adds = np.arange(inner.size), np.arange(free.size)
        if inner.size * free.size > _SWAP_PAIRS:
            # Large graphs: only the biggest savings against the cheapest insertions.
            drops = np.argsort(-saving, kind='stable')[:_SWAP_SIDE]
            adds = np.argsort(added, kind='stable')[:_SWAP_SIDE]
        # gain[i, j]: dropping inner[drops[i]] and inserting free[adds[j]] (into the path with
        # the dropped site: an estimate where the insertion's edge touches it, so each
        # candidate is rebuilt and measured)
        gain = saving[drops, None] - added[None, adds]  # shape: (D, A)
        gain[rewards[free[adds]][None, :] < rewards[inner[drops]][:, None]] = -np.inf
        length = path_length(d, nodes)
        tolerance = 1e-9 * max(length, 1.0)
        swapped = None
        for flat in _largest(gain, CHECKS_PER_STEP):
            i, j = divmod(int(flat), adds.size)
            if gain[i, j] <= tolerance:
                break
            i = int(drops[i])
            dropped = path[:i + 1] + path[i + 2:]
            vertex = int(free[adds[j]])
            k = cheapest_position(d, dropped, vertex)
            candidate = dropped[:k] + [vertex] + dropped[k:]
            if (path_length(d, np.asarray(candidate)) < length - tolerance
                    and checker.feasible(candidate)):
                swapped = candidate
                break
        if swapped is None:
            break
        path = swapped
    return path


def _largest(values: np.ndarray, count: int) -> np.ndarray:
    """Flat indices of the ``count`` largest ``values``, largest first (a full sort: 0.5 ms)."""
    flat = values.ravel()
    top = np.argpartition(-flat, count - 1)[:count] if flat.size > count else np.arange(flat.size)
    return top[np.lexsort((top, -flat[top]))]


def _fill(path: list[int], checker: PathChecker) -> list[int]:
    """Insert vertices by reward per added length while the chance constraint allows."""
    problem = checker.problem
    d = problem.distances
    free = checker.rewarding.copy()
    free[path] = False
    dense = checker.nearest is None
    if dense:
        # Every vertex's cheapest insertion (shape (N,) each), kept up to date: an insertion
        # replaces one edge by two, so only the vertices whose best edge it was rescan the
        # path (a rescan of all, O(U m) per insertion, took most of a descent).
        tails, heads = np.array(path[:-1]), np.array(path[1:])
        best_tail, best_head, best_added = cheapest_edges(d, tails, heads)
    while not checker.deadline.passed():
        if dense:
            unvisited = np.flatnonzero(free)
            tail, head, added = (best_tail[unvisited], best_head[unvisited],
                                 best_added[unvisited])
        else:
            unvisited, position, added = _near_insertions(path, checker)
            tail, head = np.array(path)[position], np.array(path)[position + 1]
        if unvisited.size == 0:
            return path
        if checker.params.screen == 'samples':
            promising = np.flatnonzero(checker.screened(path, tail, unvisited, head))
            ratio = problem.rewards[unvisited[promising]] / np.maximum(added[promising], 1e-12)
            promising = promising[np.argsort(-ratio, kind='stable')]
        else:
            promising = checker.promising(path, unvisited, tail, head, added)
        for index in promising[:CHECKS_PER_STEP]:
            vertex, before, after = int(unvisited[index]), int(tail[index]), int(head[index])
            k = path.index(after, 1)  # a loop's goal is its start too
            candidate = path[:k] + [vertex] + path[k:]
            if checker.feasible(candidate):
                path = candidate
                break
        else:
            return path
        free[vertex] = False
        if dense:
            stale = np.flatnonzero(free & (best_tail == before) & (best_head == after))
            nodes = np.array(path)
            if stale.size:
                best_tail[stale], best_head[stale], best_added[stale] = cheapest_edges(
                    d, nodes[:-1], nodes[1:], stale)
            for a, b in ((before, vertex), (vertex, after)):
                through = d[a, :] + d[:, b] - d[a, b]  # shape: (N,)
                better = free & (through < best_added)
                best_tail[better], best_head[better], best_added[better] = a, b, through[better]
    return path


def _near_insertions(path: list[int], checker: PathChecker) -> tuple[np.ndarray, ...]:
    """
    Return ``(vertices, position, added)``: each free near vertex's cheapest insertion.

    Only the nearest neighbours of path vertices are candidates, each into an
    edge at one of its neighbours: O(m K) work instead of O(N m).
    """
    d = checker.problem.distances
    nodes = np.asarray(path)
    edges = len(nodes) - 1
    near = checker.nearest[nodes]  # shape: (m + 1, K)
    at = np.repeat(np.arange(nodes.size), near.shape[1])  # the path position beside each
    # Into the edge before the neighbour's position and the one after it.
    position = np.concatenate([at - 1, at])
    vertex = np.concatenate([near.ravel(), near.ravel()])
    free = checker.rewarding.copy()
    free[nodes] = False
    keep = (position >= 0) & (position < edges) & free[vertex]
    position, vertex = position[keep], vertex[keep]
    tail, head = nodes[position], nodes[position + 1]
    added = d[tail, vertex] + d[vertex, head] - d[tail, head]  # shape: (P,)
    order = np.lexsort((added, vertex))  # by vertex, cheapest first
    vertex, position, added = vertex[order], position[order], added[order]
    first = np.ones(vertex.size, dtype=bool)
    first[1:] = vertex[1:] != vertex[:-1]
    return vertex[first], position[first], added[first]


def two_opt(path: list[int], checker: PathChecker) -> list[int]:
    """Shorten the path by best-improvement segment reversals (symmetric distances only)."""
    if len(path) < 4 or not checker.problem.symmetric:
        return path
    candidate = tsp_moves.two_opt(np.array(path), checker.problem.distances, checker.nearest,
                                  checker.deadline).tolist()
    # A shorter path is almost always less risky; confirm rather than assume.
    return candidate if checker.feasible(candidate) else path


def shorten(path: list[int], checker: PathChecker) -> list[int]:
    """
    Shorten the path by 2-opt and Or-opt moves until neither gains; same vertices.

    Returns ``path`` itself when no move gains or when the shorter path breaks
    ``P_f`` (a shorter path is almost always less risky: confirmed, not assumed).
    """
    problem = checker.problem
    if len(path) < 4:
        return path
    d = problem.distances
    nodes = tsp_moves.shortened(np.array(path), d, problem.symmetric,
                                problem.nearest(tsp_moves.OR_OPT_NEIGHBOURS), checker.nearest,
                                checker.deadline)
    tolerance = 1e-9 * max(path_length(d, nodes), 1.0)
    candidate = nodes.tolist()
    if (path_length(d, nodes) >= path_length(d, np.array(path)) - tolerance
            or not checker.feasible(candidate)):
        return path
    return candidate


def _drop_add(path: list[int], checker: PathChecker) -> list[int]:
    """Drop one visited vertex and refill; return the first of ``_DROP_TRIES`` that gains."""
    problem = checker.problem
    if len(path) <= 2:
        return path
    base = problem.path_reward(path)
    # Least reward per saved length first: those are the vertices worth trading away.
    ratios = drop_ratios(path, problem.distances, problem.rewards)
    for k in np.argsort(ratios, kind='stable')[:_DROP_TRIES]:
        if checker.deadline.passed():
            break
        dropped = path[:k + 1] + path[k + 2:]
        refilled = _fill(dropped, checker)
        if problem.path_reward(refilled) > base + 1e-12:
            return refilled
    return path
