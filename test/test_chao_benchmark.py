"""benchmarks/chao.py: --instances picks the rows, --png plots them, unknown names refused."""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / 'benchmarks' / 'chao.py'
CHAO = REPO.parent / 'shared' / 'data' / 'chao'

pytestmark = pytest.mark.skipif(not CHAO.is_dir(), reason=f'{CHAO} not available')


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          env={**os.environ, 'TQDM_DISABLE': '1'}, timeout=300)


def test_chosen_instances_are_run_and_plotted_against_time(tmp_path):
    png = tmp_path / 'curve.png'
    done = _run('--method', 'joint', '--seconds-per-robot', '1', '--instances', 'p4.2.a',
                '--out', str(tmp_path), '--png', str(png))
    assert done.returncode == 0, done.stderr[-2000:]
    records = [json.loads(line) for line in (tmp_path / 'records.jsonl').read_text().splitlines()]
    assert [(r['instance'], r['method']) for r in records] == [('p4.2.a', 'joint')]
    assert not records[0]['violations']
    assert png.stat().st_size > 0 and png.read_bytes()[:4] == b'\x89PNG'


def test_unknown_instances_are_refused(tmp_path):
    done = _run('--instances', 'p4.2.a', 'p9.9.z', '--out', str(tmp_path))
    assert done.returncode == 2 and 'no such instances' in done.stderr and 'p9.9.z' in done.stderr
    assert not (tmp_path / 'records.jsonl').exists()
