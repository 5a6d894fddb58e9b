"""
The planner's energy input: readings to the samples it plans on, and the model it learns.

:class:`EnergyInput` keeps what the node knows of the robot's energy use: the
energy model learned from the legs between readings (``learn_energy_model``,
loaded from and saved to ``calibration_file``), the distance driven since the
last reading, and the filter that fuses a reading with what that distance cost
(``fuse_energy``; with ``gauge_noise_wh`` > 0 the readings are seen through the
gauge's noise model, :class:`~nco2_ros.energy.fusion.GaugeFilter`, the filter the
mission simulator plans a noisy gauge's readings through).  It is ROS-free (the
node passes its logger and its throttled warning) and not locked: the node
serializes the calls.
"""

from __future__ import annotations

import math
import os
from typing import Callable, TYPE_CHECKING

import numpy as np

from nco2_ros.energy import EnergyModel
from nco2_ros.energy.fusion import EnergyFilter, GaugeFilter, rate_moments
from nco2_ros.energy.legs import learn, LegLog, Stay

if TYPE_CHECKING:  # the parameters' descriptors are ROS messages
    from nco2_ros.ros.params import Settings


class EnergyInput:
    """The learned energy model, the legs it learns from and the fusion of readings."""

    def __init__(self, logger, warn: Callable[[str], None]) -> None:
        """Start with no model; ``logger`` has ``info`` and ``warning``, ``warn`` is throttled."""
        self._logger, self._warn = logger, warn
        self.filter: EnergyFilter | None = None  # with fuse_energy
        self.gauge: GaugeFilter | None = None  # with fuse_energy and gauge_noise_wh > 0
        self.leg_driven = 0.0  # meters driven since the reading that started the leg
        self.arrived = False  # the robot reached a stop since the last reading
        self.model: EnergyModel | None = None  # with learn_energy_model
        self.legs = LegLog()  # readings and distances, cut into legs for the model
        self.driven = 0.0  # meters the robot moved since the last energy reading

    def learn(self, settings: Settings) -> None:
        """Start learning from the calibration file or the prior, or stop (as the settings say)."""
        if not settings.learn_energy_model:
            self.model = None
            return
        if self.model is not None:
            return
        model = EnergyModel(settings.energy_prior)
        path = settings.calibration_file
        if path:
            try:
                model = EnergyModel.load(path)
                self._logger.info(f'energy model from {path}: {model.observations} legs, '
                                  f'{model.rate_mean:.4g} +- {model.rate_sd:.2g} Wh/m')
            except FileNotFoundError:
                self._logger.info(f'no calibration file {path} yet: learning from the prior')
            except (OSError, ValueError) as error:
                # Kept aside, not overwritten by the prior's model at the next leg.
                aside = f'{path}.corrupt'
                try:
                    os.replace(path, aside)
                except OSError:
                    aside = path
                self._logger.warning(f'calibration file unusable ({error}); learning '
                                     f'from the prior (the file is now {aside})')
        self.legs.rise_tolerance = 4.0 * math.sqrt(2.0) * settings.gauge_noise_wh
        self.legs.depart_distance = 2.0 * settings.arrival_radius
        self.model = model

    def save(self, path: str) -> None:
        """Write the learned model to ``path`` (none: nothing to do); warn if it fails."""
        model = self.model
        if model is None or not path:
            return
        try:
            model.save(path)
        except OSError as error:
            self._warn(f'calibration file {path} not written: {error}')

    def drove(self, meters: float) -> None:
        """Add the distance between two poses to the leg and to what the next reading fuses."""
        self.driven += meters
        if math.isfinite(meters) and meters > 0.0:
            self.leg_driven += meters
        self.legs.drove(meters)

    def arrive(self, site: bool) -> None:
        """Mark that the robot reached a stop: a site (a stay follows) or the depot."""
        self.arrived = True
        self.legs.arrive(site=site)

    def reading(self, energy: np.ndarray, settings: Settings) -> tuple[np.ndarray, bool]:
        """Return the samples to plan on after a reading, and whether the model learned."""
        # The reading itself: a fused one leans on the model it would teach.
        learned = self._learn_leg(float(energy.mean()))
        arrived, self.arrived = self.arrived, False
        return self._fused(energy, settings, arrived), learned

    def _learn_leg(self, energy: float) -> bool:
        """Feed a reading to the leg log; learn from the leg it closes."""
        model = self.model
        leg = None if model is None else self.legs.read(energy)
        if leg is None:
            return False
        skipped = learn(model, leg)  # the simulator's learner learns through it too
        if skipped is not None:
            self._warn(f'energy model: {type(leg).__name__.lower()} ignored: {skipped}')
            return False
        if isinstance(leg, Stay):
            return True
        if model.outside_prior():
            self._warn(f'the robot spends {model.rate_mean:.4g} Wh/m, far from energy_per_meter '
                       f'{model.prior.energy_per_meter:g} (prior cv {model.prior.rate_cv:g}): '
                       'check the configuration')
        return True

    def _fused(self, energy: np.ndarray, settings: Settings, arrived: bool) -> np.ndarray:
        """Return the energy samples to plan on: the reading, or fused (``fuse_energy``)."""
        driven, self.driven = self.driven, 0.0
        if not settings.fuse_energy:
            self.filter = self.gauge = None
            return energy
        # What the robot is learned to spend predicts the legs (the configuration otherwise).
        learned = self.model
        model = (settings.cost_model if learned is None
                 else learned.cost_model(settings.energy_per_meter))
        if settings.gauge_noise_wh > 0.0:
            self.filter = None
            return self._through_gauge(energy, settings, model, arrived)
        self.gauge = None
        if self.filter is None:
            self.filter = EnergyFilter(model)
        self.filter.cost_model = model
        # The filter works in the cost model's unit, meters of travel.
        per_meter = settings.energy_per_meter
        return self.filter.update(energy / per_meter, [driven]) * per_meter

    def _through_gauge(self, energy: np.ndarray, settings: Settings, model,
                       arrived: bool) -> np.ndarray:
        """Return the gauge filter's belief after a reading (``arrived``: the first at a stop)."""
        gauge = self.gauge
        if gauge is None or (gauge.absolute, gauge.correlation) != (
                settings.gauge_noise_wh, settings.gauge_correlation):
            gauge = self.gauge = GaugeFilter(settings.gauge_correlation,
                                             absolute=settings.gauge_noise_wh)
        mean, variance = rate_moments(model)  # per meter, in meters of travel
        per_meter = settings.energy_per_meter
        rate = (mean * per_meter, variance * per_meter ** 2)
        if gauge.mean is None:
            gauge.rate = rate
        belief = gauge.read(float(energy.mean()), self.leg_driven)
        if arrived:
            # The first reading at a stop ends the leg; the next one starts at it.  A
            # visit's energy is left to the readings at the stop to show.
            gauge.leg(*rate, ended=self.leg_driven)
            self.leg_driven = 0.0
        planned = belief.samples(max(energy.size, settings.battery_samples))
        return planned if planned.size else energy
