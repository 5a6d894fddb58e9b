import time

import numpy as np
import pytest
import torch

from nco2_ros import (DeterministicCost, failure_probability, MaxRuntime, Problem,
                      ShiftedExponentialCost)
from nco2_ros.core.stop import Deadline
from nco2_ros.search.tsp_moves import shortened
from nco2_ros.solver.team import robot_problem, solve_team, Team, TeamParams
from nco2_ros.solver.team_moves import improve_routes


def field(robots=3, sites=40, seed=0, same_depot=False, budget=2.0):
    """Sites in the unit square; robot k starts and ends at vertex k (its depot)."""
    rng = np.random.default_rng(seed)
    points = rng.random((sites + robots, 2))
    if same_depot:
        points[:robots] = points[0]
    rewards = rng.random(sites + robots)
    rewards[:robots] = 0.0
    budgets = [budget * (1.0 + 0.25 * k) for k in range(robots)]
    return Team(tuple(Problem.from_coordinates(points, rewards, k, k, budgets[k], 0.1)
                      for k in range(robots)))


@pytest.mark.parametrize('method', ['joint', 'sequential'])
@pytest.mark.parametrize('same_depot', [False, True])
def test_each_robot_meets_its_own_pf_and_no_site_is_visited_twice(method, same_depot):
    team = field(same_depot=same_depot, seed=3)
    result = solve_team(team, TeamParams(method), MaxRuntime(1.0), seed=1)
    team.check_paths(result.paths)
    visited = [v for path in result.paths for v in path[1:-1]]
    assert len(visited) == len(set(visited)) and set(visited) <= set(team.sites)
    for robot, path, failure in zip(team.robots, result.paths, result.failures):
        exact = failure_probability(robot, path, torch.Generator()).probability
        assert exact == pytest.approx(failure, abs=1e-9) and exact <= robot.p_f + 1e-12
        assert path[0] == path[-1] == robot.start
    assert all(result.meets_pf) and result.total_reward == pytest.approx(sum(result.rewards))
    assert all(len(path) > 2 for path in result.paths)  # every robot collects something


def test_joint_gives_a_site_to_the_robot_next_to_it():
    # Two robots at opposite corners, each budget reaching only its own corner's sites:
    # whoever plans first must leave the other's corner alone.
    points = np.array([[0.0, 0.0], [1.0, 1.0], [0.1, 0.0], [0.0, 0.1], [0.9, 1.0], [1.0, 0.9]])
    rewards = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    robots = tuple(Problem.from_coordinates(points, rewards, k, k, 0.6, 0.1) for k in range(2))
    result = solve_team(Team(robots, names=('west', 'east')), TeamParams('joint'),
                        MaxRuntime(0.5))
    assert sorted(result.paths[0][1:-1]) == [2, 3] and sorted(result.paths[1][1:-1]) == [4, 5]
    assert result.total_reward == pytest.approx(4.0)


def test_a_robot_sub_problem_holds_its_depot_and_the_sites_it_may_visit():
    team = field(robots=2, sites=6)
    vertices, sub = robot_problem(team, 1, [5, 3, 7])
    assert vertices == [1, 3, 5, 7] and sub.start == sub.goal == 0  # a loop from its depot
    assert sub.distances[1, 2] == team.robots[1].distances[3, 5]
    assert np.array_equal(sub.rewards, team.robots[1].rewards[[1, 3, 5, 7]])


def test_teams_that_do_not_share_one_graph_are_refused():
    team = field(robots=2, sites=5)
    one, other = team.robots
    with pytest.raises(ValueError, match='at least one robot'):
        Team(())
    with pytest.raises(ValueError, match='rewards differ'):
        Team((one, Problem(other.distances, other.rewards * 2, 1, 1, 1.0, 0.1)))
    with pytest.raises(ValueError, match='distances differ'):
        Team((one, Problem(other.distances * 2, other.rewards, 1, 1, 1.0, 0.1)))
    with pytest.raises(ValueError, match='2 distinct labels'):
        Team((one, other), names=('a', 'a'))
    with pytest.raises(ValueError, match='method must be one of'):
        TeamParams('auction')
    with pytest.raises(ValueError, match='is on the paths of'):
        team.check_paths([(0, 3, 0), (1, 3, 1)])
    with pytest.raises(ValueError, match='passes depot'):
        team.check_paths([(0, 1, 0), (1, 1)])


