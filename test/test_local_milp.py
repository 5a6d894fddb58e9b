"""The practitioner's local search and the SAA-MILP against brute force."""

import itertools

import numpy as np
import pytest
from reference import brute_force_optimum
import torch

from nco2_ros import MaxIterations, MaxRuntime, Problem, solve, SolveParams
from nco2_ros.core.costs import CostModel
from nco2_ros.instances.generate import random_problem
from nco2_ros.search import local_search as local_search_module
from nco2_ros.search.checker import LocalSearchParams
from nco2_ros.search.local_search import SearchChain, next_chain, local_search
from nco2_ros.search.milp import MilpParams, solve_milp
from test_risk import UniformCost

LOCAL = SolveParams(method='local')
MILP = SolveParams(method='milp')


class DeterministicCost(CostModel):
    """Costs equal to distances: the SAA-MILP becomes the deterministic orienteering MILP."""

    def sample(self, distances, num_samples, generator):
        if isinstance(generator, np.random.Generator):  # the search samples arrays
            return np.repeat(np.asarray(distances)[..., None], num_samples, axis=-1)
        return distances.unsqueeze(-1).expand(*distances.shape, num_samples).clone()

    def exceedance(self, path_distances, budgets):
        return float(np.mean(np.sum(path_distances) > np.asarray(budgets)))


def deterministic_optimum(problem):
    inner = [v for v in range(len(problem.rewards)) if v not in (problem.start, problem.goal)]
    best = (problem.path_reward((problem.start, problem.goal)), (problem.start, problem.goal))
    for size in range(1, len(inner) + 1):
        for middle in itertools.permutations(inner, size):
            path = (problem.start, *middle, problem.goal)
            if sum(problem.path_distances(path)) <= problem.budget[0]:
                best = max(best, (problem.path_reward(path), path))
    return best


def deterministic(problem, start, goal):
    return Problem.from_coordinates(problem.coordinates, problem.rewards, start, goal,
                                    budget=1.6, p_f=0.1, cost_model=DeterministicCost())


@pytest.mark.parametrize('seed', range(4))
@pytest.mark.parametrize('loop', [False, True])
def test_milp_proves_the_deterministic_optimum(seed, loop):
    base = random_problem(7, seed=seed)
    problem = deterministic(base, 0, 0 if loop else 6)
    optimum, _ = deterministic_optimum(problem)
    result = solve(problem, MILP, MaxRuntime(30), seed=0)
    problem.check_path(result.path)
    assert result.stats.milp.status == 'Optimal'
    assert result.reward == pytest.approx(optimum)
    assert result.stats.milp.bound == pytest.approx(optimum, rel=1e-3)
    assert result.path[0] == problem.start and result.path[-1] == problem.goal


def test_milp_keeps_the_saa_constraint_and_reports_the_exact_failure():
    problem = random_problem(12, seed=5, budget=2.5, p_f=0.1)
    result = solve(problem, SolveParams(method='milp', milp_samples=50), MaxRuntime(5), seed=2)
    problem.check_path(result.path)
    outcome = result.stats.milp
    assert outcome.warm_start_accepted
    assert outcome.violated_samples <= 5  # floor(0.1 * 50)
    assert outcome.bound >= outcome.objective - 1e-9
    assert result.failure == pytest.approx(problem.cost_model.exceedance(
        problem.path_distances(result.path), problem.budget))
    assert result.meets_pf == (result.failure <= problem.p_f)
    assert outcome.t_first is not None and outcome.t_first <= outcome.t_best <= outcome.runtime


def test_milp_warm_start_that_breaks_the_saa_is_repaired_not_refused():
    problem = random_problem(10, seed=1, budget=2.0, p_f=0.1)
    tour = (problem.start, *[v for v in range(10) if v not in (problem.start, problem.goal)],
            problem.goal)
    outcome = solve_milp(problem, MilpParams(num_samples=40), MaxRuntime(10),
                         torch.Generator().manual_seed(0), warm_start=tour)
    assert outcome.warm_start_accepted and outcome.path is not None


def test_milp_parameters_are_validated():
    with pytest.raises(ValueError, match='alpha'):
        SolveParams(method='milp', milp_alpha=1.5)
    with pytest.raises(ValueError, match='num_samples'):
        SolveParams(method='milp', milp_samples=0)


