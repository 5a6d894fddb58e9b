"""
How the local search checks a path: screened by samples or a proxy, admitted exactly.

Exact checks cost a matrix exponential each, so candidate moves are first
screened: with ``S`` cost samples per edge (common random numbers) on small
graphs, with the least-risk search's moment-matched proxy
(:class:`nco2_ros.search.safest.EdgeMoments`, no ``N^2 S`` samples to draw) on
large ones.  Only candidates whose screened failure is below ``screen_factor *
P_f`` are checked exactly, best first; every path kept meets the chance
constraint exactly (or by fresh Monte Carlo when the cost model has no closed
form).

Shapes: N vertices, S cost samples, U candidate vertices, m path edges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from nco2_ros.core.costs import DeterministicCost
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability, FailureEstimate
from nco2_ros.core.stop import Deadline
from nco2_ros.search.insertion import proxy_screen
from nco2_ros.search.safest import EdgeMoments

# Exact checks per insertion step: beyond the first few screened candidates the
# remaining ones are almost always infeasible too, and each check costs ~0.3 ms.
CHECKS_PER_STEP = 6
SCREENS = ('auto', 'samples', 'proxy')
# Beyond this many vertices an insertion step scans only the nearest neighbours of the path
# (the dense scan is O(N m) per step: 2.6 of a descent's 5.1 s at 2,000 sites).
_DENSE_INSERTION_SITES = 500
NEIGHBOURS = 24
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
        return self.problem.nearest(NEIGHBOURS) if self.near_only else None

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
                                 heads[order], self.threshold, CHECKS_PER_STEP,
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
