"""
Closed-loop missions: the robot follows a plan, travel costs are realized, it may replan.

A mission starts at the problem's start with a true budget (the scalar budget,
or one of the budget samples drawn at random: the energy the robot really has).
At each vertex it reaches, the policy decides the rest of the path; every leg's
cost is drawn from the cost model; the mission fails as soon as the spent
energy exceeds the budget, and ends at the goal otherwise.  Mission ``m`` sees
the same realized edge costs (and, with ``estimate_noise``, the same estimator
errors) whatever policy runs: common random numbers make policies comparable
mission by mission.

Policies:

- ``plan-once``: plan at the start, follow that path.
- ``replan``: plan again at every vertex on the residual problem with the
  chance constraint ``P_f`` re-imposed (what the node did before ``risk_policy``).
- ``replan:K``: the same at every K-th vertex only.
- ``risk-budget``: plan again at every vertex, but account for the *mission's*
  risk instead of re-imposing ``P_f``: the allowance of ``nco2_ros.policy``
  (``RiskLedger``), the node's ``risk_policy: mission`` through the same code.
  The first plan gets ``(1 - risk_margin) P_f``, every later one the followed
  rest's failure now plus what the plans before left unused, so an unlucky leg
  raises the allowance and a lucky one lowers it, and the mission fails with
  probability at most the first allowance (under the model).  The margin
  (default 0.1, as the node's) is held back against what the model gets wrong.
- ``look-ahead``: ``risk-budget``, and every decision looks ahead over what the
  leg to the plan's next stop may cost: the allowance the cap (``max_allowance``)
  would drop at the stop after a costly leg is paid there after the cheaper
  outcomes instead (``nco2_ros.policy.transfer``; the node's ``risk_policy:
  look_ahead``).  Bad news still cuts sites; the risk it cuts is not lost.

With a gauge (``gauge_every``), every policy but ``plan-once`` decides on every
reading as the node does, also while the robot drives a leg; such a decision
keeps the stop the leg leads to (the world draws its costs per edge) and may
change everything after it.

Budget samples are conditioned on survival: once ``s`` is spent, samples at or
below ``s`` are impossible and the residual samples are ``B_i - s`` for the rest.
With ``estimate_noise`` the planner sees instead what a battery estimator would
publish: samples around a noisy estimate of the remaining energy, its error new
at every decision (``estimate_persistence`` 0) or carried over in part (up to 1:
one error for the mission).  ``fuse_estimates`` plans on the readings fused
with the legs driven in between (``nco2_ros.estimate``; the node's
``fuse_energy``), which is right for new errors and too trusting for persistent
ones.

The world may spend differently from what the planner assumes
(``true_energy_scale``, ``true_kappa``: a configured energy model that is
wrong), and with ``learn_energy`` the robot learns its rate and kappa from the
legs it drove (``nco2_ros.energy``) and plans with the posterior predictive.

Shapes: N vertices, M missions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Callable, Iterator, Sequence

import numpy as np
import scipy.stats
import torch

from nco2_ros.costs import CostModel, MixtureCost, ShiftedExponentialCost
from nco2_ros.energy import DEFAULT_KAPPA_SD, DEFAULT_RATE_CV, EnergyModel, EnergyPrior
from nco2_ros.energy.legs import Leg, LegLog, Stay
from nco2_ros.estimate import energy_spread, EnergyFilter
from nco2_ros.parallel import map_cases
from nco2_ros.policy import (keeps_rest, plan_transfer, RiskLedger, stop_transfer,
                             with_allowance)
from nco2_ros.problem import Problem
from nco2_ros.risk import failure_probability
from nco2_ros.solve import solve, SolveParams
from nco2_ros.stop import StoppingCriterion

POLICIES = ('plan-once', 'replan', 'risk-budget', 'look-ahead')
LEDGER_POLICIES = ('risk-budget', 'look-ahead')  # the ones that keep the mission's allowance
DEFAULT_POLICY = 'risk-budget'
NOTHING_LEFT = 1e-9  # the budget of a robot whose estimate says nothing is left


@dataclass(frozen=True)
class MissionSettings:
    """How missions are simulated and planned."""

    params: SolveParams = field(default_factory=SolveParams)
    stop: StoppingCriterion | None = None  # per decision
    estimate_noise: float = 0.0  # relative sd of the battery estimate (0: exact residual)
    estimate_samples: int = 20  # budget samples an estimator publishes
    # Correlation of the estimator's error from one decision to the next (0: a new
    # error every time, 1: one error for the whole mission, e.g. a biased gauge).
    estimate_persistence: float = 0.0
    # With estimate_noise: plan on the readings fused with the legs driven in between
    # (nco2_ros.estimate, the node's fuse_energy) rather than on the newest alone.
    fuse_estimates: bool = False
    # risk-budget: no plan's failure above max(max_allowance, P_f) (the node's max_plan_risk):
    # bad news about the energy cuts sites instead of raising the allowance.
    max_allowance: float = 0.0
    # risk-budget: share of P_f held back from the mission (the first allowance is
    # (1 - risk_margin) P_f), against what the model gets wrong: see the module docstring.
    risk_margin: float = 0.1
    # The world: the robot's true costs are the model's with this kappa (None: the
    # planner's) times this scale (its true energy per meter over the configured one).
    true_energy_scale: float = 1.0
    true_kappa: float | None = None
    # The world: each mission a different robot, its rate and kappa drawn from the prior
    # below (then scaled by true_energy_scale; true_kappa must be None).
    true_from_prior: bool = False
    # The world: what each visit to a site spends besides travel (budget units), and what
    # the planner is configured to expect (the node's site_energy_wh; learning starts there).
    true_site_energy: float = 0.0
    site_energy: float = 0.0
    # Learn the energy rate and kappa from the legs driven (nco2_ros.energy) and plan with
    # the posterior predictive, from a prior of this coefficient of variation of the rate
    # around the configured one and this sd of kappa around the planner's (the node's).
    learn_energy: bool = True
    energy_rate_cv: float = DEFAULT_RATE_CV
    energy_kappa_sd: float = DEFAULT_KAPPA_SD
    # A battery gauge as the node reads it: a reading every gauge_every distance units
    # (0: no gauge, the exact residual or estimate_noise's estimator), quantized to
    # gauge_quantum of the mission's starting energy, with a relative error of sd
    # gauge_noise that is AR(1)-correlated from reading to reading.  The planner sees the
    # newest reading spread by gauge_uncertainty (the node's energy_uncertainty), and the
    # learner one leg per arrival (nco2_ros.energy.legs, as the node).
    gauge_every: float = 0.0
    gauge_quantum: float = 0.0
    gauge_noise: float = 0.0
    gauge_correlation: float = 0.9
    gauge_uncertainty: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.estimate_noise) and 0.0 <= self.estimate_noise < 1.0):
            raise ValueError(f'estimate_noise must be in [0, 1), got {self.estimate_noise!r}')
        if not 0.0 <= self.estimate_persistence <= 1.0:
            raise ValueError(f'estimate_persistence must be in [0, 1], got '
                             f'{self.estimate_persistence!r}')
        if not 0.0 <= self.max_allowance <= 1.0:
            raise ValueError(f'max_allowance must be in [0, 1], got {self.max_allowance!r}')
        if not 0.0 <= self.risk_margin < 1.0:
            raise ValueError(f'risk_margin must be in [0, 1), got {self.risk_margin!r}')
        if self.estimate_samples < 1:
            raise ValueError(f'estimate_samples must be >= 1, got {self.estimate_samples}')
        for name in ('true_site_energy', 'site_energy'):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0.0):
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)!r}')
        if not (math.isfinite(self.true_energy_scale) and self.true_energy_scale > 0.0):
            raise ValueError(f'true_energy_scale must be > 0, got {self.true_energy_scale!r}')
        if self.true_kappa is not None:
            ShiftedExponentialCost(self.true_kappa)  # its range check
            if self.true_from_prior:
                raise ValueError('true_kappa and true_from_prior exclude each other')
        self.prior(0.5, 0.0)  # likewise
        for name in ('gauge_every', 'gauge_quantum', 'gauge_noise', 'gauge_uncertainty'):
            value = getattr(self, name)
            limit = math.inf if name == 'gauge_every' else 1.0
            if not (math.isfinite(value) and 0.0 <= value < limit):
                raise ValueError(f'{name} must be >= 0 (and < 1 for a share), got {value!r}')
        if not 0.0 <= self.gauge_correlation < 1.0:
            raise ValueError(f'gauge_correlation must be in [0, 1), got '
                             f'{self.gauge_correlation!r}')

    def world_costs(self, problem: Problem, rng: np.random.Generator) -> CostModel:
        """Return the cost model the world draws this mission's true costs from."""
        if self.true_kappa is None and self.true_energy_scale == 1.0 and not self.true_from_prior:
            return problem.cost_model
        kappa = self.true_kappa
        if kappa is None:
            kappa = getattr(problem.cost_model, 'kappa', None)
            if kappa is None:
                raise ValueError('a true cost other than the model needs a shifted-exponential '
                                 'cost model')
        scale = self.true_energy_scale
        if self.true_from_prior:
            prior = EnergyModel(self.prior(kappa, 0.0))
            drawn_kappa, drawn_rate = prior.draw_parameters(1, rng)
            kappa, scale = float(drawn_kappa[0]), scale * float(drawn_rate[0])
        return MixtureCost((kappa,), (scale,), (1.0,))

    def prior(self, kappa: float, gauge_sd: float) -> EnergyPrior:
        """Return the learner's prior: budgets are meters at the configured rate, which is 1."""
        return EnergyPrior(1.0, self.energy_rate_cv, kappa, self.energy_kappa_sd, gauge_sd,
                           self.site_energy)

    def energy_model(self, problem: Problem) -> EnergyModel | None:
        """Return a fresh learner for one mission, or None without learning."""
        if not self.learn_energy:
            return None
        kappa = getattr(problem.cost_model, 'kappa', None)
        if kappa is None:
            raise ValueError('learn_energy needs a shifted-exponential cost model')
        # A reading's error: the gauge's noise and its rounding (uniform over a quantum).
        return EnergyModel(self.prior(kappa, self.gauge_sd(problem)))

    def gauge_sd(self, problem: Problem) -> float:
        """Return the sd of one gauge reading: its noise and its rounding (0 without one)."""
        if self.gauge_every == 0.0:
            return 0.0
        capacity = float(problem.budget.mean())  # what the quantum is a share of
        return capacity * math.hypot(self.gauge_noise, self.gauge_quantum / math.sqrt(12.0))


