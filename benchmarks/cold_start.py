"""
Cold start of a one-shot solve: ``time_s`` of a fresh ``nco2-solve`` vs the same solve warm.

Runs ``nco2-solve --tsplib berlin52 --method M --as-iters 50 --json`` in fresh
processes (as a user runs it, and with ``--cold``: no warm-up solve first), then
the same solve twice in one process (the second is the warm figure); prints
``time_s`` of each, the ratios fresh / warm (target <= 1.2) and the process wall
times (what the warm-up moves out of ``time_s`` stays in the process).

    .venv/bin/python benchmarks/cold_start.py [--repeats 5] [--method nco2]
"""

import argparse
import json
from pathlib import Path
import subprocess
import sys
import time

import numpy as np
from tqdm import tqdm

SHARED = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'tsplib'
ARGS = ['--tsplib', str(SHARED / 'berlin52.tsp'), '--as-iters', '50', '--json']
WARM = '''
import json, sys
from nco2_ros.cli.solve import main
for _ in range(2):
    main(sys.argv[1:])
'''


def solves(command):
    """Run ``command``; return the ``time_s`` of each JSON line it prints, and its wall time."""
    began = time.perf_counter()
    output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
    wall = time.perf_counter() - began
    times = [json.loads(line)['time_s'] for line in output.splitlines() if line.startswith('{')]
    return times, wall


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--method', default='nco2')
    args = parser.parse_args()
    if not (SHARED / 'berlin52.tsp').is_file():
        print(f'berlin52.tsp not found under {SHARED}')
        return 1
    cli = str(Path(sys.executable).with_name('nco2-solve'))
    solve_args = [*ARGS, '--method', args.method]
    times = {'fresh': [], 'fresh --cold': [], 'warm': []}
    walls = {'fresh': [], 'fresh --cold': []}
    for _ in tqdm(range(args.repeats), desc='fresh and warm processes', leave=False):
        for name, extra in (('fresh', []), ('fresh --cold', ['--cold'])):
            [t], wall = solves([cli, *solve_args, *extra])
            times[name].append(t)
            walls[name].append(wall)
        (_, t), _ = solves([sys.executable, '-c', WARM, *solve_args, '--cold'])
        times['warm'].append(t)
    median = {name: float(np.median(values)) for name, values in times.items()}
    print(f'nco2-solve berlin52 --method {args.method} --as-iters 50, median of {args.repeats}:')
    for name in walls:
        print(f'  {name:12s} process: time_s {median[name]:.3f} s '
              f'(process wall {np.median(walls[name]):.2f} s), '
              f'ratio to warm {median[name] / median["warm"]:.2f}')
    print(f'  warm process (second solve): time_s {median["warm"]:.3f} s')
    print('  target: fresh / warm <= 1.2')
    return 0


if __name__ == '__main__':
    sys.exit(main())
