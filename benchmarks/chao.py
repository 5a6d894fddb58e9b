"""
Chao's Team Orienteering set 4 against its best-known scores: the fleet planner at kappa 1.

With ``DeterministicCost`` (a route fails exactly when its length exceeds
``tmax``) a fleet SOPCC is the Team Orienteering Problem.  Every instance of
``../shared/data/chao`` (``p4.2.*``: 2 robots, ``p4.4.*``: 4; 100 points, the
start depot the first, the end depot the last; ``--limit K``: the first K) is
planned by each ``--method`` of ``nco2_ros.solver.team`` at each
``--seconds-per-robot`` (the team's wall time is that times its robots), and
its total score divided by the best-known one (``bks.csv``).  Every route is
checked again here: its Euclidean length at most ``tmax`` (+1e-9) and no
customer on two routes; a violation is printed loudly and counted in the table.

Writes ``--out``/records.jsonl (one JSON line per run, appended: a rerun skips
the finished ones) and ``--out``/table.md (score / best-known per instance,
geometric mean and worst per method and time).

    .venv/bin/python benchmarks/chao.py [--method joint sequential] [--seconds-per-robot 1 2]
        [--limit K | --instances NAME ...] [--seed 0] [--workers 1]
        [--out benchmarks/results/chao] [--png FILE]

``--png``: score / best-known against the time per robot, each instance at its
worst seed and the geometric mean of the seeds' means, per method.
"""

from __future__ import annotations

import argparse
import csv
from dataclasses import asdict, dataclass
import math
from pathlib import Path
import sys

from tqdm import tqdm

from nco2_ros.mission import parallel

REPO = Path(__file__).resolve().parents[1]
CHAO = REPO.parent / 'shared' / 'data' / 'chao'
METHODS = ('joint', 'sequential')
SECONDS = (1.0, 2.0, 5.0, 20.0, 60.0)
SLACK = 1e-9  # a route may be this much longer than tmax (the lengths' rounding)


@dataclass(frozen=True)
class Case:
    instance: str  # a file name under CHAO, without .txt
    method: str
    seconds_per_robot: float
    seed: int


def key(row: dict) -> tuple:
    return row['instance'], row['method'], row['seconds_per_robot'], row['seed']


def run(case: Case) -> dict:
    """Plan one instance; return its record, the checks of every route included."""
    import numpy as np
    import torch

    from nco2_ros import MaxRuntime
    from nco2_ros.instances.oplib import read_top
    from nco2_ros.solver.solve import SolveParams, warm_up
    from nco2_ros.solver.team import solve_team, Team, TeamParams

    torch.set_num_threads(1)
    warm_up(SolveParams())  # once per process: the first solve's one-time costs are not timed
    instance = read_top(CHAO / f'{case.instance}.txt')
    team = Team(instance.to_problems())
    result = solve_team(team, TeamParams(case.method),
                        MaxRuntime(case.seconds_per_robot * team.size), seed=case.seed)
    distances = instance.distances()
    lengths = [float(distances[np.asarray(p[:-1]), np.asarray(p[1:])].sum())
               for p in result.paths]
    visited = [v for path in result.paths for v in path[1:-1]]
    # Where even the direct route breaks tmax (p4.4.a-c: best-known 0), a robot that drives
    # it and visits nothing breaks nothing that could be kept.
    direct = float(distances[0, -1]) > instance.tmax + SLACK
    violations = [f'{team.names[k]}: length {length:.9f} > tmax {instance.tmax:g}'
                  for k, (length, path) in enumerate(zip(lengths, result.paths))
                  if length > instance.tmax + SLACK and not (direct and len(path) == 2)]
    if len(visited) != len(set(visited)):
        twice = sorted({v for v in visited if visited.count(v) > 1})
        violations.append(f'customers on two routes: {twice}')
    ends = [(path[0], path[-1]) for path in result.paths]
    if any(end != (0, instance.num_vertices - 1) for end in ends):
        violations.append(f'routes do not run from the first point to the last: {ends}')
    score = float(sum(instance.scores[v] for v in set(visited)))
    return {**asdict(case), 'robots': instance.robots, 'tmax': instance.tmax, 'score': score,
            'no_route_fits': direct,
            'lengths': lengths, 'paths': [list(map(int, p)) for p in result.paths],
            'runtime_s': result.runtime, 'violations': violations}


