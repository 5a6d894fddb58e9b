"""The SOPCC instance: a validated, immutable data object."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence
import weakref

import numpy as np
import scipy.spatial
import scipy.spatial.distance

from nco2_ros.core.costs import CostModel, ShiftedExponentialCost

EMPTY_BUDGET = 1e-9  # a budget with nothing left: a Problem's budget must be > 0
_TILE = 256  # Problem.symmetric compares tiles of this size
# What is known of each frozen distance matrix alive ('valid', 'symmetric', neighbour lists): a
# problem copied with another budget or allowance (dataclasses.replace) checks it once.
_KNOWN: dict[int, dict[str, object]] = {}


def _known(distances: np.ndarray) -> dict[str, object]:
    """Return what was found out about a frozen matrix so far (forgotten when it is freed)."""
    key = id(distances)
    facts = _KNOWN.get(key)
    if facts is None:
        facts = _KNOWN[key] = {}
        weakref.finalize(distances, _KNOWN.pop, key, None)
    return facts


def _frozen(array: np.ndarray) -> np.ndarray:
    """Return a read-only float64 copy; an array frozen before is no one else's: kept as is."""
    if (isinstance(array, np.ndarray) and array.dtype == np.float64 and array.base is None
            and not array.flags.writeable):
        return array  # no second N x N copy of a large graph's distances
    array = np.array(array, dtype=np.float64, copy=True)
    array.setflags(write=False)
    return array


