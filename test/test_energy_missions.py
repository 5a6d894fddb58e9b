"""The energy missions benchmark: a calibrated robot starts from its own earlier mission."""

import json
import subprocess
import sys

from ros_helpers import REPO


def test_a_calibrated_variant_writes_and_uses_the_earlier_missions_file(tmp_path):
    completed = subprocess.run(
        [sys.executable, 'benchmarks/energy_missions.py', '--missions', '2', '--workers', '1',
         '--cases', 'random20_pf0.1', '--truths', 'config,prior', '--variants',
         'learn,learn-cal', '--method', 'baseline', '--seed', '7', '--out', str(tmp_path)],
        cwd=REPO, capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr
    files = list(tmp_path.glob('calibration_*.json'))
    assert [f.name for f in files] == ['calibration_random20_pf0.1_config_baseline_6.json']
    assert json.loads(files[0].read_text())['observations'] > 0  # legs of mission 0, seed 6
    rows = [json.loads(line) for line in (tmp_path / 'records.jsonl').read_text().splitlines()]
    # A robot drawn per mission has no earlier mission of its own: that row is left out.
    assert sorted((r['truth'], r['variant']) for r in rows) == [
        ('config', 'learn'), ('config', 'learn-cal'), ('prior', 'learn')]
    assert all(r['missions'] == 2 for r in rows)
    assert [r['calibration_file'] for r in rows if r['variant'] == 'learn-cal'] == [str(files[0])]
    assert all(r['calibration_file'] == '' for r in rows if r['variant'] == 'learn')
