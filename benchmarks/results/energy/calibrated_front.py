"""
What a plan within the predictive's allowance fails with at the truth (table_calibrated.md).

st70 as ``nco2-mission --tsplib`` builds it (P_f 0.1), the right configuration (rate 1,
kappa 0.5): the first plan ``guided`` finds under the planner's predictive (the default
prior's, or a calibration file's) at a few allowances, with its exact failure under that
predictive and under the truth, and what it fails with under the closed loop's drop rule
(``nco2_ros.mission.closed_loop``, cap P_f, under the planner's model); and the plan the
truth itself would allow.

    .venv/bin/python benchmarks/results/energy/calibrated_front.py --calibration FILE
"""

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from nco2_ros import MaxIterations
from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.core.risk import exact_failure
from nco2_ros.energy.model import EnergyModel, EnergyPrior
from nco2_ros.instances.tsplib import benchmark_rewards, read_tour, read_tsplib
from nco2_ros.mission.closed_loop import closed_loop
from nco2_ros.solver.solve import solve, SolveParams

ALLOWANCES = (0.09, 0.135, 0.2)
DESCENTS = 50


def main() -> int:
    """Print one Markdown row per (planner's model, allowance)."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--tsplib', type=Path, default=Path('../shared/data/tsplib/st70.tsp'))
    parser.add_argument('--calibration', required=True, help='a --save-calibration file')
    args = parser.parse_args()
    torch.set_num_threads(1)
    # As nco2-mission --tsplib builds it: rewards seed 0, budget half the optimal tour.
    tsp = read_tsplib(args.tsplib)
    budget = float(tsp.tour_length(read_tour(args.tsplib.with_suffix('.opt.tour'))) // 2)
    problem = tsp.to_problem(benchmark_rewards(tsp.num_vertices, 0), budget, 0.1)
    truth = ShiftedExponentialCost(0.5)
    print('| planner | rate mean, sd of log rate | allowance | reward | failure, predictive '
          '| failure, truth | closed loop, planner\'s model |')
    print('|---|---|---|---|---|---|---|')
    models = (('default prior', EnergyModel(EnergyPrior(1.0))),
              ('calibration', EnergyModel.load(args.calibration)), ('truth', None))
    for name, model in models:
        cost = truth if model is None else model.cost_model()
        spread = '1, 0' if model is None else f'{model.rate_mean:.3f}, {model.rate_sd:.3f}'
        for allowance in ALLOWANCES[:1] if model is None else ALLOWANCES:
            planner = dataclasses.replace(problem, cost_model=cost, p_f=allowance)
            result = solve(planner, SolveParams(method='guided'), MaxIterations(DESCENTS),
                           seed=0)
            legs, budget = planner.path_distances(result.path), planner.path_budget(result.path)
            replanned = closed_loop(dataclasses.replace(problem, cost_model=cost), result.path,
                                    problem.p_f, np.random.default_rng(0)).failure()
            print(f'| {name} | {spread} | {allowance:g} | {result.reward:.2f} | '
                  f'{exact_failure(cost, legs, budget):.4f} | '
                  f'{exact_failure(truth, legs, budget):.4f} | {replanned:.3f} |', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
