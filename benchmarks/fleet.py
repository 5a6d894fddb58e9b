"""
A fleet on one field: joint planning against planning the robots one after another.

Per case, K robots (2, 3, 5) plan on one set of sites at equal wall time
(``--seconds`` per robot): ``sequential`` (robot 0 first, each on what the
ones before left), ``joint`` (``nco2_ros.solver.team``) and, where PyVRP is installed
(``requirements-bench.txt``), PyVRP's multi-vehicle prize-collecting solver
with a safety margin: one vehicle per robot from its depot with a distance
limit, each robot's limit bisected (``--steps`` solves sharing the time) until
its route's exact failure meets P_f; a robot whose route breaks P_f at the
end drives nothing (its reward 0).  ``solo sum`` plans every robot alone on all
the sites (as if no other robot were there, the same time each) and adds their
rewards: sharing the sites cannot collect more, so it says how much any fleet
planner could gain over ``sequential`` on a row, as far as the one-robot search
finds its optimum.  Cases: uniform fields of
100 sites (instance seeds [9300 + i, K], not tuned on) with the robots at
distinct random depots or all at one, robot k budget 7.5 / (K + 1) (1 + k / 4)
so the robots differ), and the TSPLIB graphs of ``../shared/data/tsplib``
(berlin52, st70, eil101; the paper's rewards, seed 0; robots at vertices 0..K-1,
budgets a quarter of the graph's TSP tour bound, scaled as above).  P_f 0.1.

    .venv/bin/python benchmarks/fleet.py [--instances 3] [--seconds 1] [--steps 6] [--workers 2]
        [--families distinct,'one depot',berlin52,st70,eil101] [--robots 2,3,5]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import importlib.util
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from nco2_ros.mission import parallel

SEED = 9300
ROBOTS = (2, 3, 5)
TSPLIB = Path(__file__).resolve().parents[1] / '..' / 'shared' / 'data' / 'tsplib'
GRAPHS = ('berlin52', 'st70', 'eil101')
FIELDS = ('distinct', 'one depot')  # the generated families


DISTANCE_SCALE = 10_000  # PyVRP takes integers: the longest edge becomes this many units
PRIZE = 10 * DISTANCE_SCALE  # the best site's prize (as benchmarks/pyvrp_margin.py)


@dataclass(frozen=True)
class Case:
    family: str  # 'distinct', 'one depot' or a TSPLIB name
    robots: int
    instance: int
    method: str
    seconds: float
    steps: int = 6


def team_of(case: Case):
    from nco2_ros import benchmark_rewards, Problem, read_tsplib
    from nco2_ros.solver.team import Team

    k = case.robots
    if case.family in GRAPHS:
        graph = read_tsplib(TSPLIB / f'{case.family}.tsp')
        points = np.asarray(graph.coordinates, dtype=float)
        rewards = np.asarray(benchmark_rewards(len(points), seed=case.instance), dtype=float)
        span = float(np.ptp(points, axis=0).max())
        base = 0.25 * 0.7124 * math.sqrt(len(points)) * span / k
    else:
        rng = np.random.default_rng([SEED + case.instance, k])
        points = rng.random((100 + k, 2))
        if case.family == 'one depot':
            points[:k] = points[0]
        rewards = rng.random(100 + k)
        base = 2.5 * 3 / (k + 1)
    rewards[:k] = 0.0
    return Team(tuple(Problem.from_coordinates(points, rewards, j, j, base * (1 + j / 4), 0.1)
                      for j in range(k)))


def pyvrp_routes(team, factors, seconds, seed):
    """Return PyVRP's prize-collecting routes, robot k's length at most factors[k] x budget."""
    import pyvrp
    import pyvrp.stop

    robots = team.robots
    depots = sorted({v for robot in robots for v in (robot.start, robot.goal)})
    rewards = robots[0].rewards
    sites = [v for v in team.sites if rewards[v] > 0.0]
    order = depots + sites  # PyVRP's locations: depots first
    distances = robots[0].distances
    scale = DISTANCE_SCALE / max(float(distances.max()), 1e-12)
    matrix = np.rint(distances[np.ix_(order, order)] * scale).astype(np.int64)
    top = float(rewards[sites].max()) if sites else 1.0
    clients = [pyvrp.Client(location=len(depots) + i,
                            prize=max(1, int(round(rewards[v] / top * PRIZE))), required=False)
               for i, v in enumerate(sites)]
    vehicles = [pyvrp.VehicleType(num_available=1, start_depot=depots.index(robot.start),
                                  end_depot=depots.index(robot.goal),
                                  max_distance=max(int(f * float(np.max(robot.budget)) * scale),
                                                   0))
                for robot, f in zip(robots, factors)]
    data = pyvrp.ProblemData([pyvrp.Location(x=0.0, y=0.0) for _ in order], clients,
                             [pyvrp.Depot(location=i) for i in range(len(depots))], vehicles,
                             [matrix], [np.zeros_like(matrix)])
    best = pyvrp.solve(data, pyvrp.stop.MaxRuntime(seconds), seed=seed, display=False).best
    paths = [(robot.start, robot.goal) for robot in robots]
    if best.is_feasible():
        for route in best.routes():
            k = route.vehicle_type()
            visits = [sites[a.idx] for a in route if a.is_client()]
            paths[k] = (robots[k].start, *visits, robots[k].goal)
    return paths


def pyvrp_with_margin(team, seconds, steps, seed):
    """Bisect each robot's distance limit until its route meets P_f; the best team found."""
    import torch

    from nco2_ros import failure_probability

    low, high = [0.0] * team.size, [1.0] * team.size
    best, best_reward = [(r.start, r.goal) for r in team.robots], 0.0
    for step in range(steps):
        factors = [0.5 * (a + b) for a, b in zip(low, high)]
        paths = pyvrp_routes(team, factors, seconds / steps, seed + step)
        kept = []
        for k, (robot, path) in enumerate(zip(team.robots, paths)):
            if failure_probability(robot, path, torch.Generator()).probability <= robot.p_f:
                low[k] = factors[k]
                kept.append(path)
            else:
                high[k] = factors[k]
                kept.append((robot.start, robot.goal))  # drives nothing: no failure
        reward = sum(robot.path_reward(path) for robot, path in zip(team.robots, kept))
        if reward > best_reward:
            best, best_reward = kept, reward
    return best


