"""
How much any method could gain over iterated local search on the Table I rows.

Per row (the paper's budgets, rewards seed 0, the time limits of
``guided_vs_ils.py``): the mean reward of iterated local search at the row's
time, and the best reward found by iterated local search and by ``guided`` given
``--scale`` times as long.  Their ratio is a ceiling for "method / ILS at equal
time" (no method collects more than the best path known), and the geometric
mean of the ceilings bounds the geometric-mean target of issue 12 (>= 1.03).

    .venv/bin/python benchmarks/headroom.py [--seeds 2] [--scale 10] [--instances berlin52,st70]
"""

import argparse
import math
import sys

import numpy as np
import torch
from tqdm import tqdm

from guided_vs_ils import row_problem, SECONDS, SEED  # the script's folder is on sys.path
from nco2_ros import MaxRuntime, solve, SolveParams
from nco2_ros.solver.solve import warm_up


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seeds', type=int, default=2)
    parser.add_argument('--scale', type=float, default=10.0, help='the long runs\' time factor')
    parser.add_argument('--instances', default=','.join(SECONDS))
    args = parser.parse_args()
    torch.set_num_threads(1)  # as guided_vs_ils.py and the node
    names = args.instances.split(',')
    unknown = sorted(set(names) - set(SECONDS))
    if unknown:
        parser.error(f'--instances: not a Table I row: {", ".join(unknown)}')
    for method in ('guided', 'local'):
        warm_up(SolveParams(method=method))
    rows = [(name, p_f) for name in names for p_f in (0.1, 0.05)]
    units = [(name, p_f, seed) for name, p_f in rows for seed in range(SEED, SEED + args.seeds)]
    equal: dict[tuple, list[float]] = {}
    best: dict[tuple, float] = {}
    for name, p_f, seed in tqdm(units, desc='rows x seeds'):
        problem = row_problem(name, p_f)
        seconds = SECONDS[name]
        equal.setdefault((name, p_f), []).append(
            solve(problem, SolveParams(method='local'), MaxRuntime(seconds), seed=seed).reward)
        for method in ('local', 'guided'):
            long = solve(problem, SolveParams(method=method), MaxRuntime(seconds * args.scale),
                         seed=seed)
            assert long.meets_pf, (name, p_f, method, seed)
            best[name, p_f] = max(best.get((name, p_f), 0.0), long.reward)
    print(f'iterated local search at the row\'s time vs the best path found in {args.scale:g}x '
          f'as long (ILS and guided), {args.seeds} seeds from {SEED}, rewards seed 0')
    print(f'{"instance":>9s} {"P_f":>5s} {"s":>5s} {"ILS":>8s} {"best":>8s} {"ceiling":>8s}')
    ceilings = []
    for name, p_f in rows:
        mean = float(np.mean(equal[name, p_f]))
        ceilings.append(best[name, p_f] / mean)
        print(f'{name:>9s} {p_f:5.2f} {SECONDS[name]:5.1f} {mean:8.2f} {best[name, p_f]:8.2f} '
              f'{ceilings[-1]:8.3f}')
    print(f'geometric mean of the ceilings: {math.exp(np.mean(np.log(ceilings))):.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
