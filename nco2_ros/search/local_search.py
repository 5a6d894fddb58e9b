"""
A practitioner's heuristic for SOPCC: ratio insertion, 2-opt and drop/add moves.

The kind of local search one writes without learning anything: insert the
vertex with the best reward per added length, shorten the path with 2-opt,
then try to trade one visited vertex for more reward; repeat from perturbed
paths while the stopping rule allows (iterated local search).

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

import numpy as np
import torch

from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability, FailureEstimate
from nco2_ros.search.insertion import proxy_screen
from nco2_ros.search.safest import EdgeMoments, least_risk_path
from nco2_ros.core.stop import Deadline, MaxIterations, MaxRuntime, Progress, StoppingCriterion

# Exact checks per insertion step: beyond the first few screened candidates the
# remaining ones are almost always infeasible too, and each check costs ~0.3 ms.
_CHECKS_PER_STEP = 6
_PERTURB_SHARE = 0.3  # most of the path's vertices an iterated-search restart drops
# Drop/add trades tried per step, least reward per saved length first: the successful trade
# was among the first 10 in all of them on berlin52, 98 % on ch150, 81 % on a280, and every
# descent ends with a sweep that finds none (a refill per visited vertex without the cap).
_DROP_TRIES = 10
_TRAILER_SHARE = 3  # hedged search: leader's descents per descent of the other chain
SCREENS = ('auto', 'samples', 'proxy')
# Beyond this many vertices an insertion step scans only the nearest neighbours of the path
# (the dense scan is O(N m) per step: 2.6 of a descent's 5.1 s at 2,000 sites).
_DENSE_INSERTION_SITES = 500
_NEIGHBOURS = 24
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

    def __init__(self, problem: Problem, params: LocalSearchParams, generator: torch.Generator,
                 deadline: Deadline):
        self.problem = problem
        self.deadline = deadline  # every move loop ends when it passes, keeping its path
        self.params = params
        self.generator = generator
        if params.screen == 'samples':
            distances = torch.from_numpy(np.array(problem.distances))
            # shape: (N, N, S); float32 halves the memory of the largest TSPLIB graphs
            self.costs = problem.cost_model.sample(
                distances, params.num_samples, generator).to(torch.float32).numpy()
            self.costs += problem.service.astype(np.float32)[None, :, None]  # paid on arrival
            draw = torch.randint(problem.budget.size, (params.num_samples,), generator=generator)
            # float32 like the costs; a budget beyond its range is as good as unlimited.
            self.budget = np.minimum(problem.budget[draw.numpy()],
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

    def path_costs(self, path: list[int]) -> np.ndarray:
        return self.costs[path[:-1], path[1:]].sum(0)  # shape: (S,)

    def screened(self, candidate_costs: np.ndarray) -> np.ndarray:
        """Which candidates (rows of ``[U, S]`` sampled costs) are worth an exact check."""
        return (candidate_costs > self.budget).mean(-1) <= self.threshold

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
                                 heads[order], self.threshold, _CHECKS_PER_STEP)
        return order[passed]

    def failure(self, path: list[int]) -> FailureEstimate:
        key = tuple(path)
        if key not in self.failures:
            self.failures[key] = failure_probability(
                self.problem, key, self.generator, self.params.evaluation_samples)
        return self.failures[key]

    def feasible(self, path: list[int]) -> bool:
        return self.failure(path).probability <= self.problem.p_f


@dataclass
class SearchChain:
    """One iterated-search trajectory: where it stands, the best path it found, its descents."""

    current: list[int]
    best: list[int] = field(init=False)
    descents: int = 0

    def __post_init__(self) -> None:
        self.best = self.current

    def step(self, checker: PathChecker, generator: torch.Generator,
             weights: np.ndarray | None) -> None:
        if self.descents > 0:
            # Walk on from the latest local optimum, not the best: restarts from the best
            # tend to fall back into it.
            self.current = _perturb(self.current, checker, generator, weights)
        if checker.feasible(self.current):
            self.current = _descend(self.current, checker)
            reward = checker.problem.path_reward
            if reward(self.current) > reward(self.best) + 1e-12:
                self.best = self.current
        else:
            # Dropping vertices can make a path riskier: restart from the best instead.
            self.current = self.best
        self.descents += 1


def local_search(
    problem: Problem,
    params: LocalSearchParams | None = None,
    stop: StoppingCriterion | None = None,
    generator: torch.Generator | None = None,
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
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    deadline = deadline or Deadline()
    if params.screen == 'auto':
        params = dataclasses.replace(
            params, screen='samples' if screens_with_samples(problem, params) else 'proxy')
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
    return problem.num_vertices ** 2 * params.num_samples <= _SAMPLED_SCREEN_WORK


def next_chain(chains: list[SearchChain], problem: Problem) -> SearchChain:
    if len(chains) == 1:
        return chains[0]
    # Stable sort: on equal rewards the chain from the given start leads.
    leader, trailer = sorted(chains, key=lambda chain: -problem.path_reward(chain.best))
    return trailer if _TRAILER_SHARE * trailer.descents < leader.descents else leader


def _descend(path: list[int], checker: PathChecker) -> list[int]:
    problem = checker.problem
    while not checker.deadline.passed():
        path = two_opt(_fill(path, checker), checker)
        traded = _drop_add(path, checker)
        if problem.path_reward(traded) <= problem.path_reward(path) + 1e-12:
            return path
        path = traded
    return path


def _fill(path: list[int], checker: PathChecker) -> list[int]:
    """Insert vertices by reward per added length while the chance constraint allows."""
    problem = checker.problem
    d = problem.distances
    while not checker.deadline.passed():
        unvisited = checker.outside(path)
        if unvisited.size == 0:
            return path
        tails, heads = np.array(path[:-1]), np.array(path[1:])
        if checker.nearest is None:
            # Added length of inserting u between tails[k] and heads[k]: shape (U, m)
            every = (d[np.ix_(tails, unvisited)].T + d[np.ix_(unvisited, heads)]
                     - d[tails, heads])
            position = every.argmin(1)  # shape: (U,), cheapest place for each candidate
            added = every[np.arange(unvisited.size), position]
        else:
            unvisited, position, added = _near_insertions(path, checker)
            if unvisited.size == 0:
                return path
        tail, head = tails[position], heads[position]
        if checker.params.screen == 'samples':
            sampled = (checker.path_costs(path) + checker.costs[tail, unvisited]
                       + checker.costs[unvisited, head] - checker.costs[tail, head])  # (U, S)
            promising = np.flatnonzero(checker.screened(sampled))
            ratio = problem.rewards[unvisited[promising]] / np.maximum(added[promising], 1e-12)
            promising = promising[np.argsort(-ratio, kind='stable')]
        else:
            promising = checker.promising(path, unvisited, tail, head, added)
        for index in promising[:_CHECKS_PER_STEP]:
            k = position[index] + 1
            candidate = path[:k] + [int(unvisited[index])] + path[k:]
            if checker.feasible(candidate):
                path = candidate
                break
        else:
            return path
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
    d = checker.problem.distances
    if len(path) < 4 or not checker.problem.symmetric:
        return path
    shortened = np.array(path)
    position = np.full(checker.problem.num_vertices, -1)
    position[shortened] = np.arange(shortened.size)  # a loop's start: its last position
    while not checker.deadline.passed():
        # Reversing shortened[a+1..b] swaps edges (a, a+1), (b, b+1) for (a, b), (a+1, b+1).
        before, after = shortened[:-1], shortened[1:]
        if checker.nearest is None:
            gain = (d[before, after][:, None] + d[before, after][None, :]
                    - d[before[:, None], before[None, :]] - d[after[:, None], after[None, :]])
            gain = np.triu(gain, 1)  # shape: (m, m), edge pairs a < b
            a, b = np.unravel_index(gain.argmax(), gain.shape)
            best = gain[a, b]
        else:
            a, b, best = _near_two_opt(before, after, position, checker)
        if best <= 1e-9 * max(float(d[before, after].max()), 1.0):
            break
        shortened[a + 1:b + 1] = shortened[a + 1:b + 1][::-1].copy()
        position[shortened[a + 1:b + 1]] = np.arange(a + 1, b + 1)
    candidate = shortened.tolist()
    # A shorter path is almost always less risky; confirm rather than assume.
    return candidate if checker.feasible(candidate) else path


def _near_two_opt(before, after, position, checker) -> tuple[int, int, float]:
    """
    Return ``(a, b, gain)``: the best reversal whose new edge (a, b) joins near neighbours.

    O(m K) instead of the dense O(m^2): on large graphs a shortening reversal
    almost always joins a vertex to one of its nearest.
    """
    d = checker.problem.distances
    edges = before.size
    near = checker.nearest[before]  # shape: (m, K)
    a = np.repeat(np.arange(edges), near.shape[1])
    b = position[near.ravel()]  # where each neighbour stands on the path (-1: not on it)
    keep = (b > a) & (b < edges)
    a, b = a[keep], b[keep]
    if a.size == 0:
        return 0, 0, 0.0
    gain = (d[before[a], after[a]] + d[before[b], after[b]]
            - d[before[a], before[b]] - d[after[a], after[b]])  # shape: (P,)
    best = int(gain.argmax())
    return int(a[best]), int(b[best]), float(gain[best])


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


def _perturb(path: list[int], checker: PathChecker, generator: torch.Generator,
             weights: np.ndarray | None = None) -> list[int]:
    """Drop a random share of the path, then insert random vertices where they fit."""
    interior = len(path) - 2
    if interior > 0:
        # Between one and a share of the vertices (at least two, so short paths can change).
        most = max(2, math.ceil(_PERTURB_SHARE * interior))
        drop = int(torch.randint(1, most + 1, (), generator=generator))
        removed = set((torch.randperm(interior, generator=generator)[:drop] + 1).tolist())
        path = [vertex for position, vertex in enumerate(path) if position not in removed]
    d = checker.problem.distances
    outside = checker.outside(path, rewarding_only=False)
    # Random rather than best-ratio vertices: the next descent starts somewhere new.
    if weights is None or outside.size == 0 or weights[outside].sum() <= 0.0:
        order = torch.randperm(outside.size, generator=generator).numpy()
    else:
        order = torch.multinomial(torch.from_numpy(weights[outside].astype(np.float64)),
                                  outside.size, generator=generator).numpy()
    for vertex in outside[order][:3]:
        added = d[path[:-1], vertex] + d[vertex, path[1:]] - d[path[:-1], path[1:]]
        k = int(added.argmin()) + 1
        candidate = path[:k] + [int(vertex)] + path[k:]
        if checker.feasible(candidate):
            path = candidate
    return path
