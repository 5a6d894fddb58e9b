"""
Time one walk (Algorithm 1) of K = 100 rollouts with S = 100 samples on TSPLIB graphs.

Uniform heatmap, paper budgets, P_f = 0.1, median of --runs walks after a warm-up
(the warm-up loads the compiled kernel).  Sampling the edge costs and building
the SAA look-up tables happens once per instance and is reported separately.

    .venv/bin/python benchmarks/walk_speed.py [--runs 30]
"""

import argparse
from pathlib import Path
import statistics
import time

import torch
from tqdm import tqdm

from nco2_ros.instances.tsplib import benchmark_rewards, read_tsplib
from nco2_ros.heatmap.walk import construct, ProblemBatch

TSPLIB = Path(__file__).resolve().parents[2] / 'shared' / 'data' / 'tsplib'
# instance: (paper budget, the authors' implementation on this machine [ms], target [ms])
CASES = {'berlin52': (3771, 100.0, 5.0), 'eil101': (314, 235.0, 12.0),
         'a280': (1289, 1000.0, 50.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--runs', type=int, default=30)
    parser.add_argument('--rollouts', type=int, default=100)
    parser.add_argument('--samples', type=int, default=100)
    parser.add_argument('--tsplib', type=Path, default=TSPLIB)
    args = parser.parse_args()

    rows = []
    for name, (budget, authors_ms, target_ms) in tqdm(CASES.items(), desc='instances'):
        instance = read_tsplib(args.tsplib / f'{name}.tsp')
        problem = instance.to_problem(benchmark_rewards(instance.num_vertices, 0), budget, 0.1)
        generator = torch.Generator().manual_seed(0)
        tick = time.perf_counter()
        batch = ProblemBatch.from_problems([problem], args.samples, generator)
        prepare_ms = 1e3 * (time.perf_counter() - tick)
        heatmap = torch.zeros(1, problem.num_vertices, problem.num_vertices)
        construct(batch, heatmap, args.rollouts, generator)  # warm-up
        times, lengths = [], []
        for _ in tqdm(range(args.runs), desc=name, leave=False):
            tick = time.perf_counter()
            rollouts = construct(batch, heatmap, args.rollouts, generator)
            times.append(1e3 * (time.perf_counter() - tick))
            lengths.append(rollouts.lengths.float().mean().item())
        median = statistics.median(times)
        rows.append((name, problem.num_vertices, median, min(times), max(times),
                     statistics.mean(lengths), prepare_ms, authors_ms, target_ms))

    print(f'\nK = {args.rollouts} rollouts, S = {args.samples} samples, uniform heatmap, '
          f'P_f = 0.1, median of {args.runs} walks, torch threads {torch.get_num_threads()}')
    print(f'{"instance":<9} {"n":>4} {"median ms":>10} {"min":>7} {"max":>7} {"path len":>9} '
          f'{"prep ms":>8} {"authors ms":>11} {"speed-up":>9} {"target ms":>10} ok')
    for name, n, median, low, high, length, prepare, authors, target in rows:
        print(f'{name:<9} {n:>4} {median:>10.2f} {low:>7.2f} {high:>7.2f} {length:>9.1f} '
              f'{prepare:>8.1f} {authors:>11.0f} {authors / median:>8.0f}x {target:>10.0f} '
              f'{"yes" if median <= target else "NO"}')


if __name__ == '__main__':
    main()
