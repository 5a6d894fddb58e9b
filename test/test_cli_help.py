"""Every command line's --help shows the defaults (the shared parser, nco2_ros.cli.args)."""

from pathlib import Path

import pytest

from nco2_ros.cli import mission, solve, train
from nco2_ros.cli.args import DefaultsHelpFormatter, OneLineParser


def help_text(capsys, main) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(['--help'])
    assert exit_info.value.code == 0
    return ' '.join(capsys.readouterr().out.split())  # one line: argparse wraps the help


@pytest.mark.parametrize('main, shown', [
    (solve.main, '--robot-radius ROBOT_RADIUS --map: obstacles are inflated by this many '
                 'meters (default: 0.3)'),
    (solve.main, '(default: joint)'),
    (solve.main, 'rewards = numpy.random.default_rng(SEED).random(N) (default: 0)'),
    (mission.main, '--missions MISSIONS missions per policy (default: 200)'),
    (mission.main, 'the local Ray instance\'s CPUs (default: 1)'),
    (train.main, 'default cpu'),
    (train.main, '(default: torch)'),
])
def test_help_shows_the_defaults(capsys, main, shown):
    assert shown in help_text(capsys, main)


def test_help_says_no_default_twice_and_none_that_is_not_one(capsys):
    text = help_text(capsys, solve.main)
    assert '(default: None)' not in text and '(default: False)' not in text
    threads = text[text.index('--threads THREADS torch'):text.index('--seed SEED random')]
    assert '(default 1, as the planner' in threads and '(default:' not in threads


def test_the_plot_training_and_calibrate_parsers_are_the_shared_one(capsys):
    assert 'PNG file' in help_text(capsys, train.plot_main)  # no option there has a default
    calibrate = pytest.importorskip('nco2_ros.ros.tools.calibrate')
    assert calibrate.OneLineParser is OneLineParser
    assert '--arrival-radius' in help_text(capsys, calibrate.main)
    assert '(default: 1.0)' in help_text(capsys, calibrate.main)


def test_the_shared_parser_shows_defaults_and_errs_in_one_line(capsys):
    parser = OneLineParser(prog='tool')
    assert parser.formatter_class is DefaultsHelpFormatter
    parser.add_argument('--size', type=int, default=3, help='how many')
    parser.add_argument('--name', help='a name')
    parser.add_argument('--flag', action='store_true', help='a switch')
    text = ' '.join(parser.format_help().split())
    assert 'how many (default: 3)' in text and 'a name --flag' in text
    with pytest.raises(SystemExit) as exit_info:
        parser.parse_args(['--size', 'x'])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.count('\n') == 1


HEAVY = ('torch', 'numba', 'scipy', 'matplotlib', 'rclpy', 'nco2_ros.solver.solve')
NO_HEAVY_IMPORTS = '''
import json, sys
from {module} import {function} as main
try:
    code = main({argv!r})
except SystemExit as exit_info:
    code = exit_info.code
print(json.dumps({{'code': code, 'heavy': [m for m in {heavy!r} if m in sys.modules]}}))
'''


@pytest.mark.parametrize('module, function', [
    ('nco2_ros.cli.solve', 'main'), ('nco2_ros.cli.mission', 'main'),
    ('nco2_ros.cli.train', 'main'), ('nco2_ros.cli.train', 'plot_main'),
    ('nco2_ros.ros.tools.calibrate', 'main'),
])
@pytest.mark.parametrize('argv, code', [(['--help'], 0), (['--no-such-flag'], 2)])
def test_help_and_argument_errors_import_no_torch(module, function, argv, code):
    """``--help`` and a bad flag answer before torch, numba, scipy, matplotlib, ROS load."""
    import json
    import subprocess
    import sys

    script = NO_HEAVY_IMPORTS.format(module=module, function=function, argv=argv, heavy=HEAVY)
    completed = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                               timeout=120)
    assert completed.returncode == 0, completed.stderr
    result = json.loads(completed.stdout.strip().splitlines()[-1])
    assert result == {'code': code, 'heavy': []}


def test_the_parsers_choices_are_the_librarys():
    """The parsers' copies of the library's names (read without importing it) are its own."""
    from nco2_ros.cli import args
    from nco2_ros.heatmap.losses import OBJECTIVES
    from nco2_ros.maps.grid import GridSettings
    from nco2_ros.solver.solve import METHODS
    from nco2_ros.solver.team import TEAM_METHODS

    assert args.SOLVE_METHODS == METHODS and args.TEAM_METHODS == TEAM_METHODS
    assert args.OBJECTIVES == OBJECTIVES and args.MAX_MAP_CELLS == GridSettings.max_cells


REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize('module, argv', [
    ('nco2_ros.cli.solve', ['--map', 'examples/orchard.yaml', '--sites', 'examples/sites.txt',
                            '--budget', '80', '--method', 'local', '--json']),
    ('nco2_ros.cli.solve', ['--tsplib', '../shared/data/tsplib/berlin52.tsp', '--method',
                            'milp', '--time-limit', '0.5', '--json']),
    ('nco2_ros.ros.tools.calibrate', ['examples/mission_bag', '--energy-per-meter', '1.0',
                                      '--battery-capacity-wh', '500', '--gauge-noise', '0.3',
                                      '--out', '/dev/null', '--json']),
])
def test_a_local_search_and_a_calibration_run_without_torch(module, argv):
    """Whole runs that need no heatmap (local search, the MILP, calibration) never load torch."""
    import json
    import subprocess
    import sys

    script = NO_HEAVY_IMPORTS.format(module=module, function='main', argv=argv,
                                     heavy=('torch',))
    completed = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                               timeout=300, cwd=REPO)
    assert completed.returncode == 0, completed.stderr
    result = json.loads(completed.stdout.strip().splitlines()[-1])
    assert result == {'code': 0, 'heavy': []}, completed.stdout[-2000:]
