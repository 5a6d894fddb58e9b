"""
Start-up of the command lines: ``--help`` wall time and the heavy modules it imports.

Runs each command line's ``main(['--help'])``, one argument error and two whole
runs of the README's tour (a ``--method local`` map solve, a calibration) in fresh
processes, ``--repeats`` times each, interleaved, for two trees: BEFORE, the
committed ``HEAD`` (``git archive`` into a temporary folder) and AFTER, this
working tree, each first on ``PYTHONPATH``.  Prints the median wall times,
their ratio and which of torch, numba, scipy, matplotlib, ROS (rclpy) and the
package's solver each process imported; then, for the working tree, what the
runs themselves still import after their arguments are read, and through which
chain torch comes in (``python -X importtime``).  Writes the table to
``benchmarks/results/startup.txt``.

    .venv/bin/python benchmarks/startup.py [--repeats 5] [--output FILE]
"""

import argparse
import json
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
HEAVY = ('torch', 'numba', 'scipy', 'matplotlib', 'rclpy', 'nco2_ros.solver.solve')
SHORT = {'nco2_ros.solver.solve': 'solver'}
COMMANDS = (  # (what a user types, module, function, arguments)
    ('nco2-solve --help', 'nco2_ros.cli.solve', 'main', ['--help']),
    ('nco2-mission --help', 'nco2_ros.cli.mission', 'main', ['--help']),
    ('nco2-train --help', 'nco2_ros.cli.train', 'main', ['--help']),
    ('nco2-plot-training --help', 'nco2_ros.cli.train', 'plot_main', ['--help']),
    ('nco2-calibrate --help', 'nco2_ros.ros.tools.calibrate', 'main', ['--help']),
    ('nco2-solve --method bogus', 'nco2_ros.cli.solve', 'main',
     ['--tsplib', 'x.tsp', '--method', 'bogus']),
    # Whole runs, as the README's tour types them (without --plot: matplotlib is the plot's).
    ('nco2-solve --map ... --method local --json', 'nco2_ros.cli.solve', 'main',
     ['--map', 'examples/orchard.yaml', '--sites', 'examples/sites.txt', '--budget', '80',
      '--method', 'local', '--json']),
    ('nco2-calibrate examples/mission_bag ... --json', 'nco2_ros.ros.tools.calibrate', 'main',
     ['examples/mission_bag', '--energy-per-meter', '1.0', '--battery-capacity-wh', '500',
      '--gauge-noise', '0.3', '--out', os.devnull, '--json']),
)
WRAPPER = '''
import contextlib, io, json, sys
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    from {module} import {function} as main
    try:
        code = main({argv!r})
    except SystemExit as exit_info:
        code = exit_info.code
import nco2_ros
print(json.dumps({{'code': code, 'package': nco2_ros.__file__,
                  'heavy': [m for m in {heavy!r} if m in sys.modules]}}))
'''
# What the runs import once their arguments are read (the working tree only).
RUNS = (
    ('nco2-calibrate run: nco2_ros.energy', 'import nco2_ros.energy'),
    ('--method local run: nco2_ros.search.local_search', 'import nco2_ros.search.local_search'),
    ('nco2-solve run: nco2_ros.solver.solve', 'import nco2_ros.solver.solve'),
    ('a heatmap method: nco2_ros.heatmap.walk', 'import nco2_ros.heatmap.walk'),
)


def run(tree: Path, code: str, *flags: str) -> tuple[float, subprocess.CompletedProcess]:
    """Run ``python [flags] -c code`` with ``tree`` first on the path; return wall time, result."""
    env = {**os.environ, 'PYTHONPATH': str(tree)}
    began = time.perf_counter()
    done = subprocess.run([sys.executable, *flags, '-c', code], capture_output=True, text=True,
                          env=env, cwd=tree, check=False)
    return time.perf_counter() - began, done


def measure(tree: Path, module: str, function: str, argv: list[str]) -> tuple[float, dict]:
    wall, done = run(tree, WRAPPER.format(module=module, function=function, argv=argv,
                                          heavy=HEAVY))
    if done.returncode != 0:
        raise RuntimeError(f'{tree}: {module}.{function}({argv}) failed: {done.stderr[-2000:]}')
    result = json.loads(done.stdout.strip().splitlines()[-1])
    if not Path(result['package']).resolve().is_relative_to(tree.resolve()):
        raise RuntimeError(f'{tree}: imported nco2_ros from {result["package"]}')
    return wall, result


