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
import functools
import math

from typing import TYPE_CHECKING, Union

import numba
import numpy as np
import scipy.linalg
import scipy.special

if TYPE_CHECKING:  # imported by whoever samples with torch: the search samples with numpy
    import torch

# Samples come as the distances do: a tensor drawn with a torch.Generator (the heatmap
# walk, training), an array drawn with a numpy Generator (the search, the simulator).
Lengths = Union[np.ndarray, 'torch.Tensor']
Generator = Union[np.random.Generator, 'torch.Generator']


def exact_failure(model: CostModel, path_distances, budgets) -> float | None:
    """
    Return ``model.exceedance(path_distances, budgets)``, the recent ones remembered.

    One replan asks for the same path's exact failure several times (the mission
    allowance, the repair of the followed plan, whether to keep it): on a long path
    under the learned model's mixture each costs ~10 ms.
    """
    legs = np.ascontiguousarray(path_distances, dtype=np.float64)
    spare = np.ascontiguousarray(budgets, dtype=np.float64)
    try:
        return _remembered(model, legs.tobytes(), spare.tobytes(), spare.shape)
    except TypeError:  # a model that cannot be hashed
        return model.exceedance(legs, spare)


@functools.lru_cache(maxsize=256)
def _remembered(model: CostModel, legs: bytes, budgets: bytes, shape: tuple) -> float | None:
    return model.exceedance(np.frombuffer(legs), np.frombuffer(budgets).reshape(shape))


class CostModel(abc.ABC):
    """Distribution of the cost of traversing an edge of length ``d``."""

    @abc.abstractmethod
    def sample(self, distances: Lengths, num_samples: int, generator: Generator) -> Lengths:
        """
        Draw ``num_samples`` i.i.d. costs per edge: ``[*] -> [*, num_samples]``.

        A tensor with a ``torch.Generator``, an array with a numpy ``Generator``;
        the samples are of the distances' kind (a tensor keeps their dtype and device).
        """

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float | None:
        """
        Return ``Pr[C(path) > B]`` exactly, or None when the model has no closed form.

        ``path_distances`` are the lengths of the path's edges; ``budgets`` are
        equally likely budget values (one value for a deterministic budget).
        """
        return None

    def sample_groups(self, num_samples: int) -> np.ndarray | None:
        """
        Return a group label per sample index, or None when samples are i.i.d. per edge.

        Sample ``s`` of one edge and sample ``s`` of another are one draw of the
        path's shared randomness when the model has some (a mixture's scale):
        whoever re-pairs the samples of different edges (the walk's shifts) must
        keep each pairing inside one group.  Shape (num_samples,).
        """
        return None

    def moments(self, distances: np.ndarray) -> tuple[np.ndarray, ...] | None:
        """
        Per-edge ``(shift, mean, variance)`` of the cost, or None without a closed form.

        ``shift`` is a lower bound of the cost (0 when unknown); the least-risk
        search ranks paths with these (see ``nco2_ros.search.safest``).
        """
        return None


def _unit_exponentials(distances: Lengths, num_samples: int, generator: Generator) -> Lengths:
    """Draw Exp(1) samples shaped ``[*distances.shape, num_samples]``."""
    if isinstance(generator, np.random.Generator):
        return generator.standard_exponential((*np.shape(distances), num_samples))
    import torch
    uniform = torch.rand((*distances.shape, num_samples), generator=generator,
                         dtype=distances.dtype, device=distances.device)
    # Inverse CDF, -log(1 - U) ~ Exp(1): 4x faster than Tensor.exponential_ on CPU.
    return uniform.neg_().log1p_().neg_()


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

    def sample(self, distances: Lengths, num_samples: int, generator: Generator) -> Lengths:
        unit = _unit_exponentials(distances, num_samples, generator)
        # Exp(rate = 1 / ((1 - kappa) d)) == (1 - kappa) d * Exp(1); zero-length edges cost 0.
        return distances[..., None] * (self.kappa + (1.0 - self.kappa) * unit)

    def moments(self, distances: np.ndarray) -> tuple[np.ndarray, ...]:
        distances = np.asarray(distances, dtype=np.float64)
        return self.kappa * distances, distances, ((1.0 - self.kappa) * distances) ** 2

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float:
        distances = np.asarray(path_distances, dtype=np.float64)
        shift = self.kappa * distances.sum()
        means = (1.0 - self.kappa) * distances[distances > 0.0]
        slack = np.asarray(budgets, dtype=np.float64).ravel() - shift
        return float(np.mean(hypoexponential_tail(means, slack)))


