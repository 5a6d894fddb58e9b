"""
Data-parallel training: graphs per second with 1 and with 2 ranks (torchrun).

The paper's setup (config/train.yaml: N = 50, 32 graphs per rank and step), one
epoch of a few and of many steps per rank count; the difference of the two wall
times divided by the difference of steps is the time of one step (start-up and
rank 0's evaluation cancel out).  Prints per rank count: seconds per step,
graphs per second, and the speed-up of 2 ranks over 1.  ``--device cuda`` trains
the model on one GPU per rank (NCCL) instead of the CPU (gloo).

    .venv/bin/python benchmarks/train_ranks.py [--steps 2,10] [--ranks 1,2] [--device cuda]
"""

import argparse
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

from tqdm import tqdm
import yaml

CONFIG = Path(__file__).resolve().parents[1] / 'config' / 'train.yaml'


def wall_time(ranks: int, steps: int, out: Path, device: str) -> float:
    command = [sys.executable, '-m', 'torch.distributed.run', '--standalone',
               f'--nproc-per-node={ranks}', '-m', 'nco2_ros.cli.train', '--config', str(CONFIG),
               '--seed', '0', '--epochs', '1', '--steps-per-epoch', str(steps), '--out',
               str(out), '--device', device]
    began = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env={**os.environ,
                                                                  'OMP_NUM_THREADS': '1'})
    return time.perf_counter() - began


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--steps', default='2,10', help='few,many steps per epoch')
    parser.add_argument('--ranks', default='1,2')
    parser.add_argument('--device', choices=('cpu', 'cuda'), default='cpu')
    args = parser.parse_args()
    few, many = (int(v) for v in args.steps.split(','))
    ranks = [int(v) for v in args.ranks.split(',')]
    batch = yaml.safe_load(CONFIG.read_text())['batch_size']
    step_time = {}
    with tempfile.TemporaryDirectory() as scratch:
        runs = [(k, s) for k in ranks for s in (few, many)]
        times = {}
        for k, s in tqdm(runs, desc='training runs', leave=False):
            times[k, s] = wall_time(k, s, Path(scratch) / f'{k}_{s}', args.device)
        for k in ranks:
            step_time[k] = (times[k, many] - times[k, few]) / (many - few)
    print(f'nco2-train, {CONFIG.name} (N 50, {batch} graphs per rank and step), '
          f'{os.cpu_count()} CPUs, torch 1 thread per rank, model on {args.device}')
    for k in ranks:
        print(f'{k} rank(s): {step_time[k]:.2f} s per step, '
              f'{k * batch / step_time[k]:.1f} graphs/s')
    if 1 in ranks:
        for k in ranks:
            if k > 1:
                speed_up = (k / step_time[k]) / (1 / step_time[1])
                print(f'speed-up of {k} ranks over 1: {speed_up:.2f}x (graphs/s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
