import math

import numpy as np
import pytest
from reference import reference_walk
import torch

from nco2_ros import MixtureCost, Problem
from nco2_ros.core.costs import exact_failure
from nco2_ros.instances.generate import random_problems
from nco2_ros.heatmap.heuristics import baseline_heatmap
from nco2_ros.heatmap.walk import candidate_lists, construct, ProblemBatch


def generator(seed=0):
    return torch.Generator().manual_seed(seed)


def make_batch(count=3, n=9, seed=0, samples=40, candidates=None, **kwargs):
    problems = random_problems(count, n, seed=seed, **kwargs)
    return problems, ProblemBatch.from_problems(problems, samples, generator(seed), candidates)


def clone(g):
    copy = torch.Generator()
    copy.set_state(g.get_state())
    return copy


def assert_valid(problem, path):
    problem.check_path(path)


@pytest.mark.parametrize('candidates', [None, 3])
@pytest.mark.parametrize('greedy', [False, True])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_walk_matches_a_step_by_step_reference(greedy, seed, candidates):
    _, batch = make_batch(count=4, n=9, seed=seed, budget=2.0, candidates=candidates)
    heat = torch.randn(batch.costs.shape[:3], generator=generator(seed + 10))
    g = generator(seed + 20)
    expected = reference_walk(batch, heat, 5, clone(g), greedy)
    rollouts = construct(batch, heat, 5, g, greedy=greedy, track_log_probs=True)
    log_probs = rollouts.log_probs(heat)
    for r, (path, residual, log_prob) in enumerate(expected):
        i, k = divmod(r, 5)
        assert rollouts.path(i, k) == path
        np.testing.assert_allclose(rollouts.residual[i, k].numpy(), residual, rtol=1e-6,
                                   atol=1e-5)
        assert float(log_probs[i, k]) == pytest.approx(log_prob, abs=1e-4)


def test_every_path_is_valid_and_passes_its_own_saa_check():
    problems, batch = make_batch(count=8, n=15, seed=4, samples=60)
    rollouts = construct(batch, torch.zeros(8, 15, 15), 50, generator())
    for i, problem in enumerate(problems):
        for k in range(50):
            path = rollouts.path(i, k)
            assert_valid(problem, path)
            assert rollouts.lengths[i, k] == len(path)
            assert float(rollouts.rewards[i, k]) == pytest.approx(problem.path_reward(path),
                                                                  abs=1e-5)
            if len(path) > 2:
                assert float(rollouts.saa_failure[i, k]) <= problem.p_f + 1e-6
    assert (rollouts.paths[rollouts.paths >= 0] < 15).all()


def test_a_scale_shared_along_the_path_is_not_drawn_anew_per_edge():
    # Near-deterministic costs at half or 1.5 times the length, one scale per path: a path
    # fits P_f 0.1 only if it fits at 1.5x.  Shifting samples across the two components
    # (the walk did) averaged the scale towards 1 and admitted paths failing about half.
    model = MixtureCost(kappas=(0.99, 0.99), scales=(0.5, 1.5), weights=(0.5, 0.5))
    problems = random_problems(4, 20, seed=3, budget=2.5, p_f=0.1, cost_model=model)
    batch = ProblemBatch.from_problems(problems, 100, generator(3))
    assert batch.sample_groups.tolist() == [[0] * 50 + [1] * 50] * 4
    rollouts = construct(batch, baseline_heatmap(batch.rewards, batch.costs), 40, generator(4))
    for i, problem in enumerate(problems):
        failures = [exact_failure(model, problem.path_distances(path), problem.path_budget(path))
                    for path in (rollouts.path(i, k) for k in range(40))]
        assert max(failures) <= 0.1, max(failures)
        assert max(len(rollouts.path(i, k)) for k in range(40)) > 3  # the walk went somewhere


def test_same_seed_same_paths_and_different_seed_different_paths():
    _, batch = make_batch(count=2, n=20, seed=1, budget=2.5)
    heat = torch.zeros(2, 20, 20)
    a = construct(batch, heat, 30, generator(7))
    b = construct(batch, heat, 30, generator(7))
    c = construct(batch, heat, 30, generator(8))
    assert torch.equal(a.paths, b.paths) and torch.equal(a.residual, b.residual)
    assert not torch.equal(a.paths, c.paths)