@dataclass(frozen=True)
class DeterministicCost(CostModel):
    """
    Costs without randomness: an edge of length ``d`` costs exactly ``d`` (``kappa`` 1).

    The deterministic Orienteering Problem's model (OPLib, Chao's TOP): a path
    fails exactly when its length exceeds the budget, so its exact failure is the
    share of budget samples below the path's length, ``length <= budget`` the
    check for one budget.  Not the limit ``kappa -> 1`` of
    :class:`ShiftedExponentialCost` reached numerically: a model of its own.  It
    has no ``kappa`` attribute: what derives a shifted-exponential model from a
    problem's ``kappa`` (the mission's true costs) refuses it by name.
    """

    def sample(self, distances: Lengths, num_samples: int, generator: Generator) -> Lengths:
        # A copy, not an expanded view: callers may write into their samples.
        if isinstance(generator, np.random.Generator):
            return np.repeat(np.asarray(distances)[..., None], num_samples, axis=-1)
        return distances.unsqueeze(-1).expand(*distances.shape, num_samples).clone()

    def moments(self, distances: np.ndarray) -> tuple[np.ndarray, ...]:
        distances = np.asarray(distances, dtype=np.float64)
        return distances, distances, np.zeros_like(distances)

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float:
        length = float(np.sum(np.asarray(path_distances, dtype=np.float64)))
        budgets = np.asarray(budgets, dtype=np.float64).ravel()
        return float(np.mean(length > budgets))


@dataclass(frozen=True)
class MixtureCost(CostModel):
    """
    Shifted-exponential costs under an uncertain scale shared by every edge of a path.

    Component ``j`` (probability ``weights[j]``) is ``scales[j]`` times the paper's
    cost with ``kappas[j]``: a robot whose energy per meter is uncertain (see
    ``nco2_ros.energy``).  What makes it one model, not a cost per edge: the
    scale is drawn once per path.  ``sample`` gives sample ``s`` of every edge the
    same component (stratified by the weights), so summing sample ``s`` along a
    path draws one scale for the whole path; ``exceedance`` is the weighted sum
    of the components' exact tails.
    """

    kappas: tuple[float, ...]
    scales: tuple[float, ...]
    weights: tuple[float, ...]

    def __post_init__(self) -> None:
        sizes = {len(self.kappas), len(self.scales), len(self.weights)}
        if len(sizes) != 1 or not self.kappas:
            raise ValueError('a mixture needs as many kappas, scales and weights, at least one')
        weights = np.asarray(self.weights, dtype=np.float64)
        scales = np.asarray(self.scales, dtype=np.float64)
        if not (np.all(np.isfinite(weights)) and np.all(weights >= 0.0)
                and abs(weights.sum() - 1.0) < 1e-9):
            raise ValueError(f'mixture weights must be >= 0 and sum to 1, got {self.weights}')
        if not (np.all(np.isfinite(scales)) and np.all(scales > 0.0)):
            raise ValueError(f'mixture scales must be finite and > 0, got {self.scales}')
        for kappa in self.kappas:
            ShiftedExponentialCost(kappa)  # same range check

    def components(self, num_samples: int) -> np.ndarray:
        """Return the component of each sample index: shape (num_samples,)."""
        cumulative = np.cumsum(self.weights)
        quantiles = (np.arange(num_samples) + 0.5) / num_samples
        return np.minimum(np.searchsorted(cumulative, quantiles), len(self.weights) - 1)

    def sample_groups(self, num_samples: int) -> np.ndarray:
        return self.components(num_samples)

    def sample(self, distances: Lengths, num_samples: int, generator: Generator) -> Lengths:
        unit = _unit_exponentials(distances, num_samples, generator)
        picked = self.components(num_samples)
        # shape: (S,), one component per sample index, the same on every edge
        kappa, scale = np.asarray(self.kappas)[picked], np.asarray(self.scales)[picked]
        if not isinstance(generator, np.random.Generator):
            import torch
            kappa, scale = (torch.tensor(v, dtype=distances.dtype, device=distances.device)
                            for v in (kappa, scale))
        return distances[..., None] * scale * (kappa + (1.0 - kappa) * unit)

    def moments(self, distances: np.ndarray) -> tuple[np.ndarray, ...]:
        distances = np.asarray(distances, dtype=np.float64)[..., None]
        kappas, scales, weights = (np.asarray(v, dtype=np.float64)
                                   for v in (self.kappas, self.scales, self.weights))
        mean = (weights * scales * distances).sum(-1)
        second = (weights * (scales * distances) ** 2 * (1.0 + (1.0 - kappas) ** 2)).sum(-1)
        shift = (scales * kappas * distances).min(-1)
        return shift, mean, np.maximum(second - mean ** 2, 0.0)

    def exceedance(self, path_distances: np.ndarray, budgets: np.ndarray) -> float:
        distances = np.asarray(path_distances, dtype=np.float64)
        budgets = np.asarray(budgets, dtype=np.float64).ravel()
        kappas, scales, weights = (np.asarray(v, dtype=np.float64)
                                   for v in (self.kappas, self.scales, self.weights))
        used = weights > 0.0
        kappas, scales, weights = kappas[used], scales[used], weights[used]
        # Component j's path cost is scale_j (kappa_j D + (1 - kappa_j) sum_i d_i E_i): every
        # component's tail is that of one sum of Exp(mean d_i), at its own slack (shape (J, B)),
        # so one pass of the tail serves them all (one per component took 8x as long).
        slack = ((budgets[None, :] / scales[:, None] - kappas[:, None] * distances.sum())
                 / (1.0 - kappas[:, None]))
        tails = hypoexponential_tail(distances[distances > 0.0], slack.ravel())
        return float(weights @ tails.reshape(slack.shape).mean(1))


