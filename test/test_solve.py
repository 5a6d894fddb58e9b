import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
from reference import brute_force_optimum, simple_paths
import torch

from nco2_ros import FirstOf, MaxIterations, MaxRuntime, Problem, solve, SolveParams
from nco2_ros.heatmap.walk import ProblemBatch
from nco2_ros.solver.solve import warm_up
from nco2_ros.instances.generate import random_problem
from nco2_ros.core.risk import failure_monte_carlo, failure_probability
from test_risk import UniformCost

SEARCH = SolveParams(method='baseline', num_rollouts=200, num_samples=400, greedy=False)
BASELINE = SolveParams(method='baseline')


def clear_instances(count, n, budget):
    """Random instances whose optimum is not a knife-edge for a 400-sample SAA check."""
    found = []
    for seed in range(200):
        problem = random_problem(n, seed=seed, budget=budget, p_f=0.1)
        reward, path = brute_force_optimum(problem)
        if len(path) < 4:
            continue
        failures = {p: problem.cost_model.exceedance(problem.path_distances(p), problem.budget)
                    for p in simple_paths(problem)}
        better = [f for p, f in failures.items() if problem.path_reward(p) > reward]
        if failures[path] <= 0.05 and all(f >= 0.2 for f in better):
            found.append((problem, reward))
        if len(found) == count:
            return found
    raise AssertionError('not enough clear instances')


@pytest.mark.parametrize('problem, optimum', clear_instances(4, 6, budget=2.0))
def test_finds_the_brute_force_optimum_on_tiny_instances(problem, optimum):
    result = solve(problem, SEARCH, MaxIterations(5), seed=0)
    problem.check_path(result.path)
    assert result.meets_pf and result.failure <= problem.p_f
    assert result.reward == pytest.approx(optimum)


def test_finds_the_optimum_of_a_loop_with_budget_samples():
    for seed in range(100):
        problem = random_problem(6, seed=seed, p_f=0.1)
        if problem.start == problem.goal:
            break
    rng = np.random.default_rng(0)
    problem = Problem.from_coordinates(problem.coordinates, problem.rewards, problem.start,
                                       problem.goal, budget=rng.normal(2.2, 0.1, 100), p_f=0.1)
    optimum, path = brute_force_optimum(problem)
    result = solve(problem, SEARCH, MaxIterations(5), seed=1)
    assert result.path[0] == result.path[-1] == problem.start
    assert result.meets_pf and result.failure <= problem.p_f
    assert result.reward == pytest.approx(optimum)


def test_same_seed_same_result():
    problem = random_problem(30, seed=4, budget=2.5, p_f=0.05)
    a, b = solve(problem, BASELINE, seed=3), solve(problem, BASELINE, seed=3)
    assert a.path == b.path and a.failure == b.failure
    generator_result = solve(problem, BASELINE, seed=torch.Generator().manual_seed(3))
    assert generator_result.path == a.path


@pytest.mark.parametrize('seed', range(4))
def test_paths_that_pass_a_noisy_saa_check_by_luck_are_not_returned(seed):
    # With S = 5 the in-walk estimate is crude: many constructed paths break P_f.
    problem = random_problem(25, seed=seed, budget=2.5, p_f=0.05)
    noisy = SolveParams(method='baseline', num_rollouts=100, num_samples=5)
    result = solve(problem, noisy, MaxIterations(3), seed=seed)
    problem.check_path(result.path)
    assert result.failure_method == 'exact'
    assert result.meets_pf and result.failure <= problem.p_f
    assert result.stats.evaluated_paths > 2  # some lucky paths were checked and refused


def test_returns_the_direct_path_when_nothing_meets_p_f():
    problem = Problem.from_coordinates([[0, 0], [3, 0], [1, 0]], [0, 5, 1], 0, 2, budget=0.6,
                                       p_f=0.05)
    result = solve(problem, BASELINE, seed=0)
    assert result.path == (0, 2) and not result.meets_pf
    assert result.failure > problem.p_f


