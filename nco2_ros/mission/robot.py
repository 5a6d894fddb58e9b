"""One robot's mission, a leg at a time: it decides, drives, arrives and learns."""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Callable, Sequence

import numpy as np

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import Problem
from nco2_ros.energy.fusion import rate_moments
from nco2_ros.energy.legs import learn, Leg, Stay
from nco2_ros.mission.decide import decide
from nco2_ros.mission.ledger import RiskLedger
from nco2_ros.mission.settings import LEDGER_POLICIES, MissionSettings, parse_policy
from nco2_ros.mission.world import Estimate, Gauge, World


@dataclass(frozen=True)
class MissionOutcome:
    """One mission under one policy."""

    failed: bool
    reward: float  # collected before the end (a failed mission keeps what it collected)
    spent: float
    budget: float  # the true budget
    decisions: int
    visited: tuple[int, ...]
    first_failure: float  # the first plan's failure probability
    decision_time: float = field(compare=False)  # seconds, summed (a clock, not an outcome)
    decision_times: tuple[float, ...] = field(compare=False, default=())  # each planned one's
    # Where the mission's risk allowance went (risk-budget, look-ahead): what the cap cut,
    # summed over its decisions, and the slack left at the goal (None: failed or no ledger).
    risk_cut: float = 0.0
    risk_left: float | None = None


