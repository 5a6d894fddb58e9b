"""
A fleet on one field: joint planning against planning the robots one after another.

Per case, K robots (2, 3, 5) plan on one set of sites at equal wall time
(``--seconds`` per robot): ``sequential`` (robot 0 first, each on what the
ones before left) and ``joint`` (``nco2_ros.team``).  Cases: uniform fields of
100 sites (instance seeds [9300 + i, K], not tuned on) with the robots at
distinct random depots or all at one, robot k budget 7.5 / (K + 1) (1 + k / 4)
so the robots differ), and the TSPLIB graphs of ``../shared/data/tsplib``
(berlin52, st70, eil101; the paper's rewards, seed 0; robots at vertices 0..K-1,
budgets a quarter of the graph's TSP tour bound, scaled as above).  P_f 0.1.

    .venv/bin/python benchmarks/fleet.py [--instances 3] [--seconds 1] [--workers 2]
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from nco2_ros import parallel

SEED = 9300
ROBOTS = (2, 3, 5)
TSPLIB = Path(__file__).resolve().parents[1] / '..' / 'shared' / 'data' / 'tsplib'
GRAPHS = ('berlin52', 'st70', 'eil101')


@dataclass(frozen=True)
class Case:
    family: str  # 'distinct', 'one depot' or a TSPLIB name
    robots: int
    instance: int
    method: str
    seconds: float


def team_of(case: Case):
    from nco2_ros import benchmark_rewards, Problem, read_tsplib
    from nco2_ros.team import Team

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


def run(case: Case) -> dict:
    import torch

    from nco2_ros import failure_probability, MaxRuntime
    from nco2_ros.team import solve_team, TeamParams

    torch.set_num_threads(1)
    team = team_of(case)
    result = solve_team(team, TeamParams(case.method), MaxRuntime(case.seconds * case.robots),
                        seed=case.instance)
    team.check_paths(result.paths)
    worst = max(failure_probability(robot, path, torch.Generator()).probability
                for robot, path in zip(team.robots, result.paths))
    return {'case': (case.family, case.robots, case.instance), 'method': case.method,
            'reward': result.total_reward, 'worst_failure': worst, 'seconds': result.runtime}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--instances', type=int, default=3)
    parser.add_argument('--seconds', type=float, default=1.0, help='per robot')
    parallel.add_arguments(parser, timed='every case')
    args = parser.parse_args()
    parallel.check(args.workers, args.ray)
    families = ['distinct', 'one depot'] + [g for g in GRAPHS if (TSPLIB / f'{g}.tsp').exists()]
    cases = [Case(f, k, i, m, args.seconds) for f in families for k in ROBOTS
             for i in range(args.instances if f in ('distinct', 'one depot') else 1)
             for m in ('sequential', 'joint')]
    rows = list(tqdm(parallel.map_cases(run, cases, args.workers, args.ray), total=len(cases),
                     desc='cases'))
    table = {(r['case'], r['method']): r for r in rows}
    print(f'| family | robots | sequential | joint | joint / sequential | worst failure |  '
          f'(equal time: {args.seconds:g} s per robot; geometric mean over instances)')
    print('|---|---|---|---|---|---|')
    ratios = []
    for family in families:
        for k in ROBOTS:
            keys = sorted({r['case'] for r in rows if r['case'][:2] == (family, k)})
            seq = [table[key, 'sequential']['reward'] for key in keys]
            joint = [table[key, 'joint']['reward'] for key in keys]
            ratio = math.exp(np.mean([math.log(j / s) for j, s in zip(joint, seq)]))
            ratios.append(ratio)
            worst = max(table[key, m]['worst_failure'] for key in keys
                        for m in ('sequential', 'joint'))
            print(f'| {family} | {k} | {np.mean(seq):.2f} | {np.mean(joint):.2f} | '
                  f'{ratio:.3f} | {worst:.4f} |')
    print(f'\ngeometric mean joint / sequential over the rows: '
          f'{math.exp(np.mean(np.log(ratios))):.3f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
