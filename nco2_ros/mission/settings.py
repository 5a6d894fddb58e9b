"""
How missions are simulated: the policies, the world's truth, the robot's estimator and gauge.

``MissionSettings`` holds the solver's settings and one small group per concern
(``risk``, ``estimator``, ``world``, ``learning``, ``gauge``), each checking its
own fields; an error names a field by its path from ``MissionSettings``
(``gauge.quantum``).  The names follow the node's parameters where the two share
an idea (``max_plan_risk``, ``risk_margin``, ``fuse_energy``,
``learn_energy_model``, ``energy_uncertainty``, ``site_energy``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import math

import numpy as np

from nco2_ros.core.costs import CostModel, MixtureCost, ShiftedExponentialCost
from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import StoppingCriterion
from nco2_ros.energy import DEFAULT_KAPPA_SD, DEFAULT_RATE_CV, EnergyModel, EnergyPrior
from nco2_ros.solver.solve import SolveParams

POLICIES = ('plan-once', 'replan', 'risk-budget', 'look-ahead', 'closed-loop')
# the ones that keep the mission's allowance
LEDGER_POLICIES = ('risk-budget', 'look-ahead', 'closed-loop')
DEFAULT_POLICY = 'closed-loop'  # the node's risk_policy default, and the fleet's


def _check_share(name: str, value: float, limit: float = 1.0) -> None:
    """Raise ValueError unless ``value`` is finite, >= 0 and < ``limit``."""
    if not (math.isfinite(value) and 0.0 <= value < limit):
        raise ValueError(f'{name} must be >= 0 (and < 1 for a share), got {value!r}')


def _check_energy(name: str, value: float) -> None:
    """Raise ValueError unless ``value`` is a finite energy >= 0."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f'{name} must be >= 0, got {value!r}')


@dataclass(frozen=True)
class RiskSettings:
    """The risk rule of the policies that keep the mission's allowance (risk-budget)."""

    # No plan's failure above max(max_plan_risk, P_f) (the node's max_plan_risk): bad
    # news about the energy cuts sites instead of raising the allowance.
    max_plan_risk: float = 0.0
    # Share of P_f held back from the mission (the first allowance is (1 - risk_margin)
    # P_f), against what the model gets wrong: see nco2_ros.mission.simulate.
    risk_margin: float = 0.1

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_plan_risk <= 1.0:
            raise ValueError(f'risk.max_plan_risk must be in [0, 1], got '
                             f'{self.max_plan_risk!r}')
        if not 0.0 <= self.risk_margin < 1.0:
            raise ValueError(f'risk.risk_margin must be in [0, 1), got {self.risk_margin!r}')


@dataclass(frozen=True)
class EstimatorSettings:
    """The battery estimator the planner reads without a gauge."""

    noise: float = 0.0  # relative sd of the battery estimate (0: exact residual)
    samples: int = 20  # budget samples an estimator (or the gauge's belief) publishes
    # Correlation of the estimator's error from one decision to the next (0: a new
    # error every time, 1: one error for the whole mission, e.g. a biased gauge).
    persistence: float = 0.0
    # With noise: plan on the readings fused with the legs driven in between
    # (nco2_ros.energy.fusion, the node's fuse_energy) rather than on the newest alone.
    fuse_energy: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.noise) and 0.0 <= self.noise < 1.0):
            raise ValueError(f'estimator.noise must be in [0, 1), got {self.noise!r}')
        if not 0.0 <= self.persistence <= 1.0:
            raise ValueError(f'estimator.persistence must be in [0, 1], got '
                             f'{self.persistence!r}')
        if self.samples < 1:
            raise ValueError(f'estimator.samples must be >= 1, got {self.samples}')


@dataclass(frozen=True)
class WorldSettings:
    """The world's truth: what the robot really spends, whatever the planner is told."""

    # The robot's true costs are the model's with this kappa (None: the planner's)
    # times this scale (its true energy per meter over the configured one).
    energy_scale: float = 1.0
    kappa: float | None = None
    # Each mission a different robot, its rate and kappa drawn from the learner's prior
    # (then scaled by energy_scale; kappa must be None).
    from_prior: bool = False
    # What each visit to a site spends besides travel (budget units).
    site_energy: float = 0.0

    def __post_init__(self) -> None:
        _check_energy('world.site_energy', self.site_energy)
        if not (math.isfinite(self.energy_scale) and self.energy_scale > 0.0):
            raise ValueError(f'world.energy_scale must be > 0, got {self.energy_scale!r}')
        if self.kappa is not None:
            ShiftedExponentialCost(self.kappa)  # its range check
            if self.from_prior:
                raise ValueError('world.kappa and world.from_prior exclude each other')


