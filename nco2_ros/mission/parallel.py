"""
Independent cases in parallel: local processes, or a Ray cluster when asked.

A case (an instance, a method, a seed, a mission) carries everything its result
depends on, so ``map_cases`` returns what a serial run returns, in the same
order, however many workers compute it -- except where a case stops on a clock
(``MaxRuntime``): such a case gets the CPU its worker gets beside the others,
and the search it does within its time differs from a serial run's.

``parse_args`` takes a command's ``--workers`` / ``--ray`` (``add_arguments``);
``read_records`` / ``append_record`` keep a long run's finished rows, so a rerun
skips them.

Ray is an optional extra (``requirements-bench.txt``), imported only when a
Ray address is given.  The cluster's nodes need nco2_ros and its requirements
installed, as here.
"""

from __future__ import annotations

import argparse
import atexit
import concurrent.futures
import functools
import importlib.util
import json
import multiprocessing
import os
from pathlib import Path
import sys
from typing import Any, Callable, Hashable, Iterable, Iterator, Sequence

RAY_MISSING = ('--ray needs Ray, an optional extra: .venv/bin/pip install -r '
               'requirements-bench.txt')


def add_arguments(parser: argparse.ArgumentParser, timed: str = '') -> None:
    """
    Add ``--workers`` and ``--ray`` to a command's parser.

    ``timed`` names the command's cases that stop on a clock, whose results a
    parallel run does not repeat.
    """
    same = (f'same results as one, except {timed}: they share the cores' if timed
            else 'same results as one')
    parser.add_argument('--workers', type=int, default=1,
                        help=f'processes running independent cases in parallel ({same}); '
                             'with --ray local: the local Ray instance\'s CPUs')
    parser.add_argument('--ray', metavar='ADDRESS',
                        help='run the cases on a Ray cluster: "auto" (the running one), '
                             '"local" (start one here), or an address such as '
                             'ray://HOST:10001 (pip install -r requirements-bench.txt)')


def check(workers: int, ray_address: str | None = None) -> None:
    """Raise ValueError for a worker count below one, ImportError when Ray is asked but missing."""
    if workers < 1:
        raise ValueError(f'workers must be >= 1, got {workers}')
    if ray_address is not None:
        _ray()


def parse_args(parser: argparse.ArgumentParser,
               argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Parse a command's arguments (``add_arguments``'s too); bad ones exit via the parser."""
    args = parser.parse_args(argv)
    try:
        check(args.workers, args.ray)
    except (ImportError, ValueError) as error:
        parser.error(str(error))
    return args


def read_records(path: Path, key: Callable[[dict], Hashable]) -> dict[Hashable, dict]:
    """Return a resumable run's finished rows (JSON lines at ``path``) by ``key(row)``."""
    if not path.exists():
        return {}
    rows = (json.loads(line) for line in path.read_text().splitlines())
    return {key(row): row for row in rows}


def append_record(path: Path, row: dict) -> None:
    """Append a finished row at once, so that an interrupted run keeps it."""
    with open(path, 'a') as handle:
        handle.write(json.dumps(row) + '\n')


def map_cases(fn: Callable[[Any], Any], cases: Iterable[Any], workers: int = 1,
              ray_address: str | None = None) -> Iterator[Any]:
    """
    Return an iterator over ``fn(case)`` for every case, in the order of ``cases``.

    ``workers`` 1 and no ``ray_address``: here, one case after the other, as
    the iterator is consumed.  ``workers`` > 1: in this process's pool of that
    many processes (spawned, one torch thread each), kept for later calls.
    ``ray_address``: as Ray tasks of one CPU each (``local`` starts a local
    instance of ``workers`` CPUs, or of all cores with ``workers`` 1).  ``fn``
    and the cases must pickle; in parallel, every case is submitted before
    this returns.
    """
    check(workers, ray_address)
    cases = list(cases)
    if ray_address is not None:
        return _ray_map(fn, cases, workers, ray_address)
    if workers == 1:
        return map(fn, cases)
    return _pool(workers).map(fn, cases, chunksize=_chunk_size(len(cases), workers))


def _chunk_size(count: int, slots: int) -> int:
    # A call to a worker costs about half a millisecond (pickling the case's problem,
    # two pipe trips) and some cases take a few; chunks of up to 8 amortize it while
    # keeping the last chunk, which one worker runs while the others idle, short.
    return max(1, min(8, count // (16 * slots)))


@functools.lru_cache(maxsize=1)
def _pool(workers: int) -> concurrent.futures.ProcessPoolExecutor:
    """
    Return this process's pool of ``workers`` processes, kept for later calls.

    Starting a worker (spawn, imports, numba's kernels, the model) costs seconds:
    a benchmark of many rows pays it once, not per row.
    """
    context = multiprocessing.get_context('spawn')  # torch and numba dislike fork
    pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context,
                                                  initializer=_one_thread)
    # Shut down before the interpreter tears its modules down (else its manager thread
    # complains at exit: "'NoneType' object has no attribute 'util'").
    atexit.register(pool.shutdown)
    return pool


def _one_thread() -> None:
    """Let each worker use one core: several torch threads each would stall one another."""
    import torch  # here, not at the top: the command-line parsers import this module

    torch.set_num_threads(1)


def _ray():
    try:
        import ray
    except ImportError:
        raise ImportError(RAY_MISSING) from None
    return ray


def _ray_map(fn, cases: Sequence[Any], workers: int, address: str) -> Iterator[Any]:
    ray = _ray()
    if not ray.is_initialized():
        if address == 'local':
            ray.init(num_cpus=workers if workers > 1 else os.cpu_count(),
                     include_dashboard=False)
        else:
            ray.init(address=address)
    slots = max(1, int(ray.cluster_resources().get('CPU', 1)))
    size = _chunk_size(len(cases), slots)
    task = ray.remote(num_cpus=1)(_run_chunk)
    if getattr(fn, '__module__', None) == '__main__':
        fn = _ScriptFunction(fn)
    shared = ray.put(fn)  # once, not once per chunk
    chunks = [task.remote(shared, cases[i:i + size]) for i in range(0, len(cases), size)]

    def results() -> Iterator[Any]:
        for chunk in chunks:
            yield from ray.get(chunk)

    return results()


class _ScriptFunction:
    """
    A function of the script run as ``__main__``, by file and name.

    Pickled by value, as Ray would, a function loses its module: the caches its
    script keeps per process (a model, a warm-up) would be new in every task, and
    an ``lru_cache`` does not pickle at all.  A Ray worker imports the script
    instead, once, as the spawned processes of the local pool do.
    """

    def __init__(self, fn):
        self.path = os.path.abspath(sys.modules['__main__'].__file__)
        self.name = fn.__qualname__

    def __call__(self, case):
        return getattr(_script(self.path), self.name)(case)


@functools.lru_cache(maxsize=None)
def _script(path: str):
    """Import a script as a module, once per process (its main block does not run)."""
    name = '_nco2_script_' + os.path.splitext(os.path.basename(path))[0]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # what its dataclasses and pickled functions look up
    spec.loader.exec_module(module)
    return module


def _run_chunk(fn, chunk: Sequence[Any]) -> list[Any]:
    _one_thread()  # Ray's OMP_NUM_THREADS=1 is a default a cluster may change
    return [fn(case) for case in chunk]
