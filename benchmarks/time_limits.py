"""
Do time limits hold?  Every method under ``MaxRuntime(L)``: wall time against L + max(10 ms, 10 %).

Uniform random sites (``random_problem``, budget 2, P_f 0.1, seeds 7000 + N, not
tuned on), one thread as ``nco2-solve --threads 1``.  Every method is warmed up
first (numba's kernels, the model) and solves each case once per limit; the
table gives the wall time of ``solve``, whether it held, the plan's reward and
whether it came from the fast insertion (``stats.construction``).

    .venv/bin/python benchmarks/time_limits.py [--sizes 50,200,500,1000]
        [--limits 0.02,0.05,0.2,1] [--methods baseline,nco2,local,guided,milp]
"""

import argparse
import time

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import MaxRuntime, solve, SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.solver.solve import warm_up

SEED = 7000


def allowed(limit: float) -> float:
    """Return the wall time a solve may take under ``limit``: the issue's tolerance."""
    return limit + max(0.010, 0.1 * limit)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--sizes', default='50,200,500,1000')
    parser.add_argument('--limits', default='0.02,0.05,0.2,1')
    parser.add_argument('--methods', default='baseline,nco2,local,guided,milp')
    args = parser.parse_args()
    sizes = [int(v) for v in args.sizes.split(',')]
    limits = [float(v) for v in args.limits.split(',')]
    methods = args.methods.split(',')
    torch.set_num_threads(1)
    for method in methods:
        warm_up(SolveParams(method=method))
    rows = []
    cases = [(n, m, limit) for n in sizes for m in methods for limit in limits]
    problems = {}
    for n, method, limit in tqdm(cases, desc='solves'):
        if n not in problems:
            problems[n] = random_problem(n, np.random.default_rng(SEED + n), budget=2.0,
                                         p_f=0.1)
        tick = time.perf_counter()
        result = solve(problems[n], SolveParams(method=method), MaxRuntime(limit), seed=1)
        wall = time.perf_counter() - tick
        rows.append((n, method, limit, wall, wall <= allowed(limit), result.reward,
                     result.meets_pf, result.stats.construction))
    print('| sites | method | limit | wall | held | reward | meets P_f | insertion\'s plan |')
    print('|---|---|---|---|---|---|---|---|')
    for n, method, limit, wall, held, reward, meets, construction in rows:
        print(f'| {n} | {method} | {limit * 1e3:.0f} ms | {wall * 1e3:.1f} ms | '
              f'{"yes" if held else "**no**"} | {reward:.2f} | {meets} | {construction} |')
    held = sum(row[4] for row in rows)
    print(f'\nheld: {held} / {len(rows)}; worst wall / allowed '
          f'{max(row[3] / allowed(row[2]) for row in rows):.2f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
