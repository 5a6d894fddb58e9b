"""
Fleet missions: K robots drive one field at once, each within its own chance constraint.

Each robot drives as one robot's mission does (:class:`nco2_ros.mission.robot.RobotRun`,
one implementation): its own world (true budget and edge costs, drawn as
:mod:`nco2_ros.mission.simulate` draws one robot's, also from a cost model other than the
planner's), its own budget estimate or battery gauge, its own learned energy
model and its own risk ledger (:class:`nco2_ros.mission.ledger.RiskLedger`: the
mission's allowance across its decisions).  The robots drive concurrently: the
next to arrive somewhere (least energy spent so far, energy standing in for
time) moves next.  On arrival a robot replans alone, as the node would, on the
sites nobody visited and no other robot's current plan holds (``claims``): a
site is visited at most once, and a robot that must cut its plan short hands
the sites it drops back to the others' next decisions.  A fleet of one robot is
the one-robot mission under the node's default policy (``DEFAULT_POLICY``).

Policies differ in the first plans only:

- ``independent``: the robots plan one after another with the claims of the
  ones before (the robots planned independently, sharing site claims);
- ``joint``: the first plans are :func:`nco2_ros.solver.team.solve_team`'s, each
  robot's ``P_f`` its first allowance.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Callable, Sequence

import numpy as np

from nco2_ros.core.problem import EMPTY_BUDGET
from nco2_ros.core.stop import MaxRuntime
from nco2_ros.mission.ledger import with_allowance
from nco2_ros.mission.parallel import map_cases
from nco2_ros.mission.robot import RobotRun
from nco2_ros.mission.settings import DEFAULT_POLICY, MissionSettings
from nco2_ros.mission.simulate import wilson_interval
from nco2_ros.mission.world import World
from nco2_ros.solver.team import solve_team, Team, TeamParams

FLEET_POLICIES = ('independent', 'joint')
FIRST_PLAN_SECONDS = 0.5  # joint: the first team plan's time per robot


@dataclass(frozen=True)
class FleetSettings:
    """How fleet missions are planned: each decision as a one-robot mission's."""

    robot: MissionSettings = field(default_factory=MissionSettings)
    first_plan_seconds: float = FIRST_PLAN_SECONDS


@dataclass(frozen=True)
class FleetOutcome:
    """One fleet mission: per robot, whether it ran out of energy, its reward, its stops."""

    failed: tuple[bool, ...]
    rewards: tuple[float, ...]
    visited: tuple[tuple[int, ...], ...]
    decisions: int

    @property
    def total_reward(self) -> float:
        return float(sum(self.rewards))


@dataclass(frozen=True)
class FleetSummary:
    """Missions of one policy: each robot's failure rate and the fleet's reward."""

    policy: str
    missions: int
    failure_rates: tuple[float, ...]
    failure_wilson_hi: tuple[float, ...]
    reward_mean: float
    sites_visited_twice: int
    outcomes: tuple[FleetOutcome, ...]


def simulate_fleet(team: Team, policy: str, missions: int, seed: int = 0,
                   settings: FleetSettings | None = None, workers: int = 1,
                   ray_address: str | None = None) -> FleetSummary:
    """Run ``missions`` fleet missions of ``policy``; mission m is the same worlds."""
    settings = settings or FleetSettings()
    if policy not in FLEET_POLICIES:
        raise ValueError(f'policy must be one of {", ".join(FLEET_POLICIES)}, got {policy!r}')
    if missions < 1:
        raise ValueError(f'missions must be >= 1, got {missions}')
    outcomes = tuple(map_cases(fleet_case, [(team, policy, seed, settings, m)
                                            for m in range(missions)], workers, ray_address))
    failures = np.array([outcome.failed for outcome in outcomes])  # shape: (missions, K)
    twice = 0
    for outcome in outcomes:
        stops = [v for visited in outcome.visited for v in visited if v in set(team.sites)]
        twice += len(stops) - len(set(stops))
    return FleetSummary(
        policy=policy, missions=missions,
        failure_rates=tuple(float(rate) for rate in failures.mean(0)),
        failure_wilson_hi=tuple(wilson_interval(count, missions)[1] for count in failures.sum(0)),
        reward_mean=float(np.mean([outcome.total_reward for outcome in outcomes])),
        sites_visited_twice=twice, outcomes=outcomes)


def fleet_case(case) -> FleetOutcome:
    """Run mission m of ``(team, policy, seed, settings, m)``: a case of ``map_cases``."""
    team, policy, seed, settings, mission = case
    return run_fleet_mission(team, policy, seed, mission, settings)


def run_fleet_mission(team: Team, policy: str, seed: int, mission: int,
                      settings: FleetSettings) -> FleetOutcome:
    """Drive one fleet mission; see the module docstring."""
    robot_settings = settings.robot
    depots = team.depots
    runs: list[RobotRun] = []

    def blocked(k: int) -> Callable[[], list[int]]:
        own = team.robots[k]

        def others() -> list[int]:
            """Return every other robot's stops and plan, and the depots not robot k's."""
            taken = {v for j, run in enumerate(runs) if j != k
                     for v in (*run.visited, *run.plan)}
            return sorted((taken | depots) - {own.start, own.goal})
        return others

    for k, problem in enumerate(team.robots):
        world = World(problem, seed, mission * team.size + k, robot_settings)
        runs.append(RobotRun(problem, DEFAULT_POLICY, world, robot_settings, blocked(k)))
    if policy == 'joint':
        _first_team_plans(team, runs, settings)
    else:
        for run in runs:
            run.decide_if_due()
    while True:
        moving = [run for run in runs if not run.done]
        if not moving:
            break
        run = min(moving, key=lambda each: each.spent)  # the next to arrive somewhere
        run.drive()
        run.decide_if_due()
    return FleetOutcome(failed=tuple(run.failed for run in runs),
                        rewards=tuple(run.reward for run in runs),
                        visited=tuple(tuple(run.visited) for run in runs),
                        decisions=sum(run.decisions for run in runs))


def _first_team_plans(team: Team, runs: Sequence[RobotRun], settings: FleetSettings) -> None:
    """Plan every robot at once (solve_team), each on what it sees, within its first allowance."""
    robot_settings = settings.robot
    problems, allowances, stopped = [], [], []
    for run, problem in zip(runs, team.robots):
        cost_model = run.cost_model()
        budget = run.budget(cost_model)
        stopped.append(budget is None)
        if budget is None:  # the estimator says nothing is left: planned, then not driven
            budget = np.full(1, EMPTY_BUDGET)
        energy = float(np.mean(budget))
        allowance, _ = run.ledger.allowance(problem.p_f, energy, lambda: math.nan,
                                            robot_settings.risk.risk_margin,
                                            robot_settings.risk.max_plan_risk)
        allowances.append((allowance, energy))
        service = np.where(np.isin(np.arange(problem.num_vertices), team.sites),
                           run.visit_energy, 0.0)
        problems.append(with_allowance(dataclasses.replace(
            problem, budget=budget, cost_model=cost_model, service=service), allowance))
    result = solve_team(Team(tuple(problems), team.names),
                        TeamParams('joint', robot_settings.params),
                        MaxRuntime(settings.first_plan_seconds * team.size),
                        seed=runs[0].world.solver_seed)
    for run, path, failure, (allowance, energy), stop in zip(
            runs, result.paths, result.failures, allowances, stopped):
        run.adopt([] if stop else path, failure, allowance, energy)
