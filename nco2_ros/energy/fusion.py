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


def rate_moments(cost_model: CostModel) -> tuple[float, float]:
    """Return the mean and variance of a leg's cost per unit length (the gauge filter's rate)."""
    moments = cost_model.moments(np.ones(1))
    if moments is None:
        raise ValueError(f'{type(cost_model).__name__} has no moments to predict a gauge with')
    return float(moments[1][0]), float(moments[2][0])


class GaugeFilter:
    """
    The remaining energy given a gauge's readings, seen through the gauge's known noise model.

    A reading is ``energy * (1 + relative e) + absolute e`` rounded to ``quantum``,
    with ``e`` of sd 1 and AR(1)-correlated (``correlation``) from reading to
    reading.  Planned on alone, the newest reading lets its error decide: a low
    one makes the rest riskier than it is, the risk ledger's cap cuts sites or
    allowance, and the high reading after it does not give that back.  The
    filter weighs every reading with what was driven in between instead, so one
    reading's error moves the belief by the gain only, and readings that undo it
    move it back.

    A normal belief (a Kalman filter, the reading linearized at the prediction) of
    three states: the energy at the current leg's start, the leg's rate (energy
    per unit driven, one draw for the whole leg, as an edge's cost is one draw),
    and the reading's error.  A reading ``driven`` into the leg sees the first
    minus ``driven`` times the second, so what early readings show of the leg
    carries to the later ones.  The rounding is an independent error, uniform over
    a quantum.  A reading the prediction cannot explain, more than
    ``RESTART_SIGMAS`` sds away (a recharge, a swapped battery), starts the belief
    over from that reading.  The node (``fuse_energy`` with ``gauge_noise_wh``)
    and the simulator (a gauge with a noise model) run the same filter.
    """

    RESTART_SIGMAS = 4.0
    # Energy unknown before the first reading: a prior sd this many times that reading.
    FIRST_SPREAD = 10.0

    def __init__(self, correlation: float, quantum: float = 0.0, relative: float = 0.0,
                 absolute: float = 0.0) -> None:
        """``relative``, ``absolute``: the sd of a reading's error; ``quantum``: its rounding."""
        if not (0.0 <= relative < 1.0 and absolute >= 0.0 and 0.0 <= correlation < 1.0
                and quantum >= 0.0):
            raise ValueError(f'a gauge needs relative noise in [0, 1), absolute noise >= 0, '
                             f'correlation in [0, 1) and a quantum >= 0, got {relative!r}, '
                             f'{absolute!r}, {correlation!r}, {quantum!r}')
        self.relative, self.absolute, self.correlation = relative, absolute, correlation
        self.rounding = quantum * quantum / 12.0  # variance of a uniform rounding error
        self.mean: np.ndarray | None = None  # shape: (3,): leg start energy, leg rate, error
        self.cov = np.zeros((3, 3))
        self.rate = (0.0, 0.0)  # the current leg's rate prior, for a first reading on it
        self.driven = 0.0  # distance into the current leg at the newest reading

    def leg(self, rate_mean: float, rate_variance: float, spent: float = 0.0,
            spent_variance: float = 0.0, ended: float | None = None) -> None:
        """
        Start a leg whose rate is ``rate_mean`` with ``rate_variance``: the one before is done.

        ``ended``: the length of the leg before (the newest reading's distance
        into it by default); ``spent`` (``spent_variance``): energy spent at the
        stop before the new leg (a visit), besides travel.
        """
        self.rate = (rate_mean, rate_variance)
        ended = self.driven if ended is None else ended
        self.driven = 0.0
        if self.mean is None:
            return
        done = np.array([[1.0, -ended, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        self.mean = done @ self.mean + np.array([-spent, rate_mean, 0.0])
        self.cov = done @ self.cov @ done.T + np.diag([spent_variance, rate_variance, 0.0])

    def read(self, value: float, driven: float) -> EnergyBelief:
        """Fuse a reading ``driven`` into the current leg; return the belief now."""
        self.driven = driven
        if self.mean is None:
            self.start(value)
            return self.belief()
        rho = self.correlation
        mean, cov = self.mean.copy(), self.cov.copy()
        mean[2] *= rho  # the error's AR(1) step between two readings
        cov[2, :2] *= rho
        cov[:2, 2] *= rho
        cov[2, 2] = rho * rho * cov[2, 2] + 1.0 - rho * rho
        if not self.update(mean, cov, value):
            self.start(value)
        return self.belief()

    def start(self, value: float) -> None:
        """Start over from the reading ``value``, at the newest reading's place on the leg."""
        spread = (self.FIRST_SPREAD * max(abs(value), 1.0)) ** 2
        rate_mean, rate_variance = self.rate
        self.update(np.array([value + self.driven * rate_mean, rate_mean, 0.0]),
                    np.diag([spread, rate_variance, 1.0]), value, restart=False)

    def update(self, mean: np.ndarray, cov: np.ndarray, value: float,
               restart: bool = True) -> bool:
        """Fuse ``value`` into the prediction ``(mean, cov)``; False: unexplained (``restart``)."""
        energy = mean[0] - self.driven * mean[1]
        scale = 1.0 + self.relative * mean[2]
        gradient = np.array([scale, -self.driven * scale,
                             self.relative * energy + self.absolute])
        innovation = float(gradient @ cov @ gradient) + self.rounding
        residual = value - energy * scale - self.absolute * mean[2]
        if restart and (innovation <= 0.0 or abs(residual) > self.RESTART_SIGMAS
                        * math.sqrt(innovation)):
            return False
        gain = cov @ gradient / max(innovation, 1e-300)
        # Joseph form: the covariance stays symmetric and positive semidefinite.
        keep = np.eye(3) - np.outer(gain, gradient)
        self.mean = mean + gain * residual
        self.cov = keep @ cov @ keep.T + self.rounding * np.outer(gain, gain)
        return True

    def belief(self) -> EnergyBelief:
        """Return the belief of the energy now (at the newest reading)."""
        if self.mean is None:
            raise ValueError('no reading yet')
        share = np.array([1.0, -self.driven, 0.0])
        return EnergyBelief(float(share @ self.mean), max(float(share @ self.cov @ share), 0.0))
