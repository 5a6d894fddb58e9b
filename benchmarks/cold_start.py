"""
Cold start of a one-shot solve: ``time_s`` of a fresh ``nco2-solve`` vs the same solve warm.

Runs ``nco2-solve --tsplib berlin52 --method nco2 --as-iters 50 --json`` in fresh
processes, then the same solve twice in one process (the second is the warm
figure); prints both, their ratio (target <= 1.2) and the process wall time.

    .venv/bin/python benchmarks/cold_start.py [--repeats 3]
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
ARGS = ['--tsplib', str(SHARED / 'berlin52.tsp'), '--method', 'nco2', '--as-iters', '50',
        '--json']
WARM = '''
import json, sys
from nco2_ros.cli import main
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
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    if not (SHARED / 'berlin52.tsp').is_file():
        print(f'berlin52.tsp not found under {SHARED}')
        return 1
    cli = str(Path(sys.executable).with_name('nco2-solve'))
    fresh, fresh_wall, warm = [], [], []
    for _ in tqdm(range(args.repeats), desc='fresh and warm processes', leave=False):
        [t], wall = solves([cli, *ARGS])
        fresh.append(t)
        fresh_wall.append(wall)
        (_, t), _ = solves([sys.executable, '-c', WARM, *ARGS])
        warm.append(t)
    fresh_s, warm_s = float(np.median(fresh)), float(np.median(warm))
    print(f'nco2-solve berlin52 --method nco2 --as-iters 50, median of {args.repeats}:')
    print(f'  fresh process: time_s {fresh_s:.3f} s (process wall {np.median(fresh_wall):.2f} s)')
    print(f'  warm process (second solve): time_s {warm_s:.3f} s')
    print(f'  ratio fresh / warm: {fresh_s / warm_s:.2f}   (target <= 1.2)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