def chao_like(robots=3, sites=40, tmax=1.2, seed=0, cost_model=None, budget=None):
    """Chao's Team Orienteering layout: start the first point, goal the last, integer scores."""
    rng = np.random.default_rng(seed)
    points = rng.random((sites + 2, 2))
    scores = rng.integers(1, 10, sites + 2).astype(float)
    scores[[0, -1]] = 0.0
    problem = Problem.from_coordinates(points, scores, 0, sites + 1,
                                       tmax if budget is None else budget, 0.1,
                                       cost_model or DeterministicCost())
    return Team((problem,) * robots)


def test_joint_collects_at_least_what_sequential_does_on_a_team_orienteering_field():
    team = chao_like()
    joint, sequential = (solve_team(team, TeamParams(method), MaxRuntime(0.9), seed=2)
                         for method in ('joint', 'sequential'))
    team.check_paths(joint.paths)
    assert all(joint.meets_pf) and joint.total_reward >= sequential.total_reward
    for robot, path in zip(team.robots, joint.paths):
        assert robot.path_distances(path).sum() <= 1.2 + 1e-12  # kappa 1: length <= tmax


def test_no_robot_of_sequential_starves_when_one_overruns(monkeypatch):
    # The first robot's solve takes the team's whole time (a cold process's first solve can):
    # the others still plan with at least half of their even split.
    import nco2_ros.solver.team as team_module

    asked = []
    solve = team_module.solve

    def overrunning(problem, params, stop, seed):
        asked.append(stop.seconds)
        if len(asked) == 1:
            time.sleep(0.6)
        return solve(problem, params, stop, seed=seed)

    monkeypatch.setattr(team_module, 'solve', overrunning)
    result = solve_team(chao_like(), TeamParams('sequential'), MaxRuntime(0.6), seed=0)
    assert len(asked) == 3 and min(asked[1:]) >= 0.45 * 0.6 / 3
    assert all(len(path) > 2 for path in result.paths)


def test_the_team_search_trades_sites_between_routes_and_keeps_every_route_feasible():
    # From routes that visit nothing, the search alone fills them; each route's length stays
    # within tmax and no site is visited twice; the same seeds and rounds, the same routes.
    team = chao_like(robots=2, sites=30, tmax=1.0, seed=4)
    empty = [(0, 31)] * 2

    def search(seed):
        return improve_routes(team, empty, Deadline(time.perf_counter() + 60.0),
                              np.random.default_rng(seed), torch.Generator(), 1000, rounds=30)

    found = search(0)
    team.check_paths(found.paths)
    assert found.iterations == 30 and found.paths == search(0).paths
    rewards = team.robots[0].rewards
    total = sum(rewards[list(path[1:-1])].sum() for path in found.paths)
    alone = solve_team(Team(team.robots[:1]), TeamParams('sequential'), MaxRuntime(0.3))
    assert total > alone.total_reward  # the second route collects too
    for path in found.paths:
        assert team.robots[0].path_distances(path).sum() <= 1.0 + 1e-12


def test_the_team_search_keeps_a_stochastic_robot_within_its_pf():
    # Shifted-exponential costs and budget samples: the screen's proxy (the mean length) is
    # not the check; every route the search returns still passes the exact one.
    budgets = np.linspace(1.0, 1.4, 16)
    team = chao_like(robots=2, sites=30, seed=5, cost_model=ShiftedExponentialCost(0.5),
                     budget=budgets)
    start = [(0, 31)] * 2
    found = improve_routes(team, start, Deadline(time.perf_counter() + 60.0),
                           np.random.default_rng(1), torch.Generator(), 1000, rounds=10)
    team.check_paths(found.paths)
    assert any(len(path) > 2 for path in found.paths)
    for robot, path in zip(team.robots, found.paths):
        assert failure_probability(robot, path, torch.Generator()).probability <= robot.p_f


def test_a_route_is_shortened_to_a_two_and_or_opt_optimum():
    points = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [2.0, 0.5], [3.0, 0.0]])
    d = Problem.from_coordinates(points, np.ones(6), 0, 5, 10.0, 0.1).distances
    crossing = np.array([0, 1, 2, 3, 4, 5])
    shorter = shortened(crossing, d, True)
    assert sorted(shorter.tolist()) == list(range(6)) and shorter[0] == 0 and shorter[-1] == 5
    length = (lambda path: d[path[:-1], path[1:]].sum())
    assert length(shorter) < length(crossing) - 0.1
    assert shortened(shorter, d, True).tolist() == shorter.tolist()  # a local optimum