@pytest.mark.parametrize('seed', range(3))
def test_local_search_is_near_the_brute_force_optimum(seed):
    problem = random_problem(7, seed=seed, budget=2.0, p_f=0.1)
    optimum, _ = brute_force_optimum(problem)
    result = solve(problem, LOCAL, MaxIterations(20), seed=0)
    problem.check_path(result.path)
    assert result.meets_pf and result.failure <= problem.p_f
    assert result.reward >= 0.9 * optimum


def test_local_search_never_returns_a_path_over_pf():
    for seed in range(5):
        problem = random_problem(40, seed=seed, budget=2.0, p_f=0.05)
        result = solve(problem, LOCAL, seed=seed)
        problem.check_path(result.path)
        assert result.failure <= problem.p_f
        assert result.failure == pytest.approx(problem.cost_model.exceedance(
            problem.path_distances(result.path), problem.budget))


def test_local_search_restarts_do_not_lose_reward_and_are_reproducible():
    problem = random_problem(60, seed=3, budget=2.0, p_f=0.1)
    one = local_search(problem, generator=torch.Generator().manual_seed(4))
    more = local_search(problem, stop=MaxIterations(10),
                        generator=torch.Generator().manual_seed(4))
    again = local_search(problem, stop=MaxIterations(10),
                         generator=torch.Generator().manual_seed(4))
    assert more.reward >= one.reward and more.descents == 10
    assert more.path == again.path


def test_local_search_on_a_loop_with_budget_samples_and_a_sampled_only_model():
    base = random_problem(15, seed=2)
    budget = np.random.default_rng(0).normal(2.0, 0.1, 20)
    problem = Problem.from_coordinates(base.coordinates, base.rewards, 3, 3, budget=budget,
                                       p_f=0.1, cost_model=UniformCost())
    result = solve(problem, LOCAL, seed=0)
    problem.check_path(result.path)
    assert result.path[0] == result.path[-1] == 3 and len(result.path) > 3
    assert result.failure_method == 'monte_carlo' and result.meets_pf


@pytest.mark.parametrize('cost_model', [None, UniformCost()])
def test_the_moment_proxy_screens_as_well_as_cost_samples(cost_model):
    # Large graphs screen with the proxy (no N^2 S samples); on a small one both run.
    rewards = {}
    for screen in ('samples', 'proxy'):
        for seed in range(3):
            base = random_problem(40, seed=seed, budget=2.0, p_f=0.1)
            problem = Problem.from_coordinates(base.coordinates, base.rewards, 0, 39,
                                               budget=[1.9, 2.0, 2.1], p_f=0.1,
                                               **({'cost_model': cost_model} if cost_model
                                                  else {}))
            found = local_search(problem, LocalSearchParams(screen=screen), MaxIterations(5),
                                 torch.Generator().manual_seed(seed))
            problem.check_path(found.path)
            assert found.failure.probability <= problem.p_f
            rewards.setdefault(screen, []).append(found.reward)
    assert np.mean(rewards['proxy']) >= 0.95 * np.mean(rewards['samples'])


def test_auto_screening_samples_small_graphs_only(monkeypatch):
    seen = []
    original = local_search_module.PathChecker.__init__

    def spy(self, problem, params, generator, deadline):
        seen.append(params.screen)
        original(self, problem, params, generator, deadline)

    monkeypatch.setattr(local_search_module.PathChecker, '__init__', spy)
    for n in (30, 250):
        local_search(random_problem(n, seed=1, budget=2.0, p_f=0.1))
    assert seen == ['samples', 'proxy']
    with pytest.raises(ValueError, match='screen'):
        LocalSearchParams(screen='exact')


def test_hopeless_budget_returns_the_direct_path_flagged():
    problem = random_problem(10, seed=0, budget=0.05, p_f=0.1)
    result = solve(problem, LOCAL, seed=0)
    assert result.path == (problem.start, problem.goal) and not result.meets_pf


