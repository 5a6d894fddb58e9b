"""
A fleet shares the field: K robots, one set of sites, each robot within its own ``P_f``.

A :class:`Team` is one :class:`~nco2_ros.core.problem.Problem` per robot on the same
vertices (distances, rewards, service): each robot has its own start, goal,
energy samples, ``P_f`` and cost model (or learned energy model).  Every vertex
that is no robot's start or goal is a site; a site is visited by at most one
robot, and no robot drives through another's depot.  :func:`solve_team` returns
one path per robot, each checked exactly against its robot's ``P_f`` by
:func:`nco2_ros.solver.solve.solve`, on the robot's *sub-problem*: its start, the
sites it may visit and its goal (so a path never passes a site it does not
collect, nor one another robot visits).

Methods (``TeamParams.method``):

- ``sequential``: the robots one after another, each planned on the sites the
  robots before it left, the time split evenly (the comparator);
- ``joint``: assigns and routes together.  Which robot plans first decides
  most of the assignment: every order of up to 4 robots (8 of more) is
  screened by quick sequential plans (iterated local search), then the
  robots' own order and the best screened one are planned with the robots'
  method, in ``_ORDERS_SHARE`` of the time; the better one's routes are then
  improved by a large-neighbourhood search: a move takes a stretch of one
  robot's sites away, lets another insert with them offered, then the first
  from what is left, kept when the two together collect more, each within
  its ``P_f``; at the end each robot's route is polished by iterated local
  search on the sites no other robot visits.  The team's reward never falls
  below the better order's.

One robot: ``solve_team`` is ``solve`` on that robot's problem.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import itertools
import math
import time
from typing import Sequence

import numpy as np
import torch

from nco2_ros.core.choices import TEAM_METHODS
from nco2_ros.search.insertion import greedy_insertion
from nco2_ros.search.local_search import local_search, LocalSearchParams
from nco2_ros.core.problem import Problem
from nco2_ros.solver.solve import Result, solve, SolveParams
from nco2_ros.core.stop import Deadline, MaxRuntime, StoppingCriterion, time_limit

DEFAULT_SECONDS = 2.0  # a team solve without a time limit: this long
# joint: the share of the time spent on the two orders' plans; the rest improves the better.
_ORDERS_SHARE = 0.7
_SCREEN_SHARE = 0.25  # of the orders' time: screening every order quickly
_ORDERS = 24  # every order of up to 4 robots is screened
_FEW_ORDERS = 8  # the orders screened of more robots
# A move's replans get this many seconds each at least: shorter ones only repeat the start.
_MIN_REPLAN = 0.02
# Of a replan from a route: its insertion's share, local search the rest.
_REPLAN_INSERTION_SHARE = 0.3
_POLISH_SHARE = 0.4  # joint: of the improvement's time, the final local search's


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
    moves: int = 0  # joint: exchanges tried
    accepted: int = 0  # joint: exchanges kept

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
    routes = _best_order(team, params.robot, Deadline(started + _ORDERS_SHARE * seconds), rng,
                         generator)
    moves, accepted = _improve(team, params.robot, routes, deadline, rng, generator)
    return _result(team, routes, started, params.method, moves, accepted)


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


def _replan(team, k, allowed, params, seconds, generator, initial=None,
            polish=True) -> _Route:
    """
    Plan robot ``k`` on ``allowed`` sites for ``seconds``.

    From scratch with ``params`` (the robot's method), or from ``initial`` (a
    global path on allowed sites): the insertion extends or repairs it, then
    (``polish``) iterated local search goes on from there (a method's own
    start would forget the route being improved).
    """
    vertices, sub = robot_problem(team, k, allowed)
    if initial is None:
        result: Result = solve(sub, params, MaxRuntime(max(seconds, 1e-3)), seed=generator)
        path, failure = result.path, result.failure
    else:
        index = {v: i for i, v in enumerate(vertices)}
        deadline = Deadline(time.perf_counter() + seconds)
        inserting = Deadline(time.perf_counter() + _REPLAN_INSERTION_SHARE * seconds)
        extended, estimate = greedy_insertion(sub, generator, params.evaluation_samples,
                                              inserting if polish else deadline,
                                              [index[v] for v in initial])
        if not polish:
            return _Route(tuple(vertices[v] for v in extended), sub.path_reward(extended),
                          estimate.probability, estimate.probability <= sub.p_f)
        found = local_search(sub, LocalSearchParams(evaluation_samples=params.evaluation_samples),
                             MaxRuntime(seconds), generator, initial=extended, deadline=deadline)
        path, failure = found.path, found.failure.probability
    return _Route(tuple(vertices[v] for v in path), sub.path_reward(path), failure,
                  failure <= sub.p_f)


def _sequential(team, params, order, deadline, generator) -> list[_Route]:
    """Plan the robots in ``order``, each on the sites the ones before left; time split evenly."""
    order = list(order)
    routes: list[_Route | None] = [None] * team.size
    taken: set[int] = set()
    for position, k in enumerate(order):
        seconds = deadline.left() / (len(order) - position)
        allowed = [v for v in team.sites if v not in taken]
        routes[k] = _replan(team, k, allowed, params, seconds, generator)
        taken.update(routes[k].path[1:-1])
    return routes


def _orders(team, rng) -> list[tuple[int, ...]]:
    """
    Return every order of the robots, or ``_FEW_ORDERS`` of many robots.

    Of many: theirs, by energy (most first, and least first), then random ones;
    fewer orders get more time each, which the screen's quick plans need.
    """
    if math.factorial(team.size) <= _ORDERS:
        return list(itertools.permutations(range(team.size)))
    energy = [float(np.mean(robot.budget)) for robot in team.robots]
    most = tuple(sorted(range(team.size), key=lambda k: -energy[k]))
    orders = list(dict.fromkeys([tuple(range(team.size)), most, most[::-1]]))
    while len(orders) < _FEW_ORDERS:
        order = tuple(int(k) for k in rng.permutation(team.size))
        if order not in orders:
            orders.append(order)
    return orders


def _best_order(team, params, deadline, rng, generator) -> list[_Route]:
    """
    Plan sequentially in the robots' own order and in the best order screened; return the better.

    The screen plans every order (``_orders``) quickly by iterated local search in
    ``_SCREEN_SHARE`` of the time; the two orders are then planned with ``params``.
    """
    quick = dataclasses.replace(params, method='local')
    candidates = _orders(team, rng)
    screen = Deadline(time.perf_counter() + _SCREEN_SHARE * deadline.left())
    scores = []
    for position, order in enumerate(candidates):
        share = Deadline(time.perf_counter() + screen.left() / (len(candidates) - position))
        scores.append(_total(_sequential(team, quick, order, share, generator)))
    screened = candidates[int(np.argmax(scores))]
    orders = [tuple(range(team.size))] + ([screened] if screened != candidates[0] else [])
    best: list[_Route] | None = None
    for position, order in enumerate(orders):
        share = Deadline(time.perf_counter() + deadline.left() / (len(orders) - position))
        routes = _sequential(team, params, order, share, generator)
        if best is None or _total(routes) > _total(best) + 1e-9:
            best = routes
    return best


def _total(routes) -> float:
    """Return the reward of the routes that meet their robot's ``P_f``."""
    return sum(route.reward for route in routes if route.meets_pf)


