"""Time limits hold inside iterations: the deadline, the fast insertion, skipped phases."""

import math
import sys
import time

import numpy as np
import pytest
import torch

from nco2_ros import FirstOf, MaxIterations, MaxRuntime, Problem, solve, SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.heatmap.heuristics import baseline_heatmap
from nco2_ros.search.insertion import greedy_insertion
from nco2_ros.search.local_search import local_search
from nco2_ros.core.risk import failure_probability
from nco2_ros.solver.solve import affordable_samples, METHODS
from nco2_ros.core.stop import Deadline, time_limit
from nco2_ros.heatmap.walk import construct, ProblemBatch

PASSED = Deadline(0.0)  # perf_counter's epoch is long gone


class OwnLimit:
    def __call__(self, progress):
        return False

    def time_limit(self):
        return 0.7


def test_a_rule_says_its_time_limit():
    assert time_limit(MaxRuntime(0.2)) == 0.2
    assert time_limit(MaxIterations(3)) is None and time_limit(None) is None
    assert time_limit(FirstOf(MaxIterations(3), MaxRuntime(0.5), MaxRuntime(0.2))) == 0.2
    assert time_limit(FirstOf(MaxIterations(3), OwnLimit())) == 0.7


def test_a_deadline_runs_out_on_the_clock():
    now = time.perf_counter()
    never = Deadline.of(MaxIterations(1), now)
    assert not never.bounded and not never.passed() and never.left() == math.inf
    soon = Deadline.of(MaxRuntime(60.0), now)
    assert soon.bounded and not soon.passed() and 59.0 < soon.left() <= 60.0
    assert Deadline.of(MaxRuntime(0.0), now).passed()


@pytest.mark.parametrize('loop', [False, True])
def test_greedy_insertion_returns_an_exactly_feasible_path(loop):
    for seed in range(4):
        base = random_problem(40, seed, budget=2.0, p_f=0.1)
        problem = Problem.from_coordinates(base.coordinates, base.rewards, 0,
                                           0 if loop else 39, budget=2.0, p_f=0.1)
        path, failure = greedy_insertion(problem, torch.Generator().manual_seed(0))
        problem.check_path(path)
        assert (path[0], path[-1]) == (problem.start, problem.goal)
        assert failure.probability == pytest.approx(
            failure_probability(problem, path, torch.Generator()).probability)
        assert failure.probability <= problem.p_f
        assert problem.path_reward(path) > problem.path_reward((problem.start, problem.goal))


def _replanned(problem, scale):
    """Return ``problem`` with its budget scaled: a budget update of the same graph."""
    return Problem(problem.distances, problem.rewards, problem.start, problem.goal,
                   problem.budget * scale, problem.p_f)


@pytest.mark.parametrize('scale', [0.9, 1.0, 1.1])
def test_insertion_from_a_followed_plan_keeps_it_where_it_fits(scale):
    problem = random_problem(200, 3, budget=4.0, p_f=0.1)
    followed, _ = greedy_insertion(problem, torch.Generator().manual_seed(0))
    update = _replanned(problem, scale)
    path, failure = greedy_insertion(update, torch.Generator().manual_seed(0),
                                     initial=followed)
    update.check_path(path)
    assert failure.probability == pytest.approx(
        failure_probability(update, path, torch.Generator()).probability)
    assert failure.probability <= update.p_f
    if scale >= 1.0:  # it still fits: nothing dropped, the rest in its order
        assert [v for v in path if v in followed] == list(followed)
    else:  # the fewest drops (a dropped vertex may come back elsewhere)
        assert len(set(followed) & set(path)) >= 0.8 * len(followed)
    cold, _ = greedy_insertion(update, torch.Generator().manual_seed(0))
    assert update.path_reward(path) >= 0.97 * update.path_reward(cold)