def torch_chain(tree: Path, statement: str) -> list[str]:
    """Return who imports torch first under ``statement``: [outermost, ..., 'torch']."""
    _, done = run(tree, statement, '-X', 'importtime')
    entries = []  # (depth, module) in completion order: children before their importer
    for line in done.stderr.splitlines():
        if line.startswith('import time:') and '|' in line:
            name = line.rsplit('|', 1)[1]
            entries.append((len(name) - len(name.lstrip()), name.strip()))
    for index, (depth, name) in enumerate(entries):
        if name == 'torch':
            chain = [name]
            for later_depth, later in entries[index + 1:]:
                if later_depth < depth:
                    chain.insert(0, later)
                    depth = later_depth
            return chain
    return []


def heavy_text(names: list[str]) -> str:
    return ', '.join(SHORT.get(name, name) for name in names) or '-'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--output', type=Path, default=REPO / 'benchmarks' / 'results'
                        / 'startup.txt')
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix='startup-head-') as folder:
        head = Path(folder)
        archive = subprocess.run(['git', '-C', str(REPO), 'archive', 'HEAD'], check=True,
                                 capture_output=True).stdout
        subprocess.run(['tar', '-x', '-C', str(head)], input=archive, check=True)
        commit = subprocess.run(['git', '-C', str(REPO), 'rev-parse', '--short', 'HEAD'],
                                check=True, capture_output=True, text=True).stdout.strip()
        trees = {'before': head, 'after': REPO}
        walls = {(name, tree): [] for name, *_ in COMMANDS for tree in trees}
        heavy, codes = {}, {}
        run(REPO, 'pass')  # warm the file cache once
        for _ in range(args.repeats):
            for name, module, function, argv in COMMANDS:
                for tree, path in trees.items():  # interleaved: drift hits both alike
                    wall, result = measure(path, module, function, argv)
                    walls[(name, tree)].append(wall)
                    heavy[(name, tree)], codes[(name, tree)] = result['heavy'], result['code']
        bare = statistics.median(run(REPO, 'pass')[0] for _ in range(args.repeats))
        runs = []
        for label, statement in RUNS:
            times, found = [], []
            for _ in range(args.repeats):
                wall, done = run(REPO, f'{statement}\nimport json, sys\nprint(json.dumps('
                                       f'[m for m in {HEAVY!r} if m in sys.modules]))')
                times.append(wall)
                found = json.loads(done.stdout.strip().splitlines()[-1])
            runs.append((label, statistics.median(times), found,
                         torch_chain(REPO, statement)))
    lines = [f'Start-up of the command lines: median of {args.repeats} fresh processes each '
             f'(wall, interpreter start included; a bare `python -c pass`: {bare:.3f} s).',
             f'before: HEAD {commit} (git archive); after: the working tree.  '
             f'{platform.python_implementation()} {platform.python_version()}, '
             f'{os.cpu_count()} CPUs, {platform.machine()}.', '',
             '| command | before [s] | after [s] | before / after | exit | heavy modules '
             'imported before | after |', '|---|---|---|---|---|---|---|']
    for name, *_ in COMMANDS:
        before = statistics.median(walls[(name, 'before')])
        after = statistics.median(walls[(name, 'after')])
        lines.append(f'| `{name}` | {before:.3f} | {after:.3f} | {before / after:.1f}x | '
                     f'{codes[(name, "after")]} | {heavy_text(heavy[(name, "before")])} | '
                     f'{heavy_text(heavy[(name, "after")])} |')
    lines += ['', 'What the runs still import once their arguments are read (after), and '
                  'through which modules torch comes in:', '',
              '| import | wall [s] | heavy modules | torch imported by |', '|---|---|---|---|']
    for label, wall, found, chain in runs:
        lines.append(f'| {label} | {wall:.3f} | {heavy_text(found)} | '
                     f'{" -> ".join(chain) or "-"} |')
    text = '\n'.join(lines) + '\n'
    print(text, end='')
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(text)
    print(f'written: {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