def _improve(team, params, routes, deadline, rng, generator) -> tuple[int, int]:
    """
    Exchange stretches of sites between robots, then polish each route; routes are updated.

    A move is judged by insertion alone (milliseconds: hundreds of moves a
    second); the last ``_POLISH_SHARE`` of the time runs iterated local search
    on each robot's route, on the sites no other robot visits.
    """
    moves = accepted = 0
    polish = Deadline(time.perf_counter() + (1.0 - _POLISH_SHARE) * deadline.left())
    while not polish.passed():
        givers = [k for k, route in enumerate(routes) if len(route.path) > 2]
        if not givers:
            break
        giver = int(rng.choice(givers))
        taker = int(rng.choice([k for k in range(team.size) if k != giver]))
        inner = list(routes[giver].path[1:-1])
        length = int(rng.integers(1, max(1, len(inner) // 3) + 1))
        first = int(rng.integers(0, len(inner) - length + 1))
        kept_path = (routes[giver].path[0], *inner[:first], *inner[first + length:],
                     routes[giver].path[-1])
        seconds = max(_MIN_REPLAN, min(0.05, 0.02 * polish.left()))
        others = _visited(routes, skip=(giver, taker))
        offered = [v for v in team.sites if v not in others and v not in kept_path]
        taken = _replan(team, taker, offered, params, seconds, generator, routes[taker].path,
                        polish=False)
        left = [v for v in team.sites if v not in others and v not in taken.path]
        given = _replan(team, giver, left, params, seconds, generator, kept_path, polish=False)
        moves += 1
        before = routes[giver].reward + routes[taker].reward
        if (taken.meets_pf and given.meets_pf and taken.reward + given.reward > before + 1e-9):
            routes[giver], routes[taker] = given, taken
            accepted += 1
    for k in range(team.size):
        seconds = max(_MIN_REPLAN, deadline.left() / (team.size - k))
        offered = [v for v in team.sites if v not in _visited(routes, skip=(k,))]
        again = _replan(team, k, offered, params, seconds, generator, routes[k].path)
        if again.meets_pf and again.reward > routes[k].reward + 1e-9:
            routes[k] = again
    return moves, accepted


def _visited(routes, skip=()) -> set[int]:
    """Return the sites on the routes of robots not in ``skip``."""
    return {v for k, route in enumerate(routes) if k not in skip for v in route.path[1:-1]}