def parse_policy(name: str) -> tuple[str, int]:
    """Return ``(kind, every)`` for a policy name; ValueError names the valid ones."""
    if name.startswith('replan:'):
        try:
            every = int(name.split(':', 1)[1])
        except ValueError:
            every = 0
        if every < 1:
            raise ValueError(f'policy {name!r}: replan:K needs an integer K >= 1')
        return 'replan', every
    if name not in POLICIES:
        raise ValueError(f'policy must be one of {", ".join(POLICIES)} or replan:K, '
                         f'got {name!r}')
    return name, 1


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
    outcomes: tuple[MissionOutcome, ...]

    def as_dict(self) -> dict[str, object]:
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        values.pop('outcomes')
        return values


class World:
    """One mission's randomness: its true budget, edge costs and estimator errors."""

    def __init__(self, problem: Problem, seed: int, mission: int, settings: MissionSettings):
        rng = np.random.default_rng([seed, mission])
        n = problem.num_vertices
        self.budget = float(problem.budget[rng.integers(problem.budget.size)])
        generator = torch.Generator().manual_seed(int(rng.integers(2 ** 62)))
        distances = torch.from_numpy(np.array(problem.distances))
        # shape: (N, N): the cost the robot pays the first time it drives i -> j
        # This mission's robot, from its own stream: worlds of one robot stay what they were.
        robot = settings.world_costs(problem, np.random.default_rng([seed, mission, 2]))
        self.costs = robot.sample(distances, 1, generator)[..., 0].numpy()
        self.noise = rng.standard_normal((n + 1, settings.estimate_samples + 1))
        self.solver_seed = int(rng.integers(2 ** 31))
        # The gauge's own randomness, drawn after the rest so that worlds without a gauge
        # are the ones they always were.
        self.gauge_rng = np.random.default_rng([seed, mission, 1])


