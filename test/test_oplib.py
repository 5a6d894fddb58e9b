"""The deterministic benchmarks: OPLib, Chao's TOP, EXPLICIT TSPLIB weights, DeterministicCost."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from nco2_ros.cli.args import edge_cost
from nco2_ros.cli.solve import main
from nco2_ros.core.costs import DeterministicCost, ShiftedExponentialCost
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability
from nco2_ros.instances.oplib import read_oplib, read_oplib_solution, read_top
from nco2_ros.instances.tsplib import explicit_matrix, read_tsplib
from nco2_ros.search.checker import LocalSearchParams, screening_samples
from nco2_ros.solver.solve import solve, SolveParams

DATA = Path(__file__).resolve().parents[2] / 'shared' / 'data'
OPLIB = DATA / 'oplib'
CHAO = DATA / 'chao'

# A symmetric 4-vertex road network and its EDGE_WEIGHT_SECTION in each format.
MATRIX = np.array([[0, 3, 5, 9], [3, 0, 4, 7], [5, 4, 0, 2], [9, 7, 2, 0]], dtype=float)
SECTIONS = {
    'FULL_MATRIX': '0 3 5 9\n3 0 4 7\n5 4 0 2\n9 7 2 0',
    'UPPER_ROW': '3 5 9\n4 7\n2',
    'LOWER_ROW': '3\n5 4\n9 7 2',
    'UPPER_DIAG_ROW': '0 3 5 9\n0 4 7\n0 2\n0',
    'LOWER_DIAG_ROW': '0\n3 0\n5 4 0\n9 7 2 0',
    'UPPER_COL': '3\n5 4\n9 7 2',
    'LOWER_DIAG_COL': '0 3 5 9 0 4 7 0 2 0',  # numbers may wrap anywhere
}


@pytest.fixture(autouse=True)
def torch_threads():
    """Give later tests the process's thread count back (every run sets it, 1 by default)."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def explicit_file(tmp_path, fmt, section, extra='', kind='TSP', name='road'):
    path = tmp_path / f'{name}.{"oplib" if kind == "OP" else "tsp"}'
    path.write_text(f'NAME: {name}\nTYPE: {kind}\nDIMENSION: 4\n{extra}'
                    f'EDGE_WEIGHT_TYPE: EXPLICIT\nEDGE_WEIGHT_FORMAT: {fmt} \n'
                    f'EDGE_WEIGHT_SECTION\n{section}\n')
    return path


def run(capsys, *args):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize('fmt', sorted(SECTIONS))
def test_explicit_formats_give_the_matrix(tmp_path, fmt):
    instance = read_tsplib(explicit_file(tmp_path, fmt, SECTIONS[fmt] + '\nEOF'))
    assert instance.edge_weight_type == 'EXPLICIT' and instance.num_vertices == 4
    np.testing.assert_array_equal(instance.distances(), MATRIX)
    np.testing.assert_array_equal(instance.distances(integer=True), MATRIX)
    assert instance.tour_length([0, 1, 2, 3]) == 3 + 4 + 2 + 9
    problem = instance.to_problem(np.ones(4), budget=10.0, p_f=0.1)
    assert problem.coordinates is None and problem.symmetric


def test_full_matrix_keeps_asymmetry_and_zeroes_the_diagonal():
    matrix = explicit_matrix(np.array([9999, 1, 2, 3, 9999, 4, 5, 6, 9999.0]), 3, 'FULL_MATRIX')
    np.testing.assert_array_equal(matrix, [[0, 1, 2], [3, 0, 4], [5, 6, 0]])


def test_explicit_errors_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match='needs 6 numbers, found 5'):
        read_tsplib(explicit_file(tmp_path, 'UPPER_ROW', '3 5 9 4 7'))
    with pytest.raises(ValueError, match='EDGE_WEIGHT_FORMAT UPPER_TRI is not supported'):
        read_tsplib(explicit_file(tmp_path, 'UPPER_TRI', '3 5 9 4 7 2'))
    with pytest.raises(ValueError, match='finite and >= 0'):
        read_tsplib(explicit_file(tmp_path, 'UPPER_ROW', '3 5 -9 4 7 2'))