@dataclass(frozen=True, eq=False)
class Problem:
    """
    Stochastic Orienteering Problem with Chance Constraints.

    Find a path ``start -> goal`` without revisits that maximizes the reward
    of the visited vertices subject to ``Pr[cost > budget] <= p_f``.

    Build it with :meth:`from_coordinates` or pass a distance matrix.  The
    budget is a scalar or ``S`` equally likely samples (a robot's uncertain
    remaining energy).  ``service`` is what a visit spends at each vertex besides
    travel (sampling, waiting; the budget's unit, deterministic, default 0): a
    path's cost is its edges' random costs plus the service of every vertex it
    visits after the start.  Arrays are copied and made read-only.
    """

    distances: np.ndarray
    rewards: np.ndarray
    start: int
    goal: int
    budget: np.ndarray
    p_f: float
    cost_model: CostModel = field(default_factory=ShiftedExponentialCost)
    coordinates: np.ndarray | None = None
    name: str = ''
    service: np.ndarray | None = None

    def __post_init__(self) -> None:
        distances = _frozen(self.distances)
        rewards = _frozen(self.rewards)
        budget = _frozen(np.atleast_1d(np.asarray(self.budget, dtype=np.float64)))
        if distances.ndim != 2 or distances.shape[0] != distances.shape[1]:
            raise ValueError(f'distances must be a square [N, N] matrix, got {distances.shape}')
        n = distances.shape[0]
        if n < 2:
            raise ValueError(f'a problem needs at least 2 vertices, got {n}')
        facts = _known(distances)
        if not facts.get('valid'):
            if not np.all(np.isfinite(distances)) or np.any(distances < 0.0):
                raise ValueError('distances must be finite and non-negative')
            if np.any(np.diag(distances) != 0.0):
                raise ValueError('distances must have a zero diagonal')
            facts['valid'] = True
        if rewards.shape != (n,):
            raise ValueError(f'rewards must have shape ({n},), got {rewards.shape}')
        if not np.all(np.isfinite(rewards)) or np.any(rewards < 0.0):
            raise ValueError('rewards must be finite and non-negative')
        with np.errstate(over='ignore'):
            total = float(rewards.sum())
        if not np.isfinite(total):
            raise ValueError(f'rewards must have a finite sum (the largest is '
                             f'{float(rewards.max()):g}): scale them down')
        for label in ('start', 'goal'):
            index = getattr(self, label)
            if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
                raise ValueError(f'{label} must be an integer vertex index, got {index!r}')
            if not 0 <= index < n:
                raise ValueError(f'{label} = {index} is not a vertex index in [0, {n - 1}]')
            object.__setattr__(self, label, int(index))
        if budget.ndim != 1 or budget.size == 0:
            raise ValueError('budget must be a scalar or a non-empty 1-D array of samples')
        if not np.all(np.isfinite(budget)) or np.any(budget <= 0.0):
            raise ValueError('budget (every sample) must be finite and > 0')
        p_f = float(self.p_f)
        if not (np.isfinite(p_f) and 0.0 < p_f < 1.0):
            raise ValueError(f'p_f must be in (0, 1), got {self.p_f!r}')
        if not isinstance(self.cost_model, CostModel):
            kind = type(self.cost_model).__name__
            raise ValueError(f'cost_model must be a CostModel, got {kind}')
        if self.coordinates is not None:
            coordinates = _frozen(self.coordinates)
            if coordinates.shape != (n, 2) or not np.all(np.isfinite(coordinates)):
                raise ValueError(f'coordinates must be finite with shape ({n}, 2)')
            object.__setattr__(self, 'coordinates', coordinates)
        service = _frozen(np.zeros(n) if self.service is None else self.service)
        if service.shape != (n,) or not np.all(np.isfinite(service)) or np.any(service < 0.0):
            raise ValueError(f'service must be finite and >= 0 with shape ({n},)')
        object.__setattr__(self, 'service', service)
        object.__setattr__(self, 'distances', distances)
        object.__setattr__(self, 'rewards', rewards)
        object.__setattr__(self, 'budget', budget)
        object.__setattr__(self, 'p_f', p_f)

    @classmethod
    def from_coordinates(
        cls,
        coordinates: np.ndarray | Sequence[Sequence[float]],
        rewards: np.ndarray | Sequence[float],
        start: int,
        goal: int,
        budget: float | np.ndarray | Sequence[float],
        p_f: float,
        cost_model: CostModel | None = None,
        name: str = '',
    ) -> Problem:
        """Build a problem on points in the plane with Euclidean edge lengths."""
        points = np.asarray(coordinates, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 2:
            raise ValueError(f'coordinates must have shape [N, 2], got {points.shape}')
        if not np.all(np.isfinite(points)):
            raise ValueError('coordinates must be finite')
        return cls(
            distances=euclidean_distances(points),
            rewards=np.asarray(rewards, dtype=np.float64),
            start=start,
            goal=goal,
            budget=np.asarray(budget, dtype=np.float64),
            p_f=p_f,
            cost_model=cost_model if cost_model is not None else ShiftedExponentialCost(),
            coordinates=points,
            name=name,
        )

    @property
    def symmetric(self) -> bool:
        """Whether every edge is as long both ways (checked once per matrix, tile by tile)."""
        facts = _known(self.distances)
        if 'symmetric' not in facts:
            d, n = self.distances, self.num_vertices
            # Square tiles against their mirror: cache-friendly (a pass over d.T is ~8x slower).
            facts['symmetric'] = all(
                np.array_equal(d[i:i + _TILE, j:j + _TILE], d[j:j + _TILE, i:i + _TILE].T)
                for i in range(0, n, _TILE) for j in range(i, n, _TILE))
        return facts['symmetric']

    def nearest(self, count: int) -> np.ndarray:
        """
        Return each vertex's ``count`` nearest other vertices: shape (N, K).

        Computed once per distance matrix (copies of the problem share it):
        ~36 ms at 10,000 vertices with coordinates, a pass over the matrix
        without (:meth:`nearest_cost` predicts it).
        """
        count = min(count, self.num_vertices - 1)
        facts = _known(self.distances)
        key = f'nearest {count}'
        if key not in facts:
            facts[key] = _nearest(self, count)
        return facts[key]

    def nearest_cost(self, count: int) -> float:
        """Return the seconds :meth:`nearest` is predicted to take (0 once known)."""
        if f'nearest {min(count, self.num_vertices - 1)}' in _known(self.distances):
            return 0.0
        n = self.num_vertices
        return 4e-6 * n if self.coordinates is not None and self.symmetric else 5e-9 * n * n

    @property
    def num_vertices(self) -> int:
        return self.distances.shape[0]

    def path_reward(self, path: Sequence[int]) -> float:
        """``R(P)``: rewards of every vertex of the path except the start."""
        return float(self.rewards[list(path[1:])].sum())

    def path_budget(self, path: Sequence[int]) -> np.ndarray:
        """Return the budget samples left for travel: the budget less the path's service."""
        return self.budget - float(self.service[list(path[1:])].sum())

    def path_distances(self, path: Sequence[int]) -> np.ndarray:
        """Lengths of the path's edges, in order."""
        nodes = np.asarray(path, dtype=np.int64)
        return self.distances[nodes[:-1], nodes[1:]]

    def check_path(self, path: Sequence[int]) -> None:
        """Raise ValueError unless ``path`` is a start-to-goal path without revisits."""
        nodes = [int(v) for v in path]
        if len(nodes) < 2:
            raise ValueError(f'a path needs at least start and goal, got {nodes}')
        if nodes[0] != self.start or nodes[-1] != self.goal:
            raise ValueError(f'path must run from {self.start} to {self.goal}, got {nodes}')
        if any(not 0 <= v < self.num_vertices for v in nodes):
            raise ValueError(f'path has vertex indices outside [0, {self.num_vertices - 1}]')
        # The goal may close a loop back to the start; nothing else may repeat.
        inner = nodes[:-1] if self.start == self.goal else nodes
        if len(set(inner)) != len(inner):
            raise ValueError(f'path revisits a vertex: {nodes}')


def _nearest(problem: Problem, count: int) -> np.ndarray:
    if problem.coordinates is not None and problem.symmetric:
        # Euclidean problems (the node's maps are geodesic: no coordinates shortcut there).
        _, found = scipy.spatial.cKDTree(problem.coordinates).query(problem.coordinates,
                                                                    count + 1)
        return found[:, 1:]
    found = np.empty((problem.num_vertices, count), dtype=np.int64)
    for first in range(0, problem.num_vertices, 512):  # rows a block at a time: no N^2 copy
        rows = np.array(problem.distances[first:first + 512])
        rows[np.arange(rows.shape[0]), np.arange(first, first + rows.shape[0])] = np.inf
        found[first:first + rows.shape[0]] = np.argpartition(rows, count - 1, axis=1)[:, :count]
    return found


def euclidean_distances(points: np.ndarray) -> np.ndarray:
    """Pairwise Euclidean distances ``[N, 2] -> [N, N]``, read-only (no N x N x 2 temporary)."""
    distances = scipy.spatial.distance.cdist(points, points)
    distances.setflags(write=False)
    # (a - b)^2 and (b - a)^2 are the same float: cdist's matrix is exactly symmetric.
    _known(distances)['symmetric'] = True
    return distances


def with_first_moved(distances: np.ndarray, points: np.ndarray) -> np.ndarray:
    """
    Return Euclidean ``distances`` of ``points`` after the first point moved (the robot).

    The other points must be the matrix's own: only the first row and column are
    recomputed (:func:`with_first_row`).
    """
    return with_first_row(distances, scipy.spatial.distance.cdist(points[:1], points)[0])


def with_first_row(distances: np.ndarray, row: np.ndarray) -> np.ndarray:
    """
    Return a read-only copy of ``distances`` whose first row and column are ``row``.

    What was known of the matrix (valid, symmetric) holds for the copy when the
    row is finite and non-negative: its N x N checks are not repeated.
    """
    moved = distances.copy()
    moved[0, :] = moved[:, 0] = row
    moved[0, 0] = 0.0
    moved.setflags(write=False)
    if np.all(np.isfinite(row)) and np.all(row >= 0.0):
        facts = _known(distances)
        _known(moved).update({key: facts[key] for key in ('valid', 'symmetric') if key in facts})
    return moved
