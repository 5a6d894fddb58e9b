import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # test helpers (reference.py)

REPO = Path(__file__).resolve().parents[1]
TSPLIB = REPO.parent / 'shared' / 'data' / 'tsplib'


@pytest.fixture(scope='session')
def tsplib_dir() -> Path:
    if not TSPLIB.is_dir():
        pytest.skip(f'{TSPLIB} not available')
    return TSPLIB
