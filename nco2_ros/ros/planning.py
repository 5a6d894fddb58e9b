"""
One replan: a snapshot of the node's data becomes a Problem, a first and a refined plan.

Vertex 0 is the robot, then the unvisited (and, on a map, reachable) sites sorted
by ``(ns, id)``, the last vertex is the goal; both end vertices have reward 0.
Edge lengths are straight lines, or with ``distance_source: map`` the drivable
geodesics of the latest map (``nco2_ros.maps.cache``; fields of sites and goal cached).
The first plan is fast (one baseline walk, or the network's heatmap without active search); the
refined one searches until ``planning_time_limit`` after the trigger, and stops
early when newer data arrives.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
import threading
import time
from typing import Mapping, Sequence

import numpy as np
import torch

from nco2_ros.core.costs import CostModel, exact_failure
from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import FirstOf, MaxIterations, MaxRuntime, Progress
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.maps.geodesics import warm_up as warm_up_grid
from nco2_ros.maps.instance import map_instance, MapInstance
from nco2_ros.maps.occupancy import MapError, OccupancyMap
from nco2_ros.maps.polylines import densify
from nco2_ros.mission.closed_loop import (closed_loop, ClosedLoop, rollout_stderr,
                                          warm_up as warm_up_closed_loop)
from nco2_ros.mission.decide import Decision
from nco2_ros.mission.ledger import plan_transfer, RiskLedger
from nco2_ros.ros.inputs import Point, SiteKey
from nco2_ros.ros.outputs import ErrorCode
from nco2_ros.ros.params import Settings
from nco2_ros.solver.solve import DENSE_VERTICES, Result, solve, SolveParams, warm_up_problem

EMPTY_BUDGET = 1e-9  # meters: a Problem's budget must be > 0


@dataclass(frozen=True)
class PlanRequest:
    """Everything one replan needs, copied out of the node under its lock."""

    frame: str
    start: Point
    goal: Point
    sites: tuple[tuple[SiteKey, Point, float], ...]  # unvisited: key, position, reward
    energy: np.ndarray  # remaining-energy samples
    settings: Settings
    occupancy_map: OccupancyMap | None = None  # the latest map, when one arrived
    visited: frozenset[SiteKey] = frozenset()  # sites the robot has reached
    cost_model: CostModel | None = None  # learned predictive; None: the settings' model
    site_energy: float = 0.0  # meters' worth of energy a visit to a site spends
    rate: tuple[float, float] | None = None  # learned energy per meter: (mean, sd); None: not

    @property
    def budget(self) -> np.ndarray:
        """
        Travel budget samples in meters.

        An empty battery (energy 0) becomes a budget every move exceeds, so its
        plan is the least-risk way home with an ERROR status instead of none.
        """
        return np.maximum(self.energy / self.settings.energy_per_meter, EMPTY_BUDGET)

    def _service(self, vertices: int) -> np.ndarray:
        """Return each vertex's visit energy: the sites', none for the robot and the goal."""
        service = np.full(vertices, self.site_energy)
        service[[0, -1]] = 0.0
        return service

    def points(self) -> list[Point]:
        """Vertex positions: robot, sites, goal."""
        return [self.start, *(point for _, point, _ in self.sites), self.goal]

    def problem(self) -> Problem:
        """Build the SOPCC instance of :meth:`layout` (ValueError if the data form none)."""
        return self.layout().problem

    def layout(self, cache: GeodesicCache | None = None) -> Layout:
        """
        Build the SOPCC graph: straight lines, or drivable distances on the map.

        Raises PlanRefused when the data form no graph (no map yet, the map in
        another frame, a robot or depot that cannot be placed or joined), and
        ValueError when they form no valid problem.
        """
        settings = self.settings
        rewards = np.concatenate([[0.0], [reward for _, _, reward in self.sites], [0.0]])
        cost_model = self.cost_model or settings.cost_model
        goal = len(rewards) - 1
        if settings.distance_source == 'euclidean':
            points = np.asarray(self.points(), dtype=np.float64)[:, :2]
            # Distances that overflow become inf, which Problem refuses with a clear message.
            with np.errstate(over='ignore'):
                distances = (cache or GeodesicCache()).straight(points)
                problem = Problem(distances, rewards, 0, goal, self.budget, settings.p_f,
                                  cost_model, service=self._service(goal + 1))
            return Layout(self.sites, (), self.points(), problem)
        if self.occupancy_map is None:
            raise PlanRefused('distance_source is map but no map has been received yet',
                              ErrorCode.NO_MAP)
        if self.occupancy_map.frame_id != self.frame:
            raise PlanRefused(f'mixed frames: map in {self.occupancy_map.frame_id!r}, robot_pose '
                              f'in {self.frame!r} (no transforms are used)',
                              ErrorCode.MIXED_FRAMES)
        cache = cache if cache is not None else GeodesicCache()
        try:
            grid = cache.grid(self.occupancy_map, settings.grid)
            points = np.asarray(self.points(), dtype=np.float64)[:, :2]
            found = cache.geodesics(grid, points[0], points[1:])
            instance = map_instance(grid, points, rewards, 0, goal, self.budget, settings.p_f,
                                    cost_model, found, names=('robot', 'depot'))
        except MapError as error:
            raise PlanRefused(f'map: {error}', ErrorCode.INVALID_MAP) from None
        notes = tuple(f'{label} {joint.note}' for label, joint in (
            ('robot', found.joints[0]), ('depot', found.joints[-1])) if joint.note)
        positions = [(*found.joints[v].position, 0.0) for v in instance.vertices]
        site_of = {v: self.sites[v - 1][0] for v in range(1, goal)}
        moved = tuple((site_of[m.index], f'{m.distance:.2f} m') for m in instance.moved
                      if m.index in site_of)
        problem = dataclasses.replace(instance.problem,
                                      service=self._service(instance.problem.num_vertices))
        return Layout(tuple(self.sites[v - 1] for v in instance.vertices[1:-1]),
                      tuple(site_of[v] for v in instance.unreachable), positions,
                      problem, instance, notes,
                      {site_of[v]: reason for v, reason in instance.reasons.items()}, moved)


class PlanRefused(ValueError):
    """The data form no planning graph; the text says why, ``code`` for machines."""

    def __init__(self, reason: str, code: ErrorCode) -> None:
        super().__init__(reason)
        self.code = code


@dataclass(frozen=True, eq=False)
class Layout:
    """
    The graph of one plan: its vertices (robot, reachable sites, goal) and how to drive them.

    With a map, ``instance`` holds the drivable routes; sites the map makes
    unreachable are left out and listed in ``unreachable``.
    """

    sites: tuple[tuple[SiteKey, Point, float], ...]
    unreachable: tuple[SiteKey, ...]
    points: list[Point]  # vertex positions (drivable ones with a map)
    problem: Problem
    instance: MapInstance | None = None
    notes: tuple[str, ...] = ()  # e.g. a robot snapped out of an obstacle
    reasons: Mapping[SiteKey, str] = field(default_factory=dict)  # why each is unreachable
    moved: tuple[tuple[SiteKey, str], ...] = ()  # sites snapped out of obstacles: how far

    def path_keys(self, path: tuple[int, ...]) -> list[SiteKey]:
        """Return the site keys of a path's inner vertices, in visiting order."""
        return [self.sites[v - 1][0] for v in path[1:-1]]

    def path_length(self, path: tuple[int, ...]) -> float:
        """Length of the path on this graph (the route's length with a map)."""
        return float(self.problem.path_distances(path).sum())

    def stops(self, path: tuple[int, ...]) -> list[Point]:
        """Return the sites in visiting order, then the goal (not the robot's own position)."""
        return [self.points[v] for v in path[1:]]

    def distance_from(self, point: Point, vertex: int) -> float:
        """
        Return how far ``point`` is from a vertex on this graph (inf if it cannot get there).

        With a map, the point is joined to this layout's grid and looked up in the
        vertex's distance field, so a later map does not change the answer.
        """
        if self.instance is None:
            return math.dist(point[:2], self.points[vertex][:2])
        return self.instance.geodesics.distance_from(point[:2], self.instance.vertices[vertex])

    def route(self, path: tuple[int, ...], spacing: float = 0.5) -> list[Point]:
        """
        Return the poses to drive: the vertices, or with a map the drivable legs.

        Map routes keep every turn and get a pose at least every ``spacing`` meters.
        """
        if self.instance is None:
            return [self.points[v] for v in path]
        dense = densify(self.instance.route(path), spacing)
        return [(float(x), float(y), 0.0) for x, y in dense]


