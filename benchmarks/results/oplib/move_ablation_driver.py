"""
Switch local-search moves off one at a time, interleaved solve by solve (move_ablation.md).

Every variant runs in this one process on the same unit (instance, time limit, seed) before
the next unit starts, so load hits all alike.  The library is unchanged: each variant
monkeypatches names of ``nco2_ros.search.local_search`` (and ``nco2_ros.solver.solve``'s
reference to ``local_search``) and the originals are put back before the next solve.
Each solve is ``benchmarks/oplib.py``'s ``run()``.

Variants:

- ``full``: the search as it is (method guided).
- ``no_oropt``: ``local_search.or_opt`` returns its path unchanged (2-opt alone shortens).
- ``no_2opt``: ``local_search._reversed_until_none`` returns its path unchanged (Or-opt alone).
- ``no_dropadd``: ``local_search._drop_add`` returns its path unchanged (a descent is
  insertion + shortening only).
- ``no_bold``: ``CLUSTER_PATIENCE = 10**9``: the bold cluster restarts (random size 4-30, cut
  or rebuild, undone unless better) never start; the plain 4-vertex cluster restarts stay.
- ``no_cluster``: no cluster restarts at all: ``_perturb`` draws only its two drop kinds
  (scattered drops, a run of drops) -- a copy of ``_perturb`` with ``integers(2)`` for
  ``integers(3)``.
- ``no_hedge``: guided's ``local_search`` call gets ``hedge_direct=False`` (one chain, from
  the heatmap walk's best path).
- ``local``: method ``local`` (the same search from greedy insertion, no heatmap walk, no
  hedge chain, uniform restart weights) -- the "without the heatmap" variant.

    .venv/bin/python benchmarks/results/oplib/move_ablation_driver.py \
        --units pr264-gen3-50 ... --times 5 --seeds 0 --variants full no_oropt ... --out FILE
    # Markdown tables from the records (per variant, or per time limit with --by-time),
    # and with --png a plot of score / EA4OP against the time limit:
    .venv/bin/python benchmarks/results/oplib/move_ablation_driver.py --report FILE ... \
        [--by-time] [--png PNG]
"""

import argparse
import contextlib
import json
import math
from pathlib import Path
import sys

import numpy as np

from interleaved import add_unit_arguments, chosen_units, oplib_module, run_interleaved

VARIANTS = ('full', 'no_oropt', 'no_2opt', 'no_dropadd', 'no_bold', 'no_cluster', 'no_hedge',
            'local')


def _perturb_without_clusters(restarts):
    """``restarts.perturbed`` with only its two drop kinds (no ``clustered`` restart)."""

    def perturb(path, checker, generator, weights=None, stale=0):
        run = int(generator.integers(2)) == 1
        return restarts.dropped(path, checker, generator, weights, run), False

    return perturb


@contextlib.contextmanager
def variant_patches(variant, modules):
    """Patch the modules for ``variant`` and restore every patched name afterwards."""
    ls, restarts, tsp_moves, solve_module = modules
    patches = []  # (module, name, value)
    if variant == 'no_oropt':
        patches.append((tsp_moves, 'or_opt',
                        lambda nodes, distances, symmetric, nearest=None, deadline=None:
                        np.asarray(nodes, dtype=np.int64).copy()))
    elif variant == 'no_2opt':
        patches.append((tsp_moves, 'two_opt',
                        lambda nodes, distances, nearest=None, deadline=None:
                        np.asarray(nodes, dtype=np.int64).copy()))
    elif variant == 'no_dropadd':
        patches.append((ls, '_drop_add', lambda path, checker: path))
    elif variant == 'no_bold':
        patches.append((restarts, 'CLUSTER_PATIENCE', 10 ** 9))
    elif variant == 'no_cluster':
        patches.append((ls, 'perturbed', _perturb_without_clusters(restarts)))
        patches.append((restarts, 'CLUSTER_PATIENCE', 10 ** 9))
    elif variant == 'no_hedge':
        original = ls.local_search

        def unhedged(*args, **kwargs):
            kwargs['hedge_direct'] = False
            return original(*args, **kwargs)

        patches.append((solve_module, 'local_search', unhedged))
    elif variant not in ('full', 'local'):
        raise ValueError(f'unknown variant {variant!r}')
    saved = [(module, name, getattr(module, name)) for module, name, _ in patches]
    try:
        for module, name, value in patches:
            setattr(module, name, value)
        yield 'local' if variant == 'local' else 'guided'
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


def _geometric_mean(values) -> float:
    return math.exp(float(np.mean(np.log(np.maximum(values, 1e-12)))))


