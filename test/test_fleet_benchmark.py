"""benchmarks/fleet.py: its rows are chosen by --families and --robots, bad choices refused."""

import os
from pathlib import Path
import subprocess
import sys

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / 'benchmarks' / 'fleet.py'


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          env={**os.environ, 'TQDM_DISABLE': '1'}, timeout=300)


def test_one_family_and_one_fleet_size_give_one_row():
    done = _run('--families', 'one depot', '--robots', '2', '--instances', '1',
                '--seconds', '0.05')
    assert done.returncode == 0, done.stderr[-2000:]
    rows = [line for line in done.stdout.splitlines() if line.startswith('| one depot | 2 |')]
    assert len(rows) == 1
    assert not any(line.startswith(('| distinct', '| berlin52')) for line in
                   done.stdout.splitlines())
    assert 'solo sum is >= 1.05 x sequential' in done.stdout and 'of 1' in done.stdout


def test_unknown_families_and_fleets_of_one_are_refused():
    for args, message in ((('--families', 'distinct,bogus'), 'unknown families: bogus'),
                          (('--robots', '1'), 'at least 2 robots'),
                          (('--robots', 'two'), 'takes integers')):
        done = _run(*args)
        assert done.returncode == 2 and message in done.stderr, done.stderr[-2000:]
