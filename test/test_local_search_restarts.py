"""Iterated local search's restarts: clusters of random size, the partner chain's route."""

import numpy as np
import pytest
import torch

from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import Deadline, MaxIterations
from nco2_ros.search import local_search as ls, restarts
from nco2_ros.search.checker import LocalSearchParams, PathChecker
from nco2_ros.search.local_search import local_search


def clustered_problem(seed: int = 0) -> Problem:
    """Sixty sites in four tight clusters around the depot, rewards growing with distance."""
    rng = np.random.default_rng(seed)
    centres = np.array([[5.0, 0.0], [-6.0, 1.0], [0.0, 7.0], [1.0, -8.0]])
    sites = [c + 0.4 * rng.standard_normal((15, 2)) for c in centres]
    points = np.concatenate([[[0.0, 0.0]]] + sites)
    rewards = np.concatenate([[0.0], np.round(np.linalg.norm(points[1:], axis=1))])
    return Problem.from_coordinates(points, rewards, start=0, goal=0, budget=30.0, p_f=0.1)


def checker(problem: Problem) -> PathChecker:
    return PathChecker(problem, LocalSearchParams(), np.random.default_rng(0), Deadline())


def test_cluster_restarts_of_any_size_keep_a_feasible_loop():
    problem = clustered_problem()
    check = checker(problem)
    path = local_search(problem, generator=torch.Generator().manual_seed(0)).path
    generator = np.random.default_rng(1)
    sizes = set()
    for _ in range(40):
        restarted = restarts.clustered(list(path), check, generator, restarts.CLUSTER_PATIENCE)
        assert restarted[0] == restarted[-1] == 0
        assert len(set(restarted[1:])) == len(restarted) - 1  # every site at most once
        assert check.feasible(restarted)
        sizes.add(len(set(restarted) - set(path)))
    assert max(sizes) > restarts.CLUSTER_SIZE  # some restarts bring in more than the small cluster


def test_a_repair_meets_p_f_even_from_every_site():
    problem = clustered_problem(1)
    check = checker(problem)
    repaired = restarts.repaired([0, 0], list(range(1, problem.num_vertices)), check)
    assert check.feasible(repaired)
    assert len(repaired) > 2
    assert len(set(repaired[1:])) == len(repaired) - 1


@pytest.mark.parametrize('seed', [0, 1])
def test_hedged_search_from_a_poor_start_finds_a_feasible_rich_path(seed):
    problem = clustered_problem(seed)
    poor = [0, 1, 0]
    found = local_search(problem, stop=MaxIterations(40),
                         generator=torch.Generator().manual_seed(seed), initial=tuple(poor),
                         hedge_direct=True)
    assert found.failure.probability <= problem.p_f
    assert found.reward > problem.path_reward(poor)
    assert found.descents == 40


def line_problem(near_reward: float) -> Problem:
    """Return a depot, two sites on a line, one far off it and one of ``near_reward`` beside."""
    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [1.5, 3.0], [1.5, 0.1]])
    rewards = np.array([0.0, 1.0, 1.0, 1.0, near_reward])
    return Problem.from_coordinates(points, rewards, start=0, goal=0, budget=12.0, p_f=0.1)


def test_an_equal_reward_swap_shortens_the_path():
    problem = line_problem(near_reward=1.0)
    check = checker(problem)
    path = [0, 1, 3, 2, 0]  # the far site 3 visited, the near site 4 of equal reward free
    swapped = ls.exchanged(path, check)
    assert sorted(swapped) == [0, 0, 1, 2, 4]
    assert problem.path_reward(swapped) == problem.path_reward(path)
    assert (problem.path_distances(swapped).sum() < problem.path_distances(path).sum() - 1.0)
    assert check.feasible(swapped)


def test_no_swap_gives_up_reward_for_length():
    problem = line_problem(near_reward=0.5)
    path = [0, 1, 3, 2, 0]
    assert ls.exchanged(path, checker(problem)) is path


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_a_sampled_rebuild_is_a_feasible_loop_of_sites_from_across_the_graph(seed):
    problem = clustered_problem(seed)
    check = checker(problem)
    path = list(local_search(problem, generator=torch.Generator().manual_seed(seed)).path)
    generator = np.random.default_rng(seed)
    clusters = set()
    for _ in range(10):
        rebuilt = restarts.sampled_rebuild(path, check, generator)
        assert rebuilt[0] == rebuilt[-1] == 0
        assert len(set(rebuilt[1:])) == len(rebuilt) - 1
        assert check.feasible(rebuilt)
        assert len(rebuilt) > 2
        clusters |= {(site - 1) // 15 for site in rebuilt[1:-1]}
    assert len(clusters) >= 2  # not one cluster's neighbourhood, as a cluster restart is


def test_a_bold_restart_walks_on_for_its_trial_before_the_chain_goes_back(monkeypatch):
    problem = clustered_problem()
    check = checker(problem)
    best = list(local_search(problem, generator=torch.Generator().manual_seed(0)).path)
    rebuilt = [0, best[1], 0]  # poorer than the best, feasible
    chain = ls.SearchChain(best)
    chain.descents, chain.stale = 5, restarts.CLUSTER_PATIENCE
    walks = []

    def perturbed(path, checker, generator, weights, stale):
        walks.append(path)
        return (rebuilt, True) if len(walks) == 1 else (path, False)

    monkeypatch.setattr(ls, 'perturbed', perturbed)
    monkeypatch.setattr(ls, '_descend', lambda path, checker: path)
    generator = np.random.default_rng(0)
    chain.step(check, generator, None)
    assert chain.current == rebuilt and chain.trial == ls.BOLD_TRIAL
    for _ in range(ls.BOLD_TRIAL):
        chain.step(check, generator, None)
    assert walks[1:] == [rebuilt] * ls.BOLD_TRIAL  # every restart of the trial from its path
    assert chain.current == best and chain.best == best and chain.trial == 0