@pytest.mark.parametrize('seed', range(4))
def test_hedging_with_the_direct_start_never_ends_below_either_start(seed):
    problem = random_problem(30, np.random.default_rng(seed), budget=2.0, p_f=0.1)
    # A poor start: the first feasible vertex of least reward.
    poor = min((v for v in range(problem.num_vertices) if v not in (problem.start, problem.goal)
                and local_search(problem, initial=(problem.start, v, problem.goal),
                                 stop=MaxIterations(1)).origin == 'initial'),
               key=lambda v: problem.rewards[v])
    start = (problem.start, poor, problem.goal)
    one = MaxIterations(1)
    alone = local_search(problem, stop=one, generator=torch.Generator().manual_seed(seed))
    stuck = local_search(problem, stop=one, generator=torch.Generator().manual_seed(seed),
                         initial=start)
    # Two descents: the given start's chain leads (it collects more), the direct one trails.
    hedged = local_search(problem, stop=MaxIterations(2),
                          generator=torch.Generator().manual_seed(seed), initial=start,
                          hedge_direct=True)
    assert hedged.reward >= max(alone.reward, stuck.reward) - 1e-12
    assert hedged.descents == 2 and hedged.failure.probability <= problem.p_f


def test_the_trailing_chain_gets_a_quarter_of_the_descents():
    problem = random_problem(10, seed=0)
    rich, poor = [0, 1, 2, 3, 9], [0, 1, 9]  # rewards: rich collects more
    assert problem.path_reward(rich) > problem.path_reward(poor)
    picks = []
    chains = [SearchChain(poor), SearchChain(rich)]
    for _ in range(40):
        chain = next_chain(chains, problem)
        chain.descents += 1
        picks.append(chain.best is rich)
    assert sum(picks) == 30  # the leader three of every four, from whichever position
    # On equal rewards the given start (the first chain) leads.
    tied = [SearchChain(poor), SearchChain(list(poor))]
    assert next_chain(tied, problem) is tied[0]


def test_nearest_neighbours_agree_with_and_without_coordinates():
    base = random_problem(700, seed=2, budget=2.0, p_f=0.1)
    # A copy of the matrix: what is known of one matrix is not known of the other.
    plain = Problem(base.distances.copy(), base.rewards, base.start, base.goal, 2.0, 0.1)
    assert plain.nearest_cost(8) > 0.0 and base.nearest_cost(8) > 0.0
    by_tree, by_rows = base.nearest(8), plain.nearest(8)
    assert by_tree.shape == by_rows.shape == (700, 8)
    assert all(set(a) == set(b) for a, b in zip(by_tree.tolist(), by_rows.tolist()))
    assert not any(v in row for v, row in enumerate(by_rows.tolist()))
    again = Problem(base.distances, base.rewards, base.start, base.goal, 3.0, 0.2)
    assert again.nearest(8) is by_tree and again.nearest_cost(8) == 0.0  # once per matrix


def test_large_graphs_insert_near_the_path_and_stay_within_pf():
    # 700 vertices: insertions scan the path's nearest neighbours, the proxy screens them.
    problem = random_problem(700, seed=5, budget=6.0, p_f=0.1)
    found = local_search(problem, stop=MaxIterations(2), generator=torch.Generator())
    problem.check_path(found.path)
    assert found.failure.probability <= problem.p_f and len(found.path) > 20


def test_two_opt_on_near_neighbours_undoes_a_crossing():
    from nco2_ros.search.insertion import greedy_insertion
    from nco2_ros.search.checker import PathChecker
    from nco2_ros.search.local_search import two_opt
    from nco2_ros.core.stop import Deadline

    problem = random_problem(700, seed=7, budget=6.0, p_f=0.1)
    path, _ = greedy_insertion(problem, torch.Generator())
    path = list(path)
    crossed = path[:5] + path[5:15][::-1] + path[15:]  # two long edges: a crossing
    checker = PathChecker(problem, LocalSearchParams(screen='proxy'), torch.Generator(),
                          Deadline())
    assert checker.nearest is not None
    shortened = two_opt(crossed, checker)
    assert sorted(shortened) == sorted(crossed)
    length = lambda p: problem.path_distances(p).sum()  # noqa: E731
    assert length(shortened) <= length(path) + 1e-9 < length(crossed)
