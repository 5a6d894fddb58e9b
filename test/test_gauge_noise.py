"""A gauge's readings are seen through its noise model, by the simulator and the node alike."""

import dataclasses
import math

import numpy as np
import pytest

from nco2_ros import Problem
from nco2_ros.energy.fusion import GaugeFilter
from nco2_ros.mission.settings import GaugeSettings, LearningSettings, MissionSettings
from nco2_ros.mission.world import Gauge, World
from nco2_ros.ros.energy_input import EnergyInput
from nco2_ros.ros.params import Settings

NOISE, CORRELATION, CAPACITY, QUANTUM = 0.01, 0.9, 3771.0, 0.01


def gauge_missions(missions, legs, seed):
    """Yield (belief, reading, truth) at every stop of simulated gauges as the simulator's."""
    rng = np.random.default_rng(seed)
    quantum = QUANTUM * CAPACITY
    for _ in range(missions):
        gauge = GaugeFilter(CORRELATION, quantum, NOISE)
        energy, error = CAPACITY, rng.standard_normal()

        def read(true, driven):
            nonlocal error
            error = CORRELATION * error + math.sqrt(1.0 - CORRELATION ** 2) * rng.standard_normal()
            value = quantum * round(true * (1.0 + NOISE * error) / quantum)
            return gauge.read(value, driven), value

        read(energy, 0.0)
        for _ in range(legs):
            length = 150.0
            cost = 0.5 * length + rng.exponential(0.5 * length)  # kappa 0.5
            gauge.leg(1.0, 0.5 ** 2)  # rate: kappa 0.5 + Exp(0.5) per unit
            for step in range(1, 4):
                read(energy - cost * step / 3, length * step / 3)
            energy -= cost
            belief, value = read(energy, length)
            yield belief, value, energy


def test_the_gauge_filter_is_calibrated_and_no_worse_than_the_newest_reading():
    beliefs, readings, truths = zip(*gauge_missions(150, 20, seed=3))
    means = np.array([b.mean for b in beliefs])
    sds = np.sqrt([b.variance for b in beliefs])
    z = (means - np.array(truths)) / sds
    # The belief is as wide as its error: planned on, its failure is the failure.
    assert abs(z.mean()) < 0.1 and 0.9 < z.std() < 1.1
    assert 0.87 < np.mean(np.abs(z) < 1.645) < 0.93
    assert (np.sqrt(np.mean((means - truths) ** 2))
            < np.sqrt(np.mean((np.array(readings) - truths) ** 2)))
    # Far narrower than the node's default spread of a reading (5 %) at the start.
    assert sds[0] < 0.02 * CAPACITY


def test_a_low_reading_moves_the_belief_less_and_readings_that_undo_it_move_it_back():
    def run(errors):
        """Return the belief's error at each reading: four legs of 200, four readings each."""
        gauge = GaugeFilter(CORRELATION, QUANTUM * CAPACITY, NOISE)
        gauge.read(CAPACITY, 0.0)
        beliefs, energy = [], CAPACITY
        for leg in range(4):
            gauge.leg(1.0, 0.2 ** 2)
            for step in range(1, 5):
                truth = energy - 200.0 * step / 4
                beliefs.append(gauge.read(truth + errors[4 * leg + step - 1], 50.0 * step).mean
                               - truth)
            energy -= 200.0
        return np.array(beliefs)

    assert np.allclose(run([0.0] * 16), 0.0)
    low = 2.0 * NOISE * (CAPACITY - 200.0)  # one reading 2 sds low, then the truth again
    noisy = run([0.0, 0.0, 0.0, -low] + [0.0] * 12)
    assert -0.7 * low < noisy[3] < 0.0  # the gain, not the whole error
    assert abs(noisy[-1]) < 0.05 * low


def test_a_gauge_restarts_on_a_recharge_and_a_perfect_one_reads_the_truth():
    gauge = GaugeFilter(CORRELATION)
    gauge.read(100.0, 0.0)
    gauge.leg(1.0, 0.25)
    belief = gauge.read(93.0, 10.0)
    assert (belief.mean, belief.variance) == (pytest.approx(93.0), pytest.approx(0.0, abs=1e-9))
    noisy = GaugeFilter(CORRELATION, relative=NOISE)
    noisy.read(100.0, 0.0)
    noisy.leg(1.0, 0.01)
    assert noisy.read(500.0, 10.0).mean == pytest.approx(500.0)  # a swapped battery
    with pytest.raises(ValueError, match='correlation'):
        GaugeFilter(1.0, relative=NOISE)


