"""
Reproduce the paper's evaluation: Table I, the compliance, active-search and a280 figures.

    .venv/bin/python benchmarks/paper_eval.py [--quick] [--parts table,compliance,...]
                                              [--milp-time-limit S] [--runs N] [--out DIR]
                                              [--workers N] [--ray local|auto|ADDRESS]

Every finished unit of work (one method, instance, P_f and seed; one figure point) is
appended to ``DIR/records.jsonl`` at once, so an interrupted run resumes where it stopped
(rerun the same command); delete the file to start afresh.  Outputs in ``DIR``:
``table.csv``, ``table.md`` (with the paper's figures beside ours), ``compliance.png``,
``active_search.png`` and ``paths.png`` (plus their CSVs).  ``--quick`` runs a small
version of everything (berlin52 only, short limits) in about a minute, for CI.

``--workers N`` runs the units in N processes (one torch thread each), ``--ray`` on a Ray
cluster; the records are those of a serial run, in its order, except for the units that
stop on a clock (``local_ils``, ``milp``, ``milp_cold``), which share the cores, and the
measured times.

Methods: ``baseline`` (the paper's heuristic: best of 100 greedy paths), ``local`` (the
practitioner's insertion + 2-opt + drop/add search, one descent), ``local_ils`` (the same,
iterated for as long as N(CO)^2 + AS took on that run), ``nco2`` (shipped weights + the
paper's active-search iterations), ``milp`` (SAA-MILP with HiGHS, Q samples, warm start
from ``local``) and ``milp_cold`` (the same without a warm start).  Failure F is exact
for every returned path.
"""

from __future__ import annotations

import argparse
import csv
import functools
import json
import os
from pathlib import Path
import platform
import statistics
import sys
import time

import numpy as np
import torch
from tqdm import tqdm
import yaml

from nco2_ros import MaxIterations, MaxRuntime, read_tsplib, solve, SolveParams
from nco2_ros.instances.datasets import EVALUATION_DATASETS, load_dataset
from nco2_ros.heatmap.network import load_model, PAPER_WEIGHTS
from nco2_ros.mission.parallel import add_arguments, map_cases, parse_args
from nco2_ros.cli.plotting import draw_path, plt
from nco2_ros.core.risk import failure_probability
from nco2_ros.heatmap.active_search import active_search, BestFeasible
from nco2_ros.instances.tsplib import benchmark_rewards
from nco2_ros.heatmap.walk import construct, ProblemBatch

REPO = Path(__file__).resolve().parents[1]
TSPLIB = REPO.parent / 'shared' / 'data' / 'tsplib'
PAPER = yaml.safe_load((REPO / 'config' / 'paper_tsplib.yaml').read_text())
METHODS = ('baseline', 'local', 'nco2', 'local_ils', 'milp', 'milp_cold')  # local_ils: nco2's t
LABELS = {'baseline': 'Baseline', 'local': 'Local search', 'local_ils': 'Local search (ILS)',
          'nco2': 'N(CO)2+AS', 'milp': 'SAA-MILP', 'milp_cold': 'SAA-MILP (no warm start)'}


class Records:
    """Finished units of work, appended to a JSON-lines file as soon as each is done."""

    def __init__(self, path: Path):
        self.path = path
        self.done: dict[str, dict] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                if line.strip():
                    record = json.loads(line)
                    self.done[record['key']] = record
        self.resumed = len(self.done)

    def run(self, jobs: dict, fn, args, desc: str) -> list[dict]:
        """
        Return the records of ``jobs`` (key -> ``fn``'s case), computing those not on record.

        The missing ones run in parallel as ``args.workers`` and ``args.ray`` ask; each is
        appended as soon as it and those before it are done, so a rerun resumes.
        """
        todo = [key for key in jobs if key not in self.done]
        computed = map_cases(fn, [jobs[key] for key in todo], args.workers, args.ray)
        for key, record in zip(todo, tqdm(computed, desc=desc, unit='run', total=len(todo))):
            record = {'key': key, **record}
            with self.path.open('a') as handle:
                handle.write(json.dumps(record) + '\n')
            self.done[key] = record
        return [self.done[key] for key in jobs]


def tsplib_problem(args, name, p_f):
    instance = read_tsplib(args.tsplib / f'{name}.tsp')
    return instance.to_problem(benchmark_rewards(instance.num_vertices, args.rewards_seed),
                               PAPER['instances'][name]['budget'], p_f)