class MissionRisk:
    """
    The mission's risk allowance across replans (``risk_policy``: the ledger's policies).

    The arithmetic and when a new mission starts are the library's
    (``nco2_ros.mission.ledger.RiskLedger``, which the mission simulator runs too); this
    class measures the rest of the followed plan.  Between energy updates the
    robot may be anywhere on a leg, so the failure of the leg in progress is not
    credited back (which only makes the allowance smaller).

    The rest is accounted on the graph its plan was made on (the depot, map and
    sites of that plan), from where the robot is now: only energy spent and energy
    information move the allowance.  A changed depot, map or site set is not news
    about the energy; measured on the new graph, a depot glitched away and back,
    or a map briefly blocked, ratcheted the allowance up for good, and a deleted
    site shrank it for good.  The new plan still has to fit the allowance on the
    graph as it is now.  The rest of a plan decided under replanning
    (``risk_policy: closed_loop``) is measured under replanning too
    (``nco2_ros.mission.closed_loop``), on the same graph, and its table is kept
    (``rest_loop``) for what the rest fails with if it is kept; the rest of an
    open-loop plan (the certificate did not fit its time) open loop, cheaply: the
    allowance is a supermartingale only when a rest is measured as its plan was.

    Besides the ledger's rules (nothing followed yet, ``P_f`` changed, a
    recharge), a new mission starts when the robot is back at the depot with no
    sites left in its plan, after a sortie: it was away from the depot in this
    mission, and the depot is the one the followed plan led to.  A robot that
    never left and whose plan was emptied (its sites replaced, the depot moved
    onto it) goes on with the allowance it holds.  The allowance never exceeds
    ``max(max_plan_risk, P_f)`` (an estimate revised sharply down would otherwise
    let the robot follow a plan that is likely to fail); capping only lowers it,
    so the mission's bound still holds.
    """

    BACK_AT_DEPOT = 'back at the depot'  # why a new mission starts, besides the ledger's

    def __init__(self) -> None:
        self.ledger = RiskLedger()
        self.followed: tuple[SiteKey, ...] = ()  # the stops of the plan followed
        self.layout: Layout | None = None  # the graph the followed plan was made on
        self.paid_at: SiteKey | None = None  # the stop the ledger's transfer is paid at
        self.away = False  # the robot left the depot in this mission
        self.rest_loop: ClosedLoop | None = None  # its rest's table, at this decision

    def allowance(self, request: PlanRequest, layout: Layout,
                  rng: np.random.Generator | None = None) -> tuple[float, tuple | None]:
        """
        Return the allowance for this plan and the rest of the followed plan, if any.

        ``rng`` draws the closed loop's costs (default: from the seed), the stream
        the plan's certificate goes on with, as in the simulator.
        """
        self.rest_loop = None
        radius = request.settings.arrival_radius
        at_depot = math.dist(request.start[:2], request.goal[:2]) <= radius
        if self.returned(request.start, at_depot, radius):
            self.ledger.reset(self.BACK_AT_DEPOT)
        decision = self.decision(request)
        _, continuing = decision.bound(
            layout.problem, lambda: self.rest_failure(request, rng),
            arrived=self.paid_at is not None and self.paid_at in request.visited)
        if not continuing:
            self.away = False
        self.away = self.away or not at_depot
        return decision.allowance, self.followed_on(layout) if continuing else None

    def returned(self, start: Point, at_depot: bool, radius: float) -> bool:
        """Whether the robot is back from a sortie: at the depot its plan led to, none left."""
        if self.layout is None or self.followed or not (self.away and at_depot):
            return False
        return math.dist(start[:2], self.layout.points[-1][:2]) <= radius

    def decision(self, request: PlanRequest, allowance: float | None = None) -> Decision:
        """Return the mission decision of ``request`` (the simulator's, ``mission.decide``)."""
        settings = request.settings
        return Decision(self.ledger, settings.p_f, float(request.energy.mean()),
                        settings.risk_margin, settings.max_plan_risk,
                        settings.risk_policy == 'look_ahead', request.rate, allowance)

    def followed_on(self, layout: Layout) -> tuple[int, ...] | None:
        """Return the rest of the followed plan on ``layout``'s graph (None: nothing followed)."""
        if self.layout is None:
            return None
        vertex = {key: v for v, (key, _, _) in enumerate(layout.sites, start=1)}
        goal = layout.problem.num_vertices - 1
        return (0, *(vertex[key] for key in self.followed if key in vertex), goal)

    def rest_failure(self, request: PlanRequest, rng: np.random.Generator | None = None) -> float:
        """Return the failure of the followed rest on its own graph, from the robot, now."""
        followed = self.layout
        index = {key: v for v, (key, _, _) in enumerate(followed.sites, start=1)}
        goal = followed.problem.num_vertices - 1
        remaining = [key for key in self.followed if key not in request.visited]
        rest = [*(index[key] for key in remaining), goal]
        # The newest cost model: what was learned since is energy information too.
        cost_model = request.cost_model or request.settings.cost_model
        settings = request.settings
        if self.ledger.closed_loop:
            rng = rng if rng is not None else np.random.default_rng(settings.seed)
            # As the simulator: measured with costlier costs once the learned rate is doubted.
            problem = self.decision(request).doubted(self.rest_problem(request, rest, cost_model))
            self.rest_loop = closed_loop(problem, range(problem.num_vertices),
                                         RiskLedger.cap(settings.p_f, settings.max_plan_risk),
                                         rng)
            # As a rollout that reached this stop: the rule may drop sites here already.
            return self.rest_loop.failure(drop_now=True)
        legs = np.array([self.reach(request, rest[0]), *followed.problem.path_distances(rest)])
        service = float(followed.problem.service[rest].sum())
        return float(exact_failure(cost_model, legs, request.budget - service))

    def kept_rest_loop(self, problem: Problem, rest: Sequence[int]) -> ClosedLoop | None:
        """
        Return the rest's table if ``rest`` is the same route on ``problem``'s graph, else None.

        A changed depot, map or site moves what the rest drives now: kept, it fails
        with its exact failure on the graph as it is (and is then measured open loop).
        """
        loop = self.rest_loop
        if loop is None:
            return None
        rest = list(rest)
        distances = problem.distances[np.ix_(rest, rest)]
        same = (distances.shape == loop.problem.distances.shape
                and np.allclose(distances, loop.problem.distances)
                and np.array_equal(problem.rewards[rest[1:]], loop.problem.rewards[1:]))
        return loop if same else None

    def reach(self, request: PlanRequest, vertex: int) -> float:
        """Return how far the robot is from a vertex of the followed graph."""
        distance = self.layout.distance_from(request.start, vertex)
        if not math.isfinite(distance):
            # Off the followed graph (where its map had an obstacle): the straight line, the
            # shortest any map can give, so that this never raises the allowance.
            distance = math.dist(request.start[:2], self.layout.points[vertex][:2])
        return distance

    def rest_problem(self, request: PlanRequest, rest: Sequence[int],
                     cost_model: CostModel) -> Problem:
        """
        Return the followed rest as a problem of its own: the robot, then ``rest``'s vertices.

        The drop rule may skip from the robot to any later stop, so every stop's
        distance from the robot is needed, not only the first one's.
        """
        graph = self.layout.problem
        size = len(rest) + 1
        distances = np.zeros((size, size))
        distances[1:, 1:] = graph.distances[np.ix_(rest, rest)]
        distances[0, 1:] = distances[1:, 0] = [self.reach(request, v) for v in rest]
        rewards = np.concatenate([[0.0], graph.rewards[rest]])
        service = np.concatenate([[0.0], graph.service[rest]])
        return Problem(distances, rewards, 0, size - 1, request.budget, request.settings.p_f,
                       cost_model, name=graph.name, service=service)

    def follow(self, request: PlanRequest, layout: Layout, result: Result,
               allowance: float, closed_loop: bool = False) -> None:
        """
        Record the plan just published (``look_ahead``: and what its next stop is paid).

        ``closed_loop``: it was decided under replanning, and its failure is the
        closed loop's (or, where nothing fitted under replanning, the open loop's).
        """
        self.followed = tuple(layout.path_keys(result.path))
        self.layout = layout
        seed = request.settings.seed
        self.decision(request, allowance).follow(
            result.failure, lambda slack, cap: plan_transfer(
                layout.problem, result.path, slack, cap, torch.Generator().manual_seed(seed)),
            closed_loop)
        self.paid_at = self.followed[0] if self.ledger.transfer > 0.0 else None


