"""
Fleet missions: K robots drive one field at once, each within its own chance constraint.

Each robot has its own world (true budget and edge costs, drawn as
:mod:`nco2_ros.mission` draws one robot's), its own budget estimate and its
own risk ledger (:class:`nco2_ros.policy.RiskLedger`: the mission's allowance
across its decisions).  The robots drive concurrently: the next to arrive
somewhere (least energy spent so far, energy standing in for time) moves
next.  On arrival a robot replans alone, as the node would, on the sites
nobody visited and no other robot's current plan holds (``claims``): a site
is visited at most once, and a robot that must cut its plan short hands the
sites it drops back to the others' next decisions.

Policies differ in the first plans only:

- ``independent``: the robots plan one after another with the claims of the
  ones before (the robots planned independently, sharing site claims);
- ``joint``: the first plans are :func:`nco2_ros.team.solve_team`'s, each
  robot's ``P_f`` its first allowance.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math
import numpy as np
import scipy.stats

from nco2_ros.mission import _decide, _Estimate, _World, MissionSettings
from nco2_ros.parallel import map_cases
from nco2_ros.policy import RiskLedger, with_allowance
from nco2_ros.stop import MaxRuntime
from nco2_ros.team import solve_team, Team, TeamParams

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
        failure_wilson_hi=tuple(
            float(scipy.stats.binomtest(int(count), missions).proportion_ci(method='wilson').high)
            for count in failures.sum(0)),
        reward_mean=float(np.mean([outcome.total_reward for outcome in outcomes])),
        sites_visited_twice=twice, outcomes=outcomes)


def fleet_case(case) -> FleetOutcome:
    """Run mission m of ``(team, policy, seed, settings, m)``: a case of ``map_cases``."""
    team, policy, seed, settings, mission = case
    return run_fleet_mission(team, policy, seed, mission, settings)


@dataclass
class _Robot:
    here: int
    visited: list[int]
    plan: list[int]
    ledger: RiskLedger
    spent: float = 0.0
    reward: float = 0.0
    failed: bool = False
    done: bool = False
    decisions: int = 0


def run_fleet_mission(team: Team, policy: str, seed: int, mission: int,
                      settings: FleetSettings) -> FleetOutcome:
    """Drive one fleet mission; see the module docstring."""
    robot_settings = settings.robot
    worlds = [_World(problem, seed, mission * team.size + k, robot_settings)
              for k, problem in enumerate(team.robots)]
    estimates = [_Estimate(problem, world, robot_settings)
                 for problem, world in zip(team.robots, worlds)]
    robots = [_Robot(p.start, [p.start], [], RiskLedger()) for p in team.robots]
    depots = team.depots

    def excluded(k: int) -> list[int]:
        """Return what robot k may not visit: every stop made, the others' plans, depots."""
        others = {v for j, robot in enumerate(robots) if j != k
                  for v in (*robot.visited, *robot.plan)}
        own = team.robots[k]
        return [*robots[k].visited, *(others | depots) - {own.start, own.goal}]

    def decide(k: int) -> None:
        robot, problem = robots[k], team.robots[k]
        budget = estimates[k].residual(robot.spent, robot.decisions, problem.cost_model)
        if budget is None:  # the estimate says nothing is left: the robot stops there
            robot.plan, robot.done = [], True
            return
        robot.plan, _ = _decide(problem, robot.here, excluded(k), robot.plan, budget,
                                robot.ledger, worlds[k].solver_seed + robot.decisions,
                                robot_settings, problem.cost_model, robot_settings.site_energy)
        robot.decisions += 1

    if policy == 'joint':
        _first_team_plans(team, robots, estimates, worlds, settings)
    else:
        for k in range(team.size):
            decide(k)
    while True:
        moving = [k for k, robot in enumerate(robots) if not robot.done and len(robot.plan) > 1]
        if not moving:
            break
        k = min(moving, key=lambda j: robots[j].spent)  # the next to arrive
        robot, problem = robots[k], team.robots[k]
        following = robot.plan[1]
        robot.spent += float(worlds[k].costs[robot.here, following])
        if robot.spent > worlds[k].budget:
            robot.failed = robot.done = True
            robot.plan = []  # its claims go back to the others
            continue
        robot.here = following
        robot.visited.append(following)
        robot.plan = robot.plan[1:]
        if following == problem.goal:
            robot.done = True
            robot.reward += float(problem.rewards[following])
            continue
        robot.reward += float(problem.rewards[following])
        decide(k)
    return FleetOutcome(failed=tuple(robot.failed for robot in robots),
                        rewards=tuple(robot.reward for robot in robots),
                        visited=tuple(tuple(robot.visited) for robot in robots),
                        decisions=sum(robot.decisions for robot in robots))


def _first_team_plans(team, robots, estimates, worlds, settings) -> None:
    """Plan every robot at once (solve_team), each within its first allowance."""
    robot_settings = settings.robot
    problems, allowances = [], []
    for k, problem in enumerate(team.robots):
        budget = estimates[k].residual(0.0, 0, problem.cost_model)
        energy = float(np.mean(budget))
        allowance, _ = robots[k].ledger.allowance(problem.p_f, energy, lambda: math.nan,
                                                  robot_settings.risk_margin,
                                                  robot_settings.max_allowance)
        allowances.append((allowance, energy))
        problems.append(with_allowance(dataclasses.replace(problem, budget=budget), allowance))
    result = solve_team(Team(tuple(problems), team.names),
                        TeamParams('joint', robot_settings.params),
                        MaxRuntime(settings.first_plan_seconds * team.size),
                        seed=worlds[0].solver_seed)
    for robot, problem, path, failure, (allowance, energy) in zip(
            robots, team.robots, result.paths, result.failures, allowances):
        robot.plan = list(path)
        robot.ledger.follow(allowance, failure, problem.p_f, energy)
        robot.decisions += 1
