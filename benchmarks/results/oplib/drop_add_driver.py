"""
Cheaper drop/add variants of the single-robot search, interleaved solve by solve (drop_add.md).

Every variant runs in this one process on the same unit (instance, time limit, seed) before
the next unit starts, so load hits all alike.  Variants monkeypatch names of
``nco2_ros.search.local_search`` and the originals are put back before the next solve; each
solve is ``benchmarks/oplib.py``'s ``run()`` (method guided, one thread, warmed up).

Variants (the gate is asked before each drop/add sweep of a descent):

- ``full``: the search as the module has it.
- ``none``: no drop/add (a descent is insertion + 2-opt/Or-opt only).
- ``tries2``: ``_DROP_TRIES = 2``.
- ``near_best``: drop/add only while the descent's path collects at least 0.99 of its chain's
  best reward (only the optima that may become the chain's best are polished).
- ``every4``: drop/add only in every 4th descent of a chain (descents 0, 4, 8, ...).
- ``current``: no patch, for comparing the working tree's module against ``full`` when
  ``full`` is given by ``--full-from COMMIT`` (the module as that commit holds it).

    .venv/bin/python benchmarks/results/oplib/drop_add_driver.py --units pr264-gen3-50 ... \
        --times 5 --seeds 0 1 --variants full none tries2 near_best every4 --out FILE
    .venv/bin/python benchmarks/results/oplib/drop_add_driver.py --all --times 2 5 \
        --variants full none --out FILE
    .venv/bin/python benchmarks/results/oplib/drop_add_driver.py --report FILE ...
"""

import argparse
import collections
import contextlib
import json
import math
from pathlib import Path
import sys

import numpy as np

from interleaved import (add_unit_arguments, local_search_at, oplib_module, patched,
                         run_guided_variants)

VARIANTS = ('full', 'none', 'tries2', 'near_best', 'every4', 'current')
NEAR_BEST = 0.99
EVERY = 4


def _gated_descend(ls, gate, chain_of):
    """``ls._descend`` with the drop/add sweep only where ``gate(chain, path, problem)``."""

    def descend(path, checker):
        problem = checker.problem
        while not checker.deadline.passed():
            path = ls._fill_shortened(path, checker)
            if not gate(chain_of['chain'], path, problem):
                return path
            traded = ls._drop_add(path, checker)
            if problem.path_reward(traded) <= problem.path_reward(path) + 1e-12:
                return path
            path = traded
        return path

    return descend


def _near_best(chain, path, problem) -> bool:
    return problem.path_reward(path) >= NEAR_BEST * problem.path_reward(chain.best)


def _every(chain, path, problem) -> bool:
    return chain.descents % EVERY == 0


@contextlib.contextmanager
def variant_patches(variant, ls, solve_module, reference):
    """Patch the modules for ``variant`` and restore every patched name afterwards."""
    patches = []  # (module, name, value)
    chain_of = {}
    gate = None
    if variant == 'none':
        patches.append((ls, '_drop_add', lambda path, checker: path))
    elif variant == 'tries2':
        patches.append((ls, '_DROP_TRIES', 2))
    elif variant == 'near_best':
        gate = _near_best
    elif variant == 'every4':
        gate = _every
    elif variant not in ('full', 'current'):
        raise ValueError(f'unknown variant {variant!r}')
    if gate is not None:
        original_step = ls.SearchChain.step

        def step(self, checker, generator, weights):
            chain_of['chain'] = self
            return original_step(self, checker, generator, weights)

        patches.append((ls.SearchChain, 'step', step))
        patches.append((ls, '_descend', _gated_descend(ls, gate, chain_of)))
    if variant == 'full' and reference is not None:
        patches.append((solve_module, 'local_search', reference.local_search))
    with patched(patches):
        yield


def _geometric_mean(values) -> float:
    return math.exp(float(np.mean(np.log(np.maximum(values, 1e-12)))))


