"""
How fast the energy model learns a wrong configuration: the information limit, measured.

Robots spend ``--truth`` times the configured rate, their legs (lengths uniform
in 5-20 m) drawn from the paper's cost model (kappa 0.5: one leg's cost has a
coefficient of variation of 0.5).  For each prior (rate cv, kappa sd) and number
of legs, print the median learned rate and the share of robots whose learned
rate is within 15 % of the truth, over ``--robots`` robots.

    .venv/bin/python benchmarks/learning_speed.py [--truth 1.25] [--robots 200]
"""

import argparse
import sys

import numpy as np
from tqdm import tqdm

from nco2_ros.energy import EnergyModel, EnergyPrior

PRIORS = ((0.05, 0.15), (0.07, 0.15), (0.1, 0.15), (0.15, 0.15), (0.3, 0.15), (0.07, 0.0),
          (0.3, 0.0))
LEGS = (2, 5, 10, 20, 40)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--truth', type=float, default=1.25)
    parser.add_argument('--robots', type=int, default=200)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    print(f'truth {args.truth:g} x the configured rate, {args.robots} robots per row\n')
    print('| rate cv | kappa sd | ' + ' | '.join(f'{n} legs' for n in LEGS) + ' |')
    print('|---|---|' + '---|' * len(LEGS))
    for cv, kappa_sd in tqdm(PRIORS, desc='priors', file=sys.stderr):
        learned = np.empty((args.robots, len(LEGS)))
        for robot in range(args.robots):
            rng = np.random.default_rng([args.seed, robot])
            model = EnergyModel(EnergyPrior(1.0, cv, 0.5, kappa_sd))
            for leg in range(1, LEGS[-1] + 1):
                distance = rng.uniform(5.0, 20.0)
                model.update(distance, args.truth * distance * (0.5 + 0.5 * rng.exponential()))
                if leg in LEGS:
                    learned[robot, LEGS.index(leg)] = model.rate_mean
        within = np.abs(learned - args.truth) <= 0.15 * args.truth
        cells = [f'{np.median(learned[:, k]):.3f} ({within[:, k].mean():.0%})'
                 for k in range(len(LEGS))]
        print(f'| {cv:g} | {kappa_sd:g} | ' + ' | '.join(cells) + ' |')
    print('\ncell: median learned rate (share of robots within 15 % of the truth)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
