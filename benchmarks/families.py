"""
Generated families (uniform, clustered, rows) x sizes: learned heatmaps vs the heuristics.

Per family and size, ``--instances`` held-out graphs (seeds from 5000: never used
for training or tuning; budget 2, P_f 0.1): the paper's baseline (best of 100
greedy paths), nco2's first plan (one walk, no active search) with each model
given by ``--models``, and ``guided`` with each model vs iterated local search
(``local``) at equal ``MaxRuntime``.  Prints mean rewards, the geometric-mean
ratios guided / ILS, how often each method fell below the baseline, and the
largest exact failure.  Every method is warmed up first and runs with one torch
thread, as the node does.

    .venv/bin/python benchmarks/families.py [--models paper,default,PATH] [--sizes 50,100,200]
        [--workers N] [--ray local|auto|ADDRESS]

``--workers N`` runs one method on one graph per case in N processes (one torch thread
each, warmed up as above), ``--ray`` on a Ray cluster: the baseline and nco2 columns are a
serial run's; ``guided`` and ``local`` stop on a clock, and in parallel each gets the core
its process gets beside the others (on this 2-core machine, one each, as one serial
process has).
"""

import argparse
import functools
import math
from pathlib import Path
import sys

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import MaxIterations, MaxRuntime, solve, SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.heatmap.network import DEFAULT_WEIGHTS, PAPER_WEIGHTS
from nco2_ros.mission.parallel import add_arguments, map_cases, parse_args
from nco2_ros.solver.solve import warm_up

SEED = 5000
FAMILIES = ('uniform', 'clustered', 'rows')
SECONDS = {20: 0.3, 50: 0.5, 100: 1.0, 200: 3.0}


def geometric(ratios) -> float:
    return math.exp(float(np.mean(np.log(ratios))))


@functools.lru_cache(maxsize=1)
def warmed_up(models: tuple[tuple[str, str], ...]) -> None:
    """Pay this process's one-time costs (compiled kernels, model loading), not a search's."""
    for params in (SolveParams(method='baseline'), SolveParams(method='local'),
                   *(SolveParams(method=method, model_path=path) for _, path in models
                     for method in ('nco2', 'guided'))):
        warm_up(params)


def solve_case(case) -> tuple[float, float]:
    """Return the reward and exact failure of one method on one graph."""
    family, n, k, method, models = case
    warmed_up(models)
    problem = random_problem(n, np.random.default_rng([SEED, n, k]), budget=2.0, p_f=0.1,
                             family=family)
    runs = {'baseline': (SolveParams(method='baseline'), MaxIterations(1)),
            'local': (SolveParams(method='local'), MaxRuntime(SECONDS[n]))}
    for name, path in models:
        runs[f'nco2[{name}]'] = (SolveParams(method='nco2', model_path=path), MaxIterations(1))
        runs[f'guided[{name}]'] = (SolveParams(method='guided', model_path=path),
                                   MaxRuntime(SECONDS[n]))
    params, stop = runs[method]
    result = solve(problem, params, stop, seed=k)
    return result.reward, result.failure


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--models', default='paper,default',
                        help='comma-separated weights files; "paper" and "default" are the '
                             'shipped nco2_pop.pt and the default model')
    parser.add_argument('--sizes', default='50,100,200')
    parser.add_argument('--instances', type=int, default=10)
    add_arguments(parser, timed='guided and local, which stop on a clock')
    args = parse_args(parser)
    # One intra-op thread, as the node runs: with two, a busy core stalls every parallel op
    # of the model (a 20 ms heatmap took 0.8 s beside one other process).
    torch.set_num_threads(1)
    shipped = {'paper': str(PAPER_WEIGHTS), 'default': str(DEFAULT_WEIGHTS)}
    models = {(name if name in shipped else Path(name).stem): shipped.get(name, name)
              for name in args.models.split(',')}
    sizes = [int(n) for n in args.sizes.split(',')]
    methods = ['baseline', *(f'nco2[{m}]' for m in models), *(f'guided[{m}]' for m in models),
               'local']
    guided = [f'guided[{m}]' for m in models]
    units = [(f, n, k) for f in FAMILIES for n in sizes for k in range(args.instances)]
    shared = tuple(models.items())
    cases = [(family, n, k, method, shared) for family, n, k in units for method in methods]
    rewards: dict[tuple, list[float]] = {}
    worst = 0.0
    for (family, n, _, method, _), (reward, failure) in zip(cases, tqdm(
            map_cases(solve_case, cases, args.workers, args.ray), total=len(cases),
            desc='graphs x methods')):
        worst = max(worst, failure)
        rewards.setdefault((family, n, method), []).append(reward)
    print(f'{args.instances} graphs per family and size (seeds from {SEED}), budget 2, P_f 0.1; '
          'guided and local (ILS) at equal MaxRuntime ' +
          ', '.join(f'{SECONDS[n]:g} s (N {n})' for n in sizes))
    print(f'{"family":>10s} {"N":>4s} ' + ' '.join(f'{m:>16s}' for m in methods)
          + ''.join(f' {m + "/ILS":>16s}' for m in guided))

    def versus_ils(family, n, method):
        return geometric(np.array(rewards[family, n, method])
                         / np.maximum(rewards[family, n, 'local'], 1e-9))

    for family in FAMILIES:
        for n in sizes:
            means = [np.mean(rewards[family, n, m]) for m in methods]
            print(f'{family:>10s} {n:4d} ' + ' '.join(f'{v:16.3f}' for v in means)
                  + ''.join(f' {versus_ils(family, n, m):16.3f}' for m in guided))
    for family in FAMILIES:
        for method in guided:
            per_size = geometric([versus_ils(family, n, method) for n in sizes])
            print(f'{family}: {method} / ILS, geometric mean over the sizes {per_size:.3f}')
    for method in methods[1:]:
        below = sum(r < b - 1e-9 for key in rewards if key[2] == method
                    for r, b in zip(rewards[key], rewards[key[0], key[1], 'baseline']))
        print(f'{method} below the baseline on {below} of {len(units)} graphs')
    print(f'largest exact failure of any returned path: {worst:.4f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
