"""
Walks on candidate graphs at field scale: what the learned heatmap's walk adds there.

Beyond ``DENSE_VERTICES`` sites the walks run on candidate graphs (each site's
16 nearest and its goal edge).  Per size and instance, at equal wall time
(``--limit`` seconds, one thread per case):

- ``guided``: the network's walk on the candidate graph, then iterated local
  search from the better of it and the insertion (the package's default);
- ``guided, dense only``: ``dense_vertices`` unbounded, as before candidate
  graphs: the dense heatmap does not fit the time, so guided is iterated local
  search from the insertion;
- ``local``: iterated local search;
- the walks alone, one iteration of 100 rollouts, no local search: the
  network's (``nco2``, weights ``--weights``) and the paper's heuristic
  (``baseline``), with their seconds.

Uniform random sites in a square of side sqrt(N), rewards U[0, 1], budget a
quarter of a TSP tour, P_f 0.1, instance seeds [9100 + i, N] (not tuned on).

    .venv/bin/python benchmarks/candidate_graphs.py [--sizes 1000,2000,5000,10000]
        [--instances 3] [--limit 5] [--workers 2] [--weights FILE] [--walks-only]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import functools
import math

import numpy as np
from tqdm import tqdm

from nco2_ros.mission import parallel

SEED = 9100
METHODS = ('guided', 'guided, dense only', 'local', 'nco2 walk', 'baseline walk')


@dataclass(frozen=True)
class Case:
    sites: int
    instance: int
    method: str
    limit: float
    weights: str | None


def field(sites: int, instance: int):
    from nco2_ros import Problem

    rng = np.random.default_rng([SEED + instance, sites])
    side = math.sqrt(sites)
    return Problem.from_coordinates(rng.random((sites, 2)) * side, rng.random(sites), 0,
                                    sites - 1, budget=0.25 * 0.7124 * math.sqrt(sites) * side,
                                    p_f=0.1)


@functools.lru_cache(maxsize=1)
def warmed() -> bool:
    from nco2_ros import SolveParams
    from nco2_ros.solver.solve import warm_up

    for method in ('guided', 'local', 'nco2', 'baseline'):
        warm_up(SolveParams(method=method))
    return True


def run(case: Case) -> dict:
    import torch

    from nco2_ros import MaxIterations, MaxRuntime, solve, SolveParams

    torch.set_num_threads(1)
    warmed()
    problem = field(case.sites, case.instance)
    if case.method.endswith('walk'):
        params = SolveParams(method=case.method.split()[0], model_path=case.weights)
        stop = MaxIterations(1)
    else:
        params = SolveParams(method=case.method.split(',')[0], model_path=case.weights,
                             dense_vertices=10 ** 9 if 'dense' in case.method else 500)
        stop = MaxRuntime(case.limit)
    result = solve(problem, params, stop, seed=case.instance)
    return {'sites': case.sites, 'instance': case.instance, 'method': case.method,
            'reward': result.reward, 'failure': result.failure, 'seconds': result.runtime}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--sizes', default='1000,2000,5000,10000')
    parser.add_argument('--instances', type=int, default=3)
    parser.add_argument('--limit', type=float, default=5.0)
    parser.add_argument('--weights', help='the network of the walks (default: the shipped)')
    parser.add_argument('--walks-only', action='store_true', help='only the walks, untimed')
    parallel.add_arguments(parser, timed='the timed methods')
    args = parallel.parse_args(parser)
    sizes = [int(v) for v in args.sizes.split(',')]
    methods = [m for m in METHODS if m.endswith('walk') or not args.walks_only]
    cases = [Case(n, i, m, args.limit, args.weights)
             for n in sizes for i in range(args.instances) for m in methods]
    rows = list(tqdm(parallel.map_cases(run, cases, args.workers, args.ray), total=len(cases),
                     desc='cases'))
    table = {(r['sites'], r['instance'], r['method']): r for r in rows}
    print(f'| sites | guided / ILS | dense only / ILS | guided / dense only | ILS reward | '
          f'walk reward nco2 / baseline | walk seconds nco2 / baseline | worst failure |  '
          f'(geometric means over {args.instances} instances, {args.limit:g} s)')
    print('|---|---|---|---|---|---|---|---|')
    for n in sizes:
        def ratio(a, b):
            if args.walks_only:
                return math.nan
            return math.exp(np.mean([math.log(table[n, i, a]['reward'] / table[n, i, b]['reward'])
                                     for i in range(args.instances)]))

        local = (math.nan if args.walks_only else
                 np.mean([table[n, i, 'local']['reward'] for i in range(args.instances)]))
        walks = [[np.mean([table[n, i, m][what] for i in range(args.instances)])
                  for m in ('nco2 walk', 'baseline walk')] for what in ('reward', 'seconds')]
        worst = max(r['failure'] for r in rows if r['sites'] == n)
        print(f'| {n} | {ratio("guided", "local"):.3f} | '
              f'{ratio("guided, dense only", "local"):.3f} | '
              f'{ratio("guided", "guided, dense only"):.3f} | {local:.1f} | '
              f'{walks[0][0]:.1f} / {walks[0][1]:.1f} | {walks[1][0]:.2f} / {walks[1][1]:.2f} s'
              f' | {worst:.4f} |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
