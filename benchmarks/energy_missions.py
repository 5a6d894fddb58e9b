"""
Missions in a world that spends otherwise than configured: what a cap and learning buy.

Cases are those of ``benchmarks/missions.py`` (the same instances).  Truths:
the configured model; ``prior``: each mission a different robot drawn from the
prior the planner is configured with; a robot 0.8 / 1.2 / 1.3 times as costly;
kappa 0.2 / 0.8 against the configured 0.5.  Variants of the ``risk-budget``
policy (margin 0.1, as the node): ``today`` (the policy before learning: the
allowance may grow to 1), ``cap`` (no plan's allowance above P_f: bad news cuts
sites instead of raising the allowance), ``learn<CV>`` (the energy model learned
per leg from a prior of rate cv CV and kappa sd 0.15, plus the cap: ``learn``
is the node's default prior), ``learn<CV>-cap<C>`` (a cap of C x P_f), any
``learn`` variant with ``-look`` (the ``look-ahead`` policy: what the cap drops
after a costly leg is paid after the cheaper ones; the node's ``risk_policy:
look_ahead``), any variant with ``-closed`` (the ``closed-loop`` policy: plans
measured by what they fail with under replanning), any ``learn`` variant with ``-cal``
before those (the robot starts from what it learned in one earlier mission of its own,
mission 0 of seed ``--seed`` - 1: ``nco2_ros.mission.simulate.calibration_mission``, its
file in ``--out``), and ``oracle`` (plans with
the true cost model, with the cap).  ``--gauge``: the planner sees a battery
gauge instead of the exact residual and decides on every reading.  Common
random numbers: mission m of every variant sees the same world.  Every finished
row goes to ``records.jsonl`` at once; a rerun skips them.

    .venv/bin/python benchmarks/energy_missions.py [--missions 200] [--workers 2]
        [--cases ...] [--truths ...] [--variants ...] [--method baseline] [--gauge]
        [--gauge-uncertainty 0.05] [--seed 1000]
"""

import argparse
import dataclasses
import math
from pathlib import Path
import re
import sys
import time

from missions import cases, SEED
import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import SolveParams
from nco2_ros.energy import DEFAULT_RATE_CV
from nco2_ros.mission.settings import (GaugeSettings, LearningSettings, MissionSettings,
                                       RiskSettings, WorldSettings)
from nco2_ros.mission.simulate import calibration_mission, simulate
from nco2_ros.mission.parallel import append_record, read_records
from nco2_ros.core.stop import MaxIterations

OUT = Path(__file__).resolve().parent / 'results' / 'energy'
TRUTHS = {'config': (1.0, None), 'prior': (1.0, None), 'x0.8': (0.8, None),
          'x1.2': (1.2, None), 'x1.3': (1.3, None), 'kappa0.2': (1.0, 0.2),
          'kappa0.8': (1.0, 0.8)}
VARIANT = re.compile(r'(today|cap|oracle|learn(?P<cv>[0-9.]+)?(-cap(?P<cap>[0-9.]+))?)'
                     r'(?P<cal>-cal)?(-look|-closed)?$')
DEFAULT_VARIANTS = ('today', 'cap', 'learn', 'oracle')
DEFAULT_CASES = ('random20_pf0.1', 'random50_pf0.05', 'random100_pf0.1', 'berlin52_pf0.1',
                 'st70_pf0.1', 'orchard_pf0.1')


def variant_fields(variant, p_f):
    """Return ``(learning, max_plan_risk)`` of a variant name (ValueError if it is none)."""
    match = VARIANT.match(variant)
    if match is None:
        raise ValueError(variant)
    variant = variant.removesuffix('-closed').removesuffix('-look').removesuffix('-cal')
    if variant == 'today':
        return LearningSettings(learn_energy_model=False), 1.0
    if variant in ('cap', 'oracle'):
        return LearningSettings(learn_energy_model=False), 0.0
    cap = float(match['cap'] or 1.0)
    return (LearningSettings(learn_energy_model=True,
                             energy_rate_cv=float(match['cv'] or DEFAULT_RATE_CV)),
            min(cap * p_f, 1.0) if cap > 1.0 else 0.0)


