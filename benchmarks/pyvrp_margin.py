"""
``guided`` vs PyVRP's prize-collecting solver with a safety margin, and ILS, at equal time.

The comparator a practitioner reaches for: a state-of-the-art deterministic
solver (PyVRP, hybrid genetic search) on the prize-collecting problem with one
vehicle from the start to the goal, its distance limit bisected until the exact
failure of its route meets ``P_f`` (the margin).  Every bisection step gets an
equal share of the wall time ``guided`` and ``local`` (iterated local search)
get.  Cases: the TSPLIB graphs here (Table I's: the paper's budgets, rewards seed
0) and generated families of uniform random sites in the unit square (budget 2,
the paper's training distribution) at 200 and 1,000 sites, instance seeds
[9000, N, k] (not tuned on); solver seeds 100 + k.

PyVRP is an optional extra (``pip install -r requirements-bench.txt``).

    .venv/bin/python benchmarks/pyvrp_margin.py [--seconds 2] [--steps 8] [--seeds 2]
        [--cases berlin52,...,random200,random1000] [--pf 0.1]
"""

import argparse
import math
from pathlib import Path
import time
import warnings

import numpy as np
import torch
from tqdm import tqdm
import yaml

from nco2_ros import MaxRuntime, read_tsplib, solve, SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability
from nco2_ros.solver.solve import warm_up
from nco2_ros.instances.tsplib import benchmark_rewards

REPO = Path(__file__).resolve().parents[1]
TSPLIB = REPO.parent / 'shared' / 'data' / 'tsplib'
PAPER = yaml.safe_load((REPO / 'config' / 'paper_tsplib.yaml').read_text())
FAMILY_SEED = 9000
DISTANCE_SCALE = 10_000  # PyVRP takes integers: the longest edge becomes this many units
PRIZE = 10 * DISTANCE_SCALE  # the best site's prize


def tsplib_problem(name: str, p_f: float) -> Problem:
    instance = read_tsplib(TSPLIB / f'{name}.tsp')
    return instance.to_problem(benchmark_rewards(instance.num_vertices, 0),
                               PAPER['instances'][name]['budget'], p_f)


def family_problem(sites: int, seed: int, p_f: float) -> Problem:
    """Uniform random sites in the unit square, the paper's training distribution's budget 2."""
    return random_problem(sites, np.random.default_rng([FAMILY_SEED, sites, seed]), budget=2.0,
                          p_f=p_f)


def pyvrp_route(problem: Problem, limit: float, seconds: float, seed: int):
    """Return PyVRP's best prize-collecting start-goal path within distance ``limit``."""
    import pyvrp
    import pyvrp.stop

    n = problem.num_vertices
    start, goal = problem.start, problem.goal
    loop = start == goal
    sites = [v for v in range(n) if v not in (start, goal) and problem.rewards[v] > 0.0]
    order = [start] + ([] if loop else [goal]) + sites  # PyVRP's locations: depots first
    scale = DISTANCE_SCALE / max(float(problem.distances.max()), 1e-12)
    distances = np.rint(problem.distances[np.ix_(order, order)] * scale).astype(np.int64)
    # The objective is distance + uncollected prizes: the best site is worth ten of the
    # longest edges, so reward leads and length breaks ties (larger prizes, or none on
    # distance, leave PyVRP's penalties unable to find feasible routes on a280).
    reach = max(int(limit * scale), 0)
    top = float(problem.rewards[sites].max()) if sites else 1.0
    depots = [pyvrp.Depot(location=0)] + ([] if loop else [pyvrp.Depot(location=1)])
    clients = [pyvrp.Client(location=k + len(depots),
                            prize=max(1, int(round(problem.rewards[v] / top * PRIZE))),
                            required=False)
               for k, v in enumerate(sites)]
    vehicle = pyvrp.VehicleType(num_available=1, start_depot=0, end_depot=0 if loop else 1,
                                max_distance=reach)
    locations = [pyvrp.Location(x=0.0, y=0.0) for _ in order]
    data = pyvrp.ProblemData(locations, clients, depots, [vehicle], [distances],
                             [np.zeros_like(distances)])
    result = pyvrp.solve(data, pyvrp.stop.MaxRuntime(seconds), seed=seed, display=False)
    best = result.best
    if not best.is_feasible() or not best.routes():
        return (start, goal)
    visits = [sites[activity.idx] for activity in best.routes()[0] if activity.is_client()]
    return (start, *visits, goal)


