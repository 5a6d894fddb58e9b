"""
Missions on small graphs with tight budgets (issue 24): where a closed-loop peer is strongest.

Cases: uniform random graphs of 10, 20 and 30 vertices (instance seeds [7700, N, B],
not tuned on), budget 1.0 (tight) or 2.0 (the paper's), P_f 0.1.  Policies, all
planning with ``--method`` (default nco2) for one iteration per decision and the
node's defaults otherwise (learning the energy rate, risk margin 0.1): plan once;
``risk-budget`` with the node's default ``max_plan_risk`` (no plan riskier than
P_f: bad news cuts sites); ``risk-budget`` with ``max_plan_risk`` 1 (bad news may
take the mission's whole allowance, as the ledger's bound allows), also without
the margin (its first plan then gets P_f, as plan-once's does); ``look-ahead``;
and ``closed-loop`` (the node's default).  The world is the planner's cost model
(``--true-from-prior``: each mission a robot drawn from the learner's prior);
missions use common random numbers (mission m of every policy sees the same world),
seeds from ``--seed`` (default 7000; the policies were looked at on 5000).  Every
finished row goes to ``records.jsonl`` at once; a rerun skips it.

    .venv/bin/python benchmarks/small_missions.py [--missions 1000] [--workers 2]
        [--true-from-prior] [--sizes 10,20,30] [--budgets 1,2] [--method nco2]
        [--policies 'closed-loop;closed-loop, risk_margin 0']
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.mission.settings import MissionSettings, RiskSettings, WorldSettings
from nco2_ros.mission.simulate import mission_case, summarize
from nco2_ros.mission.parallel import (add_arguments, append_record, map_cases, parse_args,
                                       read_records)
from nco2_ros.core.stop import MaxIterations

SEED = 7700
OUT = Path(__file__).resolve().parent / 'results' / 'small_missions'
P_F = 0.1
# label -> (policy, max_plan_risk, risk_margin); plan-once plans at P_f itself.
POLICIES = {'plan-once': ('plan-once', 0.0, 0.0),
            'risk-budget': ('risk-budget', 0.0, 0.1),
            'risk-budget, max_plan_risk 1': ('risk-budget', 1.0, 0.1),
            'risk-budget, max_plan_risk 1, risk_margin 0': ('risk-budget', 1.0, 0.0),
            'look-ahead': ('look-ahead', 0.0, 0.1),
            'closed-loop': ('closed-loop', 0.0, 0.1),
            'closed-loop, risk_margin 0': ('closed-loop', 0.0, 0.0)}


def problem_of(n: int, budget: float):
    """Return the case's problem: a path (start != goal) on a uniform random graph."""
    problem = random_problem(n, np.random.default_rng([SEED, n, int(10 * budget)]),
                             budget=budget, p_f=P_F)
    if problem.start == problem.goal:
        problem = random_problem(n, np.random.default_rng([SEED, n, int(10 * budget), 1]),
                                 budget=budget, p_f=P_F)
    return problem


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--missions', type=int, default=1000)
    parser.add_argument('--seed', type=int, default=7000, help='first mission seed')
    parser.add_argument('--sizes', default='10,20,30')
    parser.add_argument('--budgets', default='1,2')
    parser.add_argument('--true-from-prior', action='store_true',
                        help='each mission a robot drawn from the learner\'s prior')
    parser.add_argument('--method', choices=('nco2', 'guided', 'baseline', 'local'),
                        default='nco2', help='planner at every decision (guided: the node\'s)')
    parser.add_argument('--policies', default=';'.join(POLICIES),
                        help='labels of the rows to run, separated by ";" (plan-once and '
                             'risk-budget always: the ratios are of them)')
    parser.add_argument('--out', type=Path, default=OUT)
    add_arguments(parser)
    args = parse_args(parser)
    named = {label.strip() for label in args.policies.split(';') if label.strip()}
    labels = [label for label in POLICIES if label in {'plan-once', 'risk-budget', *named}]
    unknown = named - set(POLICIES)
    if unknown:
        parser.error(f'unknown policies: {", ".join(sorted(unknown))} ({", ".join(POLICIES)})')
    torch.set_num_threads(1)
    sizes = [int(n) for n in args.sizes.split(',')]
    budgets = [float(b) for b in args.budgets.split(',')]
    base = MissionSettings(params=SolveParams(method=args.method), stop=MaxIterations(1),
                           world=WorldSettings(from_prior=args.true_from_prior))
    args.out.mkdir(parents=True, exist_ok=True)
    records = args.out / 'records.jsonl'
    # Rows recorded before --method planned with nco2.
    done = read_records(records, lambda row: _key(row['n'], row['budget'], row['label'],
                                                  row['missions'], row['seed'],
                                                  row['true_from_prior'],
                                                  row.get('method', 'nco2')))
    units = [(n, b, label) for n in sizes for b in budgets for label in labels]
    todo = [u for u in units if _key(*u, args.missions, args.seed, args.true_from_prior,
                                     args.method) not in done]
    problems = {(n, b): problem_of(n, b) for n, b, _ in todo}
    # Every row's missions in one stream: the workers never wait for a row to end.
    outcomes = map_cases(mission_case, [
        (problems[n, b], POLICIES[label][0], args.seed,
         dataclasses.replace(base, risk=RiskSettings(max_plan_risk=POLICIES[label][1],
                                                     risk_margin=POLICIES[label][2])), m)
        for n, b, label in todo for m in range(args.missions)], args.workers, args.ray)
    for n, budget, label in tqdm(todo, desc='rows'):
        summary = summarize(POLICIES[label][0], [next(outcomes) for _ in range(args.missions)])
        row = {'n': n, 'budget': budget, 'label': label, 'missions': args.missions,
               'seed': args.seed, 'true_from_prior': args.true_from_prior,
               'method': args.method,
               **{k: v for k, v in summary.as_dict().items() if k != 'outcomes'}}
        done[_key(n, budget, label, args.missions, args.seed, args.true_from_prior,
                  args.method)] = row
        append_record(records, row)
    world = 'robots from the learner\'s prior' if args.true_from_prior else 'the cost model'
    print(f'$ benchmarks/small_missions.py --missions {args.missions} --seed {args.seed} '
          f'--method {args.method}  # world: {world}; P_f {P_F}\n')
    print('| case | policy | failure (95% Wilson) | within P_f + 0.01 | reward | '
          'ms / decision | p95 ms | vs risk-budget | vs plan-once |')
    print('|---|---|---|---|---|---|---|---|---|')
    ratios = {label: [] for label in labels}
    for n in sizes:
        for budget in budgets:
            rows = {label: done[_key(n, budget, label, args.missions, args.seed,
                                     args.true_from_prior, args.method)] for label in labels}
            reference, once = rows['risk-budget']['reward_mean'], rows['plan-once']['reward_mean']
            for label, row in rows.items():
                ratios[label].append(row['reward_mean'] / reference)
                ok = 'yes' if row['failure_wilson_hi'] <= P_F + 0.01 else '**no**'
                print(f'| random{n}, B {budget:g} | {label} | {row["failure_rate"]:.3f} '
                      f'[{row["failure_wilson_lo"]:.3f}, {row["failure_wilson_hi"]:.3f}] | '
                      f'{ok} | {row["reward_mean"]:.3f} | '
                      f'{1000 * row["decision_time_mean"]:.1f} | {_p95(row)} | '
                      f'{row["reward_mean"] / reference:.3f} | {row["reward_mean"] / once:.3f} |')
    print()
    for label, values in ratios.items():
        print(f'geometric mean over the cases, {label} / risk-budget: '
              f'{math.exp(np.mean(np.log(values))):.3f}')
    return 0


def _p95(row) -> str:
    """Return the row's 95th percentile decision time in ms ('-' in rows recorded before it)."""
    return f'{1000 * row["decision_time_p95"]:.1f}' if 'decision_time_p95' in row else '-'


def _key(n, budget, label, missions, seed, prior, method):
    return int(n), float(budget), label, int(missions), int(seed), bool(prior), method


if __name__ == '__main__':
    raise SystemExit(main())