def keep_rest(plan: Plan, problem: Problem, rest: tuple | None,
              rest_loop: ClosedLoop | None = None) -> Plan:
    """
    Return the followed plan's rest instead of ``plan`` when it fits and collects as much.

    ``rest_loop`` (``closed_loop``): the rest's table, whose failure (the rest
    taken as it is, the rule acting from its next stop) is what a kept rest fails
    with; without it, the rest's exact failure on ``problem``.
    """
    result = plan.result
    # The same path from the closed loop keeps the rest's failure, as the simulator's
    # decision does: the certificate's draws differ from the rest table's.
    if rest is None or (result.path == rest and rest_loop is None):
        return plan
    if rest_loop is None:
        def failure_of() -> float:
            return exact_failure(problem.cost_model, problem.path_distances(rest),
                                 problem.path_budget(rest))
    else:
        failure_of = rest_loop.failure
    _, failure, kept = Decision.choose(problem, result, rest, failure_of)
    if not kept:
        return plan
    method, stderr = ('exact', 0.0) if rest_loop is None else ('closed_loop',
                                                               rollout_stderr(failure))
    kept = dataclasses.replace(result, path=rest, reward=problem.path_reward(rest),
                               failure=failure, failure_method=method, failure_stderr=stderr,
                               meets_pf=True)
    return Plan(kept, plan.stage, plan.method, plan.fallback)