def report(files) -> str:
    """Per time limit and seed: each variant's geometric mean, worst, instances below 0.97."""
    records = [json.loads(line) for name in files for line in open(name) if line.strip()]
    variants = list(dict.fromkeys(r['variant'] for r in records))
    cell = {(r['instance'], r['seconds'], r['seed'], r['variant']): r for r in records}
    lines = ['| time | seed | variant | n | geometric mean | worst | below 0.97 | '
             'mean descents | over limit |', '|---|---|---|---|---|---|---|---|---|']
    for seconds in sorted({r['seconds'] for r in records}):
        for seed in sorted({r['seed'] for r in records}):
            # Only the instances every variant solved, so the columns compare like with like.
            names = [n for n in dict.fromkeys(r['instance'] for r in records)
                     if all((n, seconds, seed, v) in cell for v in variants)]
            if not names:
                continue
            for v in variants:
                rows = [cell[(n, seconds, seed, v)] for n in names]
                ratios = [r['ratio'] for r in rows]
                worst = min(rows, key=lambda r: r['ratio'])
                below = ', '.join(f'{r["instance"]} {r["ratio"]:.3f}'
                                  for r in sorted(rows, key=lambda r: r['ratio'])
                                  if r['ratio'] < 0.97)
                lines.append(
                    f'| {seconds:g} s | {seed} | {v} | {len(rows)} | '
                    f'{_geometric_mean(ratios):.4f} | {worst["ratio"]:.3f} '
                    f'({worst["instance"]}) | {below or "-"} | '
                    f'{np.mean([r["descents"] for r in rows]):.0f} | '
                    f'{sum(not r["within_limit"] for r in rows)} |')
    # Per time limit: the seeds' mean ratio per instance, then its geometric mean and worst.
    lines += ['', '| time | variant | seeds | geometric mean of seed-mean ratios | '
              'worst seed-mean | worst single solve |', '|---|---|---|---|---|---|']
    for seconds in sorted({r['seconds'] for r in records}):
        seeds = sorted({r['seed'] for r in records if r['seconds'] == seconds})
        names = [n for n in dict.fromkeys(r['instance'] for r in records)
                 if all((n, seconds, s, v) in cell for v in variants for s in seeds)]
        for v in variants:
            means = collections.OrderedDict(
                (n, np.mean([cell[(n, seconds, s, v)]['ratio'] for s in seeds])) for n in names)
            single = min(cell[(n, seconds, s, v)]['ratio'] for n in names for s in seeds)
            worst = min(means, key=means.get)
            lines.append(f'| {seconds:g} s | {v} | {len(seeds)} | '
                         f'{_geometric_mean(list(means.values())):.4f} | '
                         f'{means[worst]:.3f} ({worst}) | {single:.3f} |')
    over = sum(not r['within_limit'] for r in records)
    lines += ['', f'{len(records)} records, {over} routes over COST_LIMIT, meets_pf all: '
              f'{all(r["meets_pf"] for r in records)}']
    return '\n'.join(lines) + '\n'


def per_instance(files, seconds: float) -> str:
    """Return a table of every instance's ratio per (seed, variant) at ``seconds``."""
    records = [json.loads(line) for name in files for line in open(name) if line.strip()
               if json.loads(line)['seconds'] == seconds]
    columns = list(dict.fromkeys((r['seed'], r['variant']) for r in records))
    cell = {(r['instance'], r['seed'], r['variant']): r for r in records}
    names = list(dict.fromkeys(r['instance'] for r in records))
    lines = ['| instance | ' + ' | '.join(f's{s} {v}' for s, v in columns) + ' |',
             '|---|' + '---|' * len(columns)]
    for n in names:
        lines.append(f'| {n} | ' + ' | '.join(
            f'{cell[(n, s, v)]["ratio"]:.3f}' if (n, s, v) in cell else ''
            for s, v in columns) + ' |')
    return '\n'.join(lines) + '\n'


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    if '--report' in sys.argv:
        parser = argparse.ArgumentParser()
        parser.add_argument('--report', nargs='+', type=Path, required=True)
        parser.add_argument('--per-instance', type=float)
        args = parser.parse_args()
        print(report(args.report) if args.per_instance is None
              else per_instance(args.report, args.per_instance), end='')
        return 0
    oplib = oplib_module()
    import nco2_ros.search.local_search as ls
    import nco2_ros.solver.solve as solve_module

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    add_unit_arguments(parser)
    parser.add_argument('--variants', nargs='+', default=['full', 'none'], choices=VARIANTS)
    parser.add_argument('--full-from', help='commit whose local_search.py variant full runs')
    args = parser.parse_args()
    reference = local_search_at(args.full_from) if args.full_from else None
    run_guided_variants(oplib, args,
                        lambda variant: variant_patches(variant, ls, solve_module, reference))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
