"""The PyVRP comparator of benchmarks/pyvrp_margin.py (an optional extra: skipped without it)."""

from pathlib import Path
import sys

import numpy as np
import pytest
import torch

from nco2_ros import Problem
from nco2_ros.instances.generate import random_problem
from nco2_ros.core.risk import failure_probability

pytest.importorskip('pyvrp')
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'benchmarks'))
import pyvrp_margin  # noqa: E402


@pytest.mark.parametrize('loop', [False, True])
def test_pyvrp_routes_keep_the_distance_limit_and_the_margin_meets_p_f(loop):
    base = random_problem(30, np.random.default_rng(1), budget=2.0, p_f=0.1)
    problem = Problem.from_coordinates(base.coordinates, base.rewards, 0, 0 if loop else 29,
                                       budget=2.0, p_f=0.1)
    path = pyvrp_margin.pyvrp_route(problem, 1.5, 0.2, 0)
    problem.check_path(path)
    assert problem.path_distances(path).sum() <= 1.5 * (1 + 1e-3)
    assert problem.path_reward(path) > problem.path_reward((problem.start, problem.goal))
    safe = pyvrp_margin.pyvrp_with_margin(problem, 0.6, 3, 0)
    problem.check_path(safe)
    assert failure_probability(problem, safe, torch.Generator()).probability <= problem.p_f
