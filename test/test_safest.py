"""The least-risk path: safer than the direct edge where sites split it; every method uses it."""

import itertools

import numpy as np
import pytest
from reference import brute_force_optimum, simple_paths
import torch

from nco2_ros import MaxIterations, Problem, solve, SolveParams
from nco2_ros.search.local_search import local_search
from nco2_ros.search.safest import least_risk_path
from test_risk import UniformCost

METHODS = ('baseline', 'nco2', 'local', 'milp')
# Start and goal one unit apart with two sites splitting the line in thirds, and two
# far-off sites.  One edge of length 1 is a single heavy-tailed exponential; three edges
# of a third each are an Erlang sum with a much lighter tail.
LINE = [[0.0, 0.0], [1 / 3, 0.01], [2 / 3, -0.01], [0.5, 3.0], [2.0, 2.0], [1.0, 0.0]]


def line_problem(budget, p_f):
    return Problem.from_coordinates(LINE, [0, 1, 1, 1, 1, 0], 0, 5, budget, p_f)


def exact(problem, path):
    return problem.cost_model.exceedance(problem.path_distances(path), problem.budget)


def short_paths(problem):
    """Yield the direct path and every path through one or two other vertices."""
    inner = [v for v in range(problem.num_vertices) if v not in (problem.start, problem.goal)]
    yield problem.start, problem.goal
    for size in (1, 2):
        for middle in itertools.permutations(inner, size):
            yield problem.start, *middle, problem.goal


def run(problem, method, seed=0):
    stop = None if method == 'milp' else MaxIterations(1)
    return solve(problem, SolveParams(method=method), stop, seed=seed)


def test_line_instance_needs_both_sites():
    problem = line_problem(1.4, 0.1)
    assert exact(problem, (0, 5)) > 0.15
    assert min(exact(problem, (0, v, 5)) for v in range(1, 5)) > 0.11
    assert exact(problem, (0, 1, 2, 5)) < 0.1
    assert brute_force_optimum(problem) == (2.0, (0, 1, 2, 5))


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_every_method_finds_the_path_through_two_sites(method, seed):
    problem = line_problem(1.4, 0.1)
    result = run(problem, method, seed)
    assert result.meets_pf
    assert result.path == (0, 1, 2, 5)
    assert result.failure == pytest.approx(exact(problem, result.path))


def test_walk_methods_fall_back_to_the_least_risk_search():
    # With seed 1 the walk admits no site (every one-site SAA check fails) and
    # returns the direct edge; the least-risk search then finds the two-site path.
    result = run(line_problem(1.4, 0.1), 'baseline', seed=1)
    assert result.stats.least_risk and result.meets_pf


def test_local_search_starts_from_the_safest_path_when_the_direct_edge_breaks_pf():
    found = local_search(line_problem(1.4, 0.1))
    assert found.origin == 'least_risk'
    assert found.path == (0, 1, 2, 5)
    assert local_search(line_problem(3.0, 0.1)).origin == 'direct'


def nothing_meets_problems():
    yield line_problem(1.2, 0.05)
    # Random sites around a goal 0.9 from the start; seeds where some path beats the direct edge.
    for seed in (20, 36):
        rng = np.random.default_rng(seed)
        points = rng.random((7, 2))
        points[-1] = points[0] + [0.9, 0.0]
        yield Problem.from_coordinates(points, rng.random(7), 0, 6, 1.25 * 0.9, 0.02)


@pytest.mark.parametrize('problem', list(nothing_meets_problems()))
@pytest.mark.parametrize('method', ['baseline', 'nco2', 'local'])
def test_when_nothing_meets_pf_the_result_is_no_riskier_than_any_short_path(problem, method):
    assert all(exact(problem, path) > problem.p_f for path in simple_paths(problem))
    safest_short = min(exact(problem, path) for path in short_paths(problem))
    assert safest_short < exact(problem, (problem.start, problem.goal))  # not trivial
    result = run(problem, method)
    assert not result.meets_pf and result.stats.least_risk
    assert result.failure <= safest_short + 1e-12
    assert result.reward == problem.path_reward(result.path)
    problem.check_path(result.path)


def test_least_risk_path_beats_short_paths_on_random_graphs():
    rng = np.random.default_rng(7)
    for n in (8, 15, 40):
        points = rng.random((n, 2))
        direct = float(np.linalg.norm(points[0] - points[-1]))
        problem = Problem.from_coordinates(points, np.ones(n), 0, n - 1, 1.4 * direct, 0.1)
        safest = least_risk_path(problem, torch.Generator().manual_seed(0))
        assert safest.failure.probability <= min(
            exact(problem, path) for path in short_paths(problem)) + 1e-12
        problem.check_path(safest.path)


def test_least_risk_path_with_budget_samples_and_a_model_without_moments():
    budgets = np.linspace(1.3, 1.5, 50)
    problem = Problem.from_coordinates(LINE, [0, 1, 1, 1, 1, 0], 0, 5, budgets, 0.1)
    assert least_risk_path(problem).path == (0, 1, 2, 5)
    sampled = Problem.from_coordinates(LINE, [0, 1, 1, 1, 1, 0], 0, 5, 1.05, 0.1,
                                       cost_model=UniformCost())
    safest = least_risk_path(sampled, torch.Generator().manual_seed(0))
    assert safest.failure.method == 'monte_carlo'
    sampled.check_path(safest.path)


def test_least_risk_path_on_a_loop_is_staying_put():
    problem = Problem.from_coordinates(LINE, [0, 1, 1, 1, 1, 0], 0, 0, 0.5, 0.1)
    safest = least_risk_path(problem)
    assert safest.path == (0, 0) and safest.failure.probability == 0.0