def simulate(problem: Problem, policy: str, missions: int, seed: int = 0,
             settings: MissionSettings | None = None,
             progress: Callable[[int], None] | None = None, workers: int = 1,
             ray_address: str | None = None) -> PolicySummary:
    """
    Run ``missions`` missions of ``policy`` on ``problem``; mission m is the same world.

    With ``workers`` > 1 the missions run in that many processes (one torch thread
    each), with ``ray_address`` on a Ray cluster (``nco2_ros.parallel``); a mission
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
    interval = scipy.stats.binomtest(failures, count).proportion_ci(method='wilson')
    decisions = sum(o.decisions for o in outcomes)
    times = [t for o in outcomes for t in o.decision_times]
    return PolicySummary(
        policy=policy, missions=count, failures=failures, failure_rate=failures / count,
        failure_wilson_lo=float(interval.low), failure_wilson_hi=float(interval.high),
        reward_mean=float(np.mean([o.reward for o in outcomes])),
        reward_zero_on_fail_mean=float(np.mean([0.0 if o.failed else o.reward
                                                for o in outcomes])),
        decisions_mean=decisions / count,
        decision_time_mean=sum(o.decision_time for o in outcomes) / max(decisions, 1),
        decision_time_p95=float(np.percentile(times, 95)) if times else 0.0,
        outcomes=tuple(outcomes))


def run_mission(problem: Problem, policy: str, world: World,
                settings: MissionSettings) -> MissionOutcome:
    """Drive one mission; see the module docstring for the policies."""
    run = RobotRun(problem, policy, world, settings)
    run.decide_if_due()
    while not run.done:
        run.drive()
        run.decide_if_due()
    return run.outcome()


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
        self.first_failure = math.nan
        self.legs_driven = 0
        self.failed = self.done = False
        self._adopted = False  # the plan came from outside (a fleet's): followed before a replan
        self.estimate = _Estimate(problem, world, settings)
        self.learner = settings.energy_model(problem)
        self.gauge = _Gauge(problem, world, settings) if settings.gauge_every > 0.0 else None
        # As the node: a replan on every reading, also while the robot drives a leg.
        self.on_the_way = self.gauge is not None and self.kind != 'plan-once' and self.every == 1

    @property
    def visit_energy(self) -> float:
        """Return the energy a visit to a site is expected to spend (learned, or configured)."""
        return self.settings.site_energy if self.learner is None else self.learner.site_energy_mean

    def learned_rate(self) -> tuple[float, float] | None:
        """Return the learned energy rate's ``(mean, sd)``, or None without learning."""
        return None if self.learner is None else (self.learner.rate_mean, self.learner.rate_sd)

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
            for left in gauge.drive(length, leg_cost, self.spent):
                budget = gauge.budget()
                if self.on_the_way and following != problem.goal and budget is not None:
                    self._decide(budget, self.cost_model(), (following, left))
            if self.learner is not None and gauge.stay is not None:
                _learn(self.learner, [gauge.stay])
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
            self.spent += settings.true_site_energy  # sampling: collected, then paid
            if self.spent > world.budget:
                self._fail()
                return
            if gauge is None:  # with a gauge, its next reading on the way closes the stay
                observations.append(Stay(settings.true_site_energy, 0.0))
        if self.learner is not None:
            _learn(self.learner, observations)
        if following == problem.goal:
            self.done = True

    def outcome(self) -> MissionOutcome:
        return MissionOutcome(self.failed, self.reward, self.spent, self.world.budget,
                              self.decisions, tuple(self.visited), self.first_failure,
                              self.decision_time, tuple(self.decision_times))

    def _decide(self, budget, cost_model, approach=None) -> None:
        tick = time.perf_counter()
        self.plan, failure = _decide(self.problem, self.here, [*self.visited, *self.blocked()],
                                     self.plan, budget, self.ledger,
                                     self.world.solver_seed + self.decisions, self.settings,
                                     cost_model, self.visit_energy, approach,
                                     self.kind == 'look-ahead', self.learned_rate())
        seconds = time.perf_counter() - tick
        self.decision_times.append(seconds)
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


