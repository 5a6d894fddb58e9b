"""
Crossover restarts with and without, interleaved (crossover.md).

Every variant runs in this one process on the same unit (instance, time limit, seed) before
the next unit starts, so load hits all alike.  Variants monkeypatch names of
``nco2_ros.search.local_search`` and the originals are put back before the next solve; each
solve is ``benchmarks/oplib.py``'s ``run()`` (method guided, one thread, warmed up).

Variants:

- ``none``: ``CROSSOVER = 0`` (no crossover restarts: the search before them).
- ``crossover``: the search as the module has it.
- ``half``: ``CROSSOVER = 0.5``.

    PYTHONPATH=benchmarks/results/oplib .venv/bin/python \
        benchmarks/results/oplib/crossover_driver.py --units pr264-gen3-50 ... --times 5 \
        --seeds 0 1 2 --variants none crossover --out FILE
    .venv/bin/python benchmarks/results/oplib/drop_add_driver.py --report FILE
"""

import argparse

from interleaved import add_unit_arguments, oplib_module, patched, run_guided_variants

VARIANTS = ('none', 'crossover', 'half')


def variant_patches(variant, ls):
    """Return the ``(module, name, value)`` patches of ``variant``."""
    return {'none': [(ls, 'CROSSOVER', 0.0)], 'crossover': [],
            'half': [(ls, 'CROSSOVER', 0.5)]}[variant]


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    oplib = oplib_module()
    import nco2_ros.search.local_search as ls

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    add_unit_arguments(parser)
    parser.add_argument('--variants', nargs='+', default=['none', 'crossover'],
                        choices=VARIANTS)
    args = parser.parse_args()
    run_guided_variants(oplib, args, lambda variant: patched(variant_patches(variant, ls)))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
