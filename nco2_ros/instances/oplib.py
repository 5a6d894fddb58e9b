"""
Deterministic orienteering benchmarks as SOPCC problems: OPLib and Chao's TOP.

OPLib's ``.oplib`` files (Kobeaga, Merino, Lozano 2018) are TSPLIB graphs with
``TYPE : OP``, a ``COST_LIMIT``, a ``NODE_SCORE_SECTION`` and a ``DEPOT_SECTION``:
one route from the depot back to it, its length (TSPLIB's integer distances of
the ``EDGE_WEIGHT_TYPE``) at most the cost limit.  OPLib's route score counts
the depot's score; a path's reward in this package counts the vertices after the
start, and the depot (start and goal) carries no reward here, as every end:
:meth:`OplibInstance.route_score` gives the score as OPLib counts it.

Chao, Golden and Wasil's Team Orienteering files (``n N``, ``m M``, ``tmax T``,
then ``x y score`` per point) give ``m`` robots from the first point to the
last, each route at most ``tmax`` long (continuous Euclidean lengths).

Both are deterministic: their problems' cost model is :class:`DeterministicCost`
(``kappa`` 1) unless another is given, with which a path is feasible exactly when
its length is within the budget.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from nco2_ros.core.costs import CostModel, DeterministicCost
from nco2_ros.core.problem import euclidean_distances, Problem
from nco2_ros.instances.tsplib import (read_sections, tsplib_instance, tsplib_rounded,
                                       TsplibInstance)


@dataclass(frozen=True)
class OplibInstance:
    """An OPLib instance: a TSPLIB graph, a score per vertex, a cost limit and a depot."""

    graph: TsplibInstance
    scores: np.ndarray  # shape: (N,), the depot's included
    cost_limit: float
    depot: int  # 0-based

    @property
    def name(self) -> str:
        return self.graph.name

    @property
    def num_vertices(self) -> int:
        return self.graph.num_vertices

    def to_problem(self, p_f: float = 0.1, cost_model: CostModel | None = None,
                   integer: bool = True) -> Problem:
        """
        Return the SOPCC problem: start = goal = the depot, the cost limit the budget.

        ``integer`` (the default, OPLib's convention) measures edges with TSPLIB's
        integer distances; the depot's reward is 0 (see :meth:`route_score`).
        """
        rewards = self.scores.copy()
        rewards[self.depot] = 0.0
        return self.graph.to_problem(
            rewards, self.cost_limit, p_f, start=self.depot, goal=self.depot,
            cost_model=DeterministicCost() if cost_model is None else cost_model,
            integer=integer)

    def route_score(self, path: Sequence[int]) -> float:
        """Return the score of a route as OPLib counts it: every vertex on it, the depot too."""
        return float(self.scores[sorted({int(v) for v in path} | {self.depot})].sum())

    def route_cost(self, path: Sequence[int]) -> int:
        """Return a path's length in TSPLIB's integer distances (OPLib's ``ROUTE_COST``)."""
        nodes = np.asarray(path, dtype=np.int64)
        return int(self.graph.distances(integer=True)[nodes[:-1], nodes[1:]].sum())


@dataclass(frozen=True)
class OplibSolution:
    """An OPLib ``.sol`` file: the route (0-based, closed at the depot), score and cost."""

    name: str
    route: tuple[int, ...]
    score: float
    cost: float


def read_oplib(path: str | Path) -> OplibInstance:
    """Parse an OPLib ``.oplib`` file (``TYPE : OP``; coordinates or EXPLICIT weights)."""
    tsplib_file = read_sections(path)
    path, header = tsplib_file.path, tsplib_file.header
    kind = header.get('TYPE', '')
    if kind != 'OP':
        raise ValueError(f'{path}: TYPE is {kind or "(missing)"}, an OPLib file has TYPE : OP')
    graph = tsplib_instance(tsplib_file)
    n = graph.num_vertices
    if 'COST_LIMIT' not in header:
        raise ValueError(f'{path}: no COST_LIMIT')
    try:
        cost_limit = float(header['COST_LIMIT'])
    except ValueError:
        raise ValueError(f'{path}: COST_LIMIT must be a number, got '
                         f'{header["COST_LIMIT"]!r}') from None
    if not (math.isfinite(cost_limit) and cost_limit > 0.0):
        raise ValueError(f'{path}: COST_LIMIT must be finite and > 0, got {cost_limit:g}')
    rows = tsplib_file.sections.get('NODE_SCORE_SECTION')
    if not rows:
        raise ValueError(f'{path}: no NODE_SCORE_SECTION')
    scores = np.full(n, np.nan)
    for row in rows:
        if len(row) != 2 or row[0] != int(row[0]) or not 1 <= row[0] <= n:
            raise ValueError(f'{path}: NODE_SCORE_SECTION lines are "node score" with a node '
                             f'in 1..{n}, got {" ".join(f"{v:g}" for v in row)!r}')
        scores[int(row[0]) - 1] = row[1]
    if np.isnan(scores).any():
        missing = int(np.flatnonzero(np.isnan(scores))[0]) + 1
        raise ValueError(f'{path}: NODE_SCORE_SECTION has no score for node {missing}')
    if not (np.all(np.isfinite(scores)) and np.all(scores >= 0.0)):
        raise ValueError(f'{path}: scores must be finite and >= 0')
    depots = [int(v) for v in tsplib_file.numbers('DEPOT_SECTION') if v != -1]
    if len(depots) != 1 or not 1 <= depots[0] <= n:
        raise ValueError(f'{path}: DEPOT_SECTION must name one node in 1..{n} (then -1), '
                         f'got {depots}')
    return OplibInstance(graph, scores, cost_limit, depots[0] - 1)


def read_oplib_solution(path: str | Path) -> OplibSolution:
    """Parse an OPLib ``.sol`` file (``ROUTE_SCORE``, ``ROUTE_COST``, ``NODE_SEQUENCE``)."""
    tsplib_file = read_sections(path)
    header = tsplib_file.header
    sequence = [int(v) - 1 for v in tsplib_file.numbers('NODE_SEQUENCE_SECTION') if v != -1]
    if not sequence or 'ROUTE_SCORE' not in header:
        raise ValueError(f'{tsplib_file.path}: no NODE_SEQUENCE_SECTION or ROUTE_SCORE')
    route = tuple(sequence) if sequence[-1] == sequence[0] else tuple(sequence + sequence[:1])
    return OplibSolution(header.get('NAME', tsplib_file.path.stem), route,
                         float(header['ROUTE_SCORE']), float(header.get('ROUTE_COST', 'nan')))


@dataclass(frozen=True)
class TopInstance:
    """A Team Orienteering instance in Chao's format: points, scores, robots, ``tmax``."""

    name: str
    coordinates: np.ndarray  # shape: (N, 2); the first point the start, the last the goal
    scores: np.ndarray  # shape: (N,)
    robots: int
    tmax: float

    @property
    def num_vertices(self) -> int:
        return self.coordinates.shape[0]

    def distances(self, integer: bool = False) -> np.ndarray:
        """Euclidean lengths ``[N, N]``; ``integer``: TSPLIB's ``EUC_2D`` nint of them."""
        exact = euclidean_distances(self.coordinates)
        return tsplib_rounded(exact, 'EUC_2D') if integer else exact

    def to_problems(self, p_f: float = 0.1, cost_model: CostModel | None = None,
                    integer: bool = False) -> tuple[Problem, ...]:
        """
        Return one problem per robot: first point to last, budget ``tmax``, one graph.

        The two depots carry no reward (Chao's score them 0 anyway); every robot's
        problem shares the distance matrix (a fleet's ``Team`` checks it).
        """
        rewards = self.scores.copy()
        rewards[[0, -1]] = 0.0
        distances = self.distances(integer)
        model = DeterministicCost() if cost_model is None else cost_model
        problem = Problem(distances=distances, rewards=rewards, start=0,
                          goal=self.num_vertices - 1, budget=self.tmax, p_f=p_f,
                          cost_model=model, coordinates=self.coordinates, name=self.name)
        return (problem,) * self.robots


def read_top(path: str | Path) -> TopInstance:
    """Parse a Team Orienteering file of Chao's format (``n``, ``m``, ``tmax``, ``x y score``)."""
    path = Path(path)
    header: dict[str, float] = {}
    points: list[list[float]] = []
    for line_number, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if fields[0].lower() in ('n', 'm', 'tmax') and not points:
            try:
                header[fields[0].lower()] = float(fields[1])
            except (IndexError, ValueError):
                raise ValueError(f'{path}: line {line_number}: expected "{fields[0]} '
                                 f'NUMBER", got {line.strip()!r}') from None
            continue
        try:
            numbers = [float(field) for field in fields]
        except ValueError:
            raise ValueError(f'{path}: line {line_number}: a point is "x y score", got '
                             f'{line.strip()!r}') from None
        if len(numbers) != 3:
            raise ValueError(f'{path}: line {line_number}: a point is "x y score", got '
                             f'{len(numbers)} numbers')
        if not all(math.isfinite(v) for v in numbers) or numbers[2] < 0.0:
            raise ValueError(f'{path}: line {line_number}: coordinates and score must be '
                             'finite, the score >= 0')
        points.append(numbers)
    missing = [key for key in ('n', 'm', 'tmax') if key not in header]
    if missing:
        raise ValueError(f'{path}: a TOP file starts with "n N", "m M" and "tmax T" lines; '
                         f'missing {", ".join(missing)}')
    n, m, tmax = header['n'], header['m'], header['tmax']
    if n != len(points) or n < 2:
        raise ValueError(f'{path}: n is {n:g} but {len(points)} points are listed (at least 2)')
    if m != int(m) or m < 1:
        raise ValueError(f'{path}: m (the robots) must be an integer >= 1, got {m:g}')
    if not (math.isfinite(tmax) and tmax > 0.0):
        raise ValueError(f'{path}: tmax must be finite and > 0, got {tmax:g}')
    table = np.array(points, dtype=np.float64)
    name = path.name[:-4] if path.name.endswith('.txt') else path.stem
    return TopInstance(name, table[:, :2], table[:, 2], int(m), tmax)
