"""
Interleave local-search variants solve by solve in one process (cluster_restarts.md).

``before`` is ``nco2_ros/search/local_search.py`` as commit ``BEFORE`` holds it (the
search before the bold cluster restarts), ``after`` the working tree; further variants
set the working tree's module constants, e.g. ``--set c60:CLUSTER_MAX=60``.  Each
solve is ``benchmarks/oplib.py``'s ``run()``.
"""

import argparse
import collections
import importlib.util
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[3]
BEFORE = 'b2c5a84'


def load_before(ls):
    """Return ``BEFORE``'s local-search module, loaded beside the working tree's ``ls``."""
    source = subprocess.run(['git', 'show', f'{BEFORE}:nco2_ros/search/local_search.py'],
                            cwd=REPO, capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / 'ls_before.py'
    path.write_text(source)
    spec = importlib.util.spec_from_file_location('ls_before', path)
    module = importlib.util.module_from_spec(spec)
    sys.modules['ls_before'] = module
    spec.loader.exec_module(module)
    return module


def main() -> int:
    """Run every chosen unit under every variant, appending records to ``--out``."""
    sys.path.insert(0, str(REPO / 'benchmarks'))
    import oplib
    import torch

    from nco2_ros import SolveParams
    import nco2_ros.search.local_search as ls
    import nco2_ros.solver.solve as solve_module

    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--units', nargs='+', help='instance stems, e.g. pr264-gen3-50')
    parser.add_argument('--all', action='store_true', help='all of gen1-3 up to 400 sites')
    parser.add_argument('--times', type=float, nargs='+', default=[5.0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[0])
    parser.add_argument('--variants', nargs='+', default=['before', 'after'])
    parser.add_argument('--set', nargs='*', default=[], help='VARIANT:CONSTANT=python literal')
    parser.add_argument('--out', type=Path, required=True)
    args = parser.parse_args()
    before = load_before(ls)
    variants = collections.defaultdict(dict, after={})
    for item in args.set:
        name, assignment = item.split(':', 1)
        constant, value = assignment.split('=', 1)
        variants[name][constant] = json.loads(value)
    defaults = {constant: getattr(ls, constant)
                for changes in variants.values() for constant in changes}
    chosen = oplib.instances([1, 2, 3], 400)
    if not args.all:
        chosen = [unit for unit in chosen if unit[1].stem in args.units]
    torch.set_num_threads(1)
    oplib.warm_up(SolveParams(method='guided'))
    with open(args.out, 'a') as file:
        for generation, path, solution in chosen:
            for seconds in args.times:
                for seed in args.seeds:
                    cells = []
                    for variant in args.variants:
                        for constant, value in defaults.items():
                            setattr(ls, constant, value)
                        for constant, value in variants[variant].items():
                            setattr(ls, constant, value)
                        solve_module.local_search = (before.local_search if variant == 'before'
                                                     else ls.local_search)
                        record = oplib.run((generation, path, solution, seconds, 'guided', seed))
                        record['variant'] = variant
                        file.write(json.dumps(record) + '\n')
                        file.flush()
                        cells.append(f'{variant}={record["ratio"]:.3f}')
                    print(path.stem, f'{seconds:g}', seed, ' '.join(cells),
                          time.strftime('%H:%M:%S'), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