def solve_record(case) -> dict:
    problem, method, seed, args, nco2_time = case
    if method == 'nco2':
        iterations = args.as_iters or PAPER['instances'][problem.name]['as_iterations']
        params, stop = SolveParams(method='nco2', active_search_iterations=iterations,
                                   model_path=args.model), None
    elif method in ('milp', 'milp_cold'):
        params = SolveParams(method='milp', milp_samples=args.milp_samples,
                             milp_warm_start=method == 'milp')
        stop = MaxRuntime(args.milp_time_limit)
    elif method == 'local_ils':
        params, stop = SolveParams(method='local'), MaxRuntime(nco2_time)
    else:
        params, stop = SolveParams(method=method), MaxIterations(1)
    result = solve(problem, params, stop, seed=seed)
    problem.check_path(result.path)
    record = {
        'reward': result.reward, 'failure': result.failure, 'meets_pf': result.meets_pf,
        'runtime': result.runtime, 't_model': result.stats.t_model, 't_as': result.stats.t_as,
        't_path': result.stats.t_path, 'path': list(result.path),
    }
    if result.stats.milp is not None:
        milp = result.stats.milp
        record.update(bound=milp.bound, gap=milp.gap, status=milp.status, t_first=milp.t_first,
                      t_best=milp.t_best, violated_samples=milp.violated_samples)
    elif method.startswith('milp'):
        # The warm start left the MILP too little of its time limit (a loaded machine, a cold
        # process): the unit's path is local search's, and the table says so.
        record.update(status='not run')
    return record


