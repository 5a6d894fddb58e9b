"""
Random SOPCC instances: the paper's training distribution and field-like layouts.

Families (all in the unit square, rewards uniform in [0, 1], budget and P_f drawn
as in the paper unless given):

- ``uniform``: the paper's: points uniform, start and goal uniform (may coincide);
- ``clustered``: sites in 2-8 Gaussian patches of random size (sd 0.02-0.1),
  as sample sites gather in a field;
- ``rows``: sites along 3-8 parallel alleys (as in an orchard or a vineyard),
  start and goal on the headland at the bottom;
- ``mixed``: one of the three above per instance.
"""

from __future__ import annotations

import numpy as np

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import Problem

BUDGET_RANGE = (1.5, 3.0)
FAILURE_LEVELS = tuple(round(0.01 * level, 2) for level in range(1, 16))
FAMILIES = ('uniform', 'clustered', 'rows', 'mixed')


def as_rng(seed: int | np.random.Generator) -> np.random.Generator:
    """Accept a seed or an already-seeded generator; never touch global state."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def random_problem(
    num_vertices: int,
    seed: int | np.random.Generator,
    budget: float | None = None,
    p_f: float | None = None,
    cost_model: CostModel | None = None,
    family: str = 'uniform',
) -> Problem:
    """
    One instance of ``family`` (module docstring; default the paper's ``uniform``).

    Unless given, the budget is drawn from ``U[1.5, 3]`` and ``p_f`` from
    ``{0.01, 0.02, ..., 0.15}``.
    """
    if family not in FAMILIES:
        raise ValueError(f'family must be one of {", ".join(FAMILIES)}, got {family!r}')
    rng = as_rng(seed)
    if family == 'mixed':
        family = str(rng.choice(FAMILIES[:3]))
    if family == 'uniform':
        coordinates = rng.random((num_vertices, 2))
        rewards = rng.random(num_vertices)
        start, goal = (int(v) for v in rng.integers(0, num_vertices, size=2))
    else:
        layout = _clustered if family == 'clustered' else rows_layout
        coordinates, start, goal = layout(num_vertices, rng)
        rewards = rng.random(num_vertices)
        rewards[[start, goal]] = 0.0
    drawn_budget = rng.uniform(*BUDGET_RANGE)
    drawn_p_f = float(rng.choice(FAILURE_LEVELS))
    return Problem.from_coordinates(
        coordinates,
        rewards,
        start=start,
        goal=goal,
        budget=drawn_budget if budget is None else budget,
        p_f=drawn_p_f if p_f is None else p_f,
        cost_model=cost_model,
    )


def random_problems(
    count: int,
    num_vertices: int,
    seed: int | np.random.Generator,
    budget: float | None = None,
    p_f: float | None = None,
    cost_model: CostModel | None = None,
    family: str = 'uniform',
) -> list[Problem]:
    """``count`` independent instances from one generator (reproducible from the seed)."""
    rng = as_rng(seed)
    return [random_problem(num_vertices, rng, budget, p_f, cost_model, family)
            for _ in range(count)]


def _clustered(n: int, rng: np.random.Generator) -> tuple[np.ndarray, int, int]:
    """Sites in Gaussian patches; start and goal anywhere (vertices 0 and n - 1)."""
    patches = int(rng.integers(2, 9))
    centres = rng.uniform(0.1, 0.9, size=(patches, 2))
    spread = rng.uniform(0.02, 0.1, size=patches)
    member = rng.integers(0, patches, size=n)
    points = np.clip(centres[member] + rng.normal(size=(n, 2)) * spread[member, None], 0, 1)
    points[[0, n - 1]] = rng.random((2, 2))
    return points, 0, n - 1


def rows_layout(n: int, rng: np.random.Generator) -> tuple[np.ndarray, int, int]:
    """Sites along parallel alleys (x fixed per alley, y in the rows); ends on the headland."""
    alleys = int(rng.integers(3, 9))
    x = (rng.integers(0, alleys, size=n) + 0.5) / alleys + rng.normal(0.0, 0.005, size=n)
    y = rng.uniform(0.1, 0.9, size=n)
    points = np.clip(np.stack([x, y], 1), 0, 1)
    points[[0, n - 1]] = np.stack([rng.random(2), rng.uniform(0.0, 0.05, 2)], 1)
    return points, 0, n - 1