def test_greedy_rollouts_differ_through_sample_pairing():
    _, batch = make_batch(count=1, n=30, seed=2, budget=2.5)
    heat = baseline_heatmap(batch.rewards, batch.costs)
    rollouts = construct(batch, heat, 50, generator(), greedy=True)
    assert len({tuple(rollouts.path(0, k)) for k in range(50)}) > 1


def test_start_equal_goal_makes_a_loop():
    problems = [p for p in random_problems(60, 8, seed=9) if p.start == p.goal][:3]
    assert problems
    batch = ProblemBatch.from_problems(problems, 30, generator())
    rollouts = construct(batch, torch.zeros(len(problems), 8, 8), 20, generator())
    for i, problem in enumerate(problems):
        for k in range(20):
            path = rollouts.path(i, k)
            assert path[0] == path[-1] == problem.start
            assert_valid(problem, path)


def test_infeasible_budget_goes_straight_to_the_goal():
    problem = Problem.from_coordinates([[0, 0], [5, 0], [1, 0]], [0, 9, 1], 0, 2, budget=1.2,
                                       p_f=0.05)
    batch = ProblemBatch.from_problems([problem], 50, generator())
    heat = torch.zeros(1, 3, 3)
    rollouts = construct(batch, heat, 10, generator(), track_log_probs=True)
    assert all(rollouts.path(0, k) == [0, 2] for k in range(10))
    assert torch.all(rollouts.log_probs(heat) == 0)


def test_minus_infinity_in_the_heatmap_is_never_chosen():
    problems, batch = make_batch(count=1, n=10, seed=3, budget=3.0)
    heat = torch.zeros(1, 10, 10)
    banned = [v for v in range(10) if v not in (problems[0].start, problems[0].goal)][:3]
    heat[0, :, banned] = -math.inf
    rollouts = construct(batch, heat, 100, generator())
    visited = set(rollouts.paths[rollouts.paths >= 0].tolist())
    assert not visited & set(banned)


def test_sampling_frequencies_follow_the_restricted_softmax():
    # A star: from the start, all of 1..4 pass the check, and the budget allows one site only.
    points = [[0, 0], [1, 0], [0, 1], [-1, 0], [0, -1], [0, 0.01]]
    problem = Problem.from_coordinates(points, [0, 1, 1, 1, 1, 0], 0, 5, budget=3.3, p_f=0.1)
    batch = ProblemBatch.from_problems([problem], 200, generator())
    heat = torch.zeros(1, 6, 6)
    heat[0, 0, 1:5] = torch.tensor([0.0, 1.0, 2.0, -1.0])
    rollouts = construct(batch, heat, 4000, generator(), track_log_probs=True)
    first = rollouts.paths[0, :, 1]
    frequencies = torch.bincount(first, minlength=6)[1:5].double() / 4000
    expected = torch.softmax(heat[0, 0, 1:5].double(), 0)
    assert torch.allclose(frequencies, expected, atol=0.03)
    assert torch.allclose(rollouts.log_probs(heat)[0, :20].double(),
                          torch.log(expected[first[:20] - 1]), atol=1e-5)


def test_log_probs_are_differentiable_in_the_heatmap():
    _, batch = make_batch(count=2, n=12, seed=5)
    heat = torch.randn(2, 12, 12, generator=generator(), requires_grad=True)
    rollouts = construct(batch, heat, 16, generator())
    log_probs = rollouts.log_probs(heat)
    assert log_probs.shape == (2, 16) and log_probs.requires_grad
    log_probs.sum().backward()
    assert torch.isfinite(heat.grad).all() and heat.grad.abs().sum() > 0
    chosen = torch.tensor([[3], [7]])
    assert torch.equal(rollouts.log_probs(heat, chosen), log_probs.gather(1, chosen))
    with pytest.raises(ValueError, match='track_log_probs'):
        construct(batch, heat.detach(), 4, generator()).log_probs(heat)