@pytest.mark.parametrize('seed', range(4))
def test_a_followed_plan_under_a_mixture_model_loses_few_vertices(seed):
    from nco2_ros.energy.model import EnergyModel, EnergyPrior

    # An uncertain energy rate: the moment proxy's tail is far lighter than the exact one
    # (on the node's paths it said 0.026 where the exact failure was 0.094).
    mixture = EnergyModel(EnergyPrior(1.0)).cost_model(1.0)
    base = random_problem(300, seed, budget=5.0, p_f=0.1)
    problem = Problem(base.distances, base.rewards, 0, base.goal, base.budget, 0.1, mixture)
    followed, _ = greedy_insertion(problem, torch.Generator().manual_seed(0))
    update = Problem(base.distances, base.rewards, 0, base.goal, base.budget * 0.95, 0.1,
                     mixture)
    path, failure = greedy_insertion(update, torch.Generator().manual_seed(0),
                                     initial=followed)
    assert failure.probability <= 0.1
    # (an additive correction of the proxy kept 0.93-0.97 of it)
    assert update.path_reward(path) >= 0.97 * update.path_reward(followed)


def test_insertion_refuses_a_followed_plan_between_other_ends():
    problem = random_problem(20, 0, budget=2.0, p_f=0.1)
    with pytest.raises(ValueError, match='initial path must run from start'):
        greedy_insertion(problem, torch.Generator(), initial=(1, 2, problem.goal))
    inner = next(v for v in range(problem.num_vertices) if v not in (problem.start, problem.goal))
    with pytest.raises(ValueError, match='outside'):
        greedy_insertion(problem, torch.Generator(), initial=(problem.start, 999, problem.goal))
    with pytest.raises(ValueError, match='revisits'):
        greedy_insertion(problem, torch.Generator(),
                         initial=(problem.start, inner, inner, problem.goal))


def test_a_solve_from_a_plan_is_no_worse_and_repeats_itself():
    problem = random_problem(300, 7, budget=5.0, p_f=0.1)
    followed, _ = greedy_insertion(problem, torch.Generator().manual_seed(0))
    limit = FirstOf(MaxIterations(1), MaxRuntime(0.05))
    for method in ('nco2', 'guided', 'local'):
        result = solve(problem, SolveParams(method=method), limit, 1, initial=followed)
        assert result.meets_pf and result.reward >= problem.path_reward(followed) - 1e-9
    again = [solve(problem, SolveParams(method='local'), MaxIterations(1), 1, initial=followed)
             for _ in range(2)]
    assert again[0].path == again[1].path
    small = random_problem(10, 1, budget=2.0, p_f=0.1)  # no insertion runs: checked anyway
    with pytest.raises(ValueError, match='outside'):
        solve(small, SolveParams(method='nco2'), initial=(small.start, 50, small.goal))


def test_greedy_insertion_with_no_time_left_returns_the_checked_direct_path():
    problem = random_problem(40, 1, budget=2.0, p_f=0.1)
    path, failure = greedy_insertion(problem, torch.Generator(), deadline=PASSED)
    assert path == (problem.start, problem.goal) and failure.probability <= problem.p_f


def test_a_walk_with_a_passed_deadline_returns_its_first_slice_unchanged():
    problem = random_problem(30, 2, budget=2.0, p_f=0.1)
    batch = ProblemBatch.from_problems([problem], 50, torch.Generator().manual_seed(0))
    heatmap = baseline_heatmap(batch.rewards, batch.costs)
    full = construct(batch, heatmap, 40, torch.Generator().manual_seed(3))
    cut = construct(batch, heatmap, 40, torch.Generator().manual_seed(3), deadline=PASSED)
    assert cut.paths.shape[1] == 2  # 40 rollouts in 20 slices
    assert torch.equal(cut.paths[0], full.paths[0, :2])
    assert torch.equal(cut.residual[0], full.residual[0, :2])
    same = construct(batch, heatmap, 40, torch.Generator().manual_seed(3), deadline=Deadline())
    assert torch.equal(same.paths, full.paths)


def test_local_search_with_a_passed_deadline_keeps_its_start():
    problem = random_problem(40, 1, budget=2.0, p_f=0.1)
    start, _ = greedy_insertion(problem, torch.Generator())
    found = local_search(problem, None, MaxIterations(100), torch.Generator(), initial=start,
                         deadline=PASSED)
    assert found.path == start and found.descents == 1


@pytest.mark.parametrize('method', METHODS)
def test_with_no_time_left_every_method_returns_a_checked_plan_without_sampling(method):
    problem = random_problem(40, 4, budget=2.0, p_f=0.1)
    result = solve(problem, SolveParams(method=method), MaxRuntime(0.0), seed=0)
    problem.check_path(result.path)
    assert result.meets_pf and result.failure <= problem.p_f
    assert result.stats.t_model == 0.0 and result.stats.rollouts == 0
    assert result.stats.milp is None


