"""The learned energy model: posterior coverage, correction, predictive failure, persistence."""

import json
import math

import numpy as np
import pytest
import torch

from nco2_ros.core.costs import MixtureCost, ShiftedExponentialCost
from nco2_ros.energy import EnergyModel, EnergyPrior
from nco2_ros.energy.legs import Leg, LegLog, Stay
from nco2_ros.instances.generate import random_problem
from nco2_ros.mission.settings import LearningSettings, MissionSettings, WorldSettings
from nco2_ros.mission.simulate import simulate
from nco2_ros.solver.solve import SolveParams
from nco2_ros.core.stop import MaxIterations


def drive(model, rate, kappa, legs, rng):
    """Update ``model`` with ``legs`` legs of a robot of this true rate and kappa."""
    for distance in rng.uniform(5.0, 30.0, legs):
        model.update(distance, rate * distance * (kappa + (1.0 - kappa) * rng.exponential()))


def test_the_posterior_covers_the_truth_at_its_nominal_rate():
    rng = np.random.default_rng(0)
    prior = EnergyPrior(2.0, rate_cv=0.15, kappa=0.5)
    log_sd = math.sqrt(math.log1p(0.15 ** 2))
    robots, covered = 600, 0
    for _ in range(robots):
        rate = 2.0 * math.exp(rng.normal(-0.5 * log_sd ** 2, log_sd))  # drawn from the prior
        model = EnergyModel(prior)
        drive(model, rate, 0.5, 6, rng)
        low, high = model.rate_interval(0.9)
        covered += low <= rate <= high
    assert 0.85 <= covered / robots <= 0.95, covered


def test_a_wrong_configuration_is_corrected_rate_and_kappa():
    rng = np.random.default_rng(3)
    model = EnergyModel(EnergyPrior(1.0, rate_cv=0.15, kappa=0.5, kappa_sd=0.2))
    drive(model, 1.3, 0.2, 200, rng)
    assert model.rate_mean == pytest.approx(1.3, rel=0.05)
    assert model.kappa_mean == pytest.approx(0.2, abs=0.1)
    assert model.outside_prior(sigmas=1.5) and model.observations == 200
    assert model.summary()['energy_per_meter_learned'] == model.rate_mean