def _learn(learner: EnergyModel, observations) -> None:
    for observed in observations:
        try:
            if isinstance(observed, Stay):
                learner.update_stay(observed.energy, observed.distance)
            elif isinstance(observed, Leg):
                learner.update(observed.distance, observed.energy)
        except ValueError:
            pass  # a gauge jump the likelihood cannot explain: the node skips it too


class _Gauge:
    """
    A battery gauge read while the robot drives: quantized, noisy, correlated.

    Its readings go through the node's leg log, so the learner sees what the node's
    learner would: one leg per arrival.
    """

    def __init__(self, problem: Problem, world: World, settings: MissionSettings):
        self.settings, self.rng = settings, world.gauge_rng
        self.capacity = float(problem.budget.mean())  # what the quantum is a share of
        self.energy = world.budget  # what the robot really had at the start
        self.error = self.rng.standard_normal()
        self.legs = LegLog(4.0 * math.sqrt(2.0) * settings.gauge_sd(problem))
        self.stay: Stay | None = None  # the stay the latest leg's first reading closed
        self.legs.read(self.read(self.energy))

    def read(self, remaining: float) -> float:
        settings = self.settings
        rho = settings.gauge_correlation
        self.error = rho * self.error + math.sqrt(1.0 - rho * rho) * self.rng.standard_normal()
        value = remaining * (1.0 + settings.gauge_noise * self.error)
        if settings.gauge_quantum > 0.0:
            quantum = settings.gauge_quantum * self.capacity
            value = quantum * round(value / quantum)
        self.latest = max(value, 0.0)
        return self.latest

    def drive(self, length: float, cost: float, spent: float) -> Iterator[float]:
        """
        Read the gauge along a leg, its cost spent evenly (no leg closes on the way).

        Yields the distance left to the stop after each reading short of it.  The
        first reading ends the stay at the stop before (``self.stay``).
        """
        self.stay = None
        steps = max(1, math.ceil(length / self.settings.gauge_every))
        for step in range(1, steps + 1):
            self.legs.drove(length / steps)
            closed = self.legs.read(self.read(self.energy - spent - cost * step / steps))
            if isinstance(closed, Stay):
                self.stay = closed
            if step < steps:
                yield length * (steps - step) / steps

    def arrive(self, spent: float, site: bool) -> Leg | None:
        """Read the gauge at a stop; return the leg that reading closes, as in the node."""
        self.legs.arrive(site)
        return self.legs.read(self.read(self.energy - spent))

    def budget(self) -> np.ndarray | None:
        """Return the budget samples the node would make of the newest reading."""
        settings = self.settings
        if self.latest <= 0.0:
            return None
        return energy_spread(self.latest, settings.gauge_uncertainty, settings.estimate_samples)


