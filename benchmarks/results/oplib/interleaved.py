"""
What the OPLib variant drivers share: the units, an older search, and the interleaved run.

Every variant runs on a unit (instance, time limit, seed) before the next unit starts, in
one process, so that load hits all variants alike.  Each solve is ``benchmarks/oplib.py``'s
``run()``.
"""

import contextlib
import importlib.util
import json
from pathlib import Path
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[3]


def add_unit_arguments(parser, all_units: bool = True) -> None:
    """Add ``--units`` (and ``--all``), ``--times``, ``--seeds`` and ``--out`` to ``parser``."""
    parser.add_argument('--units', nargs='+', required=not all_units,
                        help='instance stems, e.g. pr264-gen3-50')
    if all_units:
        parser.add_argument('--all', action='store_true', help='all of gen1-3 up to 400 sites')
    parser.add_argument('--times', type=float, nargs='+', default=[5.0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[0])
    parser.add_argument('--out', type=Path, required=True)


def oplib_module():
    """Return ``benchmarks/oplib.py`` as a module."""
    sys.path.insert(0, str(REPO / 'benchmarks'))
    import oplib
    return oplib


def chosen_units(oplib, args) -> list:
    """Return the ``(generation, path, solution)`` units ``args`` names (SystemExit: unknown)."""
    chosen = oplib.instances([1, 2, 3], 400)
    if getattr(args, 'all', False):
        return chosen
    chosen = [unit for unit in chosen if unit[1].stem in args.units]
    missing = set(args.units) - {unit[1].stem for unit in chosen}
    if missing:
        raise SystemExit(f'unknown units: {sorted(missing)}')
    return chosen


def run_interleaved(oplib, chosen, args, variants, solve) -> None:
    """
    Append one record per unit and variant to ``args.out``, every variant on a unit in turn.

    ``solve(variant, unit)`` returns ``oplib.run``'s record for ``unit`` = ``(generation,
    path, solution, seconds, seed)`` under ``variant``.
    """
    with open(args.out, 'a') as file:
        for generation, path, solution in chosen:
            for seconds in args.times:
                for seed in args.seeds:
                    cells = []
                    for variant in variants:
                        record = solve(variant, (generation, path, solution, seconds, seed))
                        record['variant'] = variant
                        file.write(json.dumps(record) + '\n')
                        file.flush()
                        cells.append(f'{variant}={record["ratio"]:.3f}')
                    print(path.stem, f'{seconds:g}', seed, ' '.join(cells),
                          time.strftime('%H:%M:%S'), flush=True)


def local_search_at(commit: str):
    """Return ``nco2_ros/search/local_search.py`` as ``commit`` holds it, as a module."""
    source = subprocess.run(['git', 'show', f'{commit}:nco2_ros/search/local_search.py'],
                            cwd=REPO, capture_output=True, text=True, check=True).stdout
    name = f'local_search_{commit}'
    path = Path(tempfile.mkdtemp()) / f'{name}.py'
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def patched(patches):
    """Set each ``(module, name, value)`` of ``patches``; put the originals back afterwards."""
    saved = [(module, name, getattr(module, name)) for module, name, _ in patches]
    try:
        for module, name, value in patches:
            setattr(module, name, value)
        yield
    finally:
        for module, name, value in saved:
            setattr(module, name, value)


def run_guided_variants(oplib, args, patches) -> None:
    """
    Run ``guided`` on every unit of ``args`` under every variant, interleaved.

    ``patches(variant)`` is a context manager around each solve (one torch thread,
    after ``oplib.warm_up``); records go to ``args.out`` (:func:`run_interleaved`).
    """
    import torch

    from nco2_ros import SolveParams

    def solve(variant, unit):
        generation, path, solution, seconds, seed = unit
        with patches(variant):
            return oplib.run((generation, path, solution, seconds, 'guided', seed))

    torch.set_num_threads(1)
    oplib.warm_up(SolveParams(method='guided'))
    run_interleaved(oplib, chosen_units(oplib, args), args, args.variants, solve)
