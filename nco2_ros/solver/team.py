"""
A fleet shares the field: K robots, one set of sites, each robot within its own ``P_f``.

A :class:`Team` is one :class:`~nco2_ros.core.problem.Problem` per robot on the same
vertices (distances, rewards, service): each robot has its own start, goal,
energy samples, ``P_f`` and cost model (or learned energy model).  Every vertex
that is no robot's start or goal is a site; a site is visited by at most one
robot, and no robot drives through another's depot.  :func:`solve_team` returns
one path per robot, each checked exactly against its robot's ``P_f``: planned
by :func:`nco2_ros.solver.solve.solve` on the robot's *sub-problem* (its start,
the sites it may visit and its goal, so a path never passes a site it does not
collect, nor one another robot visits), and for ``joint`` changed only where
the robot's exact check (``failure_probability``) admits the changed path.

Methods (``TeamParams.method``):

- ``sequential``: the robots one after another, each planned on the sites the
  robots before it left, each in its share of the time (the comparator);
- ``joint``: assigns and routes together.  The robots are first planned as
  ``sequential`` does in ``_SEQUENTIAL_SHARE`` of the time; the routes are then
  improved together by the Team Orienteering local search of
  :mod:`nco2_ros.solver.team_moves` (relocate sites between routes, exchange
  route ends, insert unvisited sites and trade visited ones for them, 2-opt
  and Or-opt, ruin and repair), every route changed kept only when its
  robot's exact check admits it.  The team's reward never falls below the
  sequential plan's it started from.  A plan or the search that an overrun
  before it leaves short of time gets at least ``_LEAST_SHARE`` of its share.

One robot: ``solve_team`` is ``solve`` on that robot's problem.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import time
from typing import Sequence

import numpy as np
import torch

from nco2_ros.core.choices import TEAM_METHODS
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability
from nco2_ros.solver import route_kernels
from nco2_ros.solver.solve import Result, solve, SolveParams
from nco2_ros.solver.team_moves import improve_routes
from nco2_ros.core.stop import Deadline, MaxRuntime, StoppingCriterion, time_limit

DEFAULT_SECONDS = 2.0  # a team solve without a time limit: this long
# joint: the share of the time the sequential plan it starts from gets; the rest improves it.
_SEQUENTIAL_SHARE = 0.1
# A robot's plan (sequential) and joint's team search get at least this share of their even
# split of the whole time, so that an overrun before them (a cold process's first solve,
# a one-robot solve past its limit) does not leave them nothing.
_LEAST_SHARE = 0.5


@dataclass(frozen=True, eq=False)
class Team:
    """K robots on one graph: ``robots[k]`` is robot ``k``'s problem; ``names`` label them."""

    robots: tuple[Problem, ...]
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        robots = tuple(self.robots)
        object.__setattr__(self, 'robots', robots)
        if not robots:
            raise ValueError('a team needs at least one robot')
        first = robots[0]
        for k, robot in enumerate(robots[1:], start=1):
            if robot.num_vertices != first.num_vertices:
                raise ValueError(f'robot {k} has {robot.num_vertices} vertices, robot 0 has '
                                 f'{first.num_vertices}: a team shares one graph')
            if not (robot.distances is first.distances
                    or np.array_equal(robot.distances, first.distances)):
                raise ValueError(f'robot {k}\'s distances differ from robot 0\'s: a team '
                                 'shares one graph')
            if not np.array_equal(robot.rewards, first.rewards):
                raise ValueError(f'robot {k}\'s rewards differ from robot 0\'s: a team '
                                 'shares one set of sites')
        names = tuple(self.names) or tuple(f'robot{k}' for k in range(len(robots)))
        if len(names) != len(robots) or len(set(names)) != len(names):
            raise ValueError(f'names must be {len(robots)} distinct labels, got {list(names)}')
        object.__setattr__(self, 'names', names)

    @property
    def size(self) -> int:
        return len(self.robots)

    @property
    def depots(self) -> frozenset[int]:
        """Every robot's start and goal: no one's site."""
        return frozenset(v for robot in self.robots for v in (robot.start, robot.goal))

    @property
    def sites(self) -> tuple[int, ...]:
        """Return the vertices a robot may visit for their reward."""
        depots = self.depots
        return tuple(v for v in range(self.robots[0].num_vertices) if v not in depots)

    def check_paths(self, paths: Sequence[Sequence[int]]) -> None:
        """Raise ValueError unless each path is its robot's and no site is on two paths."""
        if len(paths) != self.size:
            raise ValueError(f'a team of {self.size} needs {self.size} paths, got {len(paths)}')
        seen: dict[int, int] = {}
        depots = self.depots
        for k, (robot, path) in enumerate(zip(self.robots, paths)):
            robot.check_path(path)
            for v in path[1:-1]:
                if v in depots:
                    raise ValueError(f'{self.names[k]}\'s path passes depot {v}')
                if v in seen:
                    raise ValueError(f'site {v} is on the paths of {self.names[seen[v]]} and '
                                     f'{self.names[k]}')
                seen[v] = k


@dataclass(frozen=True)
class TeamParams:
    """How to plan a team; each robot's replans use ``robot`` (its method, samples)."""

    method: str = 'joint'
    robot: SolveParams = dataclasses.field(default_factory=SolveParams)

    def __post_init__(self) -> None:
        if self.method not in TEAM_METHODS:
            raise ValueError(f'method must be one of {", ".join(TEAM_METHODS)}, '
                             f'got {self.method!r}')