def test_stopping_rules_bound_the_loop():
    problem = random_problem(20, seed=1, budget=2.0, p_f=0.1)
    assert solve(problem, BASELINE, MaxIterations(3)).stats.iterations == 3
    timed = solve(problem, BASELINE, FirstOf(MaxIterations(10_000), MaxRuntime(0.3)))
    assert 1 <= timed.stats.iterations < 10_000 and timed.runtime < 5.0
    # No time at all: no walk, the direct path (checked) is the plan.
    instant = solve(problem, BASELINE, MaxRuntime(0.0))
    assert instant.stats.iterations == 0 and instant.path == (problem.start, problem.goal)
    assert instant.meets_pf


def test_a_cost_model_without_closed_form_is_evaluated_by_monte_carlo():
    base = random_problem(10, seed=2, budget=2.5, p_f=0.1)
    problem = Problem.from_coordinates(base.coordinates, base.rewards, base.start, base.goal,
                                       budget=2.5, p_f=0.1, cost_model=UniformCost())
    result = solve(problem, BASELINE, seed=0)
    problem.check_path(result.path)
    assert result.failure_method == 'monte_carlo'
    p = result.failure  # 10,000 fresh samples: a binomial share's standard error
    assert result.failure_stderr == pytest.approx(math.sqrt(p * (1.0 - p) / 10_000))
    assert result.meets_pf


@pytest.mark.parametrize('method', ['nco2', 'baseline', 'guided'])
def test_large_graphs_walk_on_candidate_graphs(method, monkeypatch):
    problem = random_problem(60, seed=8, budget=3.0, p_f=0.1)
    params = SolveParams(method=method, num_rollouts=20, dense_vertices=40, candidates=6)
    drawn = []
    walk = ProblemBatch.from_problems

    def recorded(*args, **kwargs):
        batch = walk(*args, **kwargs)
        drawn.append(batch.costs.shape)
        return batch

    monkeypatch.setattr(ProblemBatch, 'from_problems', recorded)
    first, again = solve(problem, params, seed=2), solve(problem, params, seed=2)
    assert drawn and all(shape[:3] == (1, 60, 7) for shape in drawn)
    assert first.path == again.path and first.meets_pf and len(first.path) > 3
    problem.check_path(first.path)
    dense = solve(problem, dataclasses.replace(params, dense_vertices=60), seed=2)
    assert drawn[-1][:3] == (1, 60, 60) and dense.meets_pf


def test_candidate_graphs_walk_with_the_model_trained_on_them(monkeypatch):
    from nco2_ros.heatmap.network import CANDIDATE_WEIGHTS, DEFAULT_WEIGHTS

    module = sys.modules['nco2_ros.solver.solve']
    loaded = []
    cached = module._cached_model

    def recorded(path):
        loaded.append(path)
        return cached(path)

    monkeypatch.setattr(module, '_cached_model', recorded)
    problem = random_problem(30, seed=9, budget=3.0, p_f=0.1)
    solve(problem, SolveParams(method='nco2', num_rollouts=5, dense_vertices=20), seed=0)
    solve(problem, SolveParams(method='nco2', num_rollouts=5), seed=0)
    solve(problem, SolveParams(method='nco2', num_rollouts=5, dense_vertices=20,
                               model_path=str(DEFAULT_WEIGHTS)), seed=0)
    assert loaded == [str(CANDIDATE_WEIGHTS), None, str(DEFAULT_WEIGHTS)]


def test_bad_parameters_are_rejected():
    for bad in (dict(method='tabu'), dict(num_rollouts=0), dict(num_samples=-1),
                dict(candidates=0), dict(dense_vertices=True),
                dict(num_rollouts=2.5), dict(active_search_iterations=-1),
                dict(active_search_lr=0.0), dict(objective='adam')):
        with pytest.raises(ValueError):
            SolveParams(**bad)
    with pytest.raises(ValueError):
        MaxIterations(0)
    with pytest.raises(ValueError):
        MaxRuntime(-1.0)


