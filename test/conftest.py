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


@pytest.fixture
def graph(tmp_path):
    """Give a test an isolated ROS graph with a spinning tester node (``ros_helpers.Graph``)."""
    from ros_helpers import Graph  # rclpy only for the tests that use a graph

    graph = Graph(tmp_path / 'log')
    yield graph
    graph.close()
