"""
Closed-loop missions: the robot follows a plan, travel costs are realized, it may replan.

A mission starts at the problem's start with a true budget (the scalar budget,
or one of the budget samples drawn at random: the energy the robot really has).
At each vertex it reaches, the policy decides the rest of the path; every leg's
cost is drawn from the cost model; the mission fails as soon as the spent
energy exceeds the budget, and ends at the goal otherwise.  Mission ``m`` sees
the same realized edge costs (and, with ``estimator.noise``, the same estimator
errors) whatever policy runs: common random numbers make policies comparable
mission by mission.

Policies:

- ``plan-once``: plan at the start, follow that path.
- ``replan``: plan again at every vertex on the residual problem with the
  chance constraint ``P_f`` re-imposed (what the node did before ``risk_policy``).
- ``replan:K``: the same at every K-th vertex only.
- ``risk-budget``: plan again at every vertex, but account for the *mission's*
  risk instead of re-imposing ``P_f``: the allowance of ``nco2_ros.mission.ledger``
  (``RiskLedger``), the node's ``risk_policy: risk_budget`` through the same code.
  The first plan gets ``(1 - risk_margin) P_f``, every later one the followed
  rest's failure now plus what the plans before left unused, so an unlucky leg
  raises the allowance and a lucky one lowers it, and the mission fails with
  probability at most the first allowance (under the model).  The margin
  (default 0.1, as the node's) is held back against what the model gets wrong.
- ``look-ahead``: ``risk-budget``, and every decision looks ahead over what the
  leg to the plan's next stop may cost: the allowance the cap (``max_plan_risk``)
  would drop at the stop after a costly leg is paid there after the cheaper
  outcomes instead (``nco2_ros.mission.ledger.transfer``; the node's ``risk_policy:
  look_ahead``).  Bad news still cuts sites; the risk it cuts is not lost.

With a gauge (``gauge.every``), every policy but ``plan-once`` decides on every
reading as the node does, also while the robot drives a leg; such a decision
keeps the stop the leg leads to (the world draws its costs per edge) and may
change everything after it.

Budget samples are conditioned on survival: once ``s`` is spent, samples at or
below ``s`` are impossible and the residual samples are ``B_i - s`` for the rest.
With ``estimator.noise`` the planner sees instead what a battery estimator would
publish: samples around a noisy estimate of the remaining energy, its error new
at every decision (``estimator.persistence`` 0) or carried over in part (up to 1:
one error for the mission).  ``estimator.fuse_energy`` plans on the readings fused
with the legs driven in between (``nco2_ros.energy.fusion``; the node's
``fuse_energy``), which is right for new errors and too trusting for persistent
ones.

The world may spend differently from what the planner assumes
(``world.energy_scale``, ``world.kappa``: a configured energy model that is
wrong), and with ``learning.learn_energy_model`` the robot learns its rate and kappa
from the legs it drove (``nco2_ros.energy``) and plans with the posterior predictive.

Shapes: N vertices, M missions.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Sequence

import numpy as np
import scipy.stats

from nco2_ros.core.problem import Problem
from nco2_ros.energy import EnergyModel
from nco2_ros.mission.parallel import map_cases
from nco2_ros.mission.robot import MissionOutcome, RobotRun
from nco2_ros.mission.settings import MissionSettings, parse_policy
from nco2_ros.mission.world import World


def wilson_interval(failures: int, count: int) -> tuple[float, float]:
    """Return the Wilson score interval (95 %) of a failure rate: ``(low, high)``."""
    interval = scipy.stats.binomtest(int(failures), count).proportion_ci(method='wilson')
    return float(interval.low), float(interval.high)


@dataclass(frozen=True)
class PolicySummary:
    """Missions of one policy, summarized."""

    policy: str
    missions: int
    failures: int
    failure_rate: float
    failure_wilson_lo: float
    failure_wilson_hi: float
    reward_mean: float
    reward_zero_on_fail_mean: float
    decisions_mean: float
    decision_time_mean: float  # seconds per decision
    decision_time_p95: float  # seconds, over the decisions planned here (a fleet's: elsewhere)
    # The ledger's risk (risk-budget, look-ahead; 0 / nan otherwise): what the cap cut per
    # mission, and the slack left at the goal per mission that got there.
    risk_cut_mean: float
    risk_left_mean: float
    outcomes: tuple[MissionOutcome, ...]

    def as_dict(self) -> dict[str, object]:
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values.pop('outcomes')
        return values


def simulate(problem: Problem, policy: str, missions: int, seed: int = 0,
             settings: MissionSettings | None = None,
             progress: Callable[[int], None] | None = None, workers: int = 1,
             ray_address: str | None = None) -> PolicySummary:
    """
    Run ``missions`` missions of ``policy`` on ``problem``; mission m is the same world.

    With ``workers`` > 1 the missions run in that many processes (one torch thread
    each), with ``ray_address`` on a Ray cluster (``nco2_ros.mission.parallel``); a mission
    depends only on its seed, so the outcomes are the serial ones.
    """
    settings = settings or MissionSettings()
    parse_policy(policy)
    if missions < 1:
        raise ValueError(f'missions must be >= 1, got {missions}')
    outcomes = []
    for outcome in map_cases(mission_case,
                             [(problem, policy, seed, settings, m) for m in range(missions)],
                             workers, ray_address):
        outcomes.append(outcome)
        if progress is not None:
            progress(1)
    return summarize(policy, outcomes)


def mission_case(case: tuple[Problem, str, int, MissionSettings, int]) -> MissionOutcome:
    """Run mission m of ``(problem, policy, seed, settings, m)``: a case of ``map_cases``."""
    problem, policy, seed, settings, mission = case
    return run_mission(problem, policy, World(problem, seed, mission, settings), settings)


def summarize(policy: str, outcomes: Sequence[MissionOutcome]) -> PolicySummary:
    count = len(outcomes)
    failures = sum(o.failed for o in outcomes)
    low, high = wilson_interval(failures, count)
    decisions = sum(o.decisions for o in outcomes)
    times = [t for o in outcomes for t in o.decision_times]
    return PolicySummary(
        policy=policy, missions=count, failures=failures, failure_rate=failures / count,
        failure_wilson_lo=low, failure_wilson_hi=high,
        reward_mean=float(np.mean([o.reward for o in outcomes])),
        reward_zero_on_fail_mean=float(np.mean([0.0 if o.failed else o.reward
                                                for o in outcomes])),
        decisions_mean=decisions / count,
        decision_time_mean=sum(o.decision_time for o in outcomes) / max(decisions, 1),
        decision_time_p95=float(np.percentile(times, 95)) if times else 0.0,
        risk_cut_mean=float(np.mean([o.risk_cut for o in outcomes])),
        risk_left_mean=_mean_known([o.risk_left for o in outcomes]),
        outcomes=tuple(outcomes))


def _mean_known(values: Sequence[float | None]) -> float:
    """Return the mean of the values that are not None (nan if none are)."""
    known = [value for value in values if value is not None]
    return float(np.mean(known)) if known else math.nan


def run_mission(problem: Problem, policy: str, world: World,
                settings: MissionSettings) -> MissionOutcome:
    """Drive one mission; see the module docstring for the policies."""
    return _driven(RobotRun(problem, policy, world, settings)).outcome()


def calibration_mission(problem: Problem, policy: str, seed: int,
                        settings: MissionSettings) -> EnergyModel:
    """
    Drive mission 0 of ``seed`` and return what its robot learned: a calibration.

    Saved (``EnergyModel.save``), it is ``learning.calibration_file`` of later
    missions of the same robot (the world's ``energy_scale`` and ``kappa``; a robot
    drawn from the prior is another robot every mission).
    """
    if not settings.learning.learn_energy_model:
        raise ValueError('learning.learn_energy_model is off: a mission without learning '
                         'learns nothing to calibrate with')
    run = _driven(RobotRun(problem, policy, World(problem, seed, 0, settings), settings))
    return run.learner


def _driven(run: RobotRun) -> RobotRun:
    run.decide_if_due()
    while not run.done:
        run.drive()
        run.decide_if_due()
    return run