def pyvrp_with_margin(problem: Problem, seconds: float, steps: int, seed: int):
    """Bisect the distance limit for the best route whose exact failure meets ``P_f``."""
    generator = torch.Generator().manual_seed(seed)
    best = (problem.start, problem.goal)
    low = float(problem.distances[problem.start, problem.goal])
    high = float(np.max(problem.budget))
    for step in range(steps):
        limit = 0.5 * (low + high)
        path = pyvrp_route(problem, limit, seconds / steps, seed + step)
        if failure_probability(problem, path, generator).probability <= problem.p_f:
            low = limit
            if problem.path_reward(path) > problem.path_reward(best):
                best = path
        else:
            high = limit
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--seconds', type=float, default=2.0, help='wall time per method')
    parser.add_argument('--steps', type=int, default=6, help='bisection steps of the margin')
    parser.add_argument('--seeds', type=int, default=2, help='solver seeds (families: instances)')
    parser.add_argument('--pf', type=float, default=0.1)
    parser.add_argument('--cases', default='berlin52,st70,eil101,ch150,tsp225,a280,'
                                           'random200,random1000')
    args = parser.parse_args()
    torch.set_num_threads(1)
    # PyVRP warns when short limits make feasible routes hard to find; the bisection handles it.
    warnings.filterwarnings('ignore', message='.*penalty parameter')
    for method in ('guided', 'local'):
        warm_up(SolveParams(method=method))
    units = [(case, seed) for case in args.cases.split(',') for seed in range(args.seeds)]
    rows = {}
    for case, seed in tqdm(units, desc='cases'):
        problem = (family_problem(int(case[len('random'):]), seed, args.pf)
                   if case.startswith('random') else tsplib_problem(case, args.pf))
        figures = {}
        for method in ('guided', 'local'):
            result = solve(problem, SolveParams(method=method), MaxRuntime(args.seconds),
                           seed=100 + seed)
            figures[method] = (result.reward, result.failure, result.runtime)
        tick = time.perf_counter()
        path = pyvrp_with_margin(problem, args.seconds, args.steps, 100 + seed)
        wall = time.perf_counter() - tick
        failure = failure_probability(problem, path, torch.Generator()).probability
        figures['pyvrp'] = (problem.path_reward(path), failure, wall)
        rows.setdefault(case, []).append(figures)
    print(f'| case | sites | guided | ILS | PyVRP + margin | guided / PyVRP | guided / ILS | '
          f'worst failure (P_f {args.pf:g}) | wall s (guided / ILS / PyVRP) |')
    print('|---|---|---|---|---|---|---|---|---|')
    ratios_pyvrp, ratios_ils = [], []
    for case, runs in rows.items():
        mean = {m: float(np.mean([r[m][0] for r in runs])) for m in ('guided', 'local', 'pyvrp')}
        worst = max(r[m][1] for r in runs for m in r)
        walls = ' / '.join(f'{np.mean([r[m][2] for r in runs]):.2f}'
                           for m in ('guided', 'local', 'pyvrp'))
        ratios_pyvrp.append(mean['guided'] / mean['pyvrp'])
        ratios_ils.append(mean['guided'] / mean['local'])
        sites = (int(case[len('random'):]) if case.startswith('random')
                 else read_tsplib(TSPLIB / f'{case}.tsp').num_vertices)
        print(f'| {case} | {sites} | {mean["guided"]:.2f} | {mean["local"]:.2f} | '
              f'{mean["pyvrp"]:.2f} | {ratios_pyvrp[-1]:.3f} | {ratios_ils[-1]:.3f} | '
              f'{worst:.4f} | {walls} |')
    geometric = (lambda values: math.exp(float(np.mean(np.log(values)))))
    print(f'\nguided >= PyVRP + margin on {sum(r >= 1.0 - 1e-9 for r in ratios_pyvrp)} of '
          f'{len(ratios_pyvrp)} cases (geometric mean {geometric(ratios_pyvrp):.3f}); '
          f'>= ILS on {sum(r >= 1.0 - 1e-9 for r in ratios_ils)} (geometric mean '
          f'{geometric(ratios_ils):.3f})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