def test_budget_samples_are_used_or_resampled():
    problem = Problem.from_coordinates([[0, 0], [1, 0], [2, 0]], [0, 1, 1], 0, 2,
                                       budget=[3.0, 4.0], p_f=0.1)
    batch = ProblemBatch.from_problems([problem], 2, generator())
    assert batch.budgets[0].tolist() == [3.0, 4.0]
    resampled = ProblemBatch.from_problems([problem], 50, generator()).budgets[0]
    assert set(resampled.tolist()) == {3.0, 4.0}


def test_saa_bound_is_the_right_order_statistic():
    _, batch = make_batch(count=2, n=6, seed=6, samples=25, p_f=0.13)
    k = int(batch.max_violations[0])
    assert k == 3  # floor(0.13 * 25)
    ordered = batch.via_goal.sort(-1, descending=True).values
    assert torch.equal(batch.via_goal_bound, ordered[..., k])


def test_bad_arguments_are_rejected():
    _, batch = make_batch(count=1, n=5)
    with pytest.raises(ValueError, match='heatmap'):
        construct(batch, torch.zeros(1, 4, 4), 3, generator())
    with pytest.raises(ValueError, match='num_rollouts'):
        construct(batch, torch.zeros(1, 5, 5), 0, generator())
    problems = random_problems(2, 5, seed=0) + random_problems(1, 6, seed=0)
    with pytest.raises(ValueError, match='one size'):
        ProblemBatch.from_problems(problems, 10, generator())


def test_candidate_lists_keep_the_nearest_others_and_the_goal_last():
    problem = random_problems(1, 12, seed=3)[0]
    kept = candidate_lists(problem, 4)
    assert kept.shape == (12, 5) and (kept[:, -1] == problem.goal).all()
    for vertex, row in enumerate(kept):
        others = [j for j in np.argsort(problem.distances[vertex], kind='stable')
                  if j not in (vertex, problem.goal)]
        assert sorted(row[:-1]) == sorted(others[:4])
    assert candidate_lists(problem, 50).shape == (12, 11)  # every other vertex, then the goal
    with pytest.raises(ValueError, match='candidates must be an integer >= 1'):
        candidate_lists(problem, 0)


def test_a_candidate_graph_samples_only_its_edges_and_walks_like_the_dense_one():
    problems, dense = make_batch(count=2, n=30, seed=5, samples=64, budget=2.5)
    sparse = ProblemBatch.from_problems(problems, 64, generator(5), candidates=6)
    assert sparse.costs.shape == (2, 30, 7, 64) and sparse.via_goal.shape == (2, 30, 7, 64)
    # Every other vertex a candidate: the greedy walk of the same heuristic takes the same
    # paths (the costs drawn in another order: compare on the same samples).
    every = ProblemBatch.from_problems(problems, 64, generator(5), candidates=28)
    targets = every.targets()
    rows = torch.arange(2).view(2, 1, 1), torch.arange(30).view(1, 30, 1)
    costs = torch.zeros(2, 30, 30, 64)
    costs[rows[0], rows[1], targets] = every.costs
    dense = ProblemBatch.from_tensors(dense.rewards, dense.start, dense.goal, dense.p_f, costs,
                                      every.budgets)
    dense_heat = baseline_heatmap(dense.rewards, dense.costs)
    sparse_heat = baseline_heatmap(every.rewards, every.costs, every.neighbours)
    moving = torch.arange(30) != dense.goal.view(2, 1)  # the goal's row: never walked from
    torch.testing.assert_close(sparse_heat[moving], dense_heat[rows[0], rows[1], targets][moving])
    g = generator(7)
    walked = construct(every, sparse_heat.requires_grad_(), 4, clone(g), greedy=True)
    expected = construct(dense, dense_heat.requires_grad_(), 4, g, greedy=True)
    assert torch.equal(walked.paths, expected.paths)
    torch.testing.assert_close(walked.log_probs(sparse_heat), expected.log_probs(dense_heat))
