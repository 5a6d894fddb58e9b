import math

import numpy as np
import pytest
import scipy.linalg
import torch

from nco2_ros import failure_monte_carlo, failure_probability, Problem, score
from nco2_ros.core.costs import (CostModel, DeterministicCost, hypoexponential_tail, MixtureCost,
                                 ShiftedExponentialCost)
from nco2_ros.instances.generate import random_problem


def generator(seed=0):
    return torch.Generator().manual_seed(seed)


def test_samples_have_the_paper_distribution():
    model = ShiftedExponentialCost(kappa=0.5)
    samples = model.sample(torch.tensor([2.0, 0.0], dtype=torch.float64), 200_000, generator())
    assert samples[0].min() >= 1.0  # shift kappa * d
    assert samples[0].mean() == pytest.approx(2.0, rel=0.01)  # mean cost is d
    assert samples[0].std() == pytest.approx(1.0, rel=0.02)  # exponential part: std = mean
    assert torch.all(samples[1] == 0.0)


def test_single_edge_tail_by_hand():
    # c = 0.5 d + Exp(mean 0.5 d): Pr[c > B] = exp(-(B - 0.5 d) / (0.5 d)).
    model = ShiftedExponentialCost()
    assert model.exceedance(np.array([2.0]), np.array([3.0])) == pytest.approx(math.exp(-2.0))
    assert model.exceedance(np.array([2.0]), np.array([0.5])) == 1.0  # below the shift


def test_tail_with_equal_rates_is_erlang():
    # Sum of k Exp(1): Pr[X > t] = exp(-t) * sum_{i<k} t^i / i!.
    t = np.array([0.5, 2.0, 7.0])
    expected = [math.exp(-x) * sum(x ** i / math.factorial(i) for i in range(4)) for x in t]
    np.testing.assert_allclose(hypoexponential_tail(np.ones(4), t), expected, rtol=1e-10)


def test_tail_with_distinct_rates_matches_the_closed_form():
    means = np.array([0.3, 1.1, 2.5])
    rates = 1.0 / means
    t = np.array([0.1, 1.0, 4.0, 12.0])
    weights = [np.prod([rates[j] / (rates[j] - rates[i]) for j in range(3) if j != i])
               for i in range(3)]
    expected = [sum(w * math.exp(-r * x) for w, r in zip(weights, rates)) for x in t]
    np.testing.assert_allclose(hypoexponential_tail(means, t), expected, rtol=1e-9)


@pytest.mark.parametrize('shortest_mean', [0.3, 1e-6])  # uniformization / stiff: expm
def test_tail_with_distinct_rates_matches_the_closed_form_on_both_routes(shortest_mean):
    means = np.array([shortest_mean, 1.1, 2.5])
    rates = 1.0 / means
    t = np.array([0.5, 4.0, 12.0])
    weights = [np.prod([rates[j] / (rates[j] - rates[i]) for j in range(3) if j != i])
               for i in range(3)]
    expected = [sum(w * math.exp(-r * x) for w, r in zip(weights, rates)) for x in t]
    np.testing.assert_allclose(hypoexponential_tail(means, t), expected, rtol=1e-9)


def test_tail_of_a_long_path_agrees_with_the_matrix_exponential():
    means = np.random.default_rng(3).uniform(0.3, 5.0, 150)
    t = means.sum() * np.array([0.8, 1.0, 1.2, 1.5])
    rates = 1.0 / means
    sub_generator = np.diag(-rates) + np.diag(rates[:-1], k=1)
    expected = [scipy.linalg.expm(sub_generator * x)[0].sum() for x in t]
    np.testing.assert_allclose(hypoexponential_tail(means, t), expected, rtol=1e-9, atol=1e-15)


def test_tail_edge_cases():
    np.testing.assert_array_equal(hypoexponential_tail(np.ones(2), np.array([-1.0, 0.0])), [1, 1])
    np.testing.assert_array_equal(hypoexponential_tail(np.array([]), np.array([-1.0, 1.0])),
                                  [1, 0])


@pytest.mark.parametrize('budget', [2.5, [2.0, 2.3, 2.6, 3.1]])
def test_exact_and_monte_carlo_agree(budget):
    problem = random_problem(12, seed=11, budget=budget, p_f=0.1)
    paths = [[problem.start, *range(k), problem.goal] for k in (2, 4, 6)]
    for path in paths:
        path = list(dict.fromkeys(path[:-1])) + [problem.goal]  # drop accidental repeats
        if problem.start == problem.goal:
            continue
        exact = failure_probability(problem, path, generator())
        mc = failure_monte_carlo(problem, path, generator(1), num_samples=100_000)
        assert exact.method == 'exact' and mc.method == 'monte_carlo'
        assert abs(exact.probability - mc.probability) <= 4 * mc.standard_error + 1e-3


