"""
Under uncertainty: guided on the problems of ``basin_moves_sopcc.py``, in the tree imported.

Six TSPLIB graphs with the paper's budgets and six generated problems, kappa 0.5,
P_f 0.1 and 0.05, solver seeds 100 and 101, MaxRuntime 1 s and 2 s, one torch
thread; one JSON line per solve.  Run it in two trees at once (one process per
core, the same load for both) and compare them with ``--report``:

    PYTHONPATH=TREE .venv/bin/python benchmarks/results/oplib/compiled_moves/sopcc_tree.py \
        --out FILE
    .venv/bin/python benchmarks/results/oplib/compiled_moves/sopcc_tree.py \
        --report BEFORE AFTER
"""

import argparse
import json
import math
from pathlib import Path
import sys

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the sibling drivers
from basin_moves_sopcc import problems, SEEDS  # noqa: E402


def run(out: Path) -> None:
    import torch

    from nco2_ros import SolveParams, solve
    from nco2_ros.core.stop import MaxRuntime
    from nco2_ros.solver.solve import warm_up

    torch.set_num_threads(1)
    warm_up(SolveParams(method='guided'))
    with open(out, 'w') as records:
        for p_f in (0.1, 0.05):
            for name, problem in problems(p_f):
                for seconds in (1, 2):
                    for seed in SEEDS:
                        result = solve(problem, SolveParams(method='guided'),
                                       MaxRuntime(seconds), seed=seed)
                        records.write(json.dumps({
                            'problem': name, 'p_f': p_f, 'seconds': seconds, 'seed': seed,
                            'reward': result.reward, 'failure': result.failure,
                            'meets_pf': bool(result.meets_pf and result.failure <= p_f)}) + '\n')
                        records.flush()


def report(before: Path, after: Path) -> None:
    rows = {}
    for label, path in (('before', before), ('after', after)):
        for line in open(path):
            r = json.loads(line)
            rows.setdefault((r['p_f'], r['seconds'], r['problem']), {}).setdefault(
                label, []).append(r)
    print('| P_f | time | after / before, geometric mean | worst | every path meets P_f |')
    print('|---|---|---|---|---|')
    for p_f, seconds in sorted({key[:2] for key in rows}, reverse=True):
        ratios, names, ok = [], [], True
        for (q, s, name), both in sorted(rows.items()):
            if (q, s) != (p_f, seconds) or len(both) < 2:
                continue
            means = {k: np.mean([r['reward'] for r in v]) for k, v in both.items()}
            ratios.append(means['after'] / means['before'])
            names.append(name)
            ok = ok and all(r['meets_pf'] for v in both.values() for r in v)
        worst = int(np.argmin(ratios))
        mean = math.exp(float(np.mean(np.log(ratios))))
        print(f'| {p_f:g} | {seconds} s | {mean:.3f} ({len(ratios)}) | '
              f'{ratios[worst]:.3f} ({names[worst]}) | {"yes" if ok else "no"} |')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--out', type=Path)
    parser.add_argument('--report', type=Path, nargs=2, metavar=('BEFORE', 'AFTER'))
    args = parser.parse_args()
    if args.report:
        report(*args.report)
    elif args.out:
        run(args.out)
    else:
        parser.error('--out or --report')


if __name__ == '__main__':
    main()
