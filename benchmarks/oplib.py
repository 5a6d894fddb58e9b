"""
A method on OPLib's deterministic orienteering instances against EA4OP's best routes.

With ``DeterministicCost`` (``kappa`` 1) an SOPCC is the classic Orienteering
Problem: every instance of the chosen generations (``/work/shared/data/oplib``,
at most ``--max-vertices`` vertices) is solved once per time limit, and its
route's score as OPLib counts it (the depot's included) is divided by EA4OP's
(``solutions/genK/*.sol``).  Every returned route's integer length is checked
against ``COST_LIMIT``; a violation is printed loudly and counted.  Prints, and
writes to ``--out``, a Markdown table (per instance and time limit the ratio;
per time limit the geometric mean and the worst) beside JSON-lines records of
every solve.

Each solve runs in a process of its own pool (``--workers``, one thread each,
warmed up first): on the project's 2-core machine keep ``--workers 1`` when
anything else runs, timings are wall time.

    .venv/bin/python benchmarks/oplib.py [--generations 1 2 3] [--max-vertices 400]
        [--times 1 2 5] [--method guided] [--seed 0] [--workers 1] [--limit K]
        [--instances a280 ...] [--out benchmarks/results/oplib] [--tag NAME]
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import datetime
import json
import math
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from nco2_ros import MaxRuntime, solve, SolveParams
from nco2_ros.core.choices import METHODS
from nco2_ros.instances.oplib import read_oplib, read_oplib_solution
from nco2_ros.solver.solve import warm_up

REPO = Path(__file__).resolve().parents[1]
OPLIB = REPO.parent / 'shared' / 'data' / 'oplib'
OUT = REPO / 'benchmarks' / 'results' / 'oplib'


def instances(generations, max_vertices: int, names=None) -> list[tuple[int, Path, Path]]:
    """Return ``(generation, instance file, solution file)`` of the chosen instances, by size."""
    found = []
    for generation in generations:
        for path in sorted((OPLIB / 'instances' / f'gen{generation}').glob('*.oplib')):
            instance = read_oplib(path)
            graph = path.name.split('-')[0]
            if instance.num_vertices > max_vertices or (names and graph not in names):
                continue
            solution = OPLIB / 'solutions' / f'gen{generation}' / (path.stem + '.sol')
            found.append((instance.num_vertices, generation, path, solution))
    found.sort(key=lambda row: (row[0], row[1], row[2].name))
    return [(generation, path, solution) for _, generation, path, solution in found]


def _start_worker(method: str) -> None:
    # One intra-op thread, as the node runs; a worker's one-time costs are not search.
    torch.set_num_threads(1)
    warm_up(SolveParams(method=method))


def run(unit) -> dict:
    """Solve one instance at one time limit; return its record."""
    generation, path, solution, seconds, method, seed = unit
    instance = read_oplib(path)
    problem = instance.to_problem()
    result = solve(problem, SolveParams(method=method), MaxRuntime(seconds), seed=seed)
    best = read_oplib_solution(solution)
    length = instance.route_cost(result.path)
    return {
        'instance': path.stem, 'generation': generation, 'vertices': instance.num_vertices,
        'method': method, 'seconds': seconds, 'seed': seed, 'runtime': result.runtime,
        'score': instance.route_score(result.path), 'ea4op': best.score,
        'ratio': instance.route_score(result.path) / best.score,
        'length': length, 'cost_limit': instance.cost_limit,
        'within_limit': length <= instance.cost_limit + 1e-9, 'meets_pf': result.meets_pf,
        'descents': result.stats.iterations, 'path': [int(v) for v in result.path],
    }


def geometric_mean(values) -> float:
    return math.exp(float(np.mean(np.log(np.maximum(values, 1e-12)))))


def table(records: list[dict], times: list[float], header: str) -> str:
    """Return the Markdown table: a row per instance, then geometric mean and worst per time."""
    by = {(r['instance'], r['seconds']): r for r in records}
    names = list(dict.fromkeys(r['instance'] for r in records))
    lines = [header, '', '| instance | n | EA4OP | ' + ' | '.join(
        f'{t:g} s score / ratio' for t in times) + ' |', '|---|---|---|' + '---|' * len(times)]
    for name in names:
        first = next(r for r in records if r['instance'] == name)
        cells = []
        for t in times:
            r = by.get((name, t))
            flag = '' if r is None or r['within_limit'] else ' **OVER LIMIT**'
            cells.append('' if r is None else f'{r["score"]:g} / {r["ratio"]:.3f}{flag}')
        lines.append(f'| {name} | {first["vertices"]} | {first["ea4op"]:g} | '
                     + ' | '.join(cells) + ' |')
    for label, reduce in (('geometric mean', geometric_mean), ('worst', np.min)):
        cells = [f'{reduce([r["ratio"] for r in records if r["seconds"] == t]):.3f}'
                 for t in times]
        lines.append(f'| **{label}** | | | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--generations', type=int, nargs='+', default=[1, 2, 3],
                        choices=[1, 2, 3, 4])
    parser.add_argument('--max-vertices', type=int, default=400)
    parser.add_argument('--times', type=float, nargs='+', default=[1.0, 2.0, 5.0],
                        help='time limits in seconds (e.g. 1 2 5 20 60)')
    parser.add_argument('--method', default='guided', choices=METHODS)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--workers', type=int, default=1, help='solving processes')
    parser.add_argument('--limit', type=int, help='only the first K instances (smallest first)')
    parser.add_argument('--instances', nargs='+', help='only these graphs (e.g. a280 pr299)')
    parser.add_argument('--out', type=Path, default=OUT)
    parser.add_argument('--tag', default='', help='appended to the output files\' names')
    args = parser.parse_args()
    chosen = instances(args.generations, args.max_vertices, args.instances)[:args.limit]
    units = [(generation, path, solution, seconds, args.method, args.seed)
             for generation, path, solution in chosen for seconds in args.times]
    with ProcessPoolExecutor(args.workers, initializer=_start_worker,
                             initargs=(args.method,)) as pool:
        records = list(tqdm(pool.map(run, units), total=len(units), desc='solves'))
    over = [r for r in records if not r['within_limit']]
    for r in over:
        print(f'!!! {r["instance"]} at {r["seconds"]:g} s: route length {r["length"]} > '
              f'COST_LIMIT {r["cost_limit"]:g} !!!')
    stem = (f'{args.method}_gen{"".join(map(str, args.generations))}_seed{args.seed}'
            + (f'_{args.tag}' if args.tag else ''))
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / f'{stem}.jsonl', 'w') as file:
        for record in records:
            file.write(json.dumps(record) + '\n')
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    header = (f'$ .venv/bin/python benchmarks/oplib.py --generations '
              f'{" ".join(map(str, args.generations))} --max-vertices {args.max_vertices} '
              f'--times {" ".join(f"{t:g}" for t in args.times)} --method {args.method} '
              f'--seed {args.seed} --workers {args.workers}'
              + (f' --limit {args.limit}' if args.limit else '')
              + (f' --instances {" ".join(args.instances)}' if args.instances else '')
              + f'   # {stamp}, {len(chosen)} instances, score / EA4OP\'s (depot included); '
              f'{len(over)} routes over COST_LIMIT')
    text = table(records, args.times, header)
    (args.out / f'{stem}.md').write_text(text)
    print(text)
    return 1 if over else 0


if __name__ == '__main__':
    raise SystemExit(main())
