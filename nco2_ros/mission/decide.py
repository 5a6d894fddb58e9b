"""
The mission decision: what the robot does next, given where it is and what it knows.

One decision is: the allowance (``nco2_ros.mission.ledger.RiskLedger``), a plan
within it, keeping the rest of the plan followed unless the new one collects
more (``keeps_rest``), what a look-ahead pays the next stop, and following the
chosen plan.  The simulator, the fleet simulator and the node decide through
the functions of this module and of the ledger.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable, Sequence

import numpy as np
import torch

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import EMPTY_BUDGET, Problem
from nco2_ros.core.risk import failure_probability
from nco2_ros.mission.closed_loop import certified, closed_loop, ClosedLoop, rollout_stderr
from nco2_ros.mission.ledger import (keeps_rest, plan_transfer, RiskLedger, stop_transfer,
                                     with_allowance)
from nco2_ros.mission.settings import MissionSettings
from nco2_ros.solver.solve import Result, solve

# Once the learned rate is not trusted, the closed loop measures plans with every cost this
# many learned sds above the learned mean: the learner lags a robot costlier than its prior.
DOUBT_SDS = 3.0


class Decision:
    """
    One mission decision under the ledger, in the order node and simulator take it.

    ``bound`` gives the allowance (the ledger's, or ``P_f`` without one:
    ``risk_policy: replan``) and the problem within it; ``choose`` keeps the rest of
    the plan followed unless the new plan collects more within the allowance;
    ``follow`` records the chosen plan, with what a look-ahead pays its next stop.
    The node calls ``follow`` again for a refined plan of the same decision.
    """

    def __init__(self, ledger: RiskLedger | None, p_f: float, energy: float, risk_margin: float,
                 max_plan_risk: float, look_ahead: bool = False,
                 rate: tuple[float, float] | None = None,
                 allowance: float | None = None) -> None:
        self.ledger, self.p_f, self.energy = ledger, p_f, energy
        self.risk_margin, self.max_plan_risk = risk_margin, max_plan_risk
        self.look_ahead, self.rate = look_ahead, rate
        self.allowance = p_f if allowance is None else allowance  # until ``bound`` sets it

    def bound(self, problem: Problem, rest_failure: Callable[[], float],
              arrived: bool) -> tuple[Problem, bool]:
        """
        Return the problem within the allowance, and whether the mission goes on.

        ``rest_failure`` measures the rest of the plan followed, from here (called
        only when the mission goes on); ``arrived``: at the stop the followed plan
        led to, where its transfer is paid (``RiskLedger.allowance``).
        """
        if self.ledger is None:
            return problem, False
        self.allowance, continuing = self.ledger.allowance(
            self.p_f, self.energy, rest_failure, self.risk_margin, self.max_plan_risk, arrived)
        return with_allowance(problem, self.allowance), continuing

    @staticmethod
    def choose(problem: Problem, result: Result, rest: Sequence[int] | None,
               rest_failure: Callable[[], float]) -> tuple[tuple[int, ...], float, bool]:
        """Return ``(path, failure, kept)``: the rest if kept (``keeps_rest``), or the plan."""
        if rest is not None and not (result.meets_pf
                                     and result.reward > problem.path_reward(rest) + 1e-9):
            failure = rest_failure()
            if keeps_rest(problem, result, rest, failure):
                return tuple(rest), failure, True
        return result.path, result.failure, False

    def follow(self, failure: float, next_stop: Callable[[float, float], float],
               closed_loop: bool = False) -> float:
        """
        Record the chosen plan of ``failure``; return what its next stop is paid.

        ``next_stop(slack, cap)`` computes the look-ahead's transfer for the plan
        (``plan_transfer``), called only when looking ahead with a trusted rate;
        ``closed_loop``: ``failure`` is the plan's under replanning.
        """
        if self.ledger is None:
            return 0.0
        paid = 0.0
        if self.look_ahead and self.ledger.trusts(self.rate):
            paid = next_stop(max(self.allowance - failure, 0.0),
                             RiskLedger.cap(self.p_f, self.max_plan_risk))
        self.ledger.follow(self.allowance, failure, self.p_f, self.energy, paid, self.rate,
                           closed_loop)
        return paid

    def doubted(self, problem: Problem) -> Problem:
        """
        Return ``problem`` as the closed loop measures it now: costlier once the rate is doubted.

        While the learned rate is as the mission began with (``RiskLedger.trusts``)
        that is ``problem``; after that, every cost (travel and visits) is
        ``1 + DOUBT_SDS sd / mean`` of the learned rate's times the model's, as a
        smaller budget.  The learner shrinks towards its prior, so a robot much
        costlier than configured is learned late, and the drop rule, cutting sites
        by the model, cuts them too late; open-loop plans keep a margin that the
        closed loop would spend.
        """
        if self.ledger is None or self.ledger.trusts(self.rate):
            return problem
        mean, sd = self.rate
        scale = 1.0 + DOUBT_SDS * sd / mean
        return dataclasses.replace(problem, budget=problem.budget / scale,
                                   service=problem.service / scale)


def decide(problem: Problem, settings: MissionSettings, *, here: int, visited: Sequence[int],
           plan: Sequence[int], budget: np.ndarray, ledger: RiskLedger | None, seed: int,
           cost_model: CostModel, visit: float, approach: tuple[int, float] | None = None,
           look_ahead: bool = False, closed_loop: bool = False,
           rate: tuple[float, float] | None = None) -> tuple[list[int], float]:
    """
    Plan the rest of the mission from ``here`` (between ``here`` and a stop: ``approach``).

    ``approach`` is ``(next stop, distance left to it)`` for a decision while the
    robot drives a leg; the robot reaches that stop first, since the world draws
    its costs per edge.  ``ledger`` (risk-budget) holds the mission's allowance,
    as in the node; without it every plan gets ``P_f``.  ``visit`` is the energy
    a visit to a site is expected to spend.  ``look_ahead`` pays the plan's next
    stop what the cap would drop there (``nco2_ros.mission.ledger.transfer``) while the
    learned ``rate`` (mean, sd) is as the mission began with.  ``closed_loop``
    (with a ledger) measures plans by what they fail with under replanning
    (:func:`closed_loop_decision`).  Returns ``(plan, failure)``, the chosen
    plan's conditional failure probability.
    """
    vertices, residual = residual_problem(problem, here, visited, budget, cost_model, approach,
                                          visit)
    index = {v: k for k, v in enumerate(vertices)}
    decision = Decision(ledger, problem.p_f, float(np.mean(budget)), settings.risk.risk_margin,
                        settings.risk.max_plan_risk, look_ahead, rate)

    def followed() -> tuple[int, ...]:
        # On the way, the stop is where the robot's vertex leads: not a vertex of its own.
        return (0, *(index[v] for v in plan[1 if approach is None else 2:]))

    if closed_loop and ledger is not None:
        chosen, failure = closed_loop_decision(residual, decision, followed, settings, seed,
                                               arrived=approach is None)
    else:
        chosen, failure = open_loop_decision(residual, decision, followed, settings, seed,
                                             approach)
    path = [vertices[v] for v in chosen]
    if approach is not None:
        path.insert(1, approach[0])  # every way on drives through the leg's stop
    return path, failure


def open_loop_decision(residual: Problem, decision: Decision,
                       followed: Callable[[], tuple[int, ...]], settings: MissionSettings,
                       seed: int, approach=None) -> tuple[tuple[int, ...], float]:
    """Return ``(path, failure)`` on ``residual``, plans measured as if followed to the end."""
    generator = torch.Generator().manual_seed(seed)
    rest = FollowedRest(residual, decision, settings, np.random.default_rng(seed), generator)
    bounded, _ = decision.bound(residual, lambda: rest.measure(followed()),
                                arrived=approach is None)
    result = solve(bounded, settings.params, settings.stop, seed=seed)
    chosen, failure, kept = decision.choose(bounded, result, rest.path, rest.kept)
    decision.follow(failure, lambda slack, cap: next_stop_transfer(bounded, chosen, slack, cap,
                                                                   generator, approach),
                    rest.closed_loop and kept)
    return chosen, failure


class FollowedRest:
    """
    The rest of the plan followed, measured as its plan was: open loop or under replanning.

    The ledger's allowance is a supermartingale only when a rest is measured as
    its plan's failure was (``RiskLedger.closed_loop``), also when this decision
    is taken otherwise.
    """

    def __init__(self, residual: Problem, decision: Decision, settings: MissionSettings,
                 rng: np.random.Generator, generator: torch.Generator) -> None:
        self.residual, self.settings = residual, settings
        self.rng, self.generator = rng, generator
        self.cap = RiskLedger.cap(decision.p_f, decision.max_plan_risk)
        self.closed_loop = decision.ledger is not None and decision.ledger.closed_loop
        self.path: tuple[int, ...] | None = None  # None until measured: a new mission has none
        self.table: ClosedLoop | None = None
        self.followed_to_end = math.nan

    def measure(self, path: tuple[int, ...]) -> float:
        """Return the ledger's measure of the rest ``path`` (under replanning: from here)."""
        self.path = path
        if self.closed_loop:
            self.table = closed_loop(self.residual, path, self.cap, self.rng)
            return self.table.failure(drop_now=True)
        return self.open_loop()

    def kept(self) -> float:
        """Return what the rest fails with if kept, as it is measured (replanning: from here)."""
        return self.open_loop() if self.table is None else self.table.failure()

    def open_loop(self) -> float:
        """Return what the rest fails with if followed to its end."""
        if math.isnan(self.followed_to_end):
            self.followed_to_end = failure_probability(
                self.residual, self.path, self.generator,
                self.settings.params.evaluation_samples).probability
        return self.followed_to_end


