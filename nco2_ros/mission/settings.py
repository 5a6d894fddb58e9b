"""
How missions are simulated: the policies, the world's truth, the robot's estimator and gauge.

The names follow the node's parameters where the two share an idea
(``max_plan_risk``, ``risk_margin``, ``fuse_energy``, ``learn_energy_model``,
``energy_uncertainty``, ``site_energy``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from nco2_ros.core.costs import CostModel, MixtureCost, ShiftedExponentialCost
from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import StoppingCriterion
from nco2_ros.energy import DEFAULT_KAPPA_SD, DEFAULT_RATE_CV, EnergyModel, EnergyPrior
from nco2_ros.solver.solve import SolveParams

POLICIES = ('plan-once', 'replan', 'risk-budget', 'look-ahead')
LEDGER_POLICIES = ('risk-budget', 'look-ahead')  # the ones that keep the mission's allowance
DEFAULT_POLICY = 'risk-budget'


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
    # (nco2_ros.energy.fusion, the node's fuse_energy) rather than on the newest alone.
    fuse_energy: bool = False
    # risk-budget: no plan's failure above max(max_plan_risk, P_f) (the node's max_plan_risk):
    # bad news about the energy cuts sites instead of raising the allowance.
    max_plan_risk: float = 0.0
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
    learn_energy_model: bool = True
    energy_rate_cv: float = DEFAULT_RATE_CV
    energy_kappa_sd: float = DEFAULT_KAPPA_SD
    # A battery gauge as the node reads it: a reading every gauge_every distance units
    # (0: no gauge, the exact residual or estimate_noise's estimator), quantized to
    # gauge_quantum of the mission's starting energy, with a relative error of sd
    # gauge_noise that is AR(1)-correlated from reading to reading.  The planner sees the
    # newest reading spread by energy_uncertainty (the node's energy_uncertainty), and the
    # learner one leg per arrival (nco2_ros.energy.legs, as the node).
    gauge_every: float = 0.0
    gauge_quantum: float = 0.0
    gauge_noise: float = 0.0
    gauge_correlation: float = 0.9
    energy_uncertainty: float = 0.05

    def __post_init__(self) -> None:
        if not (math.isfinite(self.estimate_noise) and 0.0 <= self.estimate_noise < 1.0):
            raise ValueError(f'estimate_noise must be in [0, 1), got {self.estimate_noise!r}')
        if not 0.0 <= self.estimate_persistence <= 1.0:
            raise ValueError(f'estimate_persistence must be in [0, 1], got '
                             f'{self.estimate_persistence!r}')
        if not 0.0 <= self.max_plan_risk <= 1.0:
            raise ValueError(f'max_plan_risk must be in [0, 1], got {self.max_plan_risk!r}')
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
        for name in ('gauge_every', 'gauge_quantum', 'gauge_noise', 'energy_uncertainty'):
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
        if not self.learn_energy_model:
            return None
        kappa = getattr(problem.cost_model, 'kappa', None)
        if kappa is None:
            raise ValueError('learn_energy_model needs a shifted-exponential cost model')
        # A reading's error: the gauge's noise and its rounding (uniform over a quantum).
        return EnergyModel(self.prior(kappa, self.gauge_sd(problem)))

    def gauge_sd(self, problem: Problem) -> float:
        """Return the sd of one gauge reading: its noise and its rounding (0 without one)."""
        if self.gauge_every == 0.0:
            return 0.0
        capacity = float(problem.budget.mean())  # what the quantum is a share of
        return capacity * math.hypot(self.gauge_noise, self.gauge_quantum / math.sqrt(12.0))


def parse_policy(name: str) -> tuple[str, int]:
    """
    Return ``(kind, every)`` for a policy name; ValueError names the valid ones.

    The node's spelling of a name (``risk_budget``, ``look_ahead``: its
    ``risk_policy`` values) is the same policy.
    """
    name = name.replace('_', '-')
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