@pytest.fixture(scope='module')
def random_weights(tmp_path_factory):
    from nco2_ros.heatmap.network import HeatmapModel, initialize, save_model

    model = HeatmapModel()
    initialize(model, torch.Generator().manual_seed(0))
    return str(save_model(model, tmp_path_factory.mktemp('weights') / 'random.pt'))


def test_nco2_with_active_search_reports_the_timing_split(random_weights):
    problem = random_problem(30, seed=7, budget=2.0, p_f=0.1)
    params = SolveParams(method='nco2', active_search_iterations=4, num_rollouts=20,
                         model_path=random_weights)
    result = solve(problem, params, seed=0)
    problem.check_path(result.path)
    assert result.method == 'nco2' and result.meets_pf and result.failure <= problem.p_f
    assert result.stats.iterations == 4 and result.stats.rollouts == 5 * 20
    assert result.stats.t_model > 0 and result.stats.t_as > 0 and result.stats.t_path > 0
    assert solve(problem, params, seed=0).path == result.path  # same seed, same path
    timed = solve(problem, SolveParams(method='nco2', active_search_iterations=10_000,
                                       model_path=random_weights), MaxRuntime(0.2), seed=0)
    assert timed.stats.iterations < 10_000


def test_nco2_names_a_missing_weights_file(tmp_path):
    problem = random_problem(10, seed=0)
    with pytest.raises(ValueError, match='missing.pt'):
        solve(problem, SolveParams(method='nco2', model_path=str(tmp_path / 'missing.pt')))


def test_nco2_uses_the_shipped_weights_by_default():
    problem = random_problem(40, seed=8, budget=2.0, p_f=0.05)
    result = solve(problem, SolveParams(method='nco2'), seed=0)
    assert result.meets_pf and result.reward > 0


def test_every_method_honours_a_time_limit():
    from nco2_ros.instances.generate import random_problem

    problem = random_problem(60, 3, budget=2.5, p_f=0.1)
    for method in ('baseline', 'nco2', 'local'):
        # Iteration counts far beyond what 0.3 s allows: only the time limit can end them.
        params = SolveParams(method=method)
        result = solve(problem, params, FirstOf(MaxIterations(10 ** 6), MaxRuntime(0.3)))
        assert result.runtime < 3.0, method
        assert result.stats.iterations > 1, method


@pytest.mark.parametrize('budget, reward', [(1e300, 1.0), (40.0, 1e300), (1e38, 1e300)])
@pytest.mark.parametrize('method', ['baseline', 'nco2', 'local'])
def test_huge_budgets_and_rewards_plan_sites(budget, reward, method):
    # float32 inside the walk and the local search's screen: beyond its range values are
    # rescaled or capped, never left to overflow into a plan without sites.
    points = np.random.default_rng(0).random((12, 2)) * 10.0
    problem = Problem.from_coordinates(points, np.r_[0.0, np.full(10, reward), 0.0], 0, 11,
                                       budget, 0.1)
    result = solve(problem, SolveParams(method=method))
    assert result.meets_pf and len(result.path) - 2 >= (10 if budget > 1e30 else 5)


def test_active_search_steps_exactly_like_torch_adamw():
    from nco2_ros.heatmap.active_search import AdamW
    start = torch.randn(4, 6, generator=torch.Generator().manual_seed(0))
    mine, theirs = start.clone().requires_grad_(True), start.clone().requires_grad_(True)
    ours, reference = AdamW(mine, lr=0.1), torch.optim.AdamW([theirs], lr=0.1)
    for _ in range(25):
        mine.grad = None
        reference.zero_grad()
        for tensor in (mine, theirs):
            ((tensor ** 3).sum() + tensor.sin().sum()).backward()
        ours.step()
        reference.step()
    assert torch.equal(mine, theirs)


