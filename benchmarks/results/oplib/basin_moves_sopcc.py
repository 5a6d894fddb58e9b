"""
Under uncertainty: the search with equal-reward swaps and sampled rebuilds against without.

TSPLIB graphs with the paper's budgets (config/paper_tsplib.yaml, rewards
benchmark_rewards(N, 0)) and generated families (uniform, clustered, rows; 100 and 200 sites,
budget 2.5), ShiftedExponentialCost(kappa 0.5), P_f 0.1 and 0.05, method guided, solver seeds
100 and 101, MaxRuntime 1 s and 2 s, one torch thread; one process alternating ``before``
(local_search.py as ``--before COMMIT`` holds it) and the working tree's search solve by
solve.

    PYTHONPATH=benchmarks/results/oplib .venv/bin/python \
        benchmarks/results/oplib/basin_moves_sopcc.py --before COMMIT
"""

import argparse
from pathlib import Path

import numpy as np
import torch
import yaml

from nco2_ros import SolveParams
from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.core.stop import MaxRuntime
from nco2_ros.instances.generate import random_problem
from nco2_ros.instances.tsplib import benchmark_rewards, read_tsplib
import nco2_ros.solver.solve as solve_module

from interleaved import local_search_at

ROOT = Path(__file__).resolve().parents[3]
TSPLIB = ROOT.parent / 'shared' / 'data' / 'tsplib'
SEEDS = (100, 101)


def problems(p_f: float):
    """Yield ``(name, problem)``: the TSPLIB rows, then the generated ones."""
    cost_model = ShiftedExponentialCost(0.5)
    budgets = yaml.safe_load((ROOT / 'config' / 'paper_tsplib.yaml').read_text())['instances']
    for name, entry in budgets.items():
        instance = read_tsplib(TSPLIB / f'{name}.tsp')
        yield name, instance.to_problem(benchmark_rewards(instance.num_vertices, 0),
                                        entry['budget'], p_f, cost_model=cost_model)
    for family in ('uniform', 'clustered', 'rows'):
        for size in (100, 200):
            yield f'{family}{size}', random_problem(size, 7, budget=2.5, p_f=p_f,
                                                    cost_model=cost_model, family=family)


def main() -> None:
    """Print one Markdown row per problem, P_f and time, then the geometric means."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--before', required=True)
    args = parser.parse_args()
    # As the node and every benchmark: two torch threads on a loaded 2-core machine stall the
    # heatmap ~20x (0.05 -> 1 s at 100 sites), which leaves a 1 s solve no search at all.
    torch.set_num_threads(1)
    before_search, now_search = local_search_at(args.before).local_search, \
        solve_module.local_search
    ratios = {}
    print('| problem | P_f | s | before | now | ratio | every path meets P_f |')
    print('|---|---|---|---|---|---|---|')
    for p_f in (0.1, 0.05):
        for name, problem in problems(p_f):
            for seconds in (1, 2):
                rewards, ok = {'before': [], 'now': []}, True
                for seed in SEEDS:
                    for variant, search in (('before', before_search), ('now', now_search)):
                        solve_module.local_search = search
                        result = solve_module.solve(problem, SolveParams(method='guided'),
                                                    MaxRuntime(seconds), seed=seed)
                        rewards[variant].append(result.reward)
                        ok = ok and result.meets_pf and result.failure <= p_f
                solve_module.local_search = now_search
                before, now = np.mean(rewards['before']), np.mean(rewards['now'])
                ratios.setdefault((p_f, seconds), []).append(now / before)
                print(f'| {name} | {p_f:g} | {seconds} | {before:.2f} | {now:.2f} | '
                      f'{now / before:.3f} | {"yes" if ok else "no"} |', flush=True)
    for (p_f, seconds), values in sorted(ratios.items()):
        mean = float(np.exp(np.mean(np.log(values))))
        print(f'\nP_f {p_f:g}, {seconds} s: geometric mean now / before {mean:.3f}, '
              f'worst {min(values):.3f}')


if __name__ == '__main__':
    main()
