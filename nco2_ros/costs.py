"""
Stochastic edge-cost models.

A cost model turns deterministic edge lengths ``d_ij`` into random travel
costs.  The planner only needs to *draw samples* (the SAA check of
Algorithm 1 and the Monte Carlo risk estimate work with samples alone); a
model that can also give the exact exceedance probability of a path cost
lets the planner report the failure probability exactly.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg
import torch


class CostModel(abc.ABC):
    """Distribution of the cost of traversing an edge of length ``d``."""

    @abc.abstractmethod
    def sample(
        self, distances: torch.Tensor, num_samples: int, generator: torch.Generator
    ) -> torch.Tensor:
        """Draw ``num_samples`` i.i.d. costs per edge: ``[*] -> [*, num_samples]``."""

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float | None:
        """
        Return ``Pr[C(path) > B]`` exactly, or None when the model has no closed form.

        ``path_distances`` are the lengths of the path's edges; ``budgets`` are
        equally likely budget values (one value for a deterministic budget).
        """
        return None


@dataclass(frozen=True)
class ShiftedExponentialCost(CostModel):
    """
    The paper's cost model ``c_ij = kappa * d_ij + Exp(rate = 1 / ((1 - kappa) * d_ij))``.

    The mean cost equals ``d_ij``; ``kappa`` is the deterministic share.
    """

    kappa: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kappa) and 0.0 <= self.kappa < 1.0):
            raise ValueError(f'kappa must be in [0, 1), got {self.kappa!r}')

    def sample(
        self, distances: torch.Tensor, num_samples: int, generator: torch.Generator
    ) -> torch.Tensor:
        uniform = torch.rand(
            (*distances.shape, num_samples), generator=generator, dtype=distances.dtype,
            device=distances.device,
        )
        # Inverse CDF, -log(1 - U) ~ Exp(1): 4x faster than Tensor.exponential_ on CPU.
        unit = uniform.neg_().log1p_().neg_()
        # Exp(rate = 1 / ((1 - kappa) d)) == (1 - kappa) d * Exp(1); zero-length edges cost 0.
        return distances.unsqueeze(-1) * (self.kappa + (1.0 - self.kappa) * unit)

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float:
        distances = np.asarray(path_distances, dtype=np.float64)
        shift = self.kappa * distances.sum()
        means = (1.0 - self.kappa) * distances[distances > 0.0]
        slack = np.asarray(budgets, dtype=np.float64).ravel() - shift
        return float(np.mean(hypoexponential_tail(means, slack)))


# Budget values per batched matrix exponential: bounds memory at U * m * m doubles.
_TAIL_CHUNK = 32


def hypoexponential_tail(means: np.ndarray, t: np.ndarray) -> np.ndarray:
    """
    ``Pr[X_1 + ... + X_m > t]`` for independent ``X_i ~ Exp(mean = means[i])``.

    The sum is a phase-type distribution with a bidiagonal sub-generator
    ``T``; its tail is ``alpha @ expm(T t) @ 1``.  The matrix exponential stays
    accurate when rates repeat or nearly repeat, where the textbook
    closed form (a sum with ``1 / (rate_i - rate_j)`` factors) cancels badly.
    SciPy's single-threaded ``expm`` is used because torch's multi-threaded one
    is slower on such small matrices, by orders of magnitude on a loaded CPU.
    """
    means = np.asarray(means, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if means.size == 0:
        return np.where(t < 0.0, 1.0, 0.0)
    tail = np.ones_like(t)
    positive = t > 0.0
    if not positive.any():
        return tail
    values, inverse = np.unique(t[positive], return_inverse=True)
    rates = 1.0 / means
    sub_generator = np.diag(-rates) + np.diag(rates[:-1], k=1)  # shape: (m, m)
    alive = np.empty_like(values)
    for chunk in range(0, values.size, _TAIL_CHUNK):
        times = values[chunk:chunk + _TAIL_CHUNK]  # shape: (U,)
        # Starting in phase 1, row 0 of expm(T t) holds the phase probabilities at time t.
        phases = scipy.linalg.expm(sub_generator * times[:, None, None])[:, 0, :]  # (U, m)
        alive[chunk:chunk + _TAIL_CHUNK] = phases.sum(-1).clip(0.0, 1.0)
    tail[positive] = alive[inverse]
    return tail