@dataclass(frozen=True)
class Plan:
    """A solver result and how it was obtained."""

    result: Result
    stage: str  # 'first' or 'refined'
    method: str  # the method that ran
    fallback: str  # why nco2 was replaced by baseline, or ''


@dataclass(frozen=True)
class WhenSet:
    """Stopping rule: stop once ``event`` is set (newer data is waiting)."""

    event: threading.Event

    def __call__(self, progress: Progress) -> bool:
        return self.event.is_set()


FIRST_PLAN_SHARE = 0.5  # of planning_time_limit: the first plan's, the rest refines


def plan_first(problem: Problem, settings: Settings, initial: tuple | None = None,
               seconds: float | None = None) -> Plan:
    """
    Return the fast plan: one baseline walk, or the heatmap without active search.

    Within half of ``planning_time_limit``, or ``seconds`` (when the limit is
    > 0): on a large graph the cost samples and the heatmap do not fit, and the
    first plan is the greedy insertion's (``nco2_ros.search.insertion``) or what a
    share of the samples gives.
    ``initial`` (the rest of the plan followed) is where the insertion starts:
    after a budget update it is repaired and extended in milliseconds.
    """
    # guided starts from nco2's walk: its first plan is nco2's, as fast.
    method = 'nco2' if settings.method == 'guided' else settings.method
    # No candidate graph: its walk would fit the share (0.4 s at 2,000 sites), and the first
    # plan is the fast one; beyond DENSE_VERTICES the dense phases do not fit, so it is the
    # insertion's (milliseconds from the plan followed), and the refined plan walks.
    params = dataclasses.replace(_params(settings, method, 0),
                                 dense_vertices=max(problem.num_vertices, DENSE_VERTICES))
    stop = MaxIterations(1)
    if settings.planning_time_limit > 0.0:
        limit = FIRST_PLAN_SHARE * settings.planning_time_limit if seconds is None else seconds
        stop = FirstOf(stop, MaxRuntime(max(limit, 0.0)))
    return _solve(problem, params, stop, settings, 'first', initial)