@pytest.mark.parametrize('method', METHODS)
def test_a_short_limit_on_a_large_graph_gives_at_least_the_insertions_plan(method):
    # 300 vertices, 0.1 s: the first iteration's samples alone would take ~0.4 s.
    problem = random_problem(300, 5, budget=4.0, p_f=0.1)
    inserted, _ = greedy_insertion(problem, torch.Generator().manual_seed(0))
    result = solve(problem, SolveParams(method=method), MaxRuntime(0.1), seed=0)
    assert result.meets_pf
    assert result.reward >= problem.path_reward(inserted) - 1e-9


def test_phases_shrink_or_skip_to_fit_the_time_left():
    edges = 200 ** 2
    assert affordable_samples(edges, 100, Deadline()) == 100
    assert affordable_samples(edges, 100, Deadline(time.perf_counter() + 3600.0)) == 100
    fewer = affordable_samples(edges, 100, Deadline(time.perf_counter() + 0.02), 'heatmap')
    assert fewer is None or fewer < 100
    assert affordable_samples(edges, 100, PASSED) is None


def test_without_a_time_limit_no_insertion_runs(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('greedy insertion without a time limit')

    # nco2_ros.solver.solve names the function in the package: the module is in sys.modules.
    monkeypatch.setattr(sys.modules['nco2_ros.solver.solve'], 'greedy_insertion', refuse)
    problem = random_problem(30, 6, budget=2.0, p_f=0.1)
    for method in ('baseline', 'nco2', 'local', 'guided'):  # the MILP's own run is long
        result = solve(problem, SolveParams(method=method), MaxIterations(2), seed=4)
        assert result.meets_pf and not result.stats.construction


def test_uniformization_matches_the_matrix_exponential_in_its_widened_range():
    from nco2_ros.core import costs

    means = np.random.default_rng(3).uniform(0.5, 1.5, 700)
    means[0] = 0.0035  # one short edge: many uniformization steps
    times = np.array([means.sum() * 0.9, means.sum() * 1.1])
    steps = (1.0 / means).max() * times.max()
    assert costs.UNIFORMIZATION_MAX_STEPS < steps <= 0.5 * means.size ** 2  # the new range
    assert costs.uniformized_tail(1.0 / means, times) == pytest.approx(
        costs.expm_tail(1.0 / means, times), abs=1e-9)


def test_a_small_graph_with_a_long_limit_skips_the_insertion(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('greedy insertion where the first iteration fits')

    monkeypatch.setattr(sys.modules['nco2_ros.solver.solve'], 'greedy_insertion', refuse)
    problem = random_problem(20, 6, budget=2.0, p_f=0.1)
    assert solve(problem, SolveParams(method='nco2'), MaxRuntime(5.0), seed=0).meets_pf


def test_the_laplace_inversion_matches_the_matrix_exponential_on_varied_paths():
    from nco2_ros.core import costs

    rng = np.random.default_rng(11)
    worst = 0.0
    for trial in range(24):
        m = int(rng.integers(1, 250))
        means = [rng.uniform(0.01, 2.0, m), rng.lognormal(0.0, 1.5, m),
                 0.7 + rng.uniform(0.0, 1e-6, m), rng.lognormal(0.0, 3.0, m)][trial % 4]
        total, spread = means.sum(), math.sqrt((means ** 2).sum())
        times = np.concatenate([total + spread * np.array([-2.0, -1.0, 0.0, 1.0, 2.0, 4.0]),
                                [total * 1e-3]])
        times = times[times > 0.0]
        got = costs.laplace_tail(means, times, costs.laplace_terms(means, times))
        worst = max(worst, float(np.abs(got - costs.expm_tail(1.0 / means, times)).max()))
    assert worst < 1e-8


def test_a_long_stiff_path_is_inverted_fast_and_right():
    from nco2_ros.core import costs

    means = np.random.default_rng(2).uniform(0.002, 2.0, 1500)
    budget = np.array([means.sum() * 1.05])
    steps = (1.0 / means).max() * budget[0]
    assert costs.LAPLACE_COST * costs.laplace_terms(means, budget) < steps  # takes Laplace
    assert costs.hypoexponential_tail(means, budget) == pytest.approx(
        costs.uniformized_tail(1.0 / means, budget), abs=1e-8)