def table_part(args, records, out: Path) -> dict:
    cases = [(name, p_f) for name in args.instances for p_f in args.pf]
    runs = {'baseline': args.baseline_runs, 'local': args.runs, 'nco2': args.runs,
            'local_ils': args.runs, 'milp': args.milp_runs, 'milp_cold': args.milp_runs}
    units = [(name, p_f, method, seed) for name, p_f in cases for method in METHODS
             for seed in range(runs[method])]
    problems = {case: tsplib_problem(args, *case) for case in cases}

    def key(name, p_f, method, seed):
        text = f'table/{name}/{p_f}/{method}/{seed}'
        if method.startswith('milp'):
            text += f'/t{args.milp_time_limit:g}/q{args.milp_samples}'
        return text

    # local_ils runs for as long as nco2 took on its seed: after the nco2 runs are on record.
    for methods in ([m for m in METHODS if m != 'local_ils'], ['local_ils']):
        jobs = {}
        for name, p_f, method, seed in units:
            if method in methods:
                nco2_time = None
                if method == 'local_ils':
                    nco2_time = records.done[key(name, p_f, 'nco2', seed)]['runtime']
                jobs[key(name, p_f, method, seed)] = (problems[name, p_f], method, seed, args,
                                                      nco2_time)
        records.run(jobs, solve_record, args, 'table')
    results: dict[tuple, list[dict]] = {}
    for unit in units:
        results.setdefault(unit[:3], []).append(records.done[key(*unit)])

    rows, lines = [], []
    header = ['instance', 'budget', 'P_f'] + [f'{m}_{col}' for m in METHODS
                                              for col in ('R', 'R_sd', 'F', 'F_max', 't')]
    header += ['nco2_t_model', 'nco2_t_as', 'nco2_t_path']
    header += [f'{m}_{col}' for m in ('milp', 'milp_cold')
               for col in ('bound', 'gap', 't_first', 't_best', 'status')]
    for name, p_f in cases:
        row = {'instance': name, 'budget': PAPER['instances'][name]['budget'], 'P_f': p_f}
        for method in METHODS:
            got = results[(name, p_f, method)]
            reward = [r['reward'] for r in got]
            row[f'{method}_R'] = statistics.mean(reward)
            row[f'{method}_R_sd'] = statistics.stdev(reward) if len(reward) > 1 else 0.0
            row[f'{method}_F'] = statistics.mean(r['failure'] for r in got)
            row[f'{method}_F_max'] = max(r['failure'] for r in got)
            row[f'{method}_t'] = statistics.mean(r['runtime'] for r in got)
        for split in ('t_model', 't_as', 't_path'):
            row[f'nco2_{split}'] = statistics.mean(r[split] for r in results[(name, p_f, 'nco2')])
        for method in ('milp', 'milp_cold'):
            got = results[(name, p_f, method)]
            for col in ('bound', 'gap', 't_first', 't_best'):
                # t_first is None (nan here) when HiGHS found no solution at all.
                row[f'{method}_{col}'] = statistics.mean(
                    float('nan') if r.get(col) is None else r[col] for r in got)
            row[f'{method}_status'] = '/'.join(sorted({r['status'] for r in got}))
        rows.append(row)
    with (out / 'table.csv').open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=header)
        writer.writeheader()
        writer.writerows({k: (f'{v:.4f}' if isinstance(v, float) else v) for k, v in r.items()}
                         for r in rows)

    lines = [
        '| instance | P_f | baseline R / F / t | local R / F / t | local ILS R / F | '
        'N(CO)2+AS R / F | t_model + t_as + t_path = t (s) | MILP R / F / bound / t_best | '
        'MILP cold R / F / t_first / t_best | paper: baseline / N(CO)2+AS / MILP R (F) |',
        '|---|---|---|---|---|---|---|---|---|---|',
    ]
    for row in rows:
        name, p_f = row['instance'], row['P_f']
        paper, milp = PAPER['paper'][name][p_f], PAPER['paper_milp'][name][p_f]

        def cell(method, with_time=True):
            text = (f'{row[f"{method}_R"]:.2f} ± {row[f"{method}_R_sd"]:.2f} / '
                    f'{100 * row[f"{method}_F"]:.1f}%')
            return text + (f' / {row[f"{method}_t"]:.2f}' if with_time else '')

        lines.append(
            f'| {name} | {p_f} | {cell("baseline")} | {cell("local")} | '
            f'{cell("local_ils", False)} | {cell("nco2", False)} | '
            f'{row["nco2_t_model"]:.3f} + {row["nco2_t_as"]:.2f} + {row["nco2_t_path"]:.3f} = '
            f'{row["nco2_t"]:.2f} | {row["milp_R"]:.2f} / {100 * row["milp_F"]:.1f}% / '
            f'{row["milp_bound"]:.1f} / {row["milp_t_best"]:.1f} | '
            f'{row["milp_cold_R"]:.2f} / {100 * row["milp_cold_F"]:.1f}% / '
            f'{row["milp_cold_t_first"]:.1f} / {row["milp_cold_t_best"]:.1f} | '
            f'{paper[0]:.2f} / {paper[2]:.2f} / {milp[0]:.2f} ({100 * milp[1]:.0f}%) |')
    preface = [
        '# Table I on this machine', '',
        f'Command: `.venv/bin/python {" ".join(["benchmarks/paper_eval.py", *sys.argv[1:]])}`  ',
        f'Machine: {platform.machine()}, {os.cpu_count()} cores, Python '
        f'{platform.python_version()}, torch {torch.__version__}, {time.strftime("%Y-%m-%d")}  ',
        f'Runs: baseline {args.baseline_runs}, local / local ILS / N(CO)2+AS {args.runs}, MILP '
        f'{args.milp_runs} ({args.milp_time_limit:g} s limit, Q = {args.milp_samples}, warm '
        f'start from local search; cold: none); rewards seed {args.rewards_seed}.  R: mean ± sd '
        'over runs; F: mean exact failure; t: mean seconds (MILP: to its best solution).  '
        'Paper: 12-core M2, 50 / 50 / 5 runs, MILP 600-1200 s.', '',
    ]
    (out / 'table.md').write_text('\n'.join(preface + lines) + '\n')
    return results


@functools.lru_cache(maxsize=None)
def model_of(path: str):
    """Return the model of a weights file, loaded once per process."""
    return load_model(path)


@functools.lru_cache(maxsize=None)
def dataset_of(spec):
    """Return an evaluation dataset's problems, loaded once per process."""
    return load_dataset(spec)


def compliance_record(case) -> dict:
    spec, index, num_samples, model_path = case
    problem = dataset_of(spec)[index]
    generator = torch.Generator().manual_seed(index)
    batch = ProblemBatch.from_problems([problem], num_samples, generator)
    with torch.no_grad():
        heatmap = model_of(model_path).heatmap(batch)
    rollouts = construct(batch, heatmap, 100, generator)
    paths = {tuple(row[:length]) for row, length in
             zip(rollouts.paths[0].tolist(), rollouts.lengths[0].tolist())}
    return {'failures': [failure_probability(problem, p, generator).probability
                         for p in sorted(paths)]}


