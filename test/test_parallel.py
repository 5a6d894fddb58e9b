"""Independent cases in parallel: a serial run's results, in its order, locally and on Ray."""

import argparse
import os
from pathlib import Path
import subprocess
import sys

import pytest

from nco2_ros.mission.parallel import (add_arguments, append_record, check, map_cases, parse_args,
                                       read_records)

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


def test_a_command_refuses_bad_workers_and_a_missing_ray_as_usage_errors(monkeypatch, capsys):
    parser = argparse.ArgumentParser(prog='bench')
    add_arguments(parser)
    assert parse_args(parser, ['--workers', '2']).workers == 2
    monkeypatch.setitem(sys.modules, 'ray', None)
    for argv, message in ((['--workers', '0'], 'workers must be >= 1'),
                          (['--ray', 'local'], 'needs Ray')):
        with pytest.raises(SystemExit) as exited:
            parse_args(parser, argv)
        assert exited.value.code == 2 and message in capsys.readouterr().err


def test_a_resumable_run_reads_back_every_row_it_appended(tmp_path):
    records = tmp_path / 'records.jsonl'
    assert read_records(records, lambda row: row['case']) == {}
    rows = [{'case': 'a', 'reward': 1.5}, {'case': 'b', 'reward': 2.0}]
    for row in rows:
        append_record(records, row)
    assert read_records(records, lambda row: row['case']) == {'a': rows[0], 'b': rows[1]}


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