def test_integer_distances_round_as_tsplib(tmp_path):
    path = tmp_path / 'r.tsp'
    path.write_text('NAME: r\nEDGE_WEIGHT_TYPE: EUC_2D\nDIMENSION: 3\nNODE_COORD_SECTION\n'
                    '1 0 0\n2 1.5 0\n3 0 1.4\nEOF\n')
    instance = read_tsplib(path)
    rounded = instance.distances(integer=True)
    assert rounded[0, 1] == 2.0 and rounded[0, 2] == 1.0  # nint(1.5) = 2, nint(1.4) = 1
    assert instance.distances()[0, 1] == 1.5  # continuous unless asked
    assert instance.tour_length([0, 1, 2]) == rounded[0, 1] + rounded[1, 2] + rounded[2, 0]
    problem = instance.to_problem(np.ones(3), budget=5.0, p_f=0.1, integer=True)
    assert problem.distances[0, 1] == 2.0


def test_deterministic_cost_fails_exactly_past_the_budget():
    model = DeterministicCost()
    legs = np.array([1.0, 2.0, 0.5])
    assert model.exceedance(legs, np.array([3.5])) == 0.0  # length == budget: feasible
    assert model.exceedance(legs, np.array([np.nextafter(3.5, 0.0)])) == 1.0
    assert model.exceedance(legs, np.array([3.0, 3.5, 4.0, 2.0])) == 0.5
    distances = torch.tensor([[0.0, 2.0], [2.0, 0.0]], dtype=torch.float64)
    samples = model.sample(distances, 5, torch.Generator().manual_seed(0))
    assert samples.shape == (2, 2, 5)
    assert torch.equal(samples[0, 1], torch.full((5,), 2.0, dtype=torch.float64))
    samples += 1.0  # a copy: writable
    shift, mean, variance = model.moments(np.array([1.0, 4.0]))
    np.testing.assert_array_equal(shift, mean)
    assert not variance.any()
    # On a problem: the exact check is length <= budget (3 + 4 + 3 = 10).
    points = [[0, 0], [3, 0], [3, 4], [0, 4]]
    problem = Problem.from_coordinates(points, [0, 1, 1, 0], 0, 3, budget=10.0, p_f=0.05,
                                       cost_model=model)
    generator = torch.Generator().manual_seed(0)
    estimate = failure_probability(problem, [0, 1, 2, 3], generator)
    assert (estimate.probability, estimate.method) == (0.0, 'exact')
    tight = Problem.from_coordinates(points, [0, 1, 1, 0], 0, 3, budget=9.999, p_f=0.05,
                                     cost_model=model)
    assert failure_probability(tight, [0, 1, 2, 3], generator).probability == 1.0


def test_one_sample_screens_deterministic_costs_with_one_budget():
    points = [[0, 0], [3, 0], [3, 4], [0, 4]]
    params = LocalSearchParams()

    def problem(model, budget):
        return Problem.from_coordinates(points, [0, 1, 1, 0], 0, 3, budget=budget, p_f=0.05,
                                        cost_model=model)

    # Every sample the same edge length against the same budget: one is the exact check.
    assert screening_samples(problem(DeterministicCost(), 10.0), params) == 1
    assert screening_samples(problem(DeterministicCost(), [9.0, 10.0, 11.0]), params) == 100
    assert screening_samples(problem(ShiftedExponentialCost(0.5), 10.0), params) == 100


def test_kappa_one_is_the_deterministic_model():
    assert isinstance(edge_cost(argparse.Namespace(kappa=1.0)), DeterministicCost)
    assert edge_cost(argparse.Namespace(kappa=None)) == ShiftedExponentialCost(0.5)
    assert isinstance(edge_cost(argparse.Namespace(kappa=None), 1.0), DeterministicCost)
    with pytest.raises(ValueError, match=r'--kappa must be in \[0, 1\]'):
        edge_cost(argparse.Namespace(kappa=1.5))


@pytest.mark.parametrize('method', ['local', 'guided', 'baseline'])
def test_solvers_plan_within_the_budget_with_deterministic_costs(method):
    rng = np.random.default_rng(3)
    points = rng.random((30, 2))
    problem = Problem.from_coordinates(points, rng.random(30), 0, 29, budget=2.0, p_f=0.1,
                                       cost_model=DeterministicCost())
    result = solve(problem, SolveParams(method=method, num_rollouts=20, num_samples=4), seed=0)
    problem.check_path(result.path)
    assert result.meets_pf and result.failure == 0.0 and result.failure_method == 'exact'
    assert problem.path_distances(result.path).sum() <= 2.0
    assert result.reward > 0.0


