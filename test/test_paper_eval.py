"""The paper-evaluation benchmark's quick mode runs end to end and resumes."""

import csv
import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_quick(out, *extra):
    env = {**os.environ, 'TQDM_DISABLE': '1'}
    return subprocess.run([sys.executable, str(REPO / 'benchmarks' / 'paper_eval.py'), '--quick',
                           '--out', str(out), *extra], capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory, tsplib_dir):
    out = tmp_path_factory.mktemp('paper_eval')
    done = run_quick(out)
    assert done.returncode == 0, done.stderr[-2000:]
    return out, done


def test_quick_mode_writes_the_table_and_the_figures(quick_run):
    out, done = quick_run
    with (out / 'table.csv').open() as handle:
        (row,) = list(csv.DictReader(handle))
    assert row['instance'] == 'berlin52' and float(row['P_f']) == 0.1
    for method in ('baseline', 'local', 'local_ils', 'nco2'):
        assert float(row[f'{method}_F_max']) <= 0.1  # these never return a path over P_f
        assert float(row[f'{method}_R']) > 10.0
    assert float(row['milp_bound']) >= float(row['milp_R']) > 10.0
    assert 'berlin52' in (out / 'table.md').read_text() and '| instance |' in done.stdout
    for figure in ('compliance.png', 'active_search.png', 'paths.png'):
        assert (out / figure).read_bytes()[:4] == b'\x89PNG'
    with (out / 'compliance.csv').open() as handle:
        assert {int(r['S']) for r in csv.DictReader(handle)} == {10, 100}


def test_units_in_parallel_are_the_serial_ones_but_for_the_clocks(quick_run, tmp_path):
    out, _ = quick_run
    done = run_quick(tmp_path, '--workers', '2')
    assert done.returncode == 0, done.stderr[-2000:]
    timed = ('/local_ils/', '/milp/', '/milp_cold/')  # MaxRuntime: they share the cores
    clocks = {'runtime', 't_model', 't_as', 't_path', 't_first', 't_best'}

    def outcomes(folder):
        lines = (folder / 'records.jsonl').read_text().splitlines()
        records = [json.loads(line) for line in lines]
        return [{k: v for k, v in r.items() if k not in clocks}
                if not any(t in r['key'] for t in timed) else r['key'] for r in records]

    assert outcomes(tmp_path) == outcomes(out)


def test_an_interrupted_run_resumes_without_redoing_finished_units(quick_run):
    out, _ = quick_run
    records = (out / 'records.jsonl').read_text().splitlines()
    kept = records[:-3]
    (out / 'records.jsonl').write_text('\n'.join(kept) + '\n')  # as if killed 3 units early
    done = run_quick(out)
    assert done.returncode == 0, done.stderr[-2000:]
    assert f'{out}: {len(kept)} finished units on record' in done.stdout
    again = (out / 'records.jsonl').read_text().splitlines()
    assert again[:len(kept)] == kept and len(again) == len(records)
    assert {json.loads(line)['key'] for line in again} == {json.loads(r)['key'] for r in records}
