"""
Quality and speed of N(CO)^2 against the paper's baseline heuristic.

1. The four evaluation datasets: mean reward of the baseline (best of 100 greedy paths),
   N(CO)^2 without active search (best of 100 sampled paths) and with --as-iters
   iterations of active search.  Every returned path is re-checked exactly.
2. TSPLIB (the paper's Table I instances and budgets, rewards seed 0, P_f 0.1 and 0.05):
   reward ratio over the baseline next to the paper's, and total time next to the paper's.

    .venv/bin/python benchmarks/nco2_quality.py [--model FILE] [--quick] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
import statistics

from tqdm import tqdm
import yaml

from nco2_ros import read_tsplib, solve, SolveParams
from nco2_ros.instances.datasets import EVALUATION_DATASETS, load_dataset
from nco2_ros.heatmap.network import PAPER_WEIGHTS
from nco2_ros.instances.tsplib import benchmark_rewards

REPO = Path(__file__).resolve().parents[1]
TSPLIB = REPO.parent / 'shared' / 'data' / 'tsplib'
PAPER = yaml.safe_load((REPO / 'config' / 'paper_tsplib.yaml').read_text())


def run(problem, method, as_iters=0, seed=0, model=None):
    params = SolveParams(method=method, active_search_iterations=as_iters, model_path=model)
    result = solve(problem, params, seed=seed)
    problem.check_path(result.path)
    return result


def datasets_part(args, rows):
    summary = []
    for spec in EVALUATION_DATASETS:
        problems = load_dataset(spec)[:args.graphs]
        rewards = {'baseline': [], 'nco2': [], 'nco2_as': []}
        unmet = dict.fromkeys(rewards, 0)  # no path within P_f found (returns the direct edge)
        for index, problem in enumerate(tqdm(problems, desc=spec.name, leave=False)):
            for key, method, iters in (('baseline', 'baseline', 0), ('nco2', 'nco2', 0),
                                       ('nco2_as', 'nco2', args.as_iters)):
                result = run(problem, method, iters, seed=index, model=args.model)
                rewards[key].append(result.reward)
                assert not result.meets_pf or result.failure <= problem.p_f
                unmet[key] += not result.meets_pf
                rows.append({'part': 'datasets', 'case': f'{spec.name}/{index}', 'method': key,
                             'p_f': problem.p_f, 'reward': f'{result.reward:.4f}',
                             'failure': f'{result.failure:.4f}',
                             'time_s': f'{result.runtime:.3f}'})
        means = {k: statistics.mean(v) for k, v in rewards.items()}
        summary.append((spec.name, len(problems), means, '/'.join(map(str, unmet.values()))))
    lines = [f'| dataset | graphs | baseline R | N(CO)2 R (ratio) | N(CO)2 + {args.as_iters} AS R '
             '(ratio) | graphs without a path within P_f (baseline/N(CO)2/+AS) |',
             '|---|---|---|---|---|---|']
    for name, count, means, unmet in summary:
        base = means['baseline']
        lines.append(f'| {name} | {count} | {base:.3f} | {means["nco2"]:.3f} '
                     f'({means["nco2"] / base:.3f}) | {means["nco2_as"]:.3f} '
                     f'({means["nco2_as"] / base:.3f}) | {unmet} |')
    overall = [statistics.mean(m[k] / m['baseline'] for _, _, m, _ in summary)
               for k in ('nco2', 'nco2_as')]
    lines.append(f'| **mean ratio** | | | **{overall[0]:.3f}** | **{overall[1]:.3f}** | |')
    return lines


def tsplib_part(args, rows):
    lines = ['| instance | P_f | baseline R | N(CO)2+AS R | ratio | paper ratio | max F (exact) | '
             't_model + t_as + t_path = t (s) | paper t (s) | t / paper t |',
             '|---|---|---|---|---|---|---|---|---|---|']
    names = list(PAPER['instances'])[:args.instances]
    for name in tqdm(names, desc='tsplib'):
        instance = read_tsplib(args.tsplib / f'{name}.tsp')
        budget = PAPER['instances'][name]['budget']
        iters = args.tsplib_as_iters or PAPER['instances'][name]['as_iterations']
        for p_f in (0.1, 0.05):
            problem = instance.to_problem(benchmark_rewards(instance.num_vertices, 0), budget,
                                          p_f)
            base = [run(problem, 'baseline', seed=s) for s in range(args.runs)]
            ours = [run(problem, 'nco2', iters, seed=s, model=args.model)
                    for s in range(args.runs)]
            base_r = statistics.mean(r.reward for r in base)
            ours_r = statistics.mean(r.reward for r in ours)
            paper = PAPER['paper'][name][p_f]
            t = [statistics.mean(getattr(r.stats, k) for r in ours)
                 for k in ('t_model', 't_as', 't_path')]
            total = statistics.mean(r.runtime for r in ours)
            worst = max(r.failure for r in ours)
            lines.append(
                f'| {name} | {p_f} | {base_r:.2f} | {ours_r:.2f} | {ours_r / base_r:.2f} | '
                f'{paper[2] / paper[0]:.2f} | <= {100 * worst:.1f}% | '
                f'{t[0]:.3f} + {t[1]:.2f} + {t[2]:.3f} = {total:.2f} | {paper[3]:.2f} | '
                f'{total / paper[3]:.3f} |')
            for method, results in (('baseline', base), ('nco2_as', ours)):
                for seed, r in enumerate(results):
                    rows.append({'part': 'tsplib', 'case': f'{name}/seed{seed}', 'method': method,
                                 'p_f': p_f, 'reward': f'{r.reward:.4f}',
                                 'failure': f'{r.failure:.4f}', 'time_s': f'{r.runtime:.3f}'})
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--model', default=str(PAPER_WEIGHTS),
                        help='weights file (default: the paper\'s nco2_pop.pt)')
    parser.add_argument('--as-iters', type=int, default=100, help='datasets: AS iterations')
    parser.add_argument('--graphs', type=int, default=None, help='graphs per dataset (all)')
    parser.add_argument('--runs', type=int, default=3, help='TSPLIB runs (seeds) per method')
    parser.add_argument('--instances', type=int, default=None, help='first N TSPLIB instances')
    parser.add_argument('--tsplib-as-iters', type=int, default=None,
                        help='override the paper\'s AS iterations (50 / 100)')
    parser.add_argument('--tsplib', type=Path, default=TSPLIB)
    parser.add_argument('--skip-datasets', action='store_true')
    parser.add_argument('--skip-tsplib', action='store_true')
    parser.add_argument('--quick', action='store_true',
                        help='3 graphs per dataset, 5 AS iterations, 1 run of 2 instances')
    parser.add_argument('--out', type=Path, default=REPO / 'benchmarks' / 'results')
    args = parser.parse_args()
    if args.quick:
        args.graphs, args.as_iters, args.runs, args.instances = 3, 5, 1, 2
        args.tsplib_as_iters = 5

    rows: list[dict] = []
    report = ['# N(CO)^2 quality benchmark', '',
              'Command: `.venv/bin/python benchmarks/nco2_quality.py` (options in `--help`).', '']
    if not args.skip_datasets:
        report += ['## Evaluation datasets (mean reward)', ''] + datasets_part(args, rows) + ['']
    if not args.skip_tsplib:
        report += [f'## TSPLIB (mean of {args.runs} runs; paper: 12-core M2, ours: this machine)',
                   ''] + tsplib_part(args, rows) + ['']
    text = '\n'.join(report)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = 'nco2_quality_quick' if args.quick else 'nco2_quality'
    (args.out / f'{stem}.md').write_text(text + '\n')
    with (args.out / f'{stem}.csv').open('w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == '__main__':
    main()