class _Estimate:
    """The budget samples the planner sees: conditioned on survival, or a battery estimator's."""

    def __init__(self, problem: Problem, world: World, settings: MissionSettings):
        self.problem, self.world, self.settings = problem, world, settings
        self.fusion = EnergyFilter(problem.cost_model)
        self.legs: list[float] = []  # edge lengths driven since the last reading
        self.error: float | None = None  # the estimator's standardized error, last decision

    def residual(self, spent: float, decision: int,
                 cost_model: CostModel) -> np.ndarray | None:
        """Return the samples after ``spent``, or None when nothing is left."""
        problem, world, settings = self.problem, self.world, self.settings
        if settings.estimate_noise == 0.0:
            samples = problem.budget[problem.budget > spent] - spent
            return samples if samples.size else None
        # A battery estimator: a noisy estimate of what is left, and its own spread.
        noise = world.noise[min(decision, len(world.noise) - 1)]
        rho = settings.estimate_persistence
        self.error = noise[0] if self.error is None else (
            rho * self.error + math.sqrt(1.0 - rho * rho) * noise[0])
        estimate = (world.budget - spent) * (1.0 + settings.estimate_noise * self.error)
        samples = estimate * (1.0 + settings.estimate_noise * noise[1:])
        samples = samples[samples > 0.0]
        if settings.fuse_estimates and samples.size:
            self.fusion.cost_model = cost_model  # the learned predictive, as the node's
            samples = self.fusion.update(samples, self.legs)
            self.legs = []
        return samples if samples.size else None


