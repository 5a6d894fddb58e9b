import math

import numpy as np
import pytest

from nco2_ros import Problem, ShiftedExponentialCost
from nco2_ros.instances.generate import (BUDGET_RANGE, FAILURE_LEVELS, random_problem,
                                         random_problems)
from nco2_ros.core.problem import euclidean_distances

SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


def square(**overrides):
    kwargs = dict(coordinates=SQUARE, rewards=[0.0, 1.0, 2.0, 3.0], start=0, goal=3,
                  budget=5.0, p_f=0.1)
    kwargs.update(overrides)
    return Problem.from_coordinates(**kwargs)


def test_distances_rewards_and_budget_are_stored_read_only():
    problem = square()
    assert problem.num_vertices == 4
    assert problem.distances[0, 2] == pytest.approx(math.sqrt(2.0))
    assert problem.budget.shape == (1,)
    for array in (problem.distances, problem.rewards, problem.budget, problem.coordinates):
        with pytest.raises(ValueError):
            array[0] = 1.0
    with pytest.raises(AttributeError):
        problem.p_f = 0.2


def test_input_arrays_are_copied():
    rewards = np.array([0.0, 1.0, 2.0, 3.0])
    problem = square(rewards=rewards)
    rewards[1] = 100.0
    assert problem.rewards[1] == 1.0


def test_budget_samples_are_kept():
    problem = square(budget=[4.0, 5.0, 6.0])
    np.testing.assert_array_equal(problem.budget, [4.0, 5.0, 6.0])


def test_reward_counts_every_vertex_but_the_start():
    problem = square()
    assert problem.path_reward([0, 1, 2, 3]) == 6.0
    assert problem.path_reward([0, 3]) == 3.0
    loop = square(goal=0, rewards=[5.0, 1.0, 2.0, 3.0])
    assert loop.path_reward([0, 2, 0]) == 7.0  # the goal closes the loop: counted on arrival


@pytest.mark.parametrize('overrides, message', [
    (dict(coordinates=[[0.0, 0.0], [math.nan, 1.0], [1.0, 1.0], [0.0, 1.0]]), 'finite'),
    (dict(coordinates=[[0.0, 0.0], [math.inf, 1.0], [1.0, 1.0], [0.0, 1.0]]), 'finite'),
    (dict(rewards=[0.0, -1.0, 2.0, 3.0]), 'non-negative'),
    (dict(rewards=[0.0, math.nan, 2.0, 3.0]), 'finite'),
    (dict(rewards=[0.0, 1e308, 1e308, 3.0]), 'finite sum'),
    (dict(rewards=[0.0, 1.0]), 'shape'),
    (dict(start=4), 'start'),
    (dict(goal=-1), 'goal'),
    (dict(start=1.5), 'integer'),
    (dict(budget=0.0), 'budget'),
    (dict(budget=-3.0), 'budget'),
    (dict(budget=math.nan), 'budget'),
    (dict(budget=[1.0, math.inf]), 'budget'),
    (dict(budget=[]), 'budget'),
    (dict(p_f=0.0), 'p_f'),
    (dict(p_f=1.0), 'p_f'),
    (dict(p_f=math.nan), 'p_f'),
])
def test_validation_rejects_bad_input_with_a_clear_message(overrides, message):
    with pytest.raises(ValueError, match=message):
        square(**overrides)


def test_validation_rejects_tiny_and_malformed_graphs():
    with pytest.raises(ValueError, match='at least 2'):
        Problem(distances=[[0.0]], rewards=[1.0], start=0, goal=0, budget=1.0, p_f=0.1)
    with pytest.raises(ValueError, match='square'):
        Problem(distances=np.zeros((2, 3)), rewards=[1.0, 1.0], start=0, goal=1,
                budget=1.0, p_f=0.1)
    with pytest.raises(ValueError, match='non-negative'):
        Problem(distances=[[0.0, -1.0], [1.0, 0.0]], rewards=[1.0, 1.0], start=0, goal=1,
                budget=1.0, p_f=0.1)
    with pytest.raises(ValueError, match='diagonal'):
        Problem(distances=[[1.0, 1.0], [1.0, 0.0]], rewards=[1.0, 1.0], start=0, goal=1,
                budget=1.0, p_f=0.1)
    with pytest.raises(ValueError, match='kappa'):
        ShiftedExponentialCost(kappa=1.0)


def test_a_distance_matrix_problem_works_without_coordinates():
    problem = Problem(distances=[[0.0, 2.0], [3.0, 0.0]], rewards=[1.0, 1.0], start=0, goal=1,
                      budget=4.0, p_f=0.1)
    assert problem.coordinates is None
    np.testing.assert_array_equal(problem.path_distances([0, 1]), [2.0])