def test_oplib_file_with_explicit_weights(tmp_path):
    scores = 'NODE_SCORE_SECTION\n1 5\n2 10\n3 20\n4 40\n'
    path = explicit_file(tmp_path, 'UPPER_ROW', SECTIONS['UPPER_ROW'] + '\n' + scores
                         + 'DEPOT_SECTION\n 1\n -1\nEOF', extra='COST_LIMIT : 11\n',
                         kind='OP', name='tiny')
    instance = read_oplib(path)
    assert (instance.cost_limit, instance.depot) == (11.0, 0)
    problem = instance.to_problem()
    assert (problem.start, problem.goal) == (0, 0) and problem.rewards[0] == 0.0
    assert isinstance(problem.cost_model, DeterministicCost)
    assert instance.route_score([0, 1, 2, 0]) == 35.0  # the depot's 5 counts, as in OPLib
    assert instance.route_cost([0, 1, 2, 0]) == 12


def test_oplib_cli_explicit_route_at_the_boundary(capsys, tmp_path):
    # 0 -> 2 -> 3 -> 0 costs 5 + 2 + 9 = 16 = COST_LIMIT exactly (score 20 + 40 + depot 5);
    # every route through 1 and 3 is longer than 16.
    scores = 'NODE_SCORE_SECTION\n1 5\n2 10\n3 20\n4 40\n'
    path = explicit_file(tmp_path, 'LOWER_DIAG_ROW', SECTIONS['LOWER_DIAG_ROW'] + '\n' + scores
                         + 'DEPOT_SECTION\n1\n-1\nEOF', extra='COST_LIMIT : 16\n', kind='OP',
                         name='tiny')
    code, out, err = run(capsys, '--oplib', path, '--method', 'local', '--cold', '--json')
    assert code == 0, err
    result = json.loads(out)
    assert result['path'] in ([0, 2, 3, 0], [0, 3, 2, 0])
    assert result['route_cost'] == 16.0 and result['cost_limit'] == 16.0
    assert result['oplib_score'] == 65.0 and result['reward'] == 60.0
    assert result['failure'] == 0.0 and result['meets_pf']


def test_oplib_cli_refuses_what_the_file_fixes(capsys, tmp_path):
    path = explicit_file(tmp_path, 'UPPER_ROW', SECTIONS['UPPER_ROW'] + '\nNODE_SCORE_SECTION\n'
                         '1 0\n2 1\n3 1\n4 1\nDEPOT_SECTION\n1\n-1\n', extra='COST_LIMIT : 9\n',
                         kind='OP')
    for extra, message in ((('--budget', 5), '--budget: --oplib takes the budget'),
                           (('--robots', 2), '--oplib plans one route'),
                           (('--kappa', 1.5), r'--kappa must be in [0, 1]')):
        code, _, err = run(capsys, '--oplib', path, *extra)
        assert code == 2 and message in err, err
    code, _, err = run(capsys, '--oplib', tmp_path / 'missing.oplib')
    assert code == 2 and 'missing.oplib' in err


def oplib_data():
    if not (OPLIB / 'instances').is_dir():
        pytest.skip(f'{OPLIB} not available')
    return OPLIB


@pytest.mark.parametrize('name, edge_weight_type', [
    ('brazil58-gen2-50', 'EXPLICIT'),  # UPPER_ROW
    ('gr48-gen2-50', 'EXPLICIT'),  # LOWER_DIAG_ROW
    ('gr120-gen2-50', 'EXPLICIT'),  # LOWER_DIAG_ROW with a DISPLAY_DATA_SECTION
    ('berlin52-gen2-50', 'EUC_2D'),
    ('att48-gen2-50', 'ATT'),
    ('gr96-gen2-50', 'GEO'),
])
def test_oplib_best_known_routes_measure_as_published(name, edge_weight_type):
    data = oplib_data()
    instance = read_oplib(data / 'instances' / 'gen2' / f'{name}.oplib')
    solution = read_oplib_solution(data / 'solutions' / 'gen2' / f'{name}.sol')
    assert instance.graph.edge_weight_type == edge_weight_type
    # Our integer distances and our score reproduce EA4OP's ROUTE_COST and ROUTE_SCORE.
    assert instance.route_cost(solution.route) == solution.cost <= instance.cost_limit
    assert instance.route_score(solution.route) == solution.score
    problem = instance.to_problem()
    problem.check_path(solution.route)
    assert problem.path_reward(solution.route) == solution.score - instance.scores[instance.depot]
    generator = torch.Generator().manual_seed(0)
    assert failure_probability(problem, solution.route, generator).probability == 0.0