def _decide(problem, here, visited, plan, budget, ledger, seed, settings, cost_model, visit,
            approach=None, look_ahead=False, rate=None):
    """
    Plan the rest of the mission from ``here`` (between ``here`` and a stop: ``approach``).

    ``approach`` is ``(next stop, distance left to it)`` for a decision while the
    robot drives a leg; the robot reaches that stop first, since the world draws
    its costs per edge.  ``ledger`` (risk-budget) holds the mission's allowance,
    as in the node; without it every plan gets ``P_f``.  ``visit`` is the energy
    a visit to a site is expected to spend.  ``look_ahead`` pays the plan's next
    stop what the cap would drop there (``nco2_ros.policy.transfer``) while the
    learned ``rate`` (mean, sd) is as the mission began with.  Returns
    ``(plan, failure)``, the chosen plan's conditional failure probability.
    """
    vertices, residual = _residual_problem(problem, here, visited, budget, cost_model, approach,
                                           visit)
    index = {v: k for k, v in enumerate(vertices)}
    generator = torch.Generator().manual_seed(seed)
    energy = float(np.mean(budget))
    allowance, rest, rest_failure = problem.p_f, None, math.nan
    if ledger is not None:
        def measure_rest() -> float:
            nonlocal rest, rest_failure
            # On the way, the stop is where the robot's vertex leads: not a vertex of its own.
            rest = (0, *(index[v] for v in plan[1 if approach is None else 2:]))
            rest_failure = failure_probability(residual, rest, generator,
                                               settings.params.evaluation_samples).probability
            return rest_failure

        allowance, _ = ledger.allowance(problem.p_f, energy, measure_rest, settings.risk_margin,
                                        settings.max_allowance, arrived=approach is None)
        residual = with_allowance(residual, allowance)
    result = solve(residual, settings.params, settings.stop, seed=seed)
    chosen, failure = result.path, result.failure
    if rest is not None and keeps_rest(residual, result, rest, rest_failure):
        chosen, failure = rest, rest_failure
    if ledger is not None:
        paid = 0.0
        if look_ahead and ledger.trusts(rate):
            paid = _next_stop_transfer(residual, chosen, max(allowance - failure, 0.0),
                                       RiskLedger.cap(problem.p_f, settings.max_allowance),
                                       generator, approach)
        ledger.follow(allowance, failure, problem.p_f, energy, paid, rate)
    path = [vertices[v] for v in chosen]
    if approach is not None:
        path.insert(1, approach[0])  # every way on drives through the leg's stop
    return path, failure


def _next_stop_transfer(residual: Problem, path: Sequence[int], slack: float, cap: float,
                        generator: torch.Generator, approach=None) -> float:
    """Return what the plan's next stop is to be paid (``nco2_ros.policy.stop_transfer``)."""
    if approach is None:
        return plan_transfer(residual, path, slack, cap, generator)
    # Vertex 0 is the robot at the stop, ``left`` ahead of it; the visit is paid already.
    left = approach[1]
    rest_lengths = np.array([float(residual.distances[0, path[1]]) - left,
                             *residual.path_distances(path[1:])])
    return stop_transfer(residual.cost_model, left, 0.0, rest_lengths,
                         float(residual.service[list(path[1:])].sum()), residual.budget, slack,
                         cap, generator)


def _residual_vertices(problem: Problem, here: int, visited: Sequence[int]) -> list[int]:
    """Return ``here``, the unvisited vertices and the goal: the residual vertex order."""
    seen = set(visited)  # on the way to a stop, that stop too: the robot's vertex leads there
    inner = [v for v in range(problem.num_vertices)
             if v not in seen and v not in (here, problem.goal)]
    return [here, *inner, problem.goal]


def _residual_problem(problem: Problem, here: int, visited: Sequence[int], budget,
                      cost_model: CostModel, approach=None,
                      visit: float = 0.0) -> tuple[list[int], Problem]:
    """
    Return the residual vertices and problem; vertex 0 is the robot.

    On the way to a stop (``approach``), vertex 0 is the robot there: every way on
    drives the ``left`` distance to the stop first, and the stop's visit is paid
    from the budget, so the stop is no vertex the plan could collect again later.
    """
    stop = None if approach is None else approach[0]
    vertices = _residual_vertices(problem, here, visited if stop is None else [*visited, stop])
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
        budget = budget[budget > 0.0] if np.any(budget > 0.0) else np.full(1, NOTHING_LEFT)
    elif vertices[0] == vertices[-1]:  # at the goal of a loop: start and goal are one vertex
        distances, rewards = distances[:-1, :-1], rewards[:-1]
    goal = len(rewards) - 1 if approach is not None or vertices[0] != vertices[-1] else 0
    service = np.full(len(rewards), visit)
    service[[0, goal]] = 0.0  # the robot's own vertex and the goal are no visits
    return vertices, Problem(distances, rewards, 0, goal, budget, problem.p_f, cost_model,
                             name=problem.name, service=service)