def test_the_predictive_exact_failure_matches_monte_carlo_over_the_posterior():
    rng = np.random.default_rng(5)
    model = EnergyModel(EnergyPrior(1.0, rate_cv=0.2, kappa=0.5, kappa_sd=0.15))
    drive(model, 1.15, 0.35, 5, rng)
    predictive = model.cost_model()
    legs, budgets = np.array([10.0, 12.0, 8.0, 15.0]), np.array([55.0, 60.0, 65.0])
    exact = predictive.exceedance(legs, budgets)
    # Monte Carlo straight from the grid: (kappa, rate) per path, then the path's cost.
    count = 400_000
    weights = np.exp(model.log_posterior).ravel()
    cell = rng.choice(weights.size, count, p=weights / weights.sum())
    kappa = model.kappas[cell // model.rates.size]
    rate = model.rates[cell % model.rates.size]
    cost = (legs[:, None] * rate * (kappa + (1.0 - kappa) * rng.exponential(
        size=(legs.size, count)))).sum(0)
    # One leg: the model's own predictive draws and predict() agree with the grid.
    mean, sd = model.predict(10.0)
    one_leg = model.draw(10.0, count, rng)
    assert one_leg.mean() == pytest.approx(mean, rel=0.01)
    assert one_leg.std() == pytest.approx(sd, rel=0.02)
    monte_carlo = np.mean([(cost > b).mean() for b in budgets])
    stderr = math.sqrt(monte_carlo * (1.0 - monte_carlo) / count)
    assert 0.02 < exact < 0.5
    assert abs(exact - monte_carlo) < 4.0 * stderr + 0.003, (exact, monte_carlo)
    # The mixture's own samples share the rate along a path: the same answer.
    sampled = predictive.sample(torch.tensor(legs), count, torch.Generator().manual_seed(0))
    path_cost = sampled.sum(0).numpy()
    assert np.mean([(path_cost > b).mean() for b in budgets]) == pytest.approx(exact, abs=0.005)


def test_an_uncertain_rate_makes_long_plans_riskier_than_a_known_one():
    known = ShiftedExponentialCost(0.5)
    uncertain = EnergyModel(EnergyPrior(1.0, rate_cv=0.15)).cost_model()
    short, long = np.full(2, 10.0), np.full(40, 10.0)
    assert uncertain.exceedance(short, [40.0]) < 3.0 * known.exceedance(short, [40.0])
    assert uncertain.exceedance(long, [480.0]) > 10.0 * known.exceedance(long, [480.0])


def test_a_mixture_fails_as_the_weighted_sum_of_its_components():
    mixture = MixtureCost((0.2, 0.5, 0.8, 0.4), (0.8, 1.0, 1.3, 2.0), (0.3, 0.5, 0.2, 0.0))
    legs = np.array([3.0, 0.0, 4.0, 0.5, 5.0])  # a zero-length leg costs nothing
    budgets = np.array([9.0, 12.0, 15.5, 30.0])
    separately = sum(weight * ShiftedExponentialCost(kappa).exceedance(legs, budgets / scale)
                     for kappa, scale, weight in zip(mixture.kappas, mixture.scales,
                                                     mixture.weights))
    assert mixture.exceedance(legs, budgets) == pytest.approx(separately, rel=1e-9, abs=1e-12)


def test_a_single_component_mixture_is_a_scaled_shifted_exponential():
    mixture = MixtureCost((0.3,), (1.25,), (1.0,))
    legs = np.array([3.0, 4.0, 5.0])
    base = ShiftedExponentialCost(0.3)
    assert mixture.exceedance(legs, [20.0]) == pytest.approx(base.exceedance(legs, [16.0]))
    shift, mean, variance = mixture.moments(legs)
    np.testing.assert_allclose(mean, 1.25 * legs)
    np.testing.assert_allclose(variance, (1.25 * 0.7 * legs) ** 2)
    np.testing.assert_allclose(shift, 1.25 * 0.3 * legs)
    with pytest.raises(ValueError, match='sum to 1'):
        MixtureCost((0.5, 0.5), (1.0, 2.0), (0.5, 0.6))


def test_the_model_round_trips_and_refuses_corrupt_files(tmp_path):
    rng = np.random.default_rng(1)
    model = EnergyModel(EnergyPrior(0.8, rate_cv=0.1, kappa=0.4, kappa_sd=0.1, gauge_sd=0.5))
    drive(model, 0.9, 0.4, 7, rng)
    path = model.save(tmp_path / 'calibration' / 'robot.json')
    back = EnergyModel.load(path)
    assert back.prior == model.prior and back.observations == 7
    np.testing.assert_allclose(back.log_posterior, model.log_posterior)
    assert back.cost_model() == model.cost_model()
    assert [p.name for p in path.parent.iterdir()] == ['robot.json']  # no temporary left
    text = path.read_text()
    for broken, reason in ((text[:len(text) // 2], 'not JSON'),
                           (json.dumps({'format': 'other'}), 'not an energy model'),
                           (text.replace('"version": 1', '"version": 9'), 'version 9'),
                           (text.replace('"observations": 7', '"observations": -1'),
                            'malformed')):
        path.write_text(broken)
        with pytest.raises(ValueError, match=reason):
            EnergyModel.load(path)


def test_impossible_legs_are_refused_with_a_reason():
    model = EnergyModel(EnergyPrior(1.0))
    with pytest.raises(ValueError, match='finite distance'):
        model.update(-1.0, 2.0)
    with pytest.raises(ValueError, match='energy rose'):
        model.update(10.0, -5.0)
    model.update(0.0, 1.0)  # standing still: no information
    assert model.observations == 0


def test_missions_in_a_wrong_world_fail_more_and_learning_is_reproducible():
    problem = random_problem(15, seed=4, budget=2.0, p_f=0.1)
    params = SolveParams(method='baseline', num_rollouts=20, num_samples=50)
    base = MissionSettings(params=params, stop=MaxIterations(1))
    worse = MissionSettings(params=params, stop=MaxIterations(1),
                            world=WorldSettings(energy_scale=1.3))
    plain = simulate(problem, 'plan-once', 60, seed=2, settings=base)
    costly = simulate(problem, 'plan-once', 60, seed=2, settings=worse)
    assert costly.failures > plain.failures
    learning = MissionSettings(params=params, stop=MaxIterations(1),
                               world=WorldSettings(energy_scale=1.3),
                               learning=LearningSettings(learn_energy_model=True))
    first = simulate(problem, 'risk-budget', 8, seed=2, settings=learning)
    again = simulate(problem, 'risk-budget', 8, seed=2, settings=learning)
    assert first.outcomes == again.outcomes


def test_a_high_rate_gauge_gives_one_observation_per_leg():
    log = LegLog(rise_tolerance=0.5)
    energy, legs = 100.0, []
    for leg_length in (10.0, 6.0):
        for _ in range(50):  # 50 readings along the leg, 0.2 m apart
            log.drove(leg_length / 50)
            energy -= 1.2 * leg_length / 50
            legs.append(log.read(round(energy, 1)))
        log.arrive()
        log.drove(0.1)
        energy -= 0.12
        legs.append(log.read(energy))
    closed = [leg for leg in legs if isinstance(leg, Leg)]
    stays = [stay for stay in legs if isinstance(stay, Stay)]
    # 102 readings, two legs: from the first reading (0.2 m in) to the first one after
    # arriving (0.1 m on); the stay at that site until the next reading 0.12 m on; then
    # the next leg to the next arrival.
    assert [leg.distance for leg in closed] == pytest.approx([10.0 - 0.2 + 0.1,
                                                              6.0 - 0.12 + 0.1])
    for leg in closed:
        assert leg.energy == pytest.approx(1.2 * leg.distance, abs=0.1)
    [stay] = stays
    assert stay.distance == pytest.approx(0.12) and abs(stay.energy - 1.2 * 0.12) < 0.1
    log.drove(1.0)
    assert log.read(energy + 0.3) is not None  # within the gauge's noise: the stay ends
    log.drove(5.0)
    assert log.read(energy + 40.0) is None and log.distance == 0.0  # a recharge starts over


def test_the_energy_of_a_visit_is_learned_from_stays_and_kept_in_the_file(tmp_path):
    model = EnergyModel(EnergyPrior(1.0, site_energy=1.0, gauge_sd=0.1))
    assert model.site_energy_mean == 1.0 and model.stays == 0
    rng = np.random.default_rng(0)
    for _ in range(30):
        # Each stay: 3 +- 0.5 spent standing, and the travel of 2 m driven on, at rate 1.
        model.update_stay(3.0 + 0.5 * rng.standard_normal() + 2.0, distance=2.0)
    assert model.site_energy_mean == pytest.approx((1.0 + 30 * 3.0) / 31, abs=0.2)
    assert 0.05 < model.site_energy_sd < 0.2  # about 0.5 / sqrt(31)
    back = EnergyModel.load(model.save(tmp_path / 'robot.json'))
    assert (back.stays, back.site_energy_mean) == (30, pytest.approx(model.site_energy_mean))
    old = model.to_dict()
    del old['stays']  # a file from before stays were learned
    assert EnergyModel.from_dict(old).stays == 0
    with pytest.raises(ValueError, match='stays'):
        EnergyModel.from_dict({**model.to_dict(), 'stays': [-1, 0.0, 0.0]})


def test_a_gauge_read_only_at_stops_still_gives_one_leg_per_stop():
    log = LegLog(depart_distance=1.0)
    assert log.read(100.0) is None
    observed = []
    for energy in (96.0, 91.0, 85.0):  # one reading per arrival, none on the way
        log.drove(4.0)
        log.arrive()
        observed.append(log.read(energy))
    assert observed == [Leg(4.0, 4.0), Leg(4.0, 5.0), Leg(4.0, 6.0)]


def test_a_grid_centred_elsewhere_keeps_the_prior_and_reaches_a_far_rate(tmp_path):
    prior = EnergyPrior(1.0, rate_cv=0.3, kappa=0.5)
    default, here = EnergyModel(prior), EnergyModel(prior, centre=1.0)
    # The node's grid: around the configured rate, whatever the argument.
    assert np.array_equal(default.rates, here.rates)
    assert np.array_equal(default.log_posterior, here.log_posterior)
    far = EnergyModel(prior, centre=20.0)
    assert far.rates[0] < 20.0 < far.rates[-1] < 20.0 * default.rates[-1] + 1e-9
    # The prior is still the configured one, read on the shifted grid.
    marginal = np.exp(far.log_posterior).sum(0)
    assert far.rates[marginal.argmax()] == pytest.approx(far.rates[0])
    rng = np.random.default_rng(2)
    drive(far, 20.0, 0.5, 40, rng)
    # Not capped by the grid (the prior of cv 0.3 still pulls it in a little), and
    # flagged as far off; the node's grid cannot reach it.
    assert far.rate_interval()[0] > 2.5 * default.rates[-1] and far.outside_prior()
    drive(default, 20.0, 0.5, 40, np.random.default_rng(2))
    assert default.rate_interval()[1] <= default.rates[-1] < 6.0
    again = EnergyModel.load(far.save(tmp_path / 'far.json'))
    assert np.array_equal(again.rates, far.rates)
    assert again.rate_mean == pytest.approx(far.rate_mean)
    with pytest.raises(ValueError, match='centre'):
        EnergyModel(prior, centre=0.0)