def test_the_simulator_plans_on_the_gauge_through_its_noise_model():
    rng = np.random.default_rng(0)
    problem = Problem.from_coordinates(rng.random((8, 2)), rng.random(8), 0, 7, 2.0, 0.1)
    gauge_settings = GaugeSettings(every=0.05, quantum=0.01, noise=0.01)
    settings = MissionSettings(gauge=gauge_settings,
                               learning=LearningSettings(learn_energy_model=False))
    world = World(problem, 0, 0, settings)
    gauge, spent = Gauge(problem, world, settings), 0.0
    errors = []
    for leg in (0.3, 0.2, 0.4, 0.25):
        cost = 0.5 * leg + rng.exponential(0.5 * leg)
        list(gauge.drive(leg, cost, spent, (1.0, 0.25)))  # kappa 0.5: a rate of 0.5 + Exp(0.5)
        spent += cost
        gauge.arrive(spent, True)
        budget = gauge.budget()
        errors.append((budget.mean() - (world.budget - spent)) / budget.std())
        # As wide as the gauge's noise (1 % and a quantum), not energy_uncertainty's 5 %.
        assert budget.std() < 0.02 * budget.mean()
    assert max(abs(e) for e in errors) < 3.0
    # Without a noise model (a perfect gauge) the planner spreads the reading, as the node.
    perfect = dataclasses.replace(settings, gauge=GaugeSettings(every=0.05))
    assert Gauge(problem, World(problem, 0, 0, perfect), perfect).budget().std() == (
        pytest.approx(0.05 * world.budget, rel=0.1))


class Log:
    """A logger and throttled warning that keep what they are told."""

    def __init__(self):
        self.said = []

    def info(self, text):
        self.said.append(text)

    warning = warn = info


def node_gauge(settings, readings):
    """Feed the node's energy input ``(meters driven, arrived, reading)``; the beliefs."""
    log = Log()
    energy = EnergyInput(log, log.warn)
    energy.learn(settings)
    planned = []
    for meters, arrived, value in readings:
        for _ in range(4):  # poses along the stretch
            energy.drove(meters / 4)
        if arrived:
            energy.arrive(site=True)
        samples, _ = energy.reading(np.array([value]), settings)
        planned.append(samples)
    return planned, log


def noisy_legs(rng, noise, correlation, legs=20, length=100.0):
    """Return ``(meters, arrived, reading)`` of a gauge along ``legs`` legs, and the truths."""
    readings, truths, energy, error = [(0.0, False, 3000.0)], [3000.0], 3000.0, 0.0
    for _ in range(legs):
        cost = 0.5 * length + rng.exponential(0.5 * length)  # kappa 0.5
        for step in range(1, 5):
            error = correlation * error + math.sqrt(1 - correlation ** 2) * rng.standard_normal()
            truth = energy - cost * step / 4
            readings.append((length / 4, step == 4, truth + noise * error))
            truths.append(truth)
        energy -= cost
    return readings, np.array(truths)


def test_the_node_sees_a_noisy_gauge_through_the_simulators_filter():
    noise, correlation, rng = 20.0, 0.5, np.random.default_rng(4)
    settings = Settings.from_mapping({'fuse_energy': True, 'gauge_noise_wh': noise,
                                      'gauge_correlation': correlation, 'kappa': 0.5,
                                      'learn_energy_model': False, 'battery_samples': 50})
    errors, raw_errors = [], []
    for _ in range(10):
        readings, truths = noisy_legs(rng, noise, correlation)
        planned, _ = node_gauge(settings, readings)
        assert all(samples.size == 50 for samples in planned)
        # The filter the simulator plans through, a leg ending at each arrival's reading.
        same = GaugeFilter(correlation, absolute=noise)
        same.rate = (1.0, 0.25)  # kappa 0.5: a leg's cost per meter is 0.5 + Exp(0.5)
        driven = 0.0
        for (meters, arrived, value), samples in zip(readings, planned):
            driven += meters
            belief = same.read(value, driven)
            assert samples.mean() == pytest.approx(belief.mean)
            assert samples.std() == pytest.approx(math.sqrt(belief.variance), rel=0.05)
            if arrived:
                same.leg(1.0, 0.25)
                driven = 0.0
        means = np.array([samples.mean() for samples in planned])
        errors.append(means - truths)
        raw_errors.append(np.array([value for _, _, value in readings]) - truths)
    rms = np.sqrt(np.mean(np.square(errors)))
    # Closer to the truth than the newest reading, and as wide as its error.
    assert rms < 0.95 * np.sqrt(np.mean(np.square(raw_errors)))
    assert 0.5 * rms < planned[-1].std() < 2.0 * rms
    # Without a noise model the node fuses as before: the reading's own spread weighs it.
    plain = Settings.from_mapping({'fuse_energy': True, 'learn_energy_model': False})
    samples, _ = node_gauge(plain, [(0.0, False, 3000.0), (50.0, False, 2970.0)])
    assert samples[-1].size == 1 and samples[-1][0] == pytest.approx(2970.0)


def test_one_low_reading_moves_the_node_belief_by_the_gain_and_the_next_undo_it():
    settings = Settings.from_mapping({'fuse_energy': True, 'gauge_noise_wh': 20.0,
                                      'kappa': 0.9, 'learn_energy_model': False})
    steady = [(0.0, False, 3000.0)] + [(10.0, False, 3000.0 - 10.0 * i) for i in range(1, 9)]
    low = list(steady)
    low[4] = (10.0, False, low[4][2] - 40.0)  # one reading 2 sds low
    exact, _ = node_gauge(settings, steady)
    noisy, _ = node_gauge(settings, low)
    gaps = [a.mean() - b.mean() for a, b in zip(exact[4:], noisy[4:])]
    assert 0.0 < gaps[0] < 0.7 * 40.0  # the gain, not the whole error
    # Each reading after it gives some back (the rest stays in the leg's learned rate).
    assert all(later < earlier for earlier, later in zip(gaps, gaps[1:]))
    assert gaps[-1] < 0.6 * gaps[0]
