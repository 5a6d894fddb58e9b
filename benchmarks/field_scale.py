"""
A field of thousands of sites: first plan, refined plan, peak memory, guided vs ILS.

Uniform random sites in a square field of side sqrt(N) (unit density), rewards
U[0, 1], budget a quarter of a TSP tour (0.7124 sqrt(N * area) / 4), P_f 0.1,
instance seeds [8000, N] (not tuned on), one thread.  Each size runs in its own
process so its peak RSS is its own: building the problem, the first plan
(``guided`` under a 1 s limit: the greedy insertion and what fits), then
``guided`` and iterated local search (``local``) under ``--refine`` seconds each.

    .venv/bin/python benchmarks/field_scale.py [--sizes 500,1000,2000,5000,10000]
        [--refine 5]
"""

import argparse
import json
import math
import resource
import subprocess
import sys
import time

import numpy as np
from tqdm import tqdm

SEED = 8000


def one_size(sites: int, refine: float) -> dict:
    """Measure one size in this process; return its figures."""
    import torch

    from nco2_ros import MaxRuntime, Problem, solve, SolveParams
    from nco2_ros.solver.solve import warm_up

    torch.set_num_threads(1)
    for method in ('guided', 'local'):
        warm_up(SolveParams(method=method))
    rng = np.random.default_rng([SEED, sites])
    side = math.sqrt(sites)
    tick = time.perf_counter()
    problem = Problem.from_coordinates(rng.random((sites, 2)) * side, rng.random(sites), 0,
                                       sites - 1, budget=0.25 * 0.7124 * math.sqrt(sites) * side,
                                       p_f=0.1)
    built = time.perf_counter() - tick
    figures = {'sites': sites, 'build_s': built}
    first = solve(problem, SolveParams(method='guided'), MaxRuntime(1.0), seed=0)
    figures.update(first_s=first.runtime, first_reward=first.reward,
                   first_failure=first.failure, first_visits=len(first.path) - 2)
    for method in ('guided', 'local'):
        result = solve(problem, SolveParams(method=method), MaxRuntime(refine), seed=0)
        figures.update({f'{method}_s': result.runtime, f'{method}_reward': result.reward,
                        f'{method}_failure': result.failure,
                        f'{method}_descents': result.stats.iterations})
    figures['peak_rss_gb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--sizes', default='500,1000,2000,5000,10000')
    parser.add_argument('--refine', type=float, default=5.0)
    parser.add_argument('--one', type=int, help=argparse.SUPPRESS)  # a child process's size
    args = parser.parse_args()
    if args.one:
        print(json.dumps(one_size(args.one, args.refine)))
        return 0
    rows = []
    for sites in tqdm([int(v) for v in args.sizes.split(',')], desc='sizes'):
        child = subprocess.run([sys.executable, __file__, '--one', str(sites), '--refine',
                                str(args.refine)], capture_output=True, text=True, check=True)
        rows.append(json.loads(child.stdout.strip().splitlines()[-1]))
    print('| sites | build | first plan (1 s limit) | its reward (visits) | guided, '
          f'{args.refine:g} s | ILS, {args.refine:g} s | guided / ILS | worst failure | '
          'descents guided / ILS | peak RSS |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    for row in rows:
        worst = max(row['first_failure'], row['guided_failure'], row['local_failure'])
        print(f'| {row["sites"]} | {row["build_s"]:.2f} s | {row["first_s"]:.2f} s | '
              f'{row["first_reward"]:.1f} ({row["first_visits"]}) | {row["guided_reward"]:.1f} | '
              f'{row["local_reward"]:.1f} | {row["guided_reward"] / row["local_reward"]:.3f} | '
              f'{worst:.4f} | {row["guided_descents"]} / {row["local_descents"]} | '
              f'{row["peak_rss_gb"]:.2f} GB |')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