def test_check_path():
    problem = square()
    problem.check_path([0, 2, 1, 3])
    for bad in ([0], [1, 3], [0, 1], [0, 1, 1, 3], [0, 7, 3], [0, 3, 1, 3]):
        with pytest.raises(ValueError):
            problem.check_path(bad)
    loop = square(goal=0)
    loop.check_path([0, 1, 2, 0])
    loop.check_path([0, 0])
    with pytest.raises(ValueError):
        loop.check_path([0, 1, 0, 2, 0])


def test_random_problem_follows_the_training_distribution():
    problems = random_problems(200, 10, seed=3)
    assert all(p.num_vertices == 10 for p in problems)
    budgets = np.array([p.budget[0] for p in problems])
    assert BUDGET_RANGE[0] <= budgets.min() and budgets.max() <= BUDGET_RANGE[1]
    assert {p.p_f for p in problems} <= set(FAILURE_LEVELS)
    assert any(p.start == p.goal for p in problems)
    coordinates = np.stack([p.coordinates for p in problems])
    assert coordinates.min() >= 0.0 and coordinates.max() <= 1.0


def test_random_problem_is_reproducible_from_its_seed():
    a, b = random_problem(20, seed=5), random_problem(20, seed=5)
    np.testing.assert_array_equal(a.coordinates, b.coordinates)
    assert (a.start, a.goal, a.p_f) == (b.start, b.goal, b.p_f)
    assert not np.array_equal(a.coordinates, random_problem(20, seed=6).coordinates)
    fixed = random_problem(20, seed=5, budget=2.0, p_f=0.05)
    assert fixed.budget[0] == 2.0 and fixed.p_f == 0.05
    np.testing.assert_array_equal(fixed.coordinates, a.coordinates)


@pytest.mark.parametrize('family', ['clustered', 'rows'])
def test_field_like_families_are_reproducible_unit_square_layouts(family):
    first = random_problem(40, 11, family=family)
    again = random_problem(40, 11, family=family)
    assert np.array_equal(first.distances, again.distances)
    assert first.start == 0 and first.goal == 39
    assert first.rewards[0] == first.rewards[39] == 0.0
    assert first.distances.max() <= 2 ** 0.5 + 1e-9


def test_rows_put_sites_on_few_alleys_and_the_ends_on_the_headland():
    from nco2_ros.instances.generate import rows_layout
    points, start, goal = rows_layout(60, np.random.default_rng(2))
    alleys = np.unique(np.round(points[1:-1, 0], 1))
    assert len(alleys) <= 8
    assert points[[start, goal], 1].max() <= 0.05


def test_mixed_draws_every_family():
    problems = random_problems(30, 20, 6, family='mixed')
    field_like = sum(p.start == 0 and p.goal == 19 and p.rewards[0] == 0 for p in problems)
    assert 0 < field_like < 30


def test_the_papers_family_draws_what_it_drew_before():
    assert np.array_equal(random_problem(10, 5).distances,
                          random_problem(10, 5, family='uniform').distances)


def test_a_frozen_distance_matrix_is_kept_not_copied_and_symmetry_is_known():
    points = np.random.default_rng(0).random((6, 2))
    frozen = euclidean_distances(points)
    assert not frozen.flags.writeable
    problem = Problem(frozen, np.ones(6), 0, 5, 2.0, 0.1)
    assert problem.distances is frozen and problem.symmetric
    writable = frozen.copy()
    writable[0, 1] = 0.5
    skewed = Problem(writable, np.ones(6), 0, 5, 2.0, 0.1)
    assert skewed.distances is not writable and not skewed.symmetric
    writable[0, 2] = 9.0  # the caller's array is not the problem's
    assert skewed.distances[0, 2] == frozen[0, 2]


def test_a_copy_with_another_budget_shares_the_checked_matrix(monkeypatch):
    import dataclasses

    problem = random_problem(30, 2, budget=2.0, p_f=0.1)
    assert problem.symmetric
    calls = []
    monkeypatch.setattr(np, 'array_equal', lambda *a: calls.append(a) or True)
    copy = dataclasses.replace(problem, budget=np.array([1.0, 1.5]), p_f=0.2)
    assert copy.distances is problem.distances and copy.symmetric and not calls


def test_a_moved_robot_gets_its_row_and_nothing_else():
    from nco2_ros.maps.cache import GeodesicCache
    from nco2_ros.core.problem import with_first_moved

    points = np.random.default_rng(1).uniform(-10, 10, (7, 2))
    before = euclidean_distances(points)
    points[0] += (0.3, -0.2)
    moved = with_first_moved(before, points)
    assert np.array_equal(moved, euclidean_distances(points)) and not moved.flags.writeable
    assert Problem(moved, np.ones(7), 0, 6, 2.0, 0.1).symmetric
    cache = GeodesicCache()
    first = cache.straight(points)
    assert cache.straight(points.copy()) is first  # nothing moved: the same matrix
    points[0] += 1.0
    assert np.array_equal(cache.straight(points), euclidean_distances(points))
    points[3] += 1.0  # a site moved: every pair again
    assert np.array_equal(cache.straight(points), euclidean_distances(points))
