import numpy as np
import pytest
import torch

from nco2_ros import failure_probability, MaxRuntime, Problem
from nco2_ros.solver.team import robot_problem, solve_team, Team, TeamParams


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