class RobotRun:
    """
    One robot's mission, a leg at a time: it decides, drives, arrives and learns.

    ``blocked`` returns the vertices a decision leaves out besides the robot's own
    stops (a fleet's: the other robots' stops, plans and depots).  A mission ends
    (``done``) at the goal, when the robot runs out of energy (``failed``), or when
    no plan leads on: the robot stops where it is.  A robot that is done plans
    nothing (``plan`` empty), so a fleet's other robots may take its sites.
    """

    def __init__(self, problem: Problem, policy: str, world: World, settings: MissionSettings,
                 blocked: Callable[[], Sequence[int]] = tuple) -> None:
        self.kind, self.every = parse_policy(policy)
        self.problem, self.world, self.settings, self.blocked = problem, world, settings, blocked
        self.here, self.spent, self.reward = problem.start, 0.0, 0.0
        self.visited = [problem.start]
        self.decisions, self.decision_time = 0, 0.0
        self.decision_times: list[float] = []
        self.plan: list[int] = []  # the rest of the followed plan, from ``here`` to the goal
        self.ledger = RiskLedger() if self.kind in LEDGER_POLICIES else None
        self.risk_cut = 0.0
        self._counted = None  # the ledger's account risk_cut last counted
        self.first_failure = math.nan
        self.legs_driven = 0
        self.failed = self.done = False
        self._adopted = False  # the plan came from outside (a fleet's): followed before a replan
        self.estimate = Estimate(problem, world, settings)
        self.learner = settings.energy_model(problem)
        self.gauge = Gauge(problem, world, settings) if settings.gauge.every > 0.0 else None
        # As the node: a replan on every reading, also while the robot drives a leg.
        self.on_the_way = self.gauge is not None and self.kind != 'plan-once' and self.every == 1

    @property
    def visit_energy(self) -> float:
        """Return the energy a visit to a site is expected to spend (learned, or configured)."""
        if self.learner is None:
            return self.settings.learning.site_energy
        return self.learner.site_energy_mean

    def learned_rate(self) -> tuple[float, float] | None:
        """Return the learned energy rate's ``(mean, sd)``, or None without learning."""
        return None if self.learner is None else (self.learner.rate_mean, self.learner.rate_sd)

    def visit_moments(self) -> tuple[float, float]:
        """Return the mean and variance of the visit where the robot is (none at the start)."""
        if self.legs_driven == 0:
            return 0.0, 0.0
        if self.learner is None:
            return self.settings.learning.site_energy, 0.0
        return self.learner.site_energy_mean, self.learner.site_energy_sd ** 2

    def cost_model(self) -> CostModel:
        """Return the cost model the robot plans with now (its learned one, if it learns)."""
        return self.problem.cost_model if self.learner is None else self.learner.cost_model()

    def budget(self, cost_model: CostModel) -> np.ndarray | None:
        """Return the budget samples the robot sees now, or None when nothing is left."""
        if self.gauge is not None:
            return self.gauge.budget()
        return self.estimate.residual(self.spent, self.decisions, cost_model)

    def decide_if_due(self) -> None:
        """Plan the rest of the mission if the policy says so now; done if no plan leads on."""
        if self.done:
            return
        if self._adopted:
            self._adopted = False
        elif not self.plan or (self.kind != 'plan-once' and self.legs_driven % self.every == 0):
            cost_model = self.cost_model()
            budget = self.budget(cost_model)
            if budget is None:  # the estimator says nothing is left: the robot stops there
                self._stop()
                return
            self._decide(budget, cost_model)
        if len(self.plan) < 2:
            self._stop()

    def adopt(self, plan: Sequence[int], failure: float, allowance: float,
              energy: float) -> None:
        """Follow ``plan`` made elsewhere within ``allowance`` (risk-budget), as a decision."""
        self.plan = list(plan)
        if self.ledger is not None:
            self.ledger.follow(allowance, failure, self.problem.p_f, energy)
        self._count_decision(failure, 0.0)
        self._adopted = True
        if len(self.plan) < 2:
            self._stop()

    def drive(self) -> None:
        """Drive the plan's next leg and arrive (or run out of energy on the way)."""
        problem, world, settings, gauge = self.problem, self.world, self.settings, self.gauge
        following = self.plan[1]
        leg_cost = float(world.costs[self.here, following])
        length = float(problem.distances[self.here, following])
        self.estimate.legs.append(length)
        if gauge is not None:
            for left in gauge.drive(length, leg_cost, self.spent,
                                    rate_moments(self.cost_model()), self.visit_moments()):
                budget = gauge.budget()
                if self.on_the_way and following != problem.goal and budget is not None:
                    self._decide(budget, self.cost_model(), (following, left))
            if self.learner is not None and gauge.stay is not None:
                learn(self.learner, gauge.stay)
        self.spent += leg_cost
        if self.spent > world.budget:
            self._fail()
            return
        observed = Leg(length, leg_cost)
        if gauge is not None:
            observed = gauge.arrive(self.spent, following != problem.goal)
        observations = [observed]
        self.here = following
        self.plan = self.plan[1:]
        self.legs_driven += 1
        self.visited.append(following)
        self.reward += float(problem.rewards[following])  # R(P) counts every vertex but the start
        if following != problem.goal:
            self.spent += settings.world.site_energy  # sampling: collected, then paid
            if self.spent > world.budget:
                self._fail()
                return
            if gauge is None:  # with a gauge, its next reading on the way closes the stay
                observations.append(Stay(settings.world.site_energy, 0.0))
        if self.learner is not None:
            for each in observations:
                learn(self.learner, each)  # a jump the likelihood cannot explain: skipped
        if following == problem.goal:
            self.done = True

    def outcome(self) -> MissionOutcome:
        left = None
        if self.ledger is not None and self.done and not self.failed:
            left = self.ledger.slack
        return MissionOutcome(self.failed, self.reward, self.spent, self.world.budget,
                              self.decisions, tuple(self.visited), self.first_failure,
                              self.decision_time, tuple(self.decision_times), self.risk_cut,
                              left)

    def _decide(self, budget, cost_model, approach=None) -> None:
        tick = time.perf_counter()
        self.plan, failure = decide(
            self.problem, self.settings, here=self.here, visited=[*self.visited, *self.blocked()],
            plan=self.plan, budget=budget, ledger=self.ledger,
            seed=self.world.solver_seed + self.decisions, cost_model=cost_model,
            visit=self.visit_energy, approach=approach, look_ahead=self.kind == 'look-ahead',
            closed_loop=self.kind == 'closed-loop',
            rate=self.learned_rate())
        seconds = time.perf_counter() - tick
        self.decision_times.append(seconds)
        account = None if self.ledger is None else self.ledger.account
        if account is not None and account is not self._counted and account.continued:
            self.risk_cut += max(account.uncapped - account.cap, 0.0)
        self._counted = account
        self._count_decision(failure, seconds)

    def _count_decision(self, failure: float, seconds: float) -> None:
        if self.decisions == 0:
            self.first_failure = failure
        self.decisions += 1
        self.decision_time += seconds

    def _stop(self) -> None:
        self.plan, self.done = [], True

    def _fail(self) -> None:
        self.failed = True
        self._stop()
