"""
Under uncertainty: the search with 10 drop/add tries against 2, at equal wall time.

TSPLIB graphs with the paper's budgets (config/paper_tsplib.yaml), rewards
benchmark_rewards(N, 0), ShiftedExponentialCost(kappa 0.5), P_f 0.1, method guided,
solver seeds 100 and 101, MaxRuntime 1 s and 2 s; one process alternating the two
settings solve by solve (the module constant set before each solve).

    .venv/bin/python benchmarks/results/oplib/drop_add_sopcc.py
"""

from pathlib import Path

import numpy as np
import yaml

from nco2_ros import SolveParams
from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.core.stop import MaxRuntime
from nco2_ros.instances.tsplib import benchmark_rewards, read_tsplib
import nco2_ros.search.local_search as local_search
from nco2_ros.solver.solve import solve

ROOT = Path(__file__).resolve().parents[3]
TSPLIB = ROOT.parent / 'shared' / 'data' / 'tsplib'


def main() -> None:
    """Print one Markdown row per graph and time, then the geometric means."""
    budgets = yaml.safe_load((ROOT / 'config' / 'paper_tsplib.yaml').read_text())['instances']
    ratios = {1: [], 2: []}
    print('| graph | s | 10 tries | 2 tries | ratio | every path meets P_f |')
    print('|---|---|---|---|---|---|')
    for name, entry in budgets.items():
        instance = read_tsplib(TSPLIB / f'{name}.tsp')
        problem = instance.to_problem(benchmark_rewards(instance.num_vertices, 0),
                                      entry['budget'], 0.1,
                                      cost_model=ShiftedExponentialCost(0.5))
        for seconds in (1, 2):
            rewards, ok = {10: [], 2: []}, True
            for seed in (100, 101):
                for tries in (10, 2):
                    local_search._DROP_TRIES = tries
                    result = solve(problem, SolveParams(method='guided'), MaxRuntime(seconds),
                                   seed=seed)
                    rewards[tries].append(result.reward)
                    ok = ok and result.meets_pf and result.failure <= 0.1
            before, after = np.mean(rewards[10]), np.mean(rewards[2])
            ratios[seconds].append(after / before)
            print(f'| {name} | {seconds} | {before:.2f} | {after:.2f} | {after / before:.3f} | '
                  f'{"yes" if ok else "no"} |', flush=True)
    for seconds, values in ratios.items():
        mean = float(np.exp(np.mean(np.log(values))))
        print(f'\n{seconds} s: geometric mean 2 tries / 10 tries {mean:.3f},'
              f' worst {min(values):.3f}')


if __name__ == '__main__':
    main()
