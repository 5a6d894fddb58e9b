"""Failure probability of a path and the paper's risk-aware score."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence, TYPE_CHECKING

import numpy as np

from nco2_ros.core.costs import exact_failure
from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.core.problem import Problem

if TYPE_CHECKING:
    import torch

EVALUATION_SAMPLES = 10_000  # the paper's fresh samples per edge for evaluation


@dataclass(frozen=True)
class FailureEstimate:
    """``Pr[C(P) > B]`` and how it was obtained."""

    probability: float
    method: str  # 'exact' or 'monte_carlo'
    standard_error: float  # 0 for 'exact'


def score(reward: torch.Tensor, failure: torch.Tensor, p_f: torch.Tensor | float) -> torch.Tensor:
    """Score paths with the paper's ``f_s = R * (1 - max(0, F_hat - P_f))`` (broadcasts)."""
    return reward * (1.0 - (failure - p_f).clip(min=0.0))  # tensors or arrays


def failure_monte_carlo(
    problem: Problem,
    path: Sequence[int],
    generator: Seed,
    num_samples: int = EVALUATION_SAMPLES,
) -> FailureEstimate:
    """
    Estimate the failure probability with fresh cost samples for every edge of the path.

    Each sampled path cost is compared with every budget sample, so a budget
    given as samples is averaged over, not paired with one draw.
    """
    distances = np.asarray(problem.path_distances(path), dtype=np.float64)
    total = problem.cost_model.sample(distances, num_samples,
                                      numpy_generator(generator)).sum(0)  # shape: (S,)
    sorted_total = np.sort(total)
    # For each budget b: share of sampled costs strictly above b.
    above = num_samples - np.searchsorted(sorted_total, problem.path_budget(path), side='right')
    probability = float(above.mean() / num_samples)
    stderr = float(np.sqrt(max(probability * (1.0 - probability), 0.0) / num_samples))
    return FailureEstimate(probability, 'monte_carlo', stderr)


def failure_probability(
    problem: Problem,
    path: Sequence[int],
    generator: Seed,
    num_samples: int = EVALUATION_SAMPLES,
) -> FailureEstimate:
    """Exact when the cost model has a closed form, else Monte Carlo with fresh samples."""
    exact = exact_failure(problem.cost_model, problem.path_distances(path),
                          problem.path_budget(path))
    if exact is not None:
        return FailureEstimate(float(exact), 'exact', 0.0)
    return failure_monte_carlo(problem, path, generator, num_samples)
