"""
Closed-loop missions of record: what replanning pays, and whether missions stay within P_f.

Cases: random graphs of the paper's distribution (N = 20, 50, 100; B 2; P_f 0.05
and 0.1), berlin52 / st70 / eil101 with the paper's budgets (P_f 0.1) and the
bundled orchard field on its map (drivable distances).  Policies: plan once
with nco2 and with local search, replanning at every vertex with P_f re-imposed
(``replan``), and ``risk-budget`` with the node's default ``risk_margin`` (0.1)
and without one; all with common random numbers (mission m of every policy sees
the same costs and budget).  Missions seeds
start at 1000, away from the seeds the policy was tried on (0-3).  Every
finished (case, policy) goes to ``records.jsonl`` at once; a rerun skips them.

    .venv/bin/python benchmarks/missions.py [--missions 1000] [--cases ...] [--seed S]
        [--estimate-noise 0.05 [--fuse]] [--policies all|default] [--workers 2]
        [--ray local|auto|ADDRESS] [--quick]

``--workers N`` runs the missions in N processes, ``--ray`` on a Ray cluster: the same
numbers as one (a row's ``seconds`` is then the wall time from the row before to its end).
"""

import argparse
import math
from pathlib import Path
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import SolveParams
from nco2_ros.instances.generate import random_problem
from nco2_ros.mission.settings import EstimatorSettings, MissionSettings, RiskSettings
from nco2_ros.mission.simulate import mission_case, summarize
from nco2_ros.mission.parallel import (add_arguments, append_record, map_cases, parse_args,
                                       read_records)
from nco2_ros.ros.tools.field_demo import field_problem, orchard
from nco2_ros.core.stop import MaxIterations
from nco2_ros.instances.tsplib import benchmark_rewards, read_tsplib

SHARED = Path(__file__).resolve().parents[1].parent / 'shared' / 'data' / 'tsplib'
OUT = Path(__file__).resolve().parent / 'results' / 'missions'
PAPER_BUDGETS = {'berlin52': 3771, 'st70': 337, 'eil101': 314}
# (policy, method, risk_margin); the last is the node's default (risk_policy risk_budget).
POLICIES = (('plan-once', 'nco2', 0.0), ('plan-once', 'local', 0.0), ('replan', 'nco2', 0.0),
            ('risk-budget', 'nco2', 0.0), ('risk-budget', 'nco2', 0.1))
DEFAULT = POLICIES[-1]
SEED = 1000  # the random instances' seed, and the missions' unless --seed says otherwise


def cases():
    """Every case of record: name -> a function building its problem."""
    table = {}
    for n in (20, 50, 100):
        for p_f in (0.05, 0.1):
            table[f'random{n}_pf{p_f:g}'] = (
                lambda n=n, p_f=p_f: _random(n, p_f))
    for name, budget in PAPER_BUDGETS.items():
        table[f'{name}_pf0.1'] = lambda name=name, budget=budget: read_tsplib(
            SHARED / f'{name}.tsp').to_problem(
                benchmark_rewards(read_tsplib(SHARED / f'{name}.tsp').num_vertices, 0),
                budget, 0.1)
    table['orchard_pf0.1'] = lambda: field_problem(orchard(0))
    return table


