"""
The planner node's parameters: defaults, ranges, descriptions and validation.

One table drives the declarations, the validation on set and the settings the
planning code reads, so ``config/planner.yaml`` and the README can be checked
against it.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Mapping

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.energy import DEFAULT_KAPPA_SD, DEFAULT_RATE_CV, EnergyPrior
from nco2_ros.maps.grid import GridSettings

METHODS = ('guided', 'nco2', 'baseline')
DISTANCE_SOURCES = ('euclidean', 'map')
# The simulator's policies of the same names (nco2-mission --policy risk-budget, look-ahead,
# closed-loop, replan), spelled as ROS parameter values.
RISK_POLICIES = ('risk_budget', 'look_ahead', 'closed_loop', 'replan')
# the ones that keep the mission's allowance
LEDGER_RISK_POLICIES = ('risk_budget', 'look_ahead', 'closed_loop')
RISK_POLICY_ALIASES = {'mission': 'risk_budget', 'per_plan': 'replan'}  # their earlier names
CHOICES = {'method': METHODS, 'distance_source': DISTANCE_SOURCES, 'risk_policy': RISK_POLICIES}
MAX_SEED = 2 ** 31 - 1


@dataclass(frozen=True)
class Spec:
    """One parameter: default (its type is the parameter's type) and admissible values."""

    default: float | int | str | bool
    description: str
    low: float | int | None = None
    high: float | int | None = None
    open_low: bool = False  # the range excludes ``low``
    open_high: bool = False  # the range excludes ``high``
    unit: str = ''

    def range_text(self) -> str:
        if self.low is None:
            return ''
        left = '(' if self.open_low else '['
        right = ')' if self.open_high else ']'
        return f'{left}{_number(self.low)}, {_number(self.high)}{right}'


def _number(value: float | int) -> str:
    return f'{value:g}' if isinstance(value, float) else str(value)


PARAMETERS: dict[str, Spec] = {
    'p_f': Spec(0.1, 'failure bound P_f: a plan must satisfy Pr[travel cost > budget] <= P_f',
                0.0, 1.0, open_low=True, open_high=True),
    'kappa': Spec(0.5, 'deterministic share of an edge cost: kappa d + Exp(mean (1 - kappa) d)',
                  0.0, 1.0, open_high=True),
    'num_samples': Spec(100, 'cost samples per edge for the in-walk chance-constraint check',
                        1, 1000),
    'num_rollouts': Spec(100, 'paths constructed per walk', 1, 1000),
    'method': Spec('guided', 'guided (first plan: the learned heatmap\'s walk; refined: '
                   'iterated local search from it), nco2 (learned heatmap, active search) or '
                   'baseline (the paper\'s heuristic); without weights guided falls back to '
                   'local search, nco2 to baseline'),
    'active_search_iterations': Spec(
        50, 'iterations of the refined plan (guided: local-search descents; nco2: active '
        'search; baseline: walks); 0 publishes the first plan only', 0, 10000),
    'planning_time_limit': Spec(1.0, 'time from a trigger to the refined plan; '
                                '0 publishes the first plan only', 0.0, 60.0, unit='s'),
    'model_path': Spec('', 'weights of the learned heatmap; empty: the shipped '
                       'nco2_ros/weights/nco2_fields.pt'),
    'energy_per_meter': Spec(1.0, 'energy used per meter of travel, in the unit of every '
                             'energy input (Wh; battery_status is converted to Wh): budget = '
                             'energy / this', 0.0, 1.0e6, open_low=True, unit='Wh/m'),
    'battery_capacity_wh': Spec(0.0, 'battery_status: full energy, for drivers that publish '
                                'only percentage; 0: unknown (charge x voltage needed)',
                                0.0, 1.0e7, unit='Wh'),
    'energy_uncertainty': Spec(0.05, 'battery_status: relative standard deviation of the '
                               'remaining energy; budget samples are its normal quantiles',
                               0.0, 0.3),
    'fuse_energy': Spec(False, 'fuse each energy reading with the belief before it and the '
                        'distance driven since (a Kalman filter), for estimators whose error is '
                        'new at every reading; false: plan on the newest reading alone'),
    'learn_energy_model': Spec(True, 'learn the energy per meter and kappa from what the robot '
                               'spends over what it drives, one observation per leg, and plan '
                               'with the posterior predictive (nco2_ros.energy)'),
    'energy_rate_cv': Spec(DEFAULT_RATE_CV, 'learn_energy_model: coefficient of variation '
                           'of the prior of the energy per meter around energy_per_meter',
                           0.001, 2.0),
    'energy_kappa_sd': Spec(DEFAULT_KAPPA_SD, 'learn_energy_model: sd of the prior of kappa '
                            'around kappa; 0: kappa is known', 0.0, 1.0),
    'gauge_noise_wh': Spec(0.0, 'sd of one energy reading\'s error: learn_energy_model allows '
                           'for it, and with fuse_energy the readings are seen through it (a '
                           'Kalman filter of the energy, the leg\'s rate and the error)',
                           0.0, 1.0e6, unit='Wh'),
    'gauge_correlation': Spec(0.0, 'fuse_energy with gauge_noise_wh > 0: correlation of one '
                              'reading\'s error with the one before (AR(1); 0: independent)',
                              0.0, 0.99),
    'site_energy_wh': Spec(0.0, 'energy a visit to a site spends besides travel (sampling, '
                           'waiting); with learn_energy_model the prior\'s mean, worth one '
                           'stay, learned from the energy spent standing at sites', 0.0, 1.0e6,
                           unit='Wh'),
    'calibration_file': Spec('', 'learn_energy_model: JSON file of the learned model, read at '
                             'configure and written after each leg and at cleanup; empty: none'),
    'battery_samples': Spec(20, 'battery_status: budget samples made of one message', 1,
                            1000),
    'max_input_age': Spec(0.0, 'robot_pose, depot_pose and battery_status older than this '
                          '(header stamp vs the node clock) are refused, and a plan whose '
                          'robot pose is older; 0: off', 0.0, 3600.0, unit='s'),
    'default_reward': Spec(1.0, 'reward of a site whose marker text is not a number >= 0',
                           0.0, 1.0e6),
    'max_sites': Spec(200, 'most unvisited sites planned over; more are refused', 1, 10000),
    'arrival_radius': Spec(1.0, 'a site this close to the robot counts as visited',
                           0.0, 100.0, unit='m'),
    'goal_x': Spec(0.0, 'goal (depot) x in the sites\' frame while no depot_pose arrived',
                   -1.0e6, 1.0e6, unit='m'),
    'goal_y': Spec(0.0, 'goal (depot) y in the sites\' frame while no depot_pose arrived',
                   -1.0e6, 1.0e6, unit='m'),
    'seed': Spec(0, 'random seed of every plan: same data, same seed, same first plan',
                 0, MAX_SEED),
    'distance_source': Spec('euclidean', 'map: drivable (geodesic) distances and routes on the '
                            'map topic, plans refused until a map arrives; euclidean: straight '
                            'lines'),
    'robot_radius': Spec(0.3, 'map: obstacles are inflated by this radius', 0.0, 10.0, unit='m'),
    'occupied_threshold': Spec(65, 'map: cells with occupancy >= this (0..100) are obstacles',
                               1, 100),
    'unknown_is_free': Spec(False, 'map: drive through unknown (-1) cells'),
    'outside_is_occupied': Spec(True, 'map: space beyond the map\'s edge is an obstacle for '
                                'inflation by robot_radius (as Nav2\'s costmaps), so no route '
                                'runs closer than robot_radius to the edge'),
    'snap_tolerance': Spec(0.5, 'map: a robot, site or depot inside an obstacle moves to the '
                           'nearest drivable cell within this distance, else it is unreachable',
                           0.0, 10.0, unit='m'),
    'max_map_cells': Spec(4_000_000, 'map: larger maps are refused', 1, 100_000_000),
    'risk_policy': Spec('closed_loop', 'closed_loop: risk_budget with each plan measured by '
                        'what it fails with when the robot drops sites after costly legs '
                        '(measured with costlier costs once the learned rate rose, and trimmed '
                        'to fit); risk_budget: a replan may be as risky as the rest of the '
                        'plan being followed (plus what earlier plans left unused), so the '
                        'whole mission stays within P_f; look_ahead: risk_budget, and what the '
                        'cap (max_plan_risk) would drop at the next stop after a costly leg is '
                        'paid there after the cheaper ones; replan: every plan meets P_f on its '
                        'own (mission and per_plan: the earlier names of risk_budget and '
                        'replan)'),
    'risk_margin': Spec(0.1, 'risk_policy closed_loop, risk_budget, look_ahead: share of P_f '
                        'held back from the mission (its first plan gets (1 - this) P_f), '
                        'against estimator and cost-model error', 0.0, 0.9),
    'max_plan_risk': Spec(0.0, 'risk_policy closed_loop, risk_budget, look_ahead: no plan may '
                          'fail with a higher probability than this or P_f, whichever is higher '
                          '(closed_loop: under replanning; 0: P_f; bad energy news cuts sites '
                          'instead of raising the risk)',
                          0.0, 1.0),
    'autostart': Spec(True, 'configure and activate at start (lifecycle); false: wait for '
                      'a lifecycle manager'),
    'route_resolution': Spec(0.5, 'map: most distance between consecutive poses of '
                             'planned_path (every turn of the route is a pose too)',
                             0.01, 10.0, unit='m'),
}


def descriptor(name: str) -> ParameterDescriptor:
    """Describe parameter ``name`` with its range for ``declare_parameter``."""
    spec = PARAMETERS[name]
    text = spec.description + (f' [{spec.unit}]' if spec.unit else '')
    result = ParameterDescriptor(name=name, description=text)
    if isinstance(spec.default, bool):
        pass
    elif isinstance(spec.default, float):
        result.floating_point_range = [
            FloatingPointRange(from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
        # YAML and launch files written by people say 1 for 1.0: a whole number is accepted
        # (as INTEGER, which rclpy would refuse for a DOUBLE); validate() checks the value.
        result.dynamic_typing = True
    elif isinstance(spec.default, int):
        result.integer_range = [IntegerRange(from_value=spec.low, to_value=spec.high, step=1)]
    if spec.open_low or spec.open_high:
        result.additional_constraints = f'in {spec.range_text()}'
    elif name in CHOICES:
        result.additional_constraints = 'one of: ' + ', '.join(CHOICES[name])
    elif name == 'model_path':
        result.additional_constraints = 'empty or an existing file'
    result.read_only = name == 'autostart'  # it acts at start only
    return result


def validate(name: str, value: object) -> str | None:
    """Return why ``value`` is not admissible for parameter ``name``, or None."""
    spec = PARAMETERS.get(name)
    if spec is None:
        return f'{name} is not a parameter of the planner'
    if name == 'risk_policy' and value in RISK_POLICY_ALIASES:
        return None
    if name in CHOICES:
        return None if value in CHOICES[name] else \
            f'{name} must be one of {CHOICES[name]}, got {value!r}'
    if isinstance(spec.default, bool):
        return None if isinstance(value, bool) else f'{name} must be true or false, got {value!r}'
    if name == 'calibration_file':
        return None if isinstance(value, str) else f'{name} must be a string, got {value!r}'
    if name == 'model_path':
        if not isinstance(value, str):
            return f'model_path must be a string, got {value!r}'
        if value and not Path(value).is_file():
            return f'model_path {value!r} is not a file'
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f'{name} must be a number, got {value!r}'
    if isinstance(spec.default, int) and not isinstance(value, int):
        return f'{name} must be an integer, got {value!r}'
    if not math.isfinite(value):
        return f'{name} must be finite, got {value!r}'
    below = value <= spec.low if spec.open_low else value < spec.low
    above = value >= spec.high if spec.open_high else value > spec.high
    if below or above:
        return f'{name} must be in {spec.range_text()}, got {value!r}'
    return None


@dataclass(frozen=True)
class Settings:
    """The parameter values one plan uses (a consistent snapshot)."""

    p_f: float
    kappa: float
    num_samples: int
    num_rollouts: int
    method: str
    active_search_iterations: int
    planning_time_limit: float
    model_path: str
    energy_per_meter: float
    battery_capacity_wh: float
    energy_uncertainty: float
    fuse_energy: bool
    learn_energy_model: bool
    energy_rate_cv: float
    energy_kappa_sd: float
    gauge_noise_wh: float
    gauge_correlation: float
    site_energy_wh: float
    calibration_file: str
    battery_samples: int
    max_input_age: float
    default_reward: float
    max_sites: int
    arrival_radius: float
    goal_x: float
    goal_y: float
    seed: int
    distance_source: str
    robot_radius: float
    occupied_threshold: int
    unknown_is_free: bool
    outside_is_occupied: bool
    snap_tolerance: float
    max_map_cells: int
    risk_policy: str
    risk_margin: float
    max_plan_risk: float
    autostart: bool
    route_resolution: float

    @classmethod
    def from_mapping(cls, values: Mapping[str, object]) -> Settings:
        """Build settings from parameter values, defaults for those missing; ValueError if bad."""
        merged = {name: values.get(name, spec.default) for name, spec in PARAMETERS.items()}
        problems = [reason for name, value in merged.items()
                    if (reason := validate(name, value)) is not None]
        if problems:
            raise ValueError('; '.join(problems))
        merged['risk_policy'] = RISK_POLICY_ALIASES.get(merged['risk_policy'],
                                                        merged['risk_policy'])
        return cls(**{name: float(value) if isinstance(PARAMETERS[name].default, float)
                      else value for name, value in merged.items()})

    @classmethod
    def defaults(cls) -> Settings:
        return cls.from_mapping({})

    @property
    def cost_model(self) -> ShiftedExponentialCost:
        """Return the edge-cost model of ``kappa`` (plans and the energy filter share it)."""
        return ShiftedExponentialCost(self.kappa)

    @property
    def energy_prior(self) -> EnergyPrior:
        """Return the learned energy model's prior: the configured rate and kappa, so trusted."""
        return EnergyPrior(self.energy_per_meter, self.energy_rate_cv, self.kappa,
                           self.energy_kappa_sd, self.gauge_noise_wh, self.site_energy_wh)

    @property
    def grid(self) -> GridSettings:
        """How the map becomes drivable space."""
        return GridSettings(occupied_threshold=self.occupied_threshold,
                            unknown_is_free=self.unknown_is_free, robot_radius=self.robot_radius,
                            snap_tolerance=self.snap_tolerance, max_cells=self.max_map_cells,
                            outside_is_occupied=self.outside_is_occupied)

    @property
    def refines(self) -> bool:
        """Whether a refined plan follows the first one."""
        return self.active_search_iterations > 0 and self.planning_time_limit > 0.0
