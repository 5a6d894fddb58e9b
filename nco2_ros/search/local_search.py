"""
A practitioner's heuristic for SOPCC: ratio insertion, 2-opt, Or-opt and drop/add moves.

The kind of local search one writes without learning anything: insert the
vertex with the best reward per added length, shorten the path with 2-opt and
Or-opt (:mod:`nco2_ros.search.tsp_moves`) and insert again while that frees
room, then try to trade one visited vertex for more reward; repeat from
perturbed paths while the stopping rule allows (iterated local search).

Every kept path meets the chance constraint exactly (or by fresh Monte Carlo
when the cost model has no closed form).  Exact checks cost a matrix
exponential each, so candidate moves are first screened: with ``S`` cost
samples per edge (common random numbers) on small graphs, with the least-risk
search's moment-matched proxy (:class:`nco2_ros.search.safest.EdgeMoments`, no
``N^2 S`` samples to draw) on large ones.  Only candidates whose screened
failure is below ``screen_factor * P_f`` are checked exactly, best first.

Shapes: N vertices, S cost samples, U candidate vertices, m path edges.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
import time
from typing import Sequence

import numba
import numpy as np

from nco2_ros.core.costs import DeterministicCost
from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability, FailureEstimate
from nco2_ros.search.insertion import cheapest_edges, proxy_screen
from nco2_ros.search.safest import EdgeMoments, least_risk_path
from nco2_ros.search import tsp_moves
from nco2_ros.search.tsp_moves import or_opt
from nco2_ros.core.stop import Deadline, MaxIterations, MaxRuntime, Progress, StoppingCriterion

# Exact checks per insertion step: beyond the first few screened candidates the
# remaining ones are almost always infeasible too, and each check costs ~0.3 ms.
_CHECKS_PER_STEP = 6
_PERTURB_SHARE = 0.3  # most of the path's vertices an iterated-search restart drops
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
SCREENS = ('auto', 'samples', 'proxy')
# An equal-reward swap scores every (visited, free) pair up to this many pairs (N <= 500:
# every OPLib graph); beyond, the _SWAP_SIDE biggest savings against as many cheapest
# insertions (field-scale paths meet thousands of free sites near them).
_SWAP_PAIRS = 250_000
_SWAP_SIDE = 64
# Beyond this many vertices an insertion step scans only the nearest neighbours of the path
# (the dense scan is O(N m) per step: 2.6 of a descent's 5.1 s at 2,000 sites).
_DENSE_INSERTION_SITES = 500
_NEIGHBOURS = 24
OR_OPT_NEIGHBOURS = 10  # Or-opt moves a segment only beside its ends' this many nearest
# Vertices a clustering restart inserts: a random one and its free nearest, CLUSTER_SIZE of them;
# once a chain's best has not improved for CLUSTER_PATIENCE descents, between CLUSTER_SIZE and
# CLUSTER_MAX (uniform), replacing a run of as many consecutive path vertices, or with
# probability CLUSTER_REBUILD all of them (a path rebuilt from the cluster); such a bold
# restart is undone unless its descent beats the chain's best.  Bold restarts from the start
# cost kroB100-gen2 at 30 descents (test_search_moves) 0.96-0.98 of EA4OP's score in median
# (0.996 without).  OPLib's weak instances (pr264-gen3, pr226-gen2, gr96-gen3, ...: the
# route must move from one cluster to another), 5 s, seeds 0-4: 0.959-0.963 of EA4OP's score
# in geometric mean with clusters of 4 only, 0.979-0.986 with sizes to 30 and the cut;
# pr264-gen3 over 11 seeds 0.942 on average without rebuilds, 0.976 with 0.2 of them
# (benchmarks/results/oplib/cluster_restarts.md).
CLUSTER_SIZE = 4
CLUSTER_MAX = 30
CLUSTER_REBUILD = 0.2
CLUSTER_PATIENCE = 20
# A bold restart's path walks on this many descents (ordinary restarts, the trial) before it is
# judged against the chain's best: one descent from a rebuilt path rarely beats a best that
# hundreds of descents polished, though its basin may hold a better one.  OPLib gen1-3 at 5 s,
# seed 0: worst 0.983 of EA4OP's score with 10 (0.958, kroB200-gen1, judged after one), the
# geometric mean level (1.0042 / 1.0041); 30 was worse on the weakest instances.
BOLD_TRIAL = 10
# Of the rebuilds, this share starts from a random sample of sites across the graph
# (sampled_rebuild), the others from one cluster.  Six of OPLib's weakest instances, seeds 0-5,
# 5 s, geometric mean of EA4OP's score: 0.965 before, 0.975 with equal-reward swaps, 0.966 with
# sampled rebuilds, 0.976 with both; pr136-gen1 0.958 / 0.967 / 0.974 / 0.979
# (benchmarks/results/oplib/basin_moves.md).
SAMPLED_REBUILD = 0.5
# Each chunk of insertion candidates the proxy screens is this many times the one before: near
# a full path most fail, and every chunk pays a fixed overhead (three moment look-ups, a gamma
# tail), so growing chunks reach the first that fit in a few calls.
_SCREEN_GROWTH = 4
# screen='auto' samples up to this many edge costs (N = 200 at S = 100): beyond it, drawing
# them takes longer than the proxy's slower moves save (ILS at equal time, TSPLIB rows:
# the proxy makes 40 % fewer descents on berlin52, as many on tsp225 and a280).
_SAMPLED_SCREEN_WORK = 4_000_000


@dataclass(frozen=True)
class LocalSearchParams:
    num_samples: int = 100  # S screening samples per edge
    screen_factor: float = 1.5  # check exactly when sample failure <= factor * P_f
    evaluation_samples: int = 10_000  # Monte Carlo check when the model has no closed form
    # How candidates are screened: 'samples' (S cost samples per edge: N^2 S memory and
    # time before the first move, the fastest moves), 'proxy' (the moment-matched tail of
    # the least-risk search: no samples), 'auto' (samples up to _SAMPLED_SCREEN_WORK).
    screen: str = 'auto'

    def __post_init__(self) -> None:
        if self.screen not in SCREENS:
            raise ValueError(f'screen must be one of {", ".join(SCREENS)}, got {self.screen!r}')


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


class PathChecker:
    """Screens paths with common cost samples and confirms them with the exact failure."""

    def __init__(self, problem: Problem, params: LocalSearchParams,
                 generator: np.random.Generator, deadline: Deadline):
        self.problem = problem
        self.deadline = deadline  # every move loop ends when it passes, keeping its path
        self.params = params
        self.generator = generator
        if params.screen == 'samples':
            # shape: (N, N, S); float32 halves the memory of the largest TSPLIB graphs
            self.costs = problem.cost_model.sample(
                np.array(problem.distances), params.num_samples, generator).astype(np.float32)
            self.costs += problem.service.astype(np.float32)[None, :, None]  # paid on arrival
            draw = generator.integers(problem.budget.size, size=params.num_samples)
            # float32 like the costs; a budget beyond its range is as good as unlimited.
            self.budget = np.minimum(problem.budget[draw],
                                     np.finfo(np.float32).max).astype(np.float32)  # shape: (S,)
        self.threshold = params.screen_factor * problem.p_f
        self.moments = EdgeMoments(problem, generator)
        self.failures: dict[tuple[int, ...], FailureEstimate] = {}
        self.rewarding = problem.rewards > 0.0  # shape: (N,), the only vertices worth inserting
        # Large graphs insert only near the path: each vertex's nearest neighbours (N, K).
        self.near_only = problem.num_vertices > _DENSE_INSERTION_SITES

    @property
    def nearest(self) -> np.ndarray | None:
        return self.problem.nearest(_NEIGHBOURS) if self.near_only else None

    def outside(self, path: list[int], rewarding_only: bool = True) -> np.ndarray:
        """Vertices not on ``path``, ascending (a mask: np.setdiff1d sorts, ~40 % of a descent)."""
        free = self.rewarding.copy() if rewarding_only else np.ones(len(self.rewarding), bool)
        free[path] = False
        return np.flatnonzero(free)

    def screened(self, path: list[int], tails: np.ndarray, vertices: np.ndarray,
                 heads: np.ndarray) -> np.ndarray:
        """
        Which insertions (of ``vertices[i]`` between ``tails[i]`` and ``heads[i]``) to check.

        Shape (U,): those whose sampled failure is at most the threshold.
        """
        return _screened_insertions(self.costs, np.asarray(path, dtype=np.int64), tails,
                                    vertices, heads, self.budget, self.threshold)

    def promising(self, path: list[int], unvisited: np.ndarray, tails: np.ndarray,
                  heads: np.ndarray, added: np.ndarray) -> np.ndarray:
        """
        Return the indices into ``unvisited`` worth an exact check, best ratio first.

        Inserting ``unvisited[i]`` between ``tails[i]`` and ``heads[i]`` adds ``added[i]``;
        the moment proxy screens them best ratio first until enough pass.
        """
        order = np.argsort(-self.problem.rewards[unvisited] / np.maximum(added, 1e-12),
                           kind='stable')
        nodes = np.asarray(path)
        sums = [float(v.sum()) for v in self.moments.edges(nodes[:-1], nodes[1:])]
        passed, _ = proxy_screen(self.moments, sums, unvisited[order], tails[order],
                                 heads[order], self.threshold, _CHECKS_PER_STEP,
                                 _SCREEN_GROWTH)
        return order[passed]

    def failure(self, path: list[int]) -> FailureEstimate:
        key = tuple(path)
        if key not in self.failures:
            self.failures[key] = failure_probability(
                self.problem, key, self.generator, self.params.evaluation_samples)
        return self.failures[key]

    def feasible(self, path: list[int]) -> bool:
        return self.failure(path).probability <= self.problem.p_f


@numba.njit(cache=True, nogil=True)
def _screened_insertions(costs, nodes, tails, vertices, heads, budget, threshold):
    # float32 sums in the path's order, as numpy's costs[nodes[:-1], nodes[1:]].sum(0) adds
    # them: the same screen as the (U, S) arrays it replaces, without building them.
    samples = costs.shape[2]
    path = np.zeros(samples, dtype=np.float32)  # shape: (S,), the path's sampled costs
    for i in range(nodes.size - 1):
        for s in range(samples):
            path[s] += costs[nodes[i], nodes[i + 1], s]
    passed = np.zeros(vertices.size, dtype=np.bool_)
    for u in range(vertices.size):
        tail, vertex, head = tails[u], vertices[u], heads[u]
        over = 0
        for s in range(samples):
            if (path[s] + costs[tail, vertex, s] + costs[vertex, head, s]
                    - costs[tail, head, s] > budget[s]):
                over += 1
        passed[u] = over / samples <= threshold
    return passed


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
            self.current, bold = _perturb(self.current, checker, generator, weights,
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
                and problem.nearest_cost(_NEIGHBOURS) > deadline.left())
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


def screens_with_samples(problem: Problem, params: LocalSearchParams) -> bool:
    """Whether local search screens ``problem`` with cost samples (else the moment proxy)."""
    if params.screen != 'auto':
        return params.screen == 'samples'
    return problem.num_vertices ** 2 * screening_samples(problem, params) <= _SAMPLED_SCREEN_WORK


def screening_samples(problem: Problem, params: LocalSearchParams) -> int:
    """
    Return the cost samples per edge the screen draws: ``params.num_samples``, or 1.

    One where every sample would be the same (deterministic costs, one budget):
    the screen is then the exact check, at a hundredth of the memory and time.
    """
    exact = isinstance(problem.cost_model, DeterministicCost) and problem.budget.size == 1
    return 1 if exact else params.num_samples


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
        length = _length(d, nodes)
        tolerance = 1e-9 * max(length, 1.0)
        swapped = None
        for flat in _largest(gain, _CHECKS_PER_STEP):
            i, j = divmod(int(flat), adds.size)
            if gain[i, j] <= tolerance:
                break
            i = int(drops[i])
            dropped = path[:i + 1] + path[i + 2:]
            vertex = int(free[adds[j]])
            k = _cheapest_position(d, dropped, vertex)
            candidate = dropped[:k] + [vertex] + dropped[k:]
            if (_length(d, np.asarray(candidate)) < length - tolerance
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
        for index in promising[:_CHECKS_PER_STEP]:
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
    candidate = _reversed_until_none(np.array(path), checker).tolist()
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
    nodes = _shortened_nodes(np.array(path), checker)
    tolerance = 1e-9 * max(_length(problem.distances, nodes), 1.0)
    candidate = nodes.tolist()
    if (_length(problem.distances, nodes) >= _length(problem.distances, np.array(path))
            - tolerance or not checker.feasible(candidate)):
        return path
    return candidate


def _shortened_nodes(nodes: np.ndarray, checker: PathChecker) -> np.ndarray:
    """Return the path (shape (m + 1,)) after 2-opt and Or-opt rounds until one gains nothing."""
    problem = checker.problem
    d = problem.distances
    length = _length(d, nodes)
    tolerance = 1e-9 * max(length, 1.0)
    while not checker.deadline.passed():
        if problem.symmetric:
            nodes = _reversed_until_none(nodes, checker)
        nodes = or_opt(nodes, d, problem.symmetric, problem.nearest(OR_OPT_NEIGHBOURS),
                       checker.deadline)
        # Or-opt's moves can open reversals again; stop when a round gains nothing.
        shorter, length = length, _length(d, nodes)
        if length >= shorter - tolerance:
            break
    return nodes


def _length(distances: np.ndarray, nodes: np.ndarray) -> float:
    return float(distances[nodes[:-1], nodes[1:]].sum())


def _reversed_until_none(shortened: np.ndarray, checker: PathChecker) -> np.ndarray:
    """Return the path (shape (m + 1,)) after best-improvement 2-opt reversals until none gains."""
    return tsp_moves.two_opt(shortened, checker.problem.distances, checker.nearest,
                             checker.deadline)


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


def drop_ratios(path: Sequence[int], distances: np.ndarray, rewards: np.ndarray) -> np.ndarray:
    """Reward per length saved by dropping each interior vertex of ``path``: shape (m - 1,)."""
    path = np.asarray(path)
    before, inner, after = path[:-2], path[1:-1], path[2:]
    saving = distances[before, inner] + distances[inner, after] - distances[before, after]
    return rewards[inner] / np.maximum(saving, 1e-12)


def _perturb(path: list[int], checker: PathChecker, generator: np.random.Generator,
             weights: np.ndarray | None = None, stale: int = 0) -> tuple[list[int], bool]:
    """
    Restart from the path with a random share of it dropped, or with a cluster added.

    Drops are followed by up to three random vertices inserted where they fit.
    A third of the restarts drop vertices anywhere on the path, a third a run of
    consecutive ones: scattered drops are mostly refilled by the vertices just
    dropped (each is the cheapest insertion where it stood), while a run cut out
    of the path leaves its stretch far from the path for the refill to leave
    behind, another part of the graph to fill from.  The last third adds a
    cluster instead (:func:`clustered`).
    """
    kind = int(generator.integers(3))
    if kind == 2:
        return clustered(path, checker, generator, stale), stale >= CLUSTER_PATIENCE
    interior = len(path) - 2
    if interior > 0:
        # Between one and a share of the vertices (at least two, so short paths can change).
        most = max(2, math.ceil(_PERTURB_SHARE * interior))
        drop = min(int(generator.integers(1, most + 1)), interior)
        if kind == 1:
            first = int(generator.integers(interior - drop + 1)) + 1
            removed = set(range(first, first + drop))
        else:
            removed = set((generator.permutation(interior)[:drop] + 1).tolist())
        path = [vertex for position, vertex in enumerate(path) if position not in removed]
    d = checker.problem.distances
    outside = checker.outside(path, rewarding_only=False)
    # Random rather than best-ratio vertices: the next descent starts somewhere new.
    order = _random_order(outside, generator, weights)
    for vertex in outside[order][:3]:
        k = _cheapest_position(d, path, int(vertex))
        candidate = path[:k] + [int(vertex)] + path[k:]
        if checker.feasible(candidate):
            path = candidate
    return path, False


def _random_order(vertices: np.ndarray, generator: np.random.Generator,
                  weights: np.ndarray | None) -> np.ndarray:
    """
    Return a random order of ``vertices``, drawn in proportion to ``weights`` if any.

    Drawn without replacement (Efraimidis and Spirakis: the order of the keys
    ``log(U) / w``, the order successive weighted draws give); vertices of weight
    0 come last, in a uniform order.
    """
    if weights is None or vertices.size == 0 or weights[vertices].sum() <= 0.0:
        return generator.permutation(vertices.size)
    w = weights[vertices].astype(np.float64)
    keys = np.full(vertices.size, -np.inf)
    positive = w > 0.0
    keys[positive] = np.log(generator.random(int(positive.sum()))) / w[positive]
    order = np.argsort(-keys, kind='stable')
    zero = np.flatnonzero(~positive)
    if zero.size:
        order[-zero.size:] = generator.permutation(zero)
    return order


def _cheapest_position(d: np.ndarray, path: list[int], vertex: int) -> int:
    """Return where in ``path`` inserting ``vertex`` adds the least length."""
    added = d[path[:-1], vertex] + d[vertex, path[1:]] - d[path[:-1], path[1:]]
    return int(added.argmin()) + 1


def clustered(path: list[int], checker: PathChecker, generator: np.random.Generator,
              stale: int = 0) -> list[int]:
    """
    Insert a random vertex and its free nearest neighbours whatever the risk, then repair.

    A lone vertex far from the path costs its whole detour, so ratio insertion
    never reaches a rich cluster that only pays once several of its vertices
    are on the path (OPLib's clustered pr graphs).
    After ``stale >= CLUSTER_PATIENCE`` descents without a better path the
    cluster has a random size, and one of more than ``CLUSTER_SIZE`` vertices
    takes the place of a random run of as many consecutive path vertices (or,
    now and then, of the whole path), so the route can move from one cluster
    to another.
    The cluster goes in at its cheapest positions, tour moves shorten the path,
    and the vertices of least reward per length saved are dropped until the path
    meets ``P_f`` again (the direct path when nothing else does).
    """
    problem = checker.problem
    outside = checker.outside(path)
    if outside.size == 0:
        return path
    # In proportion to reward, not to the heatmap's visits: those lie where the walk went, and
    # the cluster worth reaching is one it missed (OPLib gen3, far sites worth most, 150-300
    # sites at 2 s: 0.975 of EA4OP's score in geometric mean against 0.965 with the visits;
    # gen1-2 level).
    seed = int(outside[_random_order(outside, generator, problem.rewards)[0]])
    free = checker.rewarding.copy()
    free[path] = False
    size = CLUSTER_SIZE
    if stale >= CLUSTER_PATIENCE:
        size = int(generator.integers(CLUSTER_SIZE, max(CLUSTER_SIZE, CLUSTER_MAX) + 1))
        if generator.random() < CLUSTER_REBUILD:
            if generator.random() < SAMPLED_REBUILD:
                return sampled_rebuild(path, checker, generator)
            path = [path[0], path[-1]]
    near = problem.nearest(_NEIGHBOURS if size <= _NEIGHBOURS else CLUSTER_MAX)[seed]
    cluster = [seed] + [int(v) for v in near[free[near]][:size - 1]]
    interior = len(path) - 2
    if interior > 0 and size > CLUSTER_SIZE:
        cut = min(len(cluster), interior)
        first = int(generator.integers(interior - cut + 1)) + 1
        path = path[:first] + path[first + cut:]
    return repaired(path, cluster, checker)


def sampled_rebuild(path: list[int], checker: PathChecker,
                    generator: np.random.Generator) -> list[int]:
    """
    Return a path rebuilt from a random sample of sites, as EA4OP seeds its population.

    Between half and twice as many sites as ``path`` visits, drawn in proportion
    to reward, go in at their cheapest positions; tour moves shorten the path and
    the least reward per length saved is dropped until ``P_f`` is met.  Unlike a
    cluster, the sample spans the graph, so the rebuilt path can be one loop
    through regions the current one never joins (pr136's unit scores: two blocks
    of sites, the best route a loop through both).
    """
    problem = checker.problem
    free = checker.outside([path[0], path[-1]])
    interior = max(len(path) - 2, CLUSTER_SIZE)
    count = min(int(generator.integers(interior // 2, 2 * interior + 1)), free.size)
    sample = free[_random_order(free, generator, problem.rewards)[:count]]
    return repaired([path[0], path[-1]], [int(v) for v in sample], checker)


def repaired(path: list[int], vertices: Sequence[int], checker: PathChecker) -> list[int]:
    """Insert ``vertices`` at their cheapest positions, shorten, drop until ``P_f`` is met."""
    problem = checker.problem
    for vertex in vertices:
        k = _cheapest_position(problem.distances, path, vertex)
        path = path[:k] + [vertex] + path[k:]
    if len(path) >= 4:
        path = _shortened_nodes(np.array(path), checker).tolist()
    while len(path) > 2 and not checker.feasible(path) and not checker.deadline.passed():
        k = int(np.argmin(drop_ratios(path, problem.distances, problem.rewards))) + 1
        path = path[:k] + path[k + 1:]
    return path
