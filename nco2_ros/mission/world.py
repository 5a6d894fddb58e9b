"""
One mission's world: its randomness, and what the robot's gauge or estimator shows of it.

Shapes: N vertices.
"""

from __future__ import annotations

import math
from typing import Iterator

import numpy as np
import torch

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import Problem
from nco2_ros.energy.fusion import energy_spread, EnergyFilter, GaugeFilter
from nco2_ros.energy.legs import Leg, LegLog, Stay
from nco2_ros.mission.settings import MissionSettings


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
        self.noise = rng.standard_normal((n + 1, settings.estimator.samples + 1))
        self.solver_seed = int(rng.integers(2 ** 31))
        # The gauge's own randomness, drawn after the rest so that worlds without a gauge
        # are the ones they always were.
        self.gauge_rng = np.random.default_rng([seed, mission, 1])


class Gauge:
    """
    A battery gauge read while the robot drives: quantized, noisy, correlated.

    Its readings go through the node's leg log, so the learner sees what the node's
    learner would: one leg per arrival.  With a noise model (``noise`` or
    ``quantum``), the planner sees the readings through it: the belief of
    :class:`~nco2_ros.energy.fusion.GaugeFilter`, which weighs each reading with the
    legs driven in between, not the newest reading spread by ``energy_uncertainty``.
    """

    def __init__(self, problem: Problem, world: World, settings: MissionSettings):
        self.settings, self.rng = settings, world.gauge_rng
        self.capacity = float(problem.budget.mean())  # what the quantum is a share of
        self.energy = world.budget  # what the robot really had at the start
        self.error = self.rng.standard_normal()
        self.legs = LegLog(4.0 * math.sqrt(2.0) * settings.gauge.reading_sd(problem))
        self.stay: Stay | None = None  # the stay the latest leg's first reading closed
        gauge = settings.gauge
        self.filter = (GaugeFilter(gauge.correlation, gauge.quantum * self.capacity, gauge.noise)
                       if gauge.noise > 0.0 or gauge.quantum > 0.0 else None)
        self.leg_length = 0.0  # of the leg being driven (or just ended)
        self.legs.read(self.read(self.energy))

    def read(self, remaining: float, driven: float = 0.0) -> float:
        """Return a reading of ``remaining`` energy, ``driven`` into the current leg."""
        gauge = self.settings.gauge
        rho = gauge.correlation
        self.error = rho * self.error + math.sqrt(1.0 - rho * rho) * self.rng.standard_normal()
        value = remaining * (1.0 + gauge.noise * self.error)
        if gauge.quantum > 0.0:
            quantum = gauge.quantum * self.capacity
            value = quantum * round(value / quantum)
        self.latest = max(value, 0.0)
        if self.filter is not None:
            self.filter.read(self.latest, driven)
        return self.latest

    def drive(self, length: float, cost: float, spent: float,
              rate: tuple[float, float] = (0.0, 0.0),
              visit: tuple[float, float] = (0.0, 0.0)) -> Iterator[float]:
        """
        Read the gauge along a leg, its cost spent evenly (no leg closes on the way).

        Yields the distance left to the stop after each reading short of it.  The
        first reading ends the stay at the stop before (``self.stay``).  The filter
        predicts the leg's cost per unit length by ``rate`` and the stay before it by
        ``visit`` (means and variances, as the planner's model says).
        """
        self.stay = None
        self.leg_length = length
        if self.filter is not None:
            self.filter.leg(*rate, *visit)
        steps = max(1, math.ceil(length / self.settings.gauge.every))
        for step in range(1, steps + 1):
            self.legs.drove(length / steps)
            closed = self.legs.read(self.read(self.energy - spent - cost * step / steps,
                                              length * step / steps))
            if isinstance(closed, Stay):
                self.stay = closed
            if step < steps:
                yield length * (steps - step) / steps

    def arrive(self, spent: float, site: bool) -> Leg | None:
        """Read the gauge at a stop; return the leg that reading closes, as in the node."""
        self.legs.arrive(site)
        return self.legs.read(self.read(self.energy - spent, self.leg_length))

    def budget(self) -> np.ndarray | None:
        """Return the budget samples to plan on: the belief, or the newest reading spread."""
        settings = self.settings
        if self.latest <= 0.0:
            return None
        if self.filter is not None:
            samples = self.filter.belief().samples(settings.estimator.samples)
            return samples if samples.size else None
        return energy_spread(self.latest, settings.gauge.energy_uncertainty,
                             settings.estimator.samples)


class Estimate:
    """The budget samples the planner sees: conditioned on survival, or a battery estimator's."""

    def __init__(self, problem: Problem, world: World, settings: MissionSettings):
        self.problem, self.world, self.settings = problem, world, settings
        self.fusion = EnergyFilter(problem.cost_model)
        self.legs: list[float] = []  # edge lengths driven since the last reading
        self.error: float | None = None  # the estimator's standardized error, last decision

    def residual(self, spent: float, decision: int,
                 cost_model: CostModel) -> np.ndarray | None:
        """Return the samples after ``spent``, or None when nothing is left."""
        problem, world, estimator = self.problem, self.world, self.settings.estimator
        if estimator.noise == 0.0:
            samples = problem.budget[problem.budget > spent] - spent
            return samples if samples.size else None
        # A battery estimator: a noisy estimate of what is left, and its own spread.
        noise = world.noise[min(decision, len(world.noise) - 1)]
        rho = estimator.persistence
        self.error = noise[0] if self.error is None else (
            rho * self.error + math.sqrt(1.0 - rho * rho) * noise[0])
        estimate = (world.budget - spent) * (1.0 + estimator.noise * self.error)
        samples = estimate * (1.0 + estimator.noise * noise[1:])
        samples = samples[samples > 0.0]
        if estimator.fuse_energy and samples.size:
            self.fusion.cost_model = cost_model  # the learned predictive, as the node's
            samples = self.fusion.update(samples, self.legs)
            self.legs = []
        return samples if samples.size else None
