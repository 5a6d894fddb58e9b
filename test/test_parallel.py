"""Independent cases in parallel: a serial run's results, in its order, locally and on Ray."""

import os
from pathlib import Path
import subprocess
import sys

import pytest

from nco2_ros.parallel import check, map_cases

REPO = Path(__file__).resolve().parents[1]


def test_cases_come_back_in_their_order():
    cases = list(range(-40, 0))
    assert list(map_cases(abs, cases, workers=2)) == list(map_cases(abs, cases)) == list(
        range(40, 0, -1))
    with pytest.raises(ValueError, match='workers must be >= 1'):
        map_cases(abs, cases, workers=0)


def test_ray_is_asked_for_only_when_named(monkeypatch):
    monkeypatch.setitem(sys.modules, 'ray', None)  # as where Ray is not installed
    check(2)
    with pytest.raises(ImportError, match='pip install -r requirements-bench.txt'):
        check(1, 'local')


def test_the_mission_benchmark_on_a_local_ray_instance_is_the_serial_one():
    pytest.importorskip('ray')
    script = REPO / 'benchmarks' / 'missions.py'
    env = {**os.environ, 'TQDM_DISABLE': '1'}

    def table(*extra):
        done = subprocess.run([sys.executable, str(script), '--quick', '--policies', 'default',
                               *extra], capture_output=True, text=True, env=env, timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        # ms / decision is the one column a run's own
        return [line.split('|')[:-3] + line.split('|')[-2:] for line in done.stdout.splitlines()]

    serial = table()
    assert any('**risk-budget (nco2, margin 0.1)**' in ''.join(row) for row in serial)
    assert table('--ray', 'local', '--workers', '2') == serial