def closed_loop_decision(residual: Problem, decision: Decision,
                         followed: Callable[[], tuple[int, ...]], settings: MissionSettings,
                         seed: int, arrived: bool) -> tuple[tuple[int, ...], float]:
    """
    Return ``(path, failure)`` on ``residual``, plans measured under replanning.

    The plan is sought at the allowance (open loop) and the ledger keeps its
    failure under the drop rule of ``nco2_ros.mission.closed_loop`` (for the rest
    followed: its value where a rollout reached this stop), which is lower: what
    the open loop counts as spent on the outcomes the robot replans after is
    left for later plans.  Once the learned rate is doubted
    (:meth:`Decision.doubted`) both are measured with costlier costs, and sites
    are dropped in the rule's order until the plan fits (:func:`certify`).  The
    rest followed is kept unless the new plan collects more.  The node's
    ``risk_policy: closed_loop`` plans through the same functions.
    """
    rng = np.random.default_rng(seed)
    measured = decision.doubted(residual)
    rest = FollowedRest(measured, decision, settings, rng, torch.Generator().manual_seed(seed))
    bounded, _ = decision.bound(residual, lambda: rest.measure(followed()), arrived)
    searched = solve(bounded, settings.params, settings.stop, seed=seed)
    result = certify(measured, searched, decision.allowance, rest.cap, rng)
    closed = result is not None
    if not closed:  # not even the way home fits under replanning: as without the closed loop
        result = searched
    path, failure, kept = decision.choose(bounded, result, rest.path, rest.kept)
    decision.follow(failure, lambda slack, cap: 0.0, rest.closed_loop if kept else closed)
    return tuple(path), failure