def _random(n, p_f):
    problem = random_problem(n, np.random.default_rng([SEED, n]), budget=2.0, p_f=p_f)
    if problem.start == problem.goal:  # a path, as in the other cases
        problem = random_problem(n, np.random.default_rng([SEED, n, 1]), budget=2.0, p_f=p_f)
    return problem


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--missions', type=int, default=1000)
    parser.add_argument('--cases', default='', help='comma-separated case names (default all)')
    parser.add_argument('--out', type=Path, default=OUT)
    parser.add_argument('--quick', action='store_true', help='one small case, 5 missions')
    add_arguments(parser)  # missions stop after one iteration per decision, not on a clock
    parser.add_argument('--estimate-noise', type=float, default=0.0)
    parser.add_argument('--seed', type=int, default=SEED,
                        help='first mission seed (the instances stay those of the record)')
    parser.add_argument('--fuse', action='store_true',
                        help='with --estimate-noise: plan on the readings fused with the '
                             'distance driven (the node\'s fuse_energy)')
    parser.add_argument('--policies', choices=('all', 'default'), default='all',
                        help='default: only plan-once (nco2) and the node\'s default policy')
    args = parse_args(parser)
    torch.set_num_threads(1)
    table = cases()
    names = [n for n in args.cases.split(',') if n] or list(table)
    if args.quick:
        names, args.missions = ['random20_pf0.1'], 5
    unknown = set(names) - set(table)
    if unknown:
        parser.error(f'unknown cases: {", ".join(sorted(unknown))}')
    args.out.mkdir(parents=True, exist_ok=True)
    records = args.out / 'records.jsonl'
    done = read_records(records, lambda row: _key(
        row['case'], row['policy'], row['method'], row.get('risk_margin', 0.0), row['missions'],
        row['estimate_noise'], row.get('fuse_estimates', False), row.get('seed', SEED)))
    policies = [p for p in POLICIES if args.policies == 'all' or p == DEFAULT
                or p[:2] == ('plan-once', 'nco2')]
    units = [(case, *policy) for case in names for policy in policies]
    todo = [unit for unit in units if _key(*unit, args.missions, args.estimate_noise, args.fuse,
                                           args.seed) not in done]
    problems = {case: table[case]() for case in dict.fromkeys(unit[0] for unit in todo)}
    estimator = EstimatorSettings(noise=args.estimate_noise, fuse_energy=args.fuse)
    settings_of = {unit: MissionSettings(params=SolveParams(method=unit[2]),
                                         stop=MaxIterations(1),
                                         risk=RiskSettings(risk_margin=unit[3]),
                                         estimator=estimator)
                   for unit in todo}
    # Every row's missions in one stream of cases: the workers never wait for a row to end.
    outcomes = map_cases(mission_case, [(problems[unit[0]], unit[1], args.seed, settings, m)
                                        for unit, settings in settings_of.items()
                                        for m in range(args.missions)],
                         args.workers, args.ray)
    tick = time.perf_counter()
    with tqdm(total=len(todo) * args.missions, desc='missions') as bar:
        for case, policy, method, margin in todo:
            key = _key(case, policy, method, margin, args.missions, args.estimate_noise,
                       args.fuse, args.seed)
            summary = summarize(policy, [next(outcomes) for _ in range(args.missions)])
            bar.update(args.missions)
            now = time.perf_counter()
            seconds, tick = now - tick, now
            row = {'case': case, 'policy': policy, 'method': method, 'risk_margin': margin,
                   'estimate_noise': args.estimate_noise, 'fuse_estimates': key[-2],
                   'seed': args.seed, 'p_f': problems[case].p_f, 'seconds': seconds,
                   'workers': args.workers, 'ray': args.ray, **summary.as_dict()}
            row['policy'], row['missions'] = policy, args.missions
            done[key] = row
            if not args.quick:
                append_record(records, row)
    print(report([done[_key(c, p, m, r, args.missions, args.estimate_noise, args.fuse,
                            args.seed)] for c, p, m, r in units], names))
    return 0


def _key(case, policy, method, margin, missions, noise, fuse, seed):
    # Fusion changes nothing without noise, nor for a policy that plans once.
    fused = bool(fuse) and noise > 0.0 and policy != 'plan-once'
    return case, policy, method, margin, missions, noise, fused, seed


def report(rows, names) -> str:
    lines = ['| case | P_f | policy | failure (95% Wilson) | reward | reward, failed = 0 | '
             'ms / decision | vs plan-once nco2 |', '|---|---|---|---|---|---|---|---|']
    ratios = []
    for case in names:
        of_case = [r for r in rows if r['case'] == case]
        base = next(r for r in of_case if r['policy'] == 'plan-once' and r['method'] == 'nco2')
        for row in of_case:
            ratio = row['reward_mean'] / base['reward_mean'] if base['reward_mean'] else math.nan
            margin = row.get('risk_margin', 0.0)
            default = (row['policy'], row['method'], margin) == DEFAULT
            if default:
                ratios.append(ratio)
            label = f'{row["policy"]} ({row["method"]}' + (
                f', margin {margin:g})' if row['policy'] == 'risk-budget' else ')')
            lines.append(
                f'| {case} | {row["p_f"]:g} | {"**" * default}{label}{"**" * default} | '
                f'{row["failure_rate"]:.3f} [{row["failure_wilson_lo"]:.3f}, '
                f'{row["failure_wilson_hi"]:.3f}] | {row["reward_mean"]:.3f} | '
                f'{row["reward_zero_on_fail_mean"]:.3f} | '
                f'{row["decision_time_mean"] * 1e3:.1f} | {ratio:.3f} |')
    finite = [r for r in ratios if math.isfinite(r) and r > 0]
    if finite:
        lines.append('')
        lines.append(f'risk-budget (margin {DEFAULT[2]:g}) / plan-once (nco2), geometric mean '
                     f'over {len(finite)} cases: {math.exp(np.mean(np.log(finite))):.3f}; '
                     f'min {min(finite):.3f}')
        highs = [r for r in rows if (r['policy'], r['method'], r.get('risk_margin', 0.0))
                 == DEFAULT]
        within = sum(r['failure_wilson_hi'] <= r['p_f'] + 0.01 for r in highs)
        lines.append(f'risk-budget (margin {DEFAULT[2]:g}): Wilson upper end <= P_f + 0.01 on '
                     f'{within} of {len(highs)} cases')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