def test_exact_and_monte_carlo_agree_on_a_long_tsplib_like_path():
    rng = np.random.default_rng(0)
    points = rng.random((40, 2)) * 100
    path = list(range(40))
    length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
    problem = Problem.from_coordinates(points, rng.random(40), 0, 39, budget=1.1 * length,
                                       p_f=0.1)
    exact = failure_probability(problem, path, generator())
    mc = failure_monte_carlo(problem, path, generator(2), num_samples=100_000)
    assert 0.0 < exact.probability < 1.0
    assert abs(exact.probability - mc.probability) <= 4 * mc.standard_error + 1e-3


class UniformCost(CostModel):
    """A model without a closed form: cost uniform in [0.5 d, 1.5 d]."""

    def sample(self, distances, num_samples, generator):
        # A cost model samples arrays with a numpy Generator and tensors with a torch one.
        if isinstance(generator, np.random.Generator):
            unit = generator.random((*np.shape(distances), num_samples))
        else:
            unit = torch.rand((*distances.shape, num_samples), generator=generator,
                              dtype=distances.dtype)
        return distances[..., None] * (0.5 + unit)


def test_models_without_a_closed_form_fall_back_to_monte_carlo():
    problem = Problem.from_coordinates([[0, 0], [1, 0]], [0, 1], 0, 1, budget=1.25, p_f=0.1,
                                       cost_model=UniformCost())
    estimate = failure_probability(problem, [0, 1], generator(), num_samples=100_000)
    assert estimate.method == 'monte_carlo'
    assert estimate.probability == pytest.approx(0.25, abs=4 * estimate.standard_error + 1e-3)


def test_score_penalizes_only_the_excess_over_p_f():
    reward = torch.tensor([10.0, 10.0, 10.0])
    failure = torch.tensor([0.05, 0.1, 0.3])
    assert score(reward, failure, 0.1).tolist() == pytest.approx([10.0, 10.0, 8.0])


def test_tail_of_a_huge_budget_is_zero_without_overflow():
    from nco2_ros.core.costs import hypoexponential_tail

    with np.errstate(all='raise'):
        tail = hypoexponential_tail(np.array([3.0, 1.0, 2.0]), np.array([1e300, 1e5, 1.0]))
    assert tail[0] == 0.0 and tail[1] == 0.0 and 0.0 < tail[2] < 1.0


def test_an_exact_failure_asked_again_is_remembered(monkeypatch):
    from nco2_ros.core.costs import exact_failure, MixtureCost

    model = MixtureCost((0.5, 0.4), (0.9, 1.2), (0.6, 0.4))
    legs, budgets = np.array([1.0, 2.0, 0.5]), np.array([4.0, 4.5, 5.0])
    first = exact_failure(model, legs, budgets)
    assert first == pytest.approx(model.exceedance(legs, budgets), abs=0.0)
    calls = []
    monkeypatch.setattr(MixtureCost, 'exceedance', lambda *args: calls.append(args) or 0.5)
    assert exact_failure(model, legs.copy(), budgets.copy()) == first and not calls
    assert exact_failure(model, legs + 1.0, budgets) == 0.5 and len(calls) == 1

    class Unhashable(MixtureCost):
        __hash__ = None

    odd = Unhashable((0.5,), (1.0,), (1.0,))
    assert exact_failure(odd, legs, budgets) == 0.5  # computed, not remembered


@pytest.mark.parametrize('model', [ShiftedExponentialCost(0.3), DeterministicCost(),
                                   MixtureCost((0.2, 0.6), (0.8, 1.3), (0.25, 0.75))])
def test_models_sample_arrays_with_numpy_and_tensors_with_torch_alike(model):
    distances = np.array([[0.0, 1.0], [2.0, 0.5]])
    drawn = model.sample(distances, 40_000, np.random.default_rng(0))
    tensors = model.sample(torch.tensor(distances), 40_000, torch.Generator().manual_seed(0))
    assert isinstance(drawn, np.ndarray) and isinstance(tensors, torch.Tensor)
    assert drawn.shape == tuple(tensors.shape) == (2, 2, 40_000)
    for moment in (lambda x: x.mean(-1), lambda x: x.std(-1)):
        assert np.allclose(moment(drawn), moment(tensors.numpy()), rtol=0.03, atol=1e-9)
    same = model.sample(distances, 40_000, np.random.default_rng(0))
    assert np.array_equal(drawn, same)  # same seed, same draws