# Budget values per batched matrix exponential: bounds memory at U * m * m doubles.
_TAIL_CHUNK = 32
# Uniformization needs about rate_max * t steps; beyond this many, expm is cheaper.
UNIFORMIZATION_MAX_STEPS = 200_000
# The Laplace inversion (long paths): EULER's parameters, the shortest path it takes, and its
# cost per transform term and budget value in uniformization steps (measured here).
_EULER_A = 25.0
_EULER_TERMS = 15
_EULER_AVERAGED = 11
_LAPLACE_MIN_EDGES = 100
LAPLACE_COST = 60.0


def hypoexponential_tail(means: np.ndarray, t: np.ndarray) -> np.ndarray:
    """
    ``Pr[X_1 + ... + X_m > t]`` for independent ``X_i ~ Exp(mean = means[i])``.

    The sum is a phase-type distribution with a bidiagonal sub-generator ``T``;
    its tail is ``alpha @ expm(T t) @ 1``.  Both ways used here stay accurate when
    rates repeat or nearly repeat, where the textbook closed form (a sum with
    ``1 / (rate_i - rate_j)`` factors) cancels badly.  Uniformization (a Poisson
    mixture of powers of ``I + T / rate_max``: positive terms only) costs
    ``O(m rate_max t)`` and is ~50x faster than a dense ``expm`` on paths of
    100+ edges; a stiff path (one edge far shorter than the budget) falls back
    to SciPy's single-threaded ``expm``.  On long paths where both take long
    (thousands of edges: 1-6 s each), a numerical inversion of the Laplace
    transform (:func:`laplace_tail`, absolute error below 1e-8) is used instead.
    """
    means = np.asarray(means, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if means.size == 0:
        return np.where(t < 0.0, 1.0, 0.0)
    tail = np.ones_like(t)
    # Chernoff with theta = 1 / (2 mean_max): Pr[sum > t] <= 2^m exp(-t / (2 mean_max)),
    # below 1e-300 past this t; a huge budget must not reach the matrix exponential.
    negligible = 2.0 * means.max() * (means.size * math.log(2.0) + 700.0)
    tail[t > negligible] = 0.0
    positive = (t > 0.0) & (t <= negligible)
    if not positive.any():
        return tail
    values, inverse = np.unique(t[positive], return_inverse=True)
    rates = 1.0 / means
    steps = rates.max() * values[-1]
    terms = laplace_terms(means, values)
    # Uniformization costs ~m * steps, expm ~m^3 (measured: equal near steps = m^2 / 2; a
    # 2,146-edge path with 4e5 steps took 1.1 s against 6.0 s), the Laplace inversion
    # ~LAPLACE_COST * U * terms * m (25 ms on that path).
    if rates.size >= _LAPLACE_MIN_EDGES and LAPLACE_COST * values.size * terms < steps:
        alive = laplace_tail(means, values, terms)
    elif steps <= max(UNIFORMIZATION_MAX_STEPS, 0.5 * rates.size ** 2):
        alive = uniformized_tail(rates, values)
    else:
        alive = expm_tail(rates, values)
    tail[positive] = alive[inverse]
    return tail


def laplace_terms(means: np.ndarray, times: np.ndarray) -> int:
    """Return the transform terms the inversion needs: more when the tail drops steeply."""
    spread = math.sqrt(float((means ** 2).sum()))  # the sum's sd
    return _EULER_TERMS + int(math.ceil(3.0 * float(times.max()) / spread)) + _EULER_AVERAGED + 1


def laplace_tail(means: np.ndarray, times: np.ndarray, terms: int) -> np.ndarray:
    """
    ``Pr[sum > t]`` by numerical inversion of its Laplace transform (Abate-Whitt EULER).

    The tail's transform is ``(1 - prod_i 1 / (1 + mean_i s)) / s``; the Bromwich
    integral becomes an alternating series, averaged over its last partial sums
    (Euler summation).  With ``_EULER_A`` = 25 the discretization error is
    ``e^-25``; tested against the matrix exponential on 200 varied paths of 1-400
    edges (nearly equal rates, rates over six orders of magnitude): absolute error
    at most 4e-9.  A long path's steep tail needs more terms (:func:`laplace_terms`).
    """
    k = np.arange(terms)
    s = (_EULER_A + 2j * math.pi * k[None, :]) / (2.0 * times[:, None])  # shape: (U, K)
    log_transform = -np.log1p(means[None, None, :] * s[:, :, None]).sum(-1)  # shape: (U, K)
    values = ((1.0 - np.exp(log_transform)) / s).real
    values[:, 0] *= 0.5
    partial = np.cumsum(np.where(k % 2 == 0, 1.0, -1.0)[None, :] * values, axis=1)
    averaged = _EULER_AVERAGED
    weights = scipy.special.comb(averaged, np.arange(averaged + 1)) / 2.0 ** averaged
    euler = partial[:, terms - averaged - 1:] @ weights  # shape: (U,)
    return (math.exp(_EULER_A / 2.0) / times * euler).clip(0.0, 1.0)


def uniformized_tail(rates: np.ndarray, times: np.ndarray) -> np.ndarray:
    uniform_rate = rates.max()
    horizon = uniform_rate * times  # shape: (U,), Poisson means
    # Poisson(horizon) mass beyond this many jumps is below 1e-16.
    jumps = int(horizon.max() + 10.0 * math.sqrt(horizon.max()) + 40.0)
    alive = _alive_after_jumps(rates / uniform_rate, jumps)  # shape: (J,)
    return _poisson_averaged(horizon, alive)


@numba.njit(cache=True, nogil=True)
def _poisson_averaged(horizon: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """
    ``sum_k Poisson(k; horizon[u]) alive[k]`` for each ``u``: shape (U,).

    Only the band of k within 10 sd (+ 40) of each mean carries mass above 1e-16;
    across it each term is the one before times ``horizon / k``, from the band's
    first term in logs (about e^-50 at worst: no underflow).  Jumps past
    ``alive``'s end (the chain's early exit) leave nothing alive: their terms are 0.
    """
    averaged = np.zeros(horizon.size)
    for u in range(horizon.size):
        mean = horizon[u]
        spread = 10.0 * math.sqrt(mean) + 40.0
        first = max(int(mean - spread), 0)
        last = min(int(mean + spread), alive.size - 1)
        if first > last:
            continue
        term = math.exp(first * math.log(max(mean, 1e-300)) - mean - math.lgamma(first + 1.0))
        total = term * alive[first]
        for k in range(first + 1, last + 1):
            term *= mean / k
            total += term * alive[k]
        averaged[u] = min(max(total, 0.0), 1.0)
    return averaged


@numba.njit(cache=True, nogil=True)
def _alive_after_jumps(leave: np.ndarray, jumps: int) -> np.ndarray:
    """
    ``alive[k]``: mass still in the phases after k jumps of the uniformized chain.

    Phase i moves on to phase i + 1 with probability ``leave[i]`` per jump (the
    last phase leaves to absorption); stops once nothing is left alive.
    """
    phases = np.zeros(leave.size)
    phases[0] = 1.0
    alive = np.zeros(jumps + 1)
    total = 1.0
    for k in range(jumps + 1):
        alive[k] = total
        if total < 1e-17:
            return alive[:k + 1]
        # After k jumps only the first k + 1 phases hold mass.
        reached = min(k + 2, leave.size)
        moving, total = 0.0, 0.0
        for i in range(reached):
            leaving = phases[i] * leave[i]
            phases[i] += moving - leaving
            moving = leaving
            total += phases[i]
    return alive


def expm_tail(rates: np.ndarray, values: np.ndarray) -> np.ndarray:
    sub_generator = np.diag(-rates) + np.diag(rates[:-1], k=1)  # shape: (m, m)
    alive = np.empty_like(values)
    for chunk in range(0, values.size, _TAIL_CHUNK):
        times = values[chunk:chunk + _TAIL_CHUNK]  # shape: (U,)
        # Starting in phase 1, row 0 of expm(T t) holds the phase probabilities at time t.
        phases = scipy.linalg.expm(sub_generator * times[:, None, None])[:, 0, :]  # (U, m)
        alive[chunk:chunk + _TAIL_CHUNK] = phases.sum(-1).clip(0.0, 1.0)
    return alive
