"""
Interleave local-search variants solve by solve in one process (cluster_restarts.md).

``before`` is ``nco2_ros/search/local_search.py`` as commit ``BEFORE`` holds it (the
search before the bold cluster restarts), ``after`` the working tree; further variants
set the working tree's module constants, e.g. ``--set c60:CLUSTER_MAX=60``.  Each
solve is ``benchmarks/oplib.py``'s ``run()``.
"""

import argparse
import collections
import json

from interleaved import (add_unit_arguments, chosen_units, local_search_at, oplib_module,
                         run_interleaved)

BEFORE = 'b2c5a84'


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    oplib = oplib_module()
    import torch

    from nco2_ros import SolveParams
    import nco2_ros.search.local_search as ls
    import nco2_ros.solver.solve as solve_module

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    add_unit_arguments(parser)
    parser.add_argument('--variants', nargs='+', default=['before', 'after'])
    parser.add_argument('--set', nargs='*', default=[], help='VARIANT:CONSTANT=python literal')
    args = parser.parse_args()
    before = local_search_at(BEFORE)
    variants = collections.defaultdict(dict, after={})
    for item in args.set:
        name, assignment = item.split(':', 1)
        constant, value = assignment.split('=', 1)
        variants[name][constant] = json.loads(value)
    defaults = {constant: getattr(ls, constant)
                for changes in variants.values() for constant in changes}

    def solve(variant, unit):
        for constant, value in defaults.items():
            setattr(ls, constant, value)
        for constant, value in variants[variant].items():
            setattr(ls, constant, value)
        solve_module.local_search = (before.local_search if variant == 'before'
                                     else ls.local_search)
        generation, path, solution, seconds, seed = unit
        return oplib.run((generation, path, solution, seconds, 'guided', seed))

    torch.set_num_threads(1)
    oplib.warm_up(SolveParams(method='guided'))
    run_interleaved(oplib, chosen_units(oplib, args), args, args.variants, solve)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