@dataclass(frozen=True)
class LearningSettings:
    """Learning the energy model from the legs driven (nco2_ros.energy), as the node does."""

    # Plan with the posterior predictive of the rate and kappa learned (the node's).
    learn_energy_model: bool = True
    # The prior: this coefficient of variation of the rate around the configured one,
    # this sd of kappa around the planner's (the node's).
    energy_rate_cv: float = DEFAULT_RATE_CV
    energy_kappa_sd: float = DEFAULT_KAPPA_SD
    # What the planner is configured to expect a visit to spend (the node's site_energy_wh;
    # learning starts there).
    site_energy: float = 0.0
    # A learned model to start every mission from, instead of the prior (the node's
    # calibration_file): written by ``save_calibration`` after an earlier mission.
    calibration_file: str = ''

    def __post_init__(self) -> None:
        _check_energy('learning.site_energy', self.site_energy)
        self.prior(0.5, 0.0)  # its range checks
        if self.calibration_file:
            self.calibration()  # read once here, so that a bad file fails before any mission

    def calibration(self) -> EnergyModel:
        """
        Read ``calibration_file``: a simulated robot's model (rates relative to the planner's).

        The simulator's budgets are meters at the configured rate, which is 1; a
        node's file (Wh per meter) is refused with a message rather than misread.
        """
        try:
            model = EnergyModel.load(self.calibration_file)
        except OSError as error:
            raise ValueError(f'learning.calibration_file: cannot read {self.calibration_file}: '
                             f'{error.strerror or error}') from None
        except ValueError as error:
            raise ValueError(f'learning.calibration_file: {error}') from None
        if model.prior.energy_per_meter != 1.0:
            raise ValueError(f'learning.calibration_file: {self.calibration_file} is in units of '
                             f'{model.prior.energy_per_meter:g} per meter (a node\'s); the '
                             'simulator reads the models it wrote (rates relative to the '
                             'configured one, which is 1)')
        return model

    def prior(self, kappa: float, gauge_sd: float) -> EnergyPrior:
        """Return the learner's prior: budgets are meters at the configured rate, which is 1."""
        return EnergyPrior(1.0, self.energy_rate_cv, kappa, self.energy_kappa_sd, gauge_sd,
                           self.site_energy)


@dataclass(frozen=True)
class GaugeSettings:
    """
    A battery gauge as the node reads it (``every`` 0: none).

    A reading every ``every`` distance units (0: the exact residual or the
    estimator's), quantized to ``quantum`` of the mission's starting energy, with a
    relative error of sd ``noise`` that is AR(1)-correlated (``correlation``) from
    reading to reading.  The planner sees the readings through that noise model
    (nco2_ros.energy.fusion.GaugeFilter, the node's with ``fuse_energy`` and
    ``gauge_noise_wh``); a gauge without one (``noise`` and ``quantum`` 0), the newest
    reading spread by ``energy_uncertainty`` (the node's).  The learner sees one leg
    per arrival (nco2_ros.energy.legs, as the node).
    """

    every: float = 0.0
    quantum: float = 0.0
    noise: float = 0.0
    correlation: float = 0.9
    energy_uncertainty: float = 0.05

    def __post_init__(self) -> None:
        _check_share('gauge.every', self.every, math.inf)
        for name in ('quantum', 'noise', 'energy_uncertainty'):
            _check_share(f'gauge.{name}', getattr(self, name))
        if not 0.0 <= self.correlation < 1.0:
            raise ValueError(f'gauge.correlation must be in [0, 1), got '
                             f'{self.correlation!r}')

    def reading_sd(self, problem: Problem) -> float:
        """Return the sd of one reading: its noise and its rounding (0 without a gauge)."""
        if self.every == 0.0:
            return 0.0
        capacity = float(problem.budget.mean())  # what the quantum is a share of
        return capacity * math.hypot(self.noise, self.quantum / math.sqrt(12.0))


@dataclass(frozen=True)
class MissionSettings:
    """How missions are simulated and planned: the solver's settings and one group a concern."""

    params: SolveParams = field(default_factory=SolveParams)
    stop: StoppingCriterion | None = None  # per decision
    risk: RiskSettings = field(default_factory=RiskSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    world: WorldSettings = field(default_factory=WorldSettings)
    learning: LearningSettings = field(default_factory=LearningSettings)
    gauge: GaugeSettings = field(default_factory=GaugeSettings)

    def world_costs(self, problem: Problem, rng: np.random.Generator) -> CostModel:
        """Return the cost model the world draws this mission's true costs from."""
        world = self.world
        if world.kappa is None and world.energy_scale == 1.0 and not world.from_prior:
            return problem.cost_model
        kappa = world.kappa
        if kappa is None:
            kappa = getattr(problem.cost_model, 'kappa', None)
            if kappa is None:
                raise ValueError('a true cost other than the model needs a shifted-exponential '
                                 'cost model')
        scale = world.energy_scale
        if world.from_prior:
            prior = EnergyModel(self.learning.prior(kappa, 0.0))
            drawn_kappa, drawn_rate = prior.draw_parameters(1, rng)
            kappa, scale = float(drawn_kappa[0]), scale * float(drawn_rate[0])
        return MixtureCost((kappa,), (scale,), (1.0,))

    def energy_model(self, problem: Problem) -> EnergyModel | None:
        """Return a fresh learner for one mission, or None without learning."""
        if not self.learning.learn_energy_model:
            return None
        kappa = getattr(problem.cost_model, 'kappa', None)
        if kappa is None:
            raise ValueError('learning.learn_energy_model needs a shifted-exponential cost '
                             'model')
        # A reading's error: the gauge's noise and its rounding (uniform over a quantum).
        gauge_sd = self.gauge.reading_sd(problem)
        if not self.learning.calibration_file:
            return EnergyModel(self.learning.prior(kappa, gauge_sd))
        model = self.learning.calibration()
        # The posterior is the robot's; how a reading errs is this mission's gauge.
        model.prior = dataclasses.replace(model.prior, gauge_sd=gauge_sd)
        return model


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