def test_a_fresh_solve_with_active_search_does_not_import_the_compiler_stack():
    # torch.optim.Optimizer imports torch._dynamo (1.4-1.7 s in a fresh process).
    code = ('import sys; from nco2_ros import Problem, solve, SolveParams, MaxIterations; '
            'p = Problem.from_coordinates([[0, 0], [1, 0], [1, 1], [0, 1]], [0, 1, 1, 0], '
            'start=0, goal=3, budget=5.0, p_f=0.1); '
            'solve(p, SolveParams(method="nco2", active_search_iterations=3), '
            'MaxIterations(3), seed=0); '
            'print("torch._dynamo" in sys.modules)')
    output = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            check=True).stdout
    assert output.strip().splitlines()[-1] == 'False'


def test_guided_walks_the_heatmap_then_searches_locally_within_pf():
    problem = random_problem(30, seed=7, budget=2.0, p_f=0.1)
    params = SolveParams(method='guided')
    first = solve(problem, params, MaxIterations(3), seed=5)
    again = solve(problem, params, MaxIterations(3), seed=5)
    assert first.path == again.path and first.meets_pf and first.failure <= 0.1
    assert first.stats.iterations == 3 and first.stats.rollouts == params.num_rollouts
    walk_only = solve(problem, SolveParams(method='nco2'), MaxIterations(1), seed=5)
    assert first.reward >= walk_only.reward - 1e-9  # the search starts from the walk's best
    timed = solve(problem, params, MaxRuntime(0.3), seed=5)
    assert timed.runtime < 0.3 + 0.5 and timed.meets_pf


@pytest.mark.parametrize('method', ['nco2', 'baseline', 'local', 'guided', 'milp'])
def test_warm_up_solves_a_tiny_problem_with_every_method(method):
    result = warm_up(SolveParams(method=method, active_search_iterations=50))
    assert result.meets_pf and len(result.path) == 6  # every site


def test_a_vertex_service_is_budget_the_travel_cannot_use():
    problem = random_problem(8, seed=3, budget=np.array([2.0, 2.4, 2.8]), p_f=0.1)
    service = np.zeros(8)
    service[[2, 5]] = 0.3, 0.2
    served = dataclasses.replace(problem, service=service)
    path = (problem.start, 2, 5, 4, problem.goal)
    less = dataclasses.replace(problem, budget=problem.budget - 0.5)
    generator = torch.Generator().manual_seed(0)
    assert (failure_probability(served, path, generator).probability
            == pytest.approx(failure_probability(less, path, generator).probability))
    monte_carlo = failure_monte_carlo(served, path, torch.Generator().manual_seed(1),
                                      200_000)
    exact = failure_probability(served, path, generator).probability
    assert monte_carlo.probability == pytest.approx(exact, abs=4 * monte_carlo.standard_error)
    with pytest.raises(ValueError, match='service'):
        dataclasses.replace(problem, service=-service)


# milp adds the service to its arc costs the same way; its SAA solve takes a minute here.
@pytest.mark.parametrize('method', ['baseline', 'local', 'nco2', 'guided'])
def test_every_method_plans_around_a_site_whose_service_takes_the_budget(method):
    problem = random_problem(10, seed=5, budget=2.0, p_f=0.1)
    params = SolveParams(method=method, num_rollouts=50)
    free = solve(problem, params, MaxIterations(3), seed=0)
    site = max(free.path[1:-1], key=lambda v: problem.rewards[v])
    service = np.zeros(problem.num_vertices)
    service[site] = 1.9  # a long sampling stop: nothing but the way home fits after it
    served = dataclasses.replace(problem, service=service)
    result = solve(served, params, MaxIterations(3), seed=0)
    assert result.meets_pf and site not in result.path
    assert result.failure == pytest.approx(
        failure_probability(served, result.path, torch.Generator()).probability)
