"""Fusing energy readings with the distance driven (nco2_ros.energy.fusion)."""

import numpy as np
import pytest

from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.energy.fusion import EnergyBelief, EnergyFilter, normal_quantiles

MODEL = ShiftedExponentialCost(0.5)


def test_driving_lowers_the_mean_by_the_expected_cost_and_widens_the_belief():
    belief = EnergyBelief(100.0, 4.0).driven(MODEL, [10.0, 20.0])
    # Shifted exponential: mean cost d, variance ((1 - kappa) d)^2 per edge.
    assert belief.mean == pytest.approx(70.0)
    assert belief.variance == pytest.approx(4.0 + 25.0 + 100.0)
    assert EnergyBelief(100.0, 4.0).driven(MODEL, []) == EnergyBelief(100.0, 4.0)


def test_fusion_weighs_readings_by_their_variance():
    fused = EnergyBelief(100.0, 4.0).fused(EnergyBelief(110.0, 4.0))
    assert (fused.mean, fused.variance) == pytest.approx((105.0, 2.0))
    fused = EnergyBelief(100.0, 1.0).fused(EnergyBelief(110.0, 9.0))
    assert fused.mean == pytest.approx(101.0)
    exact = EnergyBelief(100.0, 1.0).fused(EnergyBelief(90.0, 0.0))
    assert exact == EnergyBelief(90.0, 0.0)  # a reading without spread replaces the belief


def test_samples_are_quantiles_and_bad_beliefs_are_refused():
    samples = EnergyBelief(50.0, 4.0).samples(20)
    np.testing.assert_allclose(samples, 50.0 + 2.0 * normal_quantiles(20))
    assert samples.mean() == pytest.approx(50.0)
    assert EnergyBelief(50.0, 0.0).samples(20).tolist() == [50.0]
    assert EnergyBelief(0.5, 1.0).samples(20).min() > 0.0  # nothing <= 0 is left to plan on
    with pytest.raises(ValueError, match='variance >= 0'):
        EnergyBelief(1.0, -1.0)
    with pytest.raises(ValueError, match='at least one'):
        EnergyBelief.of(np.array([]))


def test_fused_readings_track_the_energy_better_than_the_newest_alone():
    # Readings with an independent 5 % error each, legs costing what the model says:
    # the fused belief's error is clearly smaller (and still covered by its spread).
    rng = np.random.default_rng(0)
    raw_errors, fused_errors, z_scores = [], [], []
    for _ in range(200):
        energy, fusion = 100.0, EnergyFilter(MODEL)
        for step in range(8):
            legs = [] if step == 0 else [5.0]
            if legs:
                energy -= 0.5 * 5.0 + rng.exponential(0.5 * 5.0)
            reading = energy * (1.0 + 0.05 * rng.standard_normal()) * (
                1.0 + 0.05 * normal_quantiles(20))
            planned = fusion.update(reading, legs)
        raw_errors.append(reading.mean() - energy)
        fused_errors.append(planned.mean() - energy)
        z_scores.append((fusion.belief.mean - energy) / np.sqrt(fusion.belief.variance))
    assert np.sqrt(np.mean(np.square(fused_errors))) < 0.8 * np.sqrt(
        np.mean(np.square(raw_errors)))
    assert 0.7 < np.std(z_scores) < 1.3  # calibrated: neither too narrow nor too wide


def test_a_reading_the_prediction_cannot_explain_restarts_the_belief():
    fusion = EnergyFilter(MODEL)
    first = 100.0 * (1.0 + 0.05 * normal_quantiles(20))
    np.testing.assert_array_equal(fusion.update(first), first)  # nothing to fuse with yet
    after = fusion.update(first - 10.0, [10.0])
    assert after.mean() == pytest.approx(90.0, abs=0.5)
    assert after.std() < (first - 10.0).std()  # two readings: a narrower belief
    charged = 2.0 * first
    np.testing.assert_array_equal(fusion.update(charged, [1.0]), charged)  # a recharge


def test_a_belief_with_nothing_left_gives_the_reading_back():
    fusion = EnergyFilter(ShiftedExponentialCost(0.95))  # nearly deterministic costs
    fusion.update(np.array([10.0, 11.0, 12.0]))
    # 25 m predict -14 +- 1.5; a wide reading around 10 is consistent with that, and the
    # fused belief has no quantile > 0: planning goes on with the reading, and from it.
    wide = np.array([0.5, 10.0, 19.5])
    np.testing.assert_array_equal(fusion.update(wide, [25.0]), wide)
    assert fusion.belief == EnergyBelief.of(wide)
