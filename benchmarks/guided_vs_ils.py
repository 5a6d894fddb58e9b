"""
Neural-guided local search vs iterated local search at equal wall time, Table I rows.

Both methods get the same ``MaxRuntime`` per row (about what N(CO)^2 + active
search takes there, from ``benchmarks/results/paper_eval``), the paper's budgets,
rewards seed 0, the same seeds; ``guided`` spends part of it on the network's
heatmap and one walk.  Prints per row the mean reward of each, their ratio,
the largest exact failure and the mean local-search descents of each; then
wins and the geometric-mean ratio (targets of issue 12: guided >= ILS on 12
of 12 rows, geometric mean >= 1.03).

Both methods are warmed up first (a process's one-time costs are not search)
and alternate seed by seed, so a busy spell of the machine falls on both.

    .venv/bin/python benchmarks/guided_vs_ils.py [--seeds 3] [--first-seed 100] [--scale 1.0]
        [--model PATH]
"""

import argparse
import math
from pathlib import Path
import sys

import numpy as np
import torch
from tqdm import tqdm
import yaml

from nco2_ros import MaxRuntime, read_tsplib, solve, SolveParams
from nco2_ros.solver.solve import warm_up
from nco2_ros.instances.tsplib import benchmark_rewards

REPO = Path(__file__).resolve().parents[1]
TSPLIB = REPO.parent / 'shared' / 'data' / 'tsplib'
PAPER = yaml.safe_load((REPO / 'config' / 'paper_tsplib.yaml').read_text())
SECONDS = {'berlin52': 0.5, 'st70': 0.6, 'eil101': 1.0, 'ch150': 1.2, 'tsp225': 3.2,
           'a280': 4.0}  # N(CO)^2 + AS on this machine (paper_eval/table.md), rounded
SEED = 100  # solver seeds SEED, SEED + 1, ...: not the seeds the method was tried on


def row_problem(name: str, p_f: float):
    """Return a Table I row's problem: the paper's budget, rewards seed 0."""
    instance = read_tsplib(TSPLIB / f'{name}.tsp')
    return instance.to_problem(benchmark_rewards(instance.num_vertices, 0),
                               PAPER['instances'][name]['budget'], p_f)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seeds', type=int, default=3)
    parser.add_argument('--first-seed', type=int, default=SEED,
                        help='solver seeds from here (the record: %(default)s)')
    parser.add_argument('--scale', type=float, default=1.0, help='multiply every time limit')
    parser.add_argument('--model', help='guided: weights file (default: the shipped model)')
    args = parser.parse_args()
    # One intra-op thread, as the node runs: with two, a busy core stalls every parallel op
    # of the model (a 20 ms heatmap took 0.8 s beside one other process).
    torch.set_num_threads(1)
    rows = [(name, p_f) for name in SECONDS for p_f in (0.1, 0.05)]
    units = [(name, p_f, method, args.first_seed + k) for name, p_f in rows
             for k in range(args.seeds) for method in ('guided', 'local')]
    for method in ('guided', 'local'):
        warm_up(SolveParams(method=method, model_path=args.model))
    results: dict[tuple, list] = {}
    for name, p_f, method, seed in tqdm(units, desc='solves'):
        result = solve(row_problem(name, p_f), SolveParams(method=method, model_path=args.model),
                       MaxRuntime(SECONDS[name] * args.scale), seed=seed)
        assert result.meets_pf, (name, p_f, method, seed)
        results.setdefault((name, p_f, method), []).append(
            (result.reward, result.failure, result.stats.iterations))
    print(f'guided (heatmap walk + hedged iterated local search) vs iterated local search, equal '
          f'MaxRuntime, {args.seeds} seeds from {args.first_seed}, rewards seed 0')
    print(f'{"instance":>9s} {"P_f":>5s} {"s":>5s} {"guided":>8s} {"ILS":>8s} {"ratio":>6s} '
          f'{"max F":>6s} {"descents g/ILS":>14s}')
    ratios = []
    for name, p_f in rows:
        guided, local = (np.mean([r for r, _, _ in results[name, p_f, method]])
                         for method in ('guided', 'local'))
        descents = [np.mean([d for _, _, d in results[name, p_f, method]])
                    for method in ('guided', 'local')]
        worst = max(f for method in ('guided', 'local') for _, f, _ in results[name, p_f, method])
        ratios.append(guided / local)
        print(f'{name:>9s} {p_f:5.2f} {SECONDS[name] * args.scale:5.1f} {guided:8.2f} '
              f'{local:8.2f} {ratios[-1]:6.3f} {worst:6.3f} {descents[0]:7.0f}/{descents[1]:.0f}')
    wins = sum(r >= 1.0 for r in ratios)
    geometric = math.exp(np.mean(np.log(ratios)))
    print(f'guided >= ILS on {wins} of {len(rows)} rows; geometric-mean ratio {geometric:.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