def run(case: Case) -> dict:
    import time
    import warnings

    import torch

    from nco2_ros import failure_probability, MaxRuntime
    from nco2_ros.solver.team import solve_team, Team, TeamParams

    torch.set_num_threads(1)
    team = team_of(case)
    tick = time.perf_counter()
    if case.method == 'solo':  # an upper estimate: nobody shares the sites
        alone = [solve_team(Team((robot,)), TeamParams('sequential'),
                            MaxRuntime(case.seconds * case.robots), seed=case.instance)
                 for robot in team.robots]
        reward = sum(result.total_reward for result in alone)
        worst = max(result.failures[0] for result in alone)
        return {'case': (case.family, case.robots, case.instance), 'method': case.method,
                'reward': reward, 'worst_failure': worst, 'seconds': time.perf_counter() - tick}
    if case.method == 'pyvrp':
        warnings.filterwarnings('ignore', message='.*penalty parameter')
        paths = pyvrp_with_margin(team, case.seconds * case.robots, case.steps,
                                  100 + case.instance)
        reward = sum(robot.path_reward(path) for robot, path in zip(team.robots, paths))
    else:
        result = solve_team(team, TeamParams(case.method),
                            MaxRuntime(case.seconds * case.robots), seed=case.instance)
        paths, reward = result.paths, result.total_reward
    seconds = time.perf_counter() - tick
    team.check_paths(paths)
    worst = max(failure_probability(robot, path, torch.Generator()).probability
                for robot, path in zip(team.robots, paths))
    return {'case': (case.family, case.robots, case.instance), 'method': case.method,
            'reward': reward, 'worst_failure': worst, 'seconds': seconds}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--instances', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=1.0, help='per robot')
    parser.add_argument('--steps', type=int, default=6, help='PyVRP: bisection steps')
    parser.add_argument('--families', default=','.join(FIELDS + GRAPHS),
                        help='comma-separated; TSPLIB graphs run where ../shared has them')
    parser.add_argument('--robots', default=','.join(map(str, ROBOTS)),
                        help='comma-separated fleet sizes')
    parallel.add_arguments(parser, timed='every case')
    args = parallel.parse_args(parser)
    unknown = set(args.families.split(',')) - {*FIELDS, *GRAPHS}
    if unknown:
        parser.error(f'unknown families: {", ".join(sorted(unknown))}')
    families = [f for f in args.families.split(',')
                if f in FIELDS or (TSPLIB / f'{f}.tsp').exists()]
    try:
        sizes = [int(k) for k in args.robots.split(',')]
    except ValueError:
        parser.error(f'--robots takes integers, got {args.robots!r}')
    if any(k < 2 for k in sizes):
        parser.error('--robots: a fleet has at least 2 robots')
    methods = ['sequential', 'joint', 'solo'] + (
        ['pyvrp'] if importlib.util.find_spec('pyvrp') else [])
    cases = [Case(f, k, i, m, args.seconds, args.steps) for f in families for k in sizes
             for i in range(args.instances if f in FIELDS else 1)
             for m in methods]
    rows = list(tqdm(parallel.map_cases(run, cases, args.workers, args.ray), total=len(cases),
                     desc='cases'))
    table = {(r['case'], r['method']): r for r in rows}
    pyvrp = 'pyvrp' in methods
    print('| family | robots | sequential | joint | joint / sequential | '
          + ('PyVRP + margin | joint / PyVRP | ' if pyvrp else '')
          + 'solo sum | solo sum / sequential | '
          + f'worst failure |  (equal time: {args.seconds:g} s per robot; geometric mean over '
          'instances)')
    print('|---|---|---|---|---|---|---|---|' + ('---|---|' if pyvrp else ''))
    ratios, versus, reachable = [], [], 0
    for family in families:
        for k in sizes:
            keys = sorted({r['case'] for r in rows if r['case'][:2] == (family, k)})
            seq = [table[key, 'sequential']['reward'] for key in keys]
            joint = [table[key, 'joint']['reward'] for key in keys]
            ratio = math.exp(np.mean([math.log(j / s) for j, s in zip(joint, seq)]))
            ratios.append(ratio)
            worst = max(table[key, m]['worst_failure'] for key in keys for m in methods
                        if m != 'solo')
            solo = [table[key, 'solo']['reward'] for key in keys]
            # Below 1.05, no fleet planner reaches 1.05 x sequential on the row.
            room = math.exp(np.mean([math.log(o / s) for o, s in zip(solo, seq)]))
            reachable += room >= 1.05
            extra = ''
            if pyvrp:
                other = [table[key, 'pyvrp']['reward'] for key in keys]
                versus.append(float(np.mean(joint)) / max(float(np.mean(other)), 1e-12))
                extra = f'{np.mean(other):.2f} | {versus[-1]:.3f} | '
            print(f'| {family} | {k} | {np.mean(seq):.2f} | {np.mean(joint):.2f} | '
                  f'{ratio:.3f} | {extra}{np.mean(solo):.2f} | {room:.3f} | '
                  f'{worst:.4f} |')
    print(f'\ngeometric mean joint / sequential over the rows: '
          f'{math.exp(np.mean(np.log(ratios))):.3f}')
    print(f'rows whose solo sum is >= 1.05 x sequential: {reachable} of {len(ratios)}')
    if pyvrp:
        print(f'joint >= PyVRP + margin on {sum(v >= 1.0 - 1e-9 for v in versus)} of '
              f'{len(versus)} rows (geometric mean {math.exp(np.mean(np.log(versus))):.3f})')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