def best_known() -> dict[str, float]:
    with open(CHAO / 'bks.csv') as handle:
        return {row['instance']: float(row['bks']) for row in csv.DictReader(handle)}


def table(rows: list[dict], bks: dict[str, float], methods, seconds) -> str:
    """Return the Markdown table: score / best-known per instance, then geo-mean and worst."""
    # Of several seeds, an instance's ratio is their mean score's.
    by = {}
    for row in rows:
        by.setdefault((row['instance'], row['method'], row['seconds_per_robot']), []).append(row)
    columns = [(m, s) for s in seconds for m in methods]
    names = sorted({row['instance'] for row in rows}, key=lambda n: (len(n), n))
    head = ' | '.join(f'{m} {s:g} s' for m, s in columns)
    lines = [f'| instance | robots | tmax | best-known | {head} |',
             '|---|---|---|---|' + '---|' * len(columns)]
    ratios: dict[tuple, list[float]] = {c: [] for c in columns}
    for name in names:
        cells = []
        first = next(row for row in rows if row['instance'] == name)
        for column in columns:
            runs = by.get((name, *column))
            if not runs:
                cells.append('')
                continue
            mean = sum(r['score'] for r in runs) / len(runs)
            flag = ' **VIOLATION**' if any(r['violations'] for r in runs) else ''
            if bks[name] <= 0.0:  # no route fits tmax: nothing to divide by
                cells.append(f'{mean:g}{flag}')
                continue
            ratios[column].append(mean / bks[name])
            cells.append(f'{mean:g} ({mean / bks[name]:.3f}){flag}')
        lines.append(f'| {name} | {first["robots"]} | {first["tmax"]:g} | {bks[name]:g} | '
                     + ' | '.join(cells) + ' |')
    summary = []
    for column in columns:
        values = ratios[column]
        if not values:
            continue
        geo = math.exp(sum(math.log(max(v, 1e-12)) for v in values) / len(values))
        summary.append(f'| {column[0]} | {column[1]:g} | {len(values)} | {geo:.4f} | '
                       f'{min(values):.4f} |')
    lines += ['', 'Instances of best-known 0 (no route fits tmax) are left out of the ratios.',
              '', '| method | s per robot | instances | geo-mean score / best-known | worst |',
              '|---|---|---|---|---|', *summary]
    for method, s in columns:
        if method == 'joint' and ('sequential', s) in ratios:
            pairs = [(by[(n, 'joint', s)], by[(n, 'sequential', s)]) for n in names
                     if (n, 'joint', s) in by and (n, 'sequential', s) in by]
            below = sum(sum(r['score'] for r in j) / len(j) < sum(r['score'] for r in q) / len(q)
                        - 1e-9 for j, q in pairs)
            lines.append(f'\njoint < sequential at {s:g} s per robot on {below} of '
                         f'{len(pairs)} instances')
    return '\n'.join(lines) + '\n'