def compliance_part(args, records, out: Path) -> None:
    specs = EVALUATION_DATASETS[:2]  # the N = 50 datasets, P_f 0.1 and 0.05
    units = [(spec, index, s) for spec in specs for index in range(args.compliance_graphs)
             for s in args.compliance_samples]
    got = records.run({f'compliance/{spec.name}/{index}/{s}': (spec, index, s, args.model)
                       for spec, index, s in units}, compliance_record, args, 'compliance')
    failures: dict[tuple, list[float]] = {}
    for (spec, _, num_samples), record in zip(units, got):
        failures.setdefault((spec.name, num_samples), []).extend(record['failures'])

    figure, axes = plt.subplots(figsize=(6, 4), dpi=120)
    with (out / 'compliance.csv').open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['dataset', 'P_f', 'S', 'paths', 'F_mean', 'F_p10', 'F_p90',
                         'share_over_P_f'])
        for spec, color in zip(specs, ('tab:blue', 'tab:orange')):
            values = [np.array(failures[(spec.name, s)]) for s in args.compliance_samples]
            mean = [v.mean() for v in values]
            low = [np.percentile(v, 10) for v in values]
            high = [np.percentile(v, 90) for v in values]
            for s, v, m, lo, hi in zip(args.compliance_samples, values, mean, low, high):
                writer.writerow([spec.name, spec.p_f, s, v.size, f'{m:.4f}', f'{lo:.4f}',
                                 f'{hi:.4f}', f'{(v > spec.p_f).mean():.3f}'])
            axes.plot(args.compliance_samples, mean, 'o-', color=color,
                      label=f'{spec.name}: mean F')
            axes.fill_between(args.compliance_samples, low, high, color=color, alpha=0.2,
                              label='10-90th percentile')
            axes.axhline(spec.p_f, color=color, ls='--', lw=1, label=f'P_f = {spec.p_f}')
    save_figure(figure, axes, out / 'compliance.png',
                'cost samples per edge S (SAA check of Algorithm 1)',
                'exact failure probability of sampled paths',
                f'Compliance: {args.compliance_graphs} graphs x 100 paths per point')


def active_search_record(case) -> dict:
    spec, index, checkpoints, model_path = case
    problem = dataset_of(spec)[index]
    generator = torch.Generator().manual_seed(index)
    batch = ProblemBatch.from_problems([problem], 100, generator)
    with torch.no_grad():
        heatmap = model_of(model_path).heatmap(batch)
    incumbent = BestFeasible(problem, generator, 10_000)
    incumbent.offer(construct(batch, heatmap, 100, generator))
    best = [incumbent.reward if incumbent.meets_pf else 0.0]

    def record_best(progress):
        if progress.iterations in checkpoints:
            best.append(incumbent.reward if incumbent.meets_pf else 0.0)
        return progress.iterations >= checkpoints[-1]

    active_search(batch, heatmap, record_best, generator, incumbent=incumbent)
    return {'best': best}


def active_search_part(args, records, out: Path) -> None:
    specs = EVALUATION_DATASETS[2:]  # the N = 100 datasets
    checkpoints = args.as_checkpoints
    curves = {}
    for spec in specs:
        jobs = {f'active_search/{spec.name}/{index}/{"-".join(map(str, checkpoints))}':
                (spec, index, checkpoints, args.model) for index in range(args.as_graphs)}
        got = records.run(jobs, active_search_record, args, f'active search {spec.name}')
        curves[spec.name] = np.array([record['best'] for record in got]).mean(0)

    iterations = [0, *checkpoints]
    figure, axes = plt.subplots(figsize=(6, 4), dpi=120)
    with (out / 'active_search.csv').open('w', newline='') as handle:
        writer = csv.writer(handle)
        writer.writerow(['dataset', 'graphs', 'iterations', 'mean_reward'])
        for name, curve in curves.items():
            writer.writerows([name, args.as_graphs, i, f'{r:.4f}']
                             for i, r in zip(iterations, curve))
            axes.plot(iterations, curve, 'o-', label=name)
    save_figure(figure, axes, out / 'active_search.png',
                'active-search iterations (K = 100 paths each)',
                'mean best reward (exactly within P_f)',
                f'Active search on unseen N = 100 graphs ({args.as_graphs} per dataset)')


def save_figure(figure, axes, path: Path, xlabel: str, ylabel: str, title: str) -> None:
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    axes.set_title(title)
    axes.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path)
    plt.close(figure)


