import json
import os
from pathlib import Path
import subprocess
import sys
import warnings

import numpy as np
import pytest
import torch

from nco2_ros.cli import solve as cli
from nco2_ros.cli.solve import main


@pytest.fixture(autouse=True)
def torch_threads():
    """Give later tests the process's thread count back (every run sets it, 1 by default)."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def run(capsys, *args):
    code = main([str(a) for a in args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_solves_berlin52_and_prints_json(capsys, tsplib_dir, tmp_path):
    png = tmp_path / 'path.png'
    code, out, _ = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--budget', 3771,
                       '--pf', 0.1, '--start', 0, '--goal', 51, '--rewards-seed', 0,
                       '--method', 'baseline', '--rollouts', 100, '--samples', 100,
                       '--seed', 0, '--json', '--plot', png)
    assert code == 0
    result = json.loads(out)
    assert result['path'][0] == 0 and result['path'][-1] == 51
    assert result['failure_method'] == 'exact'
    assert result['failure'] <= 0.1 and result['meets_pf']
    assert result['reward'] > 10.0 and result['time_s'] > 0
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b'\x89PNG'


def test_threads_sets_torch_threads_and_is_reported(capsys, tsplib_dir):
    tsp = tsplib_dir / 'berlin52.tsp'
    torch.set_num_threads(2)
    code, out, _ = run(capsys, '--tsplib', tsp, '--method', 'nco2', '--json')
    assert code == 0 and torch.get_num_threads() == 1  # the default, as in the node
    assert json.loads(out)['threads'] == 1
    code, out, _ = run(capsys, '--tsplib', tsp, '--method', 'nco2', '--threads', 2, '--json')
    assert code == 0 and json.loads(out)['threads'] == torch.get_num_threads() == 2


def test_nco2_with_active_search(capsys, tsplib_dir):
    code, out, _ = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--method', 'nco2',
                       '--as-iters', 3, '--json')
    assert code == 0
    result = json.loads(out)
    assert result['method'] == 'nco2' and result['meets_pf'] and result['iterations'] == 3
    assert result['t_model'] > 0 and result['t_as'] > 0 and result['t_path'] > 0


def test_missing_weights_file_is_a_one_line_error(capsys, tsplib_dir, tmp_path):
    code, _, err = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--method', 'nco2',
                       '--model', tmp_path / 'gone.pt')
    assert code == 2 and 'gone.pt' in err and err.count('\n') == 1


def test_budget_defaults_to_half_the_optimal_tour(capsys, tsplib_dir):
    code, out, _ = run(capsys, '--tsplib', tsplib_dir / 'st70.tsp', '--method', 'baseline',
                       '--json')
    assert code == 0
    result = json.loads(out)
    assert result['budget'] == 337.0 and result['goal'] == 69


def test_human_readable_output(capsys, tsplib_dir):
    code, out, _ = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--budget', 3771,
                       '--method', 'baseline')
    assert code == 0 and 'meets P_f: yes' in out and '(exact)' in out


def test_local_and_milp_methods(capsys, tsplib_dir):
    tsp = tsplib_dir / 'berlin52.tsp'
    code, out, _ = run(capsys, '--tsplib', tsp, '--method', 'local', '--iterations', 3, '--json')
    local = json.loads(out)
    assert code == 0 and local['meets_pf'] and local['iterations'] == 3
    code, out, _ = run(capsys, '--tsplib', tsp, '--method', 'milp', '--time-limit', 3,
                       '--milp-samples', 50, '--json')
    milp = json.loads(out)
    assert code == 0 and milp['path'][0] == 0 and milp['path'][-1] == 51
    assert milp['milp_bound'] >= milp['reward'] > 10.0 and milp['milp_t_first'] is not None
    assert milp['failure_method'] == 'exact' and milp['milp_violated_samples'] <= 5
    assert 2.5 < milp['time_s'] < 30
    code, out, _ = run(capsys, '--tsplib', tsp, '--method', 'milp', '--time-limit', 1)
    assert code == 0 and 'milp: ' in out and 'bound' in out


@pytest.mark.parametrize('args', [
    ['--tsplib', 'missing.tsp', '--budget', '1'],
    ['--tsplib', '{berlin}', '--method', 'milp', '--milp-alpha', '1.5'],
    ['--tsplib', '{berlin}', '--method', 'milp', '--milp-samples', '0'],
    ['--tsplib', '{berlin}', '--pf', '1.5'],
    ['--tsplib', '{berlin}', '--start', '99'],
    ['--tsplib', '{berlin}', '--rollouts', '0'],
    ['--tsplib', '{berlin}', '--rollouts', 'many'],
    ['--tsplib', '{berlin}', '--budget', '-5'],
    ['--tsplib', '{berlin}', '--method', 'magic'],
    ['--tsplib', '{berlin}', '--threads', '0'],
    ['--budget', '5'],
])
def test_bad_arguments_give_one_line_and_exit_2(capsys, tsplib_dir, args):
    args = [a.replace('{berlin}', str(tsplib_dir / 'berlin52.tsp')) for a in args]
    try:
        code = main(args)
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count('\n') == 1 and err.startswith('nco2-solve: error:'), err


def test_installed_console_script(tsplib_dir):
    script = Path(sys.executable).with_name('nco2-solve')
    assert script.exists(), 'run `make venv` to install the package'
    completed = subprocess.run(
        [str(script), '--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--method', 'baseline',
         '--json'],
        capture_output=True, text=True, timeout=120, env={**os.environ},
    )
    assert completed.returncode == 0, completed.stderr
    assert json.loads(completed.stdout)['meets_pf'] is True


def write_map_case(folder):
    from nco2_ros.maps.orchard import orchard_map, orchard_sites

    occupancy_map, alleys = orchard_map(30.0, 24.0, 0.1, 4.0, 0.6, 3.0)
    map_file = occupancy_map.save(folder / 'orchard.yaml')
    sites = orchard_sites(alleys, 8, 24.0, 3.0, seed=0)
    rows = [[1.0, 1.0, 0.0], *([x, y, 1.0] for x, y in sites), [4.0, 12.0, 1.0],
            [1.0, 1.5, 0.0]]
    sites_file = folder / 'sites.txt'
    sites_file.write_text('# x y reward\n' + '\n'.join(' '.join(map(str, r)) for r in rows))
    return map_file, sites_file


def test_plans_on_a_map_with_drivable_distances(capsys, tmp_path):
    map_file, sites_file = write_map_case(tmp_path)
    png = tmp_path / 'route.png'
    code, out, _ = run(capsys, '--map', map_file, '--sites', sites_file, '--budget', 80,
                       '--method', 'local', '--json', '--plot', png)
    assert code == 0
    result = json.loads(out)
    [unreachable] = result['unreachable']  # the point on a tree row
    assert unreachable['row'] == 9 and unreachable['reason'].startswith('inside an obstacle')
    assert result['path'][0] == 0 and result['path'][-1] == 10 and 9 not in result['path']
    assert result['meets_pf'] and result['failure'] <= 0.1 and result['reward'] >= 1.0
    route = np.array(result['route'])
    assert np.allclose(route[0], [1.0, 1.0]) and np.allclose(route[-1], [1.0, 1.5])
    assert np.hypot(*np.diff(route, axis=0).T).sum() == pytest.approx(
        result['route_length_m'], rel=1e-6)
    assert png.stat().st_size > 10_000


def test_map_output_says_which_rows_moved_or_are_unreachable(capsys, tmp_path):
    map_file, _ = write_map_case(tmp_path)
    sites_file = tmp_path / 'edge.txt'
    # Row 1 is 0.1 m from the west edge, closer than the robot radius; row 2 is on a tree row.
    sites_file.write_text('1.0 1.0 0\n0.1 6.0 1\n4.0 12.0 1\n1.0 1.5 0\n')
    args = ['--map', map_file, '--sites', sites_file, '--budget', 40]
    code, out, _ = run(capsys, *args, '--json')
    assert code == 0
    result = json.loads(out)
    assert result['method'] == 'guided' and result['path'] == [0, 1, 3]
    [moved] = result['moved']
    assert moved['row'] == 1 and moved['from'] == [0.1, 6.0]
    assert moved['to'] == pytest.approx([0.35, 6.05])
    assert moved['distance'] == pytest.approx(np.hypot(0.25, 0.05))
    assert result['unreachable'] == [{'row': 2, 'reason': 'inside an obstacle, 0.55 m from the '
                                      'nearest drivable cell (snap_tolerance 0.5 m)'}]
    assert result['lattice'] == {'step': 1, 'nodes': result['lattice']['nodes'],
                                 'cells': 300 * 240}
    assert 0 < result['lattice']['nodes'] < 300 * 240
    assert result['t_map'] > 0 and result['time_s'] > 0
    code, out, _ = run(capsys, *args, '--outside-is-free', '--json')
    assert code == 0 and json.loads(out)['moved'] == []
    code, out, _ = run(capsys, *args)
    assert code == 0
    assert 'row 1 moved 0.25 m out of an obstacle: (0.1, 6) -> (0.35, 6.05)' in out
    assert 'row 2 unreachable: inside an obstacle, 0.55 m' in out


@pytest.mark.parametrize('extra, message', [
    ([], '--map needs --budget'),
    (['--budget', '50', '--goal', '99'], '--goal 99 is not a row'),
    (['--budget', '50', '--max-map-cells', '0'], '--max-map-cells must be >= 1, got 0'),
    (['--budget', '50', '--max-map-cells', '1000'], 'more than max_map_cells = 1000'),
])
def test_map_errors_are_one_line(capsys, tmp_path, extra, message):
    map_file, sites_file = write_map_case(tmp_path)
    code, _, err = run(capsys, '--map', map_file, '--sites', sites_file, *extra)
    assert code == 2 and message in err and err.count('\n') == 1


def test_map_and_tsplib_are_exclusive(capsys, tmp_path, tsplib_dir):
    map_file, _ = write_map_case(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        main(['--map', str(map_file), '--tsplib', str(tsplib_dir / 'berlin52.tsp')])
    assert exit_info.value.code == 2


def test_iterations_count_nco2_walks_without_active_search(capsys, tsplib_dir):
    code, out, _ = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--method', 'nco2',
                       '--iterations', 3, '--json')
    assert code == 0
    result = json.loads(out)
    assert result['iterations'] == 3 and result['rollouts'] == 300


@pytest.mark.parametrize('extra, flag', [(['--iterations', '0'], '--iterations'),
                                         (['--time-limit', '-1'], '--time-limit')])
def test_stopping_rule_errors_name_the_flag(capsys, tsplib_dir, extra, flag):
    code, _, err = run(capsys, '--tsplib', tsplib_dir / 'berlin52.tsp', '--method', 'nco2',
                       *extra)
    assert code == 2 and flag in err and err.count('\n') == 1


def test_the_one_time_costs_are_paid_before_the_timed_solve(capsys, tsplib_dir, monkeypatch):
    warmed = []
    monkeypatch.setattr(cli, 'warm_up', lambda params: warmed.append(params.method))
    args = ['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--method', 'baseline', '--json']
    assert main(args) == 0
    assert warmed == ['baseline']
    assert main([*args, '--cold']) == 0
    assert warmed == ['baseline']


def write_tsp(path: Path, points) -> Path:
    lines = ['NAME : field', 'TYPE : TSP', f'DIMENSION : {len(points)}',
             'EDGE_WEIGHT_TYPE : EUC_2D', 'NODE_COORD_SECTION']
    lines += [f'{i + 1} {x:.3f} {y:.3f}' for i, (x, y) in enumerate(points)]
    path.write_text('\n'.join(lines + ['EOF']) + '\n')
    return path


def test_a_fleet_plans_one_path_per_robot_without_shared_sites(capsys, tmp_path):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((30, 2)) * 100.0)
    code, out, _ = run(capsys, '--tsplib', tsp, '--robots', 3, '--starts', '0,1,2',
                       '--budgets', '150,200,250', '--time-limit', 1.5, '--json')
    assert code == 0
    summary = json.loads(out)
    robots = summary['robots']
    assert [r['start'] for r in robots] == [r['goal'] for r in robots] == [0, 1, 2]
    assert [r['budget'] for r in robots] == [150.0, 200.0, 250.0]
    sites = [v for r in robots for v in r['path'][1:-1]]
    assert len(sites) == len(set(sites)) and not set(sites) & {0, 1, 2}
    assert all(r['failure'] <= 0.1 for r in robots) and summary['all_meet_pf']
    assert summary['total_reward'] == pytest.approx(sum(r['reward'] for r in robots))
    code, out, _ = run(capsys, '--tsplib', tsp, '--robots', 2, '--budgets', '150,200',
                       '--team-method', 'sequential', '--time-limit', 1)
    assert code == 0 and 'robot1 (budget 200)' in out and 'total reward' in out


@pytest.mark.parametrize('args, message', [
    (['--robots', '2', '--starts', '0'], 'one vertex per robot'),
    (['--robots', '2', '--starts', '0,99'], 'vertex 99 is not in'),
    (['--robots', '2', '--budgets', '1,x'], 'comma-separated numbers'),
    (['--robots', '2', '--budgets', '100'], 'one budget per robot'),
    (['--robots', '0'], '--robots must be >= 1'),
])
def test_bad_fleet_arguments_give_one_line_and_exit_2(capsys, tmp_path, args, message):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((10, 2)) * 100.0)
    code, _, err = run(capsys, '--tsplib', tsp, '--budget', 100, *args)
    assert code == 2 and err.count('\n') == 1 and message in err, err


def test_map_text_path_is_the_json_path_in_rows_of_sites(capsys, tmp_path):
    map_file, sites_file = write_map_case(tmp_path)  # row 9 is on a tree row: unreachable
    args = ['--map', map_file, '--sites', sites_file, '--budget', 80, '--method', 'local']
    code, out, _ = run(capsys, *args, '--json')
    assert code == 0
    result = json.loads(out)
    assert [u['row'] for u in result['unreachable']] == [9] and result['path'][-1] == 10
    assert result['instance'] == 'sites.txt on orchard.yaml'
    assert result['num_vertices'] == 10 and result['rows'] == 11
    code, out, _ = run(capsys, *args)
    assert code == 0
    header, path_line = out.splitlines()[:2]
    assert header.startswith('sites.txt on orchard.yaml: 10 vertices, budget 80')
    assert [int(v) for v in path_line.split(':')[1].split()] == result['path']


@pytest.mark.parametrize('rows, wanted', [
    ('1 1 0\nnan nan 1\n4 12 1\n1 1.5 0\n', 'row 1 (line 3): coordinates must be finite'),
    ('1 1 0\n4 inf 1\n4 12 1\n1 1.5 0\n', 'row 1 (line 3): coordinates must be finite'),
    ('1 1 0\n4 6 nan\n4 12 1\n1 1.5 0\n', 'row 1 (line 3): the reward must be finite'),
    ('1 1 0\n5x75.0 6 1\n4 12 1\n1 1.5 0\n', "line 3: '5x75.0' is not a number"),
    ('1 1 0\n4 6\n4 12 1\n1 1.5 0\n', 'line 3 has 2 numbers but line 2 has 3'),
    ('1 1 0\n4 6 1e308\n4 12 1e308\n1 1.5 0\n', "the rewards' sum overflows"),
])
def test_bad_sites_files_name_the_file_and_the_line(capsys, tmp_path, rows, wanted):
    map_file, _ = write_map_case(tmp_path)
    sites_file = tmp_path / 'bad.txt'
    sites_file.write_text('# x y reward\n' + rows)
    with warnings.catch_warnings():
        warnings.simplefilter('error')  # no numpy RuntimeWarning on the way
        code, _, err = run(capsys, '--map', map_file, '--sites', sites_file, '--budget', 80)
    assert code == 2 and err.count('\n') == 1, err
    assert f'{sites_file}: {wanted}' in err and 'usecols' not in err


def test_bad_rewards_files_say_lines_and_name_the_line(capsys, tmp_path):
    map_file, sites_file = write_map_case(tmp_path)  # 11 rows of "x y reward"
    args = ['--map', map_file, '--sites', sites_file, '--budget', 80, '--rewards-file']
    code, _, err = run(capsys, *args, sites_file)
    assert code == 2 and err.count('\n') == 1
    assert 'expected 11 rewards, one per line; found 11 lines of 3 numbers' in err
    rewards = tmp_path / 'rewards.txt'
    rewards.write_text('0\n' * 5 + 'nan\n' + '1\n' * 5)
    code, _, err = run(capsys, *args, rewards)
    assert code == 2 and f'{rewards}: line 6: a reward must be finite' in err
    rewards.write_text('0\n' + '1e308\n' * 9 + '0\n')
    code, _, err = run(capsys, *args, rewards)
    assert code == 2 and f"{rewards}: the rewards' sum overflows" in err


def test_huge_rewards_are_refused_not_dropped(capsys, tmp_path):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((6, 2)) * 100.0)
    rewards = tmp_path / 'rewards.txt'
    rewards.write_text('0\n1e308\n1e308\n1e308\n1e308\n0\n')
    code, out, err = run(capsys, '--tsplib', tsp, '--budget', 100, '--rewards-file', rewards)
    assert code == 2 and out == '' and 'overflows' in err and err.count('\n') == 1


@pytest.mark.parametrize('extra, message', [
    (['--samples', '0'], '--samples must be an integer >= 1, got 0'),
    (['--rollouts', '0'], '--rollouts must be an integer >= 1, got 0'),
    (['--as-iters', '-1'], '--as-iters must be an integer >= 0'),
    (['--as-lr', '0'], '--as-lr must be > 0'),
    (['--pf', '1.5'], '--pf must be in (0, 1)'),
    (['--milp-samples', '0'], '--milp-samples must be an integer >= 1'),
    (['--method', 'milp', '--milp-alpha', '1.5'], '--milp-alpha must be in [0, 1)'),
    (['--start', '7'], '--start = 7 is not a vertex'),
    (['--robots', '2', '--samples', '0'], '--samples must be an integer >= 1'),
])
def test_errors_name_the_flags_not_the_library_fields(capsys, tmp_path, extra, message):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((6, 2)) * 100.0)
    code, _, err = run(capsys, '--tsplib', tsp, '--budget', 100, *extra)
    assert code == 2 and err.count('\n') == 1 and message in err, err
    assert not {'num_samples', 'num_rollouts', 'active_search', 'p_f'} & set(err.split()), err


def test_a_fleet_plot_draws_each_robots_route(capsys, tmp_path):
    import matplotlib.colors
    import matplotlib.image

    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((30, 2)) * 100.0)
    png = tmp_path / 'fleet.png'
    code, out, _ = run(capsys, '--tsplib', tsp, '--robots', 2, '--budgets', '150,200',
                       '--time-limit', 1, '--plot', png, '--json')
    assert code == 0 and json.loads(out)['plot'] == str(png)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b'\x89PNG'
    pixels = matplotlib.image.imread(png)[..., :3]
    for colour in ('tab:blue', 'tab:orange'):  # one colour per robot
        rgb = np.array(matplotlib.colors.to_rgb(colour))
        assert (np.abs(pixels - rgb).max(axis=-1) < 0.02).sum() > 50, colour
    code, out, _ = run(capsys, '--tsplib', tsp, '--robots', 2, '--budgets', '150,200',
                       '--time-limit', 1, '--plot', png)
    assert code == 0 and f'plot: {png}' in out


@pytest.mark.parametrize('extra, message', [
    (['--robots', '2', '--start', '3'], '--start plans one robot; a fleet takes --starts'),
    (['--robots', '2', '--goal', '3'], '--goal plans one robot; a fleet takes --goals'),
    (['--robots', '2', '--iterations', '3'], '--iterations plans one robot'),
    (['--team-method', 'sequential'], '--team-method needs a fleet'),
    (['--robot-radius', '1'], '--robot-radius needs --map'),
    (['--sites', 'sites.txt'], '--sites needs --map'),
    (['--robots', '2', '--threads', '0'], '--threads must be >= 1'),
])
def test_options_a_run_would_not_read_are_refused(capsys, tmp_path, extra, message):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(2).random((10, 2)) * 100.0)
    code, _, err = run(capsys, '--tsplib', tsp, '--budget', 100, *extra)
    assert code == 2 and err.count('\n') == 1 and message in err, err


@pytest.fixture
def saved_figures(monkeypatch):
    """Record every matplotlib figure saved (and still write its PNG)."""
    from matplotlib.figure import Figure

    saved, savefig = [], Figure.savefig

    def record(figure, *args, **kwargs):
        saved.append(figure)
        return savefig(figure, *args, **kwargs)

    monkeypatch.setattr(Figure, 'savefig', record)
    return saved


def legend_texts(axes) -> list[str]:
    return [text.get_text() for text in axes.get_legend().get_texts()]


def order_numbers(axes) -> list[str]:
    return [text.get_text() for text in axes.texts if text.get_text().isdigit()]


def test_a_path_plot_has_units_a_legend_and_the_visiting_order(
        capsys, tmp_path, saved_figures):
    tsp = write_tsp(tmp_path / 'field.tsp', np.random.default_rng(3).random((20, 2)) * 100.0)
    png = tmp_path / 'path.png'
    code, out, _ = run(capsys, '--tsplib', tsp, '--budget', 250, '--goal', 0, '--method',
                       'local', '--plot', png, '--json')
    assert code == 0 and png.read_bytes()[:4] == b'\x89PNG'
    path = json.loads(out)['path']
    (figure,) = saved_figures
    (axes,) = figure.axes
    assert axes.get_xlabel() == 'x [TSPLIB distance units]'
    assert axes.get_ylabel() == 'y [TSPLIB distance units]'
    texts = legend_texts(axes)
    for entry in ('unvisited site', 'visited site', 'start', 'goal', 'path'):
        assert any(text.startswith(entry) for text in texts), (entry, texts)
    assert order_numbers(axes) == [str(k) for k in range(1, len(path) - 1)]
    # Start = goal here: the goal is a larger ring drawn under the start's disc, same place.
    start, goal = (next(c for c in axes.collections if c.get_label().startswith(name))
                   for name in ('start', 'goal'))
    assert np.allclose(start.get_offsets(), goal.get_offsets())
    assert goal.get_sizes()[0] > 2 * start.get_sizes()[0] and goal.zorder < start.zorder
    assert len(goal.get_facecolors()) == 0 or goal.get_facecolors()[0][3] == 0  # a ring


def test_a_map_plot_has_meters_a_legend_and_obstacles_over_the_route(
        capsys, tmp_path, saved_figures):
    map_file, sites_file = write_map_case(tmp_path)
    png = tmp_path / 'route.png'
    code, out, _ = run(capsys, '--map', map_file, '--sites', sites_file, '--budget', 80,
                       '--method', 'local', '--json', '--plot', png)
    assert code == 0 and png.read_bytes()[:4] == b'\x89PNG'
    path = json.loads(out)['path']
    (figure,) = saved_figures
    (axes,) = figure.axes
    assert axes.get_xlabel() == 'x [m, map frame]' and axes.get_ylabel() == 'y [m, map frame]'
    texts = legend_texts(axes)
    for entry in ('unvisited site', 'visited site', 'start', 'goal', 'drivable route',
                  'obstacle', 'not drivable'):
        assert any(text.startswith(entry) for text in texts), (entry, texts)
    assert order_numbers(axes) == [str(k) for k in range(1, len(path) - 1)]
    (route,) = [line for line in axes.lines if line.get_label().startswith('drivable route')]
    assert max(image.zorder for image in axes.images) > route.zorder  # trees stay visible


def test_a_fleet_plot_has_units_and_explains_its_markers(tmp_path, saved_figures):
    from nco2_ros.cli.plotting import plot_team
    from nco2_ros.core.problem import Problem
    from nco2_ros.solver.team import Team

    points = np.random.default_rng(4).random((12, 2)) * 100.0
    rewards = np.r_[0.0, 0.0, np.ones(10)]
    team = Team(tuple(Problem.from_coordinates(points, rewards, k, k, 300.0, 0.1)
                      for k in (0, 1)))
    plot_team(team, [[0, 2, 3, 0], [1, 4, 5, 6, 1]], tmp_path / 'fleet.png', 'two robots')
    (figure,) = saved_figures
    (axes,) = figure.axes
    assert axes.get_xlabel() == 'x [TSPLIB distance units]' and axes.get_ylabel()
    texts = legend_texts(axes)
    for entry in ('unvisited site', 'robot', 'start', 'goal', 'visiting order'):
        assert any(entry in text for text in texts), (entry, texts)
    assert sorted(order_numbers(axes)) == sorted(['1', '2', '1', '2', '3'])