def report(files, by_time: bool, png: Path | None) -> str:
    """Return Markdown tables of the records in ``files``: columns per variant or time limit."""
    records = [json.loads(line) for name in files for line in open(name) if line.strip()]
    key = 'seconds' if by_time else 'variant'
    columns = list(dict.fromkeys(r[key] for r in records))
    if by_time:
        columns.sort()
    names = list(dict.fromkeys(r['instance'] for r in records))
    names.sort(key=lambda name: next(r['vertices'] for r in records if r['instance'] == name))
    cell = {(r['instance'], r[key]): r for r in records}  # the last record of a cell wins
    label = (lambda c: f'{c:g} s') if by_time else str
    lines = ['| instance | n | EA4OP | ' + ' | '.join(label(c) for c in columns) + ' |',
             '|---|---|---|' + '---|' * len(columns)]
    for name in names:
        first = next(r for r in records if r['instance'] == name)
        cells = []
        for c in columns:
            r = cell.get((name, c))
            flag = '' if r is None or r['within_limit'] else ' **OVER**'
            cells.append('' if r is None else f'{r["score"]:g} / {r["ratio"]:.3f}{flag}')
        lines.append(f'| {name} | {first["vertices"]} | {first["ea4op"]:g} | '
                     + ' | '.join(cells) + ' |')
    ratios = {c: [cell[(n, c)]['ratio'] for n in names if (n, c) in cell] for c in columns}
    lines.append('| **geometric mean** | | | ' + ' | '.join(
        f'{_geometric_mean(ratios[c]):.4f} ({len(ratios[c])})' for c in columns) + ' |')
    lines.append('| **worst** | | | ' + ' | '.join(
        f'{min(ratios[c]):.3f}' for c in columns) + ' |')
    reference = columns[0]
    if not by_time:
        for c in columns[1:]:
            deltas = [cell[(n, c)]['ratio'] - cell[(n, reference)]['ratio'] for n in names
                      if (n, c) in cell and (n, reference) in cell]
            ratios[c] = deltas
        lines.append(f'| **below / above {reference} (> 0.002)** | | | | ' + ' | '.join(
            f'{sum(d < -0.002 for d in ratios[c])} / {sum(d > 0.002 for d in ratios[c])}'
            for c in columns[1:]) + ' |')
        lines.append('| **mean descents** | | | ' + ' | '.join(
            f'{np.mean([cell[(n, c)]["descents"] for n in names if (n, c) in cell]):.0f}'
            for c in columns) + ' |')
    over = sum(not r['within_limit'] for r in records)
    lines.append('')
    lines.append(f'{len(records)} records, {over} routes over COST_LIMIT, meets_pf all: '
                 f'{all(r["meets_pf"] for r in records)}')
    if png is not None:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
        figure, axes = plt.subplots(figsize=(8, 5.5))
        for name in names:
            xs = [c for c in columns if (name, c) in cell]
            axes.plot(xs, [cell[(name, c)]['ratio'] for c in xs], marker='o', lw=1.2,
                      ms=4, label=name)
        axes.plot(columns, [_geometric_mean([cell[(n, c)]['ratio'] for n in names
                                             if (n, c) in cell]) for c in columns],
                  color='black', lw=3, marker='s', label='geometric mean')
        axes.axhline(1.0, color='grey', ls='--', lw=1, label='EA4OP best known')
        axes.set_xscale('log')
        axes.set_xticks(columns)
        axes.set_xticklabels([f'{c:g}' for c in columns])
        axes.set_xlabel('time limit per solve [s] (log scale)')
        axes.set_ylabel('score / EA4OP score [-] (depot included)')
        axes.set_title('guided, seed 0, OPLib: score vs time limit')
        axes.grid(True, alpha=0.3)
        axes.legend(fontsize=8, loc='lower right', ncol=2)
        figure.tight_layout()
        figure.savefig(png, dpi=120)
    return '\n'.join(lines) + '\n'


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    if '--report' in sys.argv:
        parser = argparse.ArgumentParser()
        parser.add_argument('--report', nargs='+', type=Path, required=True)
        parser.add_argument('--by-time', action='store_true')
        parser.add_argument('--png', type=Path)
        args = parser.parse_args()
        print(report(args.report, args.by_time, args.png), end='')
        return 0
    oplib = oplib_module()
    import torch

    from nco2_ros import SolveParams
    from nco2_ros.search import local_search as ls, restarts, tsp_moves
    import nco2_ros.solver.solve as solve_module

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    add_unit_arguments(parser, all_units=False)
    parser.add_argument('--variants', nargs='+', default=list(VARIANTS), choices=VARIANTS)
    args = parser.parse_args()

    def solve(variant, unit):
        generation, path, solution, seconds, seed = unit
        modules = (ls, restarts, tsp_moves, solve_module)
        with variant_patches(variant, modules) as method:
            return oplib.run((generation, path, solution, seconds, method, seed))

    torch.set_num_threads(1)
    oplib.warm_up(SolveParams(method='guided'))
    oplib.warm_up(SolveParams(method='local'))
    run_interleaved(oplib, chosen_units(oplib, args), args, args.variants, solve)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