def certify(problem: Problem, result: Result, allowance: float, cap: float,
            rng: np.random.Generator) -> Result | None:
    """
    Return ``result`` less the fewest sites that make it fail within ``allowance``, replanning.

    Its failure is the closed-loop one (``closed_loop.certified``; ``cap`` is the
    drop rule's), as the node's plans and the simulator's are measured; None when
    even the direct way to the goal fails with more.
    """
    started = time.perf_counter()
    kept = certified(problem, result.path, allowance, cap, rng)
    if kept is None:
        return None
    path, failure = kept
    return dataclasses.replace(result, path=path, reward=problem.path_reward(path),
                               failure=failure, failure_method='closed_loop',
                               failure_stderr=rollout_stderr(failure), meets_pf=True,
                               runtime=result.runtime + time.perf_counter() - started)


def next_stop_transfer(residual: Problem, path: Sequence[int], slack: float, cap: float,
                       generator: torch.Generator, approach=None) -> float:
    """Return what the plan's next stop is to be paid (``ledger.stop_transfer``)."""
    if approach is None:
        return plan_transfer(residual, path, slack, cap, generator)
    # Vertex 0 is the robot at the stop, ``left`` ahead of it; the visit is paid already.
    left = approach[1]
    rest_lengths = np.array([float(residual.distances[0, path[1]]) - left,
                             *residual.path_distances(path[1:])])
    return stop_transfer(residual.cost_model, left, 0.0, rest_lengths,
                         float(residual.service[list(path[1:])].sum()), residual.budget, slack,
                         cap, generator)


def residual_vertices(problem: Problem, here: int, visited: Sequence[int]) -> list[int]:
    """Return ``here``, the unvisited vertices and the goal: the residual vertex order."""
    seen = set(visited)  # on the way to a stop, that stop too: the robot's vertex leads there
    inner = [v for v in range(problem.num_vertices)
             if v not in seen and v not in (here, problem.goal)]
    return [here, *inner, problem.goal]


def residual_problem(problem: Problem, here: int, visited: Sequence[int], budget,
                     cost_model: CostModel, approach=None,
                     visit: float = 0.0) -> tuple[list[int], Problem]:
    """
    Return the residual vertices and problem; vertex 0 is the robot.

    On the way to a stop (``approach``), vertex 0 is the robot there: every way on
    drives the ``left`` distance to the stop first, and the stop's visit is paid
    from the budget, so the stop is no vertex the plan could collect again later.
    """
    stop = None if approach is None else approach[0]
    vertices = residual_vertices(problem, here, visited if stop is None else [*visited, stop])
    picked = np.asarray(vertices)
    rewards = problem.rewards[picked].copy()
    rewards[0] = 0.0
    distances = problem.distances[np.ix_(picked, picked)].copy()
    if approach is not None:
        row = approach[1] + problem.distances[stop, picked]
        row[0] = 0.0
        distances[0, :] = distances[:, 0] = row
        budget = np.asarray(budget, dtype=np.float64) - visit
        # Nothing left once the stop is sampled: planned on a sliver, it plans no site.
        budget = budget[budget > 0.0] if np.any(budget > 0.0) else np.full(1, EMPTY_BUDGET)
    elif vertices[0] == vertices[-1]:  # at the goal of a loop: start and goal are one vertex
        distances, rewards = distances[:-1, :-1], rewards[:-1]
    goal = len(rewards) - 1 if approach is not None or vertices[0] != vertices[-1] else 0
    service = np.full(len(rewards), visit)
    service[[0, goal]] = 0.0  # the robot's own vertex and the goal are no visits
    return vertices, Problem(distances, rewards, 0, goal, budget, problem.p_f, cost_model,
                             name=problem.name, service=service)
