"""
Fusing successive energy estimates with what the robot drove in between.

A battery estimator's reading of the remaining energy has an error of its
own at every update.  Planning on the newest reading alone lets those errors
decide: a replan acts on the optimistic readings (a plan that collects more
now fits) while the risk accounting of ``nco2_ros.mission.simulate`` follows each
reading's own view of the rest, so the mission's risk creeps up with the
number of replans (measured: ``benchmarks/results/missions``).  Fused, the
beliefs are one consistent sequence and the accounting holds again.

The belief is normal (a one-dimensional Kalman filter): between updates the
remaining energy falls by the cost of the distance driven (the cost model's
mean and variance for it), and each reading, taken as the normal of its
samples' mean and variance, is weighed by its variance.  A reading with no
spread (one value) replaces the belief.  The fusion assumes readings whose
errors are independent from one update to the next; an estimator whose error
persists (a biased state of charge) is fused into a belief narrower than it
should be.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import scipy.stats

from nco2_ros.core.costs import CostModel


@dataclass(frozen=True)
class EnergyBelief:
    """Normal belief of the remaining energy (the budget's units)."""

    mean: float
    variance: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mean) and math.isfinite(self.variance)
                and self.variance >= 0.0):
            raise ValueError(f'belief needs a finite mean and variance >= 0, got '
                             f'{self.mean!r}, {self.variance!r}')

    @classmethod
    def of(cls, samples: np.ndarray) -> EnergyBelief:
        """Return the normal with the samples' mean and (population) variance."""
        samples = np.asarray(samples, dtype=np.float64).ravel()
        if samples.size == 0:
            raise ValueError('a reading needs at least one energy sample')
        return cls(float(samples.mean()), float(samples.var()))

    def driven(self, cost_model: CostModel, legs) -> EnergyBelief:
        """Return the belief after driving ``legs`` (edge lengths; costs by the model)."""
        legs = np.asarray(legs, dtype=np.float64).ravel()
        if legs.size == 0:
            return self
        moments = cost_model.moments(legs)
        if moments is None:
            raise ValueError(f'{type(cost_model).__name__} has no moments to predict with')
        _, mean, variance = moments
        return EnergyBelief(self.mean - float(mean.sum()), self.variance + float(variance.sum()))

    def fused(self, reading: EnergyBelief) -> EnergyBelief:
        """Return the belief weighed with a new reading (the Kalman update)."""
        total = self.variance + reading.variance
        if reading.variance == 0.0 or total == 0.0:
            return reading
        gain = self.variance / total
        return EnergyBelief(self.mean + gain * (reading.mean - self.mean),
                            (1.0 - gain) * self.variance)

    def samples(self, count: int) -> np.ndarray:
        """Return ``count`` evenly spaced quantiles, ``(i + 0.5) / count``; only those > 0."""
        if count < 1:
            raise ValueError(f'count must be >= 1, got {count}')
        if self.variance == 0.0 or count == 1:
            values = np.array([self.mean])
        else:
            values = self.mean + math.sqrt(self.variance) * normal_quantiles(count)
        return values[values > 0.0]


def normal_quantiles(count: int) -> np.ndarray:
    """Return the standard normal's quantiles at ``(i + 0.5) / count`` (samples, no noise)."""
    return scipy.stats.norm.ppf((np.arange(count) + 0.5) / count)


def energy_spread(energy: float, relative_std: float, count: int) -> np.ndarray:
    """
    Return ``count`` budget samples of a normal energy estimate: its quantiles.

    Evenly spaced quantiles (``(i + 0.5) / count``) instead of random draws:
    the same message always gives the same samples, without sampling noise.
    Energy <= 0 stays as it is: an empty battery, or for :func:`energy_samples` to refuse.
    """
    if relative_std == 0.0 or count == 1 or energy <= 0.0:
        return np.array([energy])
    return energy * (1.0 + relative_std * normal_quantiles(count))


class EnergyFilter:
    """
    Fuses energy readings (sample arrays) with the legs driven between them.

    A reading the prediction cannot explain, more than ``RESTART_SIGMAS``
    standard deviations away (a recharge, a swapped battery, an estimator that
    reset), starts the belief over from that reading; so does one whose fusion
    leaves no energy > 0.
    """

    RESTART_SIGMAS = 4.0

    def __init__(self, cost_model: CostModel):
        self.cost_model = cost_model
        self.belief: EnergyBelief | None = None

    def update(self, samples: np.ndarray, legs=()) -> np.ndarray:
        """Return what to plan on after driving ``legs`` (edge lengths) and reading ``samples``."""
        samples = np.asarray(samples, dtype=np.float64).ravel()
        reading = EnergyBelief.of(samples)
        predicted = None if self.belief is None else self.belief.driven(self.cost_model, legs)
        if predicted is None or abs(reading.mean - predicted.mean) > self.RESTART_SIGMAS * (
                math.sqrt(predicted.variance + reading.variance)):
            self.belief = reading
            return samples
        fused = predicted.fused(reading)
        planned = fused.samples(samples.size)
        if planned.size == 0:
            # Nothing > 0 left would leave no budget to plan on, while the estimator still
            # reads some: it is trusted and the belief starts over from it.
            self.belief = reading
            return samples
        self.belief = fused
        return planned
