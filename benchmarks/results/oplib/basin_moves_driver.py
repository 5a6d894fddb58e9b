"""
Equal-reward swaps and sampled rebuilds, with and without each, interleaved (basin_moves.md).

Every variant runs in this one process on the same unit (instance, time limit, seed) before
the next unit starts, so load hits all alike.  Variants monkeypatch names of
``nco2_ros.search.local_search`` and the originals are put back before the next solve; each
solve is ``benchmarks/oplib.py``'s ``run()`` (method guided, one thread, warmed up).

Variants:

- ``before``: ``local_search.py`` as ``--before COMMIT`` holds it (neither move).
- ``both``: the search as the module has it.
- ``swap``: ``SAMPLED_REBUILD = 0`` (equal-reward swaps, no sampled rebuilds).
- ``rebuild``: ``exchanged`` returns its path (sampled rebuilds, no swaps).

    .venv/bin/python benchmarks/results/oplib/basin_moves_driver.py --units pr136-gen1-50 \
        ... --times 5 --seeds 0 1 --variants before both swap rebuild --before COMMIT \
        --out FILE
    .venv/bin/python benchmarks/results/oplib/drop_add_driver.py --report FILE ...
"""

import argparse

from interleaved import (add_unit_arguments, local_search_at, oplib_module, patched,
                         run_guided_variants)

VARIANTS = ('before', 'both', 'swap', 'rebuild')


def variant_patches(variant, ls, solve_module, reference):
    """Return the ``(module, name, value)`` patches of ``variant``."""
    return {
        'before': [(solve_module, 'local_search', getattr(reference, 'local_search', None))],
        'both': [],
        'swap': [(ls, 'SAMPLED_REBUILD', 0.0)],
        'rebuild': [(ls, 'exchanged', lambda path, checker: path)],
    }[variant]


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    oplib = oplib_module()
    import nco2_ros.search.local_search as ls
    import nco2_ros.solver.solve as solve_module

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    add_unit_arguments(parser)
    parser.add_argument('--variants', nargs='+', default=['before', 'both'], choices=VARIANTS)
    parser.add_argument('--before', help='commit whose local_search.py variant before runs')
    args = parser.parse_args()
    if 'before' in args.variants and not args.before:
        parser.error('variant before needs --before COMMIT')
    reference = local_search_at(args.before) if args.before else None
    run_guided_variants(oplib, args, lambda variant: patched(
        variant_patches(variant, ls, solve_module, reference)))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