def settings_for(variant, truth, problem, method, gauge, gauge_uncertainty=0.05):
    """Return the problem the planner sees and the mission settings of one row."""
    learning, max_plan_risk = variant_fields(variant, problem.p_f)
    scale, kappa = TRUTHS[truth]
    readings = GaugeSettings()  # none: the planner sees the exact residual
    if gauge:  # the gauge: 50 readings per budget, 1 % quantum, 1 % correlated noise
        readings = GaugeSettings(every=float(problem.budget.mean()) / 50, quantum=0.01,
                                 noise=0.01, correlation=0.9,
                                 energy_uncertainty=gauge_uncertainty)
    settings = MissionSettings(params=SolveParams(method=method), stop=MaxIterations(1),
                               risk=RiskSettings(max_plan_risk=max_plan_risk, risk_margin=0.1),
                               world=WorldSettings(energy_scale=scale, kappa=kappa,
                                                   from_prior=truth == 'prior'),
                               learning=learning, gauge=readings)
    if VARIANT.match(variant)['cal'] and truth == 'prior':
        raise ValueError('no calibration for robots drawn per mission')
    if variant == 'oracle':
        if truth == 'prior':
            raise ValueError('no oracle for robots drawn per mission')
        truth_model = settings.world_costs(problem, np.random.default_rng(0))
        problem = dataclasses.replace(problem, cost_model=truth_model)
        settings = dataclasses.replace(settings, world=dataclasses.replace(
            settings.world, energy_scale=1.0, kappa=None))
    return problem, settings


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--missions', type=int, default=200)
    parser.add_argument('--workers', type=int, default=2)
    parser.add_argument('--cases', default=','.join(DEFAULT_CASES))
    parser.add_argument('--truths', default=','.join(TRUTHS))
    parser.add_argument('--variants', default=','.join(DEFAULT_VARIANTS))
    parser.add_argument('--method', default='baseline',
                        choices=('baseline', 'nco2', 'local', 'guided'))
    parser.add_argument('--seed', type=int, default=SEED)
    parser.add_argument('--gauge', action='store_true',
                        help='the planner and the learner see a battery gauge (50 readings per '
                             'budget, quantized to 1 %%, 1 %% noise correlated 0.9), not the '
                             'exact residual')
    parser.add_argument('--gauge-uncertainty', type=float, default=0.05,
                        help='--gauge: relative spread the planner gives a reading (the '
                             'node\'s energy_uncertainty)')
    parser.add_argument('--out', type=Path, default=OUT)
    args = parser.parse_args()
    torch.set_num_threads(1)
    table = cases()
    names = [n for n in args.cases.split(',') if n]
    truths = [t for t in args.truths.split(',') if t]
    variants = [v for v in args.variants.split(',') if v]
    for given, known, what in ((names, table, 'cases'), (truths, TRUTHS, 'truths')):
        if set(given) - set(known):
            parser.error(f'unknown {what}: {", ".join(sorted(set(given) - set(known)))}')
    unknown = [v for v in variants if VARIANT.match(v) is None]
    if unknown:
        parser.error(f'unknown variants: {", ".join(unknown)} (today, cap, oracle, learn, '
                     'learn<CV>, learn<CV>-cap<C>, any learn variant with -look, any with '
                     '-closed)')
    args.out.mkdir(parents=True, exist_ok=True)
    records = args.out / 'records.jsonl'
    done = read_records(records, _key)
    units = [(c, t, v) for c in names for t in truths for v in variants]
    rows = []
    with tqdm(total=len(units), desc='cases x truths x variants') as bar:
        for case, truth, variant in units:
            key = (case, truth, variant, args.method, args.missions, args.seed, args.gauge,
                   args.gauge_uncertainty)
            if key not in done and truth == 'prior' and (variant == 'oracle'
                                                         or '-cal' in variant):
                bar.update()
                continue
            if key not in done:
                problem, settings = settings_for(variant, truth, table[case](), args.method,
                                                 args.gauge, args.gauge_uncertainty)
                tick = time.perf_counter()
                policy = ('look-ahead' if variant.endswith('-look') else 'closed-loop'
                          if variant.endswith('-closed') else 'risk-budget')
                if '-cal' in variant:
                    settings = calibrated(problem, policy, settings, args.seed - 1,
                                          args.out / f'calibration_{case}_{truth}_'
                                          f'{args.method}_{args.seed - 1}.json')
                summary = simulate(problem, policy, args.missions, args.seed, settings,
                                   workers=args.workers)
                row = {'case': case, 'truth': truth, 'variant': variant,
                       'method': args.method, 'seed': args.seed, 'gauge': args.gauge,
                       'gauge_uncertainty': args.gauge_uncertainty,
                       'p_f': problem.p_f,
                       'calibration_file': settings.learning.calibration_file,
                       'seconds': time.perf_counter() - tick, **summary.as_dict()}
                done[key] = row
                append_record(records, row)
            rows.append(done[key])
            bar.update()
    print(report(rows, names, truths, variants))
    return 0


def calibrated(problem, policy, settings, seed, path):
    """Return ``settings`` starting from mission 0 of ``seed``'s calibration, saved at ``path``."""
    learner = calibration_mission(problem, policy, seed, settings)
    learner.save(path)
    return dataclasses.replace(settings, learning=dataclasses.replace(
        settings.learning, calibration_file=str(path)))


def _key(row):
    return (row['case'], row['truth'], row['variant'], row['method'], row['missions'],
            row['seed'], row.get('gauge', False), row.get('gauge_uncertainty', 0.05))


def report(rows, names, truths, variants) -> str:
    """Failure / P_f and reward / today's per (case, truth), one column pair per variant."""
    index = {(r['case'], r['truth'], r['variant']): r for r in rows}
    head = ' | '.join(f'{v} failure / P_f | {v} reward' for v in variants)
    lines = [f'| case | truth | {head} |', '|---|---|' + '---|---|' * len(variants)]
    worst = {v: 0.0 for v in variants}
    ratios = {v: [] for v in variants}
    for case in names:
        for truth in truths:
            today = index.get((case, truth, 'today'))
            cells = []
            for variant in variants:
                row = index.get((case, truth, variant))
                if row is None:  # the oracle of robots drawn per mission
                    cells.append('- | -')
                    continue
                excess = row['failure_rate'] / row['p_f']
                worst[variant] = max(worst[variant], excess)
                reward = row['reward_mean']
                if today is not None and today['reward_mean'] > 0:
                    ratio = reward / today['reward_mean']
                    ratios[variant].append(ratio)
                    shown = f'{reward:.2f} ({ratio:.2f}x)'
                else:
                    shown = f'{reward:.2f}'
                cells.append(f'{excess:.2f} [Wilson hi {row["failure_wilson_hi"]:.3f}] | {shown}')
            lines.append(f'| {case} | {truth} | {" | ".join(cells)} |')
    lines.append('')
    for variant in variants:
        finite = [r for r in ratios[variant] if r > 0 and math.isfinite(r)]
        mean = math.exp(np.mean(np.log(finite))) if finite else math.nan
        versus = (f'; reward vs today, geometric mean {mean:.3f}' if finite
                  else ' (no today rows to compare rewards with)')
        lines.append(f'{variant}: worst failure / P_f {worst[variant]:.2f}{versus}')
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