def plot(rows: list[dict], bks: dict[str, float], methods, seconds, png: Path) -> None:
    """Plot each instance's and the geometric mean's score / best-known against time."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    ratio: dict[tuple, list[float]] = {}  # (instance, method, seconds) -> ratios of the seeds
    for row in rows:
        if bks[row['instance']] > 0.0:
            ratio.setdefault((row['instance'], row['method'], row['seconds_per_robot']),
                             []).append(row['score'] / bks[row['instance']])
    names = sorted({key[0] for key in ratio}, key=lambda n: (len(n), n))
    times = sorted(seconds)
    figure, axes = plt.subplots(figsize=(8, 5.5))
    for method, style in zip(methods, ('-', ':')):
        for name in names:
            xs = [t for t in times if (name, method, t) in ratio]
            axes.plot(xs, [min(ratio[(name, method, t)]) for t in xs], ls=style, lw=1,
                      marker='o', ms=3, alpha=0.7, label=f'{name} ({method}, worst seed)')
        means = []
        for t in times:
            per_instance = [sum(v) / len(v) for v in
                            (ratio.get((n, method, t)) for n in names) if v]
            means.append(math.exp(sum(math.log(max(v, 1e-12)) for v in per_instance)
                                  / len(per_instance)) if per_instance else math.nan)
        axes.plot(times, means, ls=style, color='black', lw=3, marker='s',
                  label=f'{method}: geometric mean')
    axes.axhline(1.0, color='grey', ls='--', lw=1, label='best known')
    axes.axhline(0.97, color='red', ls=':', lw=1, label='0.97')
    axes.set_xscale('log')
    axes.set_xticks(times)
    axes.set_xticklabels([f'{t:g}' for t in times])
    axes.set_xlabel('wall time per robot [s] (log scale)')
    axes.set_ylabel('total score / best-known score [-]')
    axes.set_title(f"Chao's set 4: score against time ({len(names)} instances)")
    axes.grid(True, alpha=0.3)
    axes.legend(fontsize=7, loc='lower right', ncol=2)
    figure.tight_layout()
    figure.savefig(png, dpi=120)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--method', nargs='+', choices=METHODS, default=list(METHODS))
    parser.add_argument('--seconds-per-robot', nargs='+', type=float, default=[1.0, 2.0],
                        help=f'wall time per robot (of {", ".join(f"{s:g}" for s in SECONDS)})')
    parser.add_argument('--limit', type=int, help='only the first K instances')
    parser.add_argument('--instances', nargs='+', metavar='NAME',
                        help='only these instances (e.g. p4.2.e p4.4.h)')
    parser.add_argument('--png', type=Path,
                        help='plot score / best-known against the time per robot here')
    parser.add_argument('--seed', type=int, nargs='+', default=[0], help='solver seeds')
    parser.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'results' / 'chao')
    parallel.add_arguments(parser, timed='every run (each stops on its clock)')
    args = parallel.parse_args(parser)
    unknown = sorted(set(args.seconds_per_robot) - set(SECONDS))
    if unknown:
        parser.error(f'--seconds-per-robot takes {", ".join(f"{s:g}" for s in SECONDS)}, '
                     f'got {", ".join(f"{s:g}" for s in unknown)}')
    bks = best_known()
    names = sorted((p.name[:-4] for p in CHAO.glob('p4.*.txt')), key=lambda n: (len(n), n))
    names = names[:args.limit] if args.limit is not None else names
    if args.instances:
        unknown = sorted(set(args.instances) - set(names))
        if unknown:
            parser.error(f'no such instances under {CHAO}: {", ".join(unknown)}')
        names = [n for n in names if n in args.instances]
    args.out.mkdir(parents=True, exist_ok=True)
    records = args.out / 'records.jsonl'
    done = parallel.read_records(records, key)
    cases = [Case(n, m, s, seed) for s in args.seconds_per_robot for n in names
             for m in args.method for seed in args.seed]
    todo = [c for c in cases if key(asdict(c)) not in done]
    for row in tqdm(parallel.map_cases(run, todo, args.workers, args.ray), total=len(todo),
                    desc='runs'):
        parallel.append_record(records, row)
        done[key(row)] = row
        for violation in row['violations']:
            print(f'VIOLATION {row["instance"]} {row["method"]} '
                  f'{row["seconds_per_robot"]:g} s: {violation}', file=sys.stderr)
    rows = [done[key(asdict(c))] for c in cases]
    text = table(rows, bks, args.method, args.seconds_per_robot)
    (args.out / 'table.md').write_text(text)
    print(text)
    if args.png is not None:
        plot(rows, bks, args.method, args.seconds_per_robot, args.png)
    broken = sum(bool(r['violations']) for r in rows)
    if broken:
        print(f'{broken} runs broke tmax or visited a customer twice', file=sys.stderr)
    return 1 if broken else 0


if __name__ == '__main__':
    raise SystemExit(main())