def test_every_oplib_gen2_file_parses():
    data = oplib_data()
    files = sorted((data / 'instances' / 'gen2').glob('*.oplib'))
    assert files
    for path in files:
        instance = read_oplib(path)
        solution = read_oplib_solution(data / 'solutions' / 'gen2' / f'{path.stem}.sol')
        assert instance.route_cost(solution.route) == solution.cost, path.name


def test_oplib_cli_on_a_real_instance(capsys):
    data = oplib_data()
    path = data / 'instances' / 'gen2' / 'gr48-gen2-50.oplib'
    code, out, err = run(capsys, '--oplib', path, '--method', 'local', '--cold', '--json')
    assert code == 0, err
    result = json.loads(out)
    instance = read_oplib(path)
    route = result['path']
    assert route[0] == route[-1] == instance.depot
    assert result['route_cost'] == instance.route_cost(route) <= instance.cost_limit
    assert result['oplib_score'] == instance.scores[sorted(set(route))].sum()
    assert result['oplib_score'] == result['reward'] + instance.scores[instance.depot]
    best = read_oplib_solution(data / 'solutions' / 'gen2' / 'gr48-gen2-50.sol').score
    assert 0.8 * best <= result['oplib_score'] <= best


def chao_data():
    if not CHAO.is_dir():
        pytest.skip(f'{CHAO} not available')
    return CHAO


def test_reads_chao_top_files():
    instance = read_top(chao_data() / 'p4.2.a.txt')
    assert (instance.name, instance.num_vertices, instance.robots) == ('p4.2.a', 100, 2)
    assert instance.tmax == 25.0
    np.testing.assert_array_equal(instance.coordinates[0], [18.19, 6.32])
    assert instance.scores[0] == instance.scores[-1] == 0.0 and instance.scores[1] == 7.0
    assert read_top(CHAO / 'p4.4.j.txt').robots == 4
    problems = instance.to_problems()
    assert len(problems) == 2 and all((p.start, p.goal) == (0, 99) for p in problems)
    assert all(float(p.budget[0]) == 25.0 for p in problems)


def test_top_errors_name_the_file(tmp_path):
    path = tmp_path / 'bad.txt'
    path.write_text('n 3\nm 1\ntmax 5\n0 0 0\n1 1 2\n')
    with pytest.raises(ValueError, match='n is 3 but 2 points'):
        read_top(path)
    path.write_text('n 2\nm 1\n0 0 0\n1 1 0\n')
    with pytest.raises(ValueError, match='missing tmax'):
        read_top(path)


def test_top_cli_gives_disjoint_routes_within_tmax(capsys):
    path = chao_data() / 'p4.2.c.txt'
    code, out, err = run(capsys, '--top', path, '--time-limit', 2, '--method', 'local',
                         '--cold', '--json')
    assert code == 0, err
    result = json.loads(out)
    instance = read_top(path)
    assert len(result['robots']) == instance.robots == 2 and result['tmax'] == 35.0
    seen = set()
    total = 0.0
    for robot in result['robots']:
        route = robot['path']
        assert route[0] == 0 and route[-1] == instance.num_vertices - 1
        points = instance.coordinates[route]
        length = np.linalg.norm(np.diff(points, axis=0), axis=1).sum()
        assert length <= instance.tmax + 1e-9 and robot['length'] == pytest.approx(length)
        assert robot['meets_pf'] and robot['failure'] == 0.0
        inner = set(route[1:-1])
        assert not inner & seen
        seen |= inner
        total += instance.scores[route[1:-1]].sum()
    assert result['total_reward'] == total > 0.0
    code, _, err = run(capsys, '--top', path, '--robots', 3)
    assert code == 2 and 'for 2 robots' in err