@dataclass(frozen=True)
class TeamResult:
    """One path per robot (global vertex indices) and each robot's exact failure."""

    paths: tuple[tuple[int, ...], ...]
    rewards: tuple[float, ...]
    failures: tuple[float, ...]
    meets_pf: tuple[bool, ...]
    runtime: float
    method: str
    moves: int = 0  # joint: ruin-and-repair rounds of the team search
    accepted: int = 0  # joint: rounds that found better routes

    @property
    def total_reward(self) -> float:
        return float(sum(self.rewards))


@dataclass(frozen=True)
class _Route:
    path: tuple[int, ...]
    reward: float
    failure: float
    meets_pf: bool


def solve_team(team: Team, params: TeamParams | None = None,
               stop: StoppingCriterion | None = None, seed: int = 0) -> TeamResult:
    """
    Plan every robot of ``team``; see the module docstring for the methods.

    ``stop`` gives the time (its time limit; default ``DEFAULT_SECONDS``); the
    same seed gives the same paths when the time does not cut a search (e.g.
    the robots' ``SolveParams`` use iteration counts and the limit is ample).
    """
    params = params or TeamParams()
    started = time.perf_counter()
    limit = time_limit(stop) if stop is not None else None
    seconds = DEFAULT_SECONDS if limit is None else limit
    deadline = Deadline(started + seconds)
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    if params.method == 'sequential' or team.size == 1:
        routes = _sequential(team, params.robot, range(team.size), deadline, generator)
        return _result(team, routes, started, params.method)
    routes = _sequential(team, params.robot, range(team.size),
                         Deadline(started + _SEQUENTIAL_SHARE * seconds), generator)
    # A route that breaks P_f gives the search no feasible start: the direct path instead.
    start = [route.path if route.meets_pf else (robot.start, robot.goal)
             for route, robot in zip(routes, team.robots)]
    # The search gets at least _LEAST_SHARE of its time when the plans before overran theirs.
    least = time.perf_counter() + _LEAST_SHARE * (1.0 - _SEQUENTIAL_SHARE) * seconds
    found = improve_routes(team, start, Deadline(max(deadline.at, least)), rng, generator,
                           params.robot.evaluation_samples)
    improved = [_checked(team, k, path, generator, params.robot.evaluation_samples)
                for k, path in enumerate(found.paths)]
    if _total(improved) > _total(routes) - 1e-9:
        routes = improved
    return _result(team, routes, started, params.method, found.iterations, found.improvements)


def warm_up_team() -> None:
    """
    Pay a process's one-time costs of the team search outside any timed solve.

    The route kernels compile on a fresh install's first team solve (several
    seconds) and load from numba's cache after.
    """
    route_kernels.warm_up()


def _result(team, routes, started, method, moves=0, accepted=0) -> TeamResult:
    team.check_paths([route.path for route in routes])
    return TeamResult(
        paths=tuple(route.path for route in routes),
        rewards=tuple(route.reward for route in routes),
        failures=tuple(route.failure for route in routes),
        meets_pf=tuple(route.meets_pf for route in routes),
        runtime=time.perf_counter() - started, method=method, moves=moves, accepted=accepted)


def robot_problem(team: Team, k: int, allowed: Sequence[int]) -> tuple[list[int], Problem]:
    """
    Return robot ``k``'s sub-problem on the sites ``allowed`` and its vertices' global indices.

    Vertex 0 is the robot's start, the last its goal (the start too, for a loop).
    """
    robot = team.robots[k]
    loop = robot.start == robot.goal
    vertices = [robot.start, *sorted(set(allowed)), *([] if loop else [robot.goal])]
    picked = np.asarray(vertices)
    coordinates = None if robot.coordinates is None else robot.coordinates[picked]
    service = None if robot.service is None else robot.service[picked]
    sub = dataclasses.replace(
        robot, distances=robot.distances[np.ix_(picked, picked)], rewards=robot.rewards[picked],
        start=0, goal=0 if loop else len(vertices) - 1, coordinates=coordinates,
        service=service)
    return vertices, sub


def _replan(team, k, allowed, params, seconds, generator) -> _Route:
    """Plan robot ``k`` on the ``allowed`` sites for ``seconds`` with ``params`` (its method)."""
    vertices, sub = robot_problem(team, k, allowed)
    result: Result = solve(sub, params, MaxRuntime(max(seconds, 1e-3)), seed=generator)
    return _Route(tuple(vertices[v] for v in result.path), sub.path_reward(result.path),
                  result.failure, result.failure <= sub.p_f)


def _checked(team, k, path, generator, evaluation_samples) -> _Route:
    """Return robot ``k``'s route on ``path`` with its exact failure."""
    robot = team.robots[k]
    failure = failure_probability(robot, path, generator, evaluation_samples).probability
    return _Route(tuple(path), robot.path_reward(path), failure, failure <= robot.p_f)


def _sequential(team, params, order, deadline, generator) -> list[_Route]:
    """
    Plan the robots in ``order``, each on the sites the ones before left.

    Each robot gets an even split of the time left, and at least ``_LEAST_SHARE``
    of an even split of the whole time (the team then overruns its time by as
    much as the robots before overran theirs, not by more).
    """
    order = list(order)
    routes: list[_Route | None] = [None] * team.size
    taken: set[int] = set()
    share = deadline.left() / len(order)
    for position, k in enumerate(order):
        seconds = max(deadline.left() / (len(order) - position), _LEAST_SHARE * share)
        allowed = [v for v in team.sites if v not in taken]
        routes[k] = _replan(team, k, allowed, params, seconds, generator)
        taken.update(routes[k].path[1:-1])
    return routes


def _total(routes) -> float:
    """Return the reward of the routes that meet their robot's ``P_f``."""
    return sum(route.reward for route in routes if route.meets_pf)
