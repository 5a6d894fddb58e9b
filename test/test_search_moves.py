"""Tour moves that make room on an orienteering path: Or-opt, and the search that uses them."""

from pathlib import Path

import numpy as np
import pytest
import torch

from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import Deadline, MaxIterations
from nco2_ros.instances.oplib import read_oplib, read_oplib_solution
from nco2_ros.search.checker import LocalSearchParams, PathChecker
from nco2_ros.search.local_search import local_search, shorten
from nco2_ros.search.tsp_moves import (best_or_move, MAX_SEGMENT, moved_segment, or_opt,
                                       OR_OPT_NEIGHBOURS, two_opt)
from reference import reference_or_opt, reference_two_opt
from nco2_ros.solver.solve import solve, SolveParams

OPLIB = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'oplib'


def length(distances: np.ndarray, nodes) -> float:
    nodes = np.asarray(nodes)
    return float(distances[nodes[:-1], nodes[1:]].sum())


def line_problem() -> Problem:
    """Six sites on a line, start 0 at the left end, goal 7 at the right one."""
    coordinates = [[float(x), 0.0] for x in range(8)]
    return Problem.from_coordinates(coordinates, [0.0] + [1.0] * 6 + [0.0], start=0, goal=7,
                                    budget=100.0, p_f=0.1)


def test_or_opt_moves_a_stray_vertex_back_in_one_move():
    problem = line_problem()
    stray = [0, 2, 3, 4, 1, 5, 6, 7]  # 1 visited late: one segment move fixes it
    checker = PathChecker(problem, LocalSearchParams(), torch.Generator(), Deadline())
    assert best_or_move(np.array(stray), problem.distances, True) == (4, 1, 0, False)
    assert or_opt(np.array(stray), problem.distances, True).tolist() == list(range(8))
    assert shorten(stray, checker) == list(range(8))


@pytest.mark.parametrize('symmetric', [True, False])
def test_best_or_move_is_the_best_segment_move(symmetric):
    rng = np.random.default_rng(3)
    for _ in range(30):
        n = int(rng.integers(5, 14))
        points = rng.random((n, 2))
        d = np.linalg.norm(points[:, None] - points[None], axis=-1)
        if not symmetric:
            d = d + 0.3 * rng.random((n, n))
        inner = rng.permutation(np.arange(1, n))[:int(rng.integers(2, n))]
        nodes = np.concatenate([[0], inner, [0]])
        base = length(d, nodes)
        gains = [base - length(d, moved_segment(nodes, first, count, edge, reverse))
                 for count in range(1, MAX_SEGMENT + 1)
                 for first in range(1, nodes.size - count)
                 for edge in range(nodes.size - 1) if not first - 1 <= edge <= first + count - 1
                 for reverse in ((False, True) if symmetric and count > 1 else (False,))]
        move = best_or_move(nodes, d, symmetric)
        if max(gains) <= 1e-9:
            assert move is None
            continue
        assert base - length(d, moved_segment(nodes, *move)) == pytest.approx(max(gains))
        # Neighbour lists of every other vertex see every move.
        nearest = np.argsort(d + np.diag(np.full(n, np.inf)), 1)[:, :n - 1]
        near = best_or_move(nodes, d, symmetric, nearest)
        assert base - length(d, moved_segment(nodes, *near)) == pytest.approx(max(gains))


@pytest.mark.parametrize('symmetric', [True, False])
@pytest.mark.parametrize('near', [False, True])
def test_compiled_descents_take_the_same_moves_as_numpy(symmetric, near):
    rng = np.random.default_rng(11)
    for _ in range(40):
        n = int(rng.integers(6, 60))
        points = rng.integers(0, 20, (n, 2)).astype(float)  # integer points: equal gains too
        d = np.linalg.norm(points[:, None] - points[None], axis=-1)
        if not symmetric:
            d = d + rng.integers(0, 3, (n, n))
        nearest = np.argsort(d + np.diag(np.full(n, np.inf)), 1, kind='stable')[:, :5]
        nearest = nearest if near else None
        inner = rng.permutation(np.arange(1, n))[:int(rng.integers(2, n))]
        goal = [0] if rng.random() < 0.5 else [int(inner[-1])]  # loops and open paths
        nodes = np.concatenate([[0], inner if goal == [0] else inner[:-1], goal])
        assert or_opt(nodes, d, symmetric, nearest).tolist() == reference_or_opt(
            nodes, d, symmetric, nearest).tolist()
        if symmetric:
            assert two_opt(nodes, d, nearest).tolist() == reference_two_opt(
                nodes, d, nearest).tolist()


def oplib(name: str, generation: int = 2):
    stem = f'{name}-gen{generation}-50'
    return (read_oplib(OPLIB / 'instances' / f'gen{generation}' / f'{stem}.oplib'),
            read_oplib_solution(OPLIB / 'solutions' / f'gen{generation}' / f'{stem}.sol'))


def test_a_descent_ends_where_no_or_opt_move_shortens_the_path():
    instance, _ = oplib('eil101')
    problem = instance.to_problem()
    found = local_search(problem, stop=MaxIterations(1),
                         generator=torch.Generator().manual_seed(0))
    assert found.failure.probability == 0.0
    assert best_or_move(np.array(found.path), problem.distances, problem.symmetric,
                        problem.nearest(OR_OPT_NEIGHBOURS)) is None


def test_seeded_local_search_repeats_its_path():
    instance, _ = oplib('st70', 3)
    problem = instance.to_problem()
    paths = [local_search(problem, stop=MaxIterations(12),
                          generator=torch.Generator().manual_seed(4)).path for _ in range(2)]
    assert paths[0] == paths[1]


def test_oplib_routes_stay_within_the_cost_limit_and_near_ea4op():
    instance, best = oplib('kroB100')
    # Descents, not seconds: the same paths on a busy machine as on an idle one.
    scores = []
    for seed in range(5):
        result = solve(instance.to_problem(), SolveParams(method='local'), MaxIterations(60),
                       seed=seed)
        assert result.meets_pf
        assert instance.route_cost(result.path) <= instance.cost_limit
        scores.append(instance.route_score(result.path) / best.score)
    # Without Or-opt and the clustering restarts: 0.879 of EA4OP's score (seed 0, 30 descents);
    # with them 0.971, 0.979, 0.996, 0.997, 0.996 for seeds 0-4.  Two drop/add tries per step
    # make a descent cheaper and weaker (30 descents: median 0.967): 60 descents give 0.967,
    # 0.996, 0.989, 0.996, 0.994, in about the time 30 took with ten tries.
    assert np.median(scores) >= 0.99, scores