def paths_part(args, results, out: Path) -> None:
    name, p_f = args.paths_instance, args.pf[0]
    problem = tsplib_problem(args, name, p_f)
    shown = ('baseline', 'nco2', 'local_ils', 'milp', 'milp_cold')
    figure, axes = plt.subplots(1, len(shown), figsize=(4.5 * len(shown), 4.8), dpi=100)
    for panel, method in zip(axes, shown):
        best = max(results[(name, p_f, method)], key=lambda r: r['reward'])
        draw_path(panel, problem, best['path'],
                  f'{LABELS[method]}: R = {best["reward"]:.2f}, F = {100 * best["failure"]:.1f}%')
    axes[0].legend(loc='lower left', fontsize=7)
    figure.suptitle(f'{name}, budget {PAPER["instances"][name]["budget"]}, P_f = {p_f} '
                    '(best run of each method)')
    figure.tight_layout()
    figure.savefig(out / 'paths.png')
    plt.close(figure)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--parts', default='table,compliance,active_search,paths',
                        help='comma-separated subset of table,compliance,active_search,paths')
    parser.add_argument('--instances', default=','.join(PAPER['instances']),
                        help='TSPLIB instances of the table (default: the paper\'s six)')
    parser.add_argument('--pf', default='0.1,0.05', help='failure bounds P_f')
    parser.add_argument('--rewards-seed', type=int, default=0)
    parser.add_argument('--runs', type=int, default=5, help='runs (seeds) of local/nco2')
    parser.add_argument('--baseline-runs', type=int, default=10)
    parser.add_argument('--milp-runs', type=int, default=1)
    parser.add_argument('--milp-time-limit', type=float, default=120.0,
                        help='seconds per MILP run (paper: 600 / 900 / 1200 by size)')
    parser.add_argument('--milp-samples', type=int, default=100, help='MILP cost samples Q')
    parser.add_argument('--as-iters', type=int, default=None,
                        help='override the paper\'s active-search iterations (50 / 100)')
    parser.add_argument('--compliance-graphs', type=int, default=20)
    parser.add_argument('--compliance-samples', default='10,25,50,100,150,200,250')
    parser.add_argument('--as-graphs', type=int, default=25, help='graphs per N=100 dataset')
    parser.add_argument('--as-checkpoints', default='10,25,50,100,150,200')
    parser.add_argument('--paths-instance', default='a280')
    parser.add_argument('--model', default=str(PAPER_WEIGHTS),
                        help='weights file (default: the paper\'s nco2_pop.pt)')
    parser.add_argument('--tsplib', type=Path, default=TSPLIB)
    parser.add_argument('--quick', action='store_true',
                        help='berlin52, P_f 0.1, 1-2 runs, 5 s MILP, few graphs (CI smoke run)')
    add_arguments(parser, timed='the times t and local_ils, milp and milp_cold, which stop '
                                'on a clock (local_ils at nco2\'s time)')
    parser.add_argument('--out', type=Path, default=None,
                        help='output folder (default: benchmarks/results/paper_eval, '
                             'or runs/paper_eval_quick with --quick)')
    args = parse_args(parser)
    if args.quick:
        args.instances, args.pf, args.runs, args.baseline_runs = 'berlin52', '0.1', 1, 2
        args.milp_time_limit, args.as_iters = 5.0, 5
        args.compliance_graphs, args.compliance_samples = 2, '10,100'
        args.as_graphs, args.as_checkpoints, args.paths_instance = 2, '2,5', 'berlin52'
    args.instances = args.instances.split(',')
    args.pf = [float(p) for p in args.pf.split(',')]
    args.compliance_samples = [int(s) for s in args.compliance_samples.split(',')]
    args.as_checkpoints = [int(i) for i in args.as_checkpoints.split(',')]
    parts = set(args.parts.split(','))
    unknown = parts - {'table', 'compliance', 'active_search', 'paths'}
    if unknown:
        parser.error(f'unknown parts: {", ".join(sorted(unknown))}')
    if 'paths' in parts and args.paths_instance not in args.instances:
        parser.error(f'--paths-instance {args.paths_instance} is not among --instances')
    out = args.out or REPO / ('runs/paper_eval_quick' if args.quick
                              else 'benchmarks/results/paper_eval')
    out.mkdir(parents=True, exist_ok=True)
    records = Records(out / 'records.jsonl')
    print(f'{out}: {records.resumed} finished units on record (resuming)')
    if 'table' in parts or 'paths' in parts:
        results = table_part(args, records, out)
        print((out / 'table.md').read_text())
        if 'paths' in parts:
            paths_part(args, results, out)
    if 'compliance' in parts:
        compliance_part(args, records, out)
        print((out / 'compliance.csv').read_text())
    if 'active_search' in parts:
        active_search_part(args, records, out)
        print((out / 'active_search.csv').read_text())
    print(f'wrote {", ".join(sorted(p.name for p in out.iterdir()))}')


if __name__ == '__main__':
    main()