def plan_refined(
    problem: Problem, settings: Settings, seconds: float, interrupt: threading.Event,
    initial: tuple | None = None,
) -> Plan:
    """
    Search for ``seconds`` at most (and ``active_search_iterations``), or until interrupted.

    From ``initial`` (the first plan's path) when given: the search goes on from
    where the plans before it got to.
    """
    iterations = settings.active_search_iterations
    rules = [MaxRuntime(max(seconds, 0.0)), WhenSet(interrupt)]
    if settings.method in ('baseline', 'guided'):  # walks, local-search descents
        rules.append(MaxIterations(iterations))
    params = _params(settings, settings.method, iterations)
    return _solve(problem, params, FirstOf(*rules), settings, 'refined', initial)


def _params(settings: Settings, method: str, iterations: int) -> SolveParams:
    return SolveParams(
        method=method, num_rollouts=settings.num_rollouts, num_samples=settings.num_samples,
        active_search_iterations=iterations if method == 'nco2' else 0,
        model_path=settings.model_path or None)


def _solve(problem, params, stop, settings, stage, initial=None) -> Plan:
    if params.method in ('nco2', 'guided'):
        try:
            return Plan(solve(problem, params, stop, settings.seed, initial), stage,
                        params.method, '')
        except ValueError as error:
            # The only ValueError of a validated problem (and the node's own initial path) is
            # a missing or unreadable model.
            fallback = str(error)
        # Without the network, guided is iterated local search (stop already counts
        # its descents); nco2 becomes baseline walks.
        method = 'local' if params.method == 'guided' else 'baseline'
        replacement = SolveParams(method=method, num_rollouts=params.num_rollouts,
                                  num_samples=params.num_samples)
        if stage == 'refined' and method == 'baseline':
            stop = FirstOf(stop, MaxIterations(max(settings.active_search_iterations, 1)))
        return Plan(solve(problem, replacement, stop, settings.seed, initial), stage, method,
                    fallback)
    return Plan(solve(problem, params, stop, settings.seed, initial), stage, params.method, '')


def time_left(settings: Settings, since: float) -> float:
    """
    Return the search time left to the refined plan, ``planning_time_limit`` after ``since``.

    A solve returns within its limit + max(10 ms, 10 %) (``benchmarks/time_limits.py``):
    that much is kept in reserve.
    """
    remaining = settings.planning_time_limit - (time.monotonic() - since)
    return (remaining - 0.010) / 1.1


def warm_up(settings: Settings) -> Plan:
    """
    Plan the library's warm-up problem once, first and refined.

    The first solve of a process loads the compiled walk, the model and the
    autograd kernels of active search (and on a map the bounded search of
    large site sets, under ``closed_loop`` the compiled rollouts); doing it
    before any trigger keeps that out of the latency of the first real plans.
    """
    if settings.distance_source == 'map':
        warm_up_grid()
    if settings.risk_policy == 'closed_loop':
        warm_up_closed_loop()
    problem = warm_up_problem(settings.p_f)
    first = plan_first(problem, settings)
    if settings.refines:
        plan_refined(problem, settings, 0.0, threading.Event())
    return first
