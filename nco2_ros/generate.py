"""Random SOPCC instances from the paper's training distribution."""

from __future__ import annotations

import numpy as np

from nco2_ros.costs import CostModel
from nco2_ros.problem import Problem

BUDGET_RANGE = (1.5, 3.0)
FAILURE_LEVELS = tuple(round(0.01 * level, 2) for level in range(1, 16))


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
) -> Problem:
    """
    One instance: points and rewards uniform in [0, 1], start and goal uniform (may coincide).

    Unless given, the budget is drawn from ``U[1.5, 3]`` and ``p_f`` from
    ``{0.01, 0.02, ..., 0.15}``.
    """
    rng = as_rng(seed)
    coordinates = rng.random((num_vertices, 2))
    rewards = rng.random(num_vertices)
    start, goal = (int(v) for v in rng.integers(0, num_vertices, size=2))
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
) -> list[Problem]:
    """``count`` independent instances from one generator (reproducible from the seed)."""
    rng = as_rng(seed)
    return [random_problem(num_vertices, rng, budget, p_f, cost_model) for _ in range(count)]
