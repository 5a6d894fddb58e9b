"""
What a plan fails with when the robot replans: the closed-loop certificate.

A plan's failure as if followed to the end (open loop, ``core.risk``) overstates
what the mission risks with it: after costly legs the robot drops sites.  This
module measures a plan under a fixed replanning rule, cheap enough for every
decision: follow the plan, and at every later stop drop its sites in one order
(least reward per length saved first) while the rest's open-loop failure, given
the energy left there, is above the cap.  The robot's own replanning does at
least what this rule does after bad news (the cap holds every allowance), so the
rule's failure is the risk the plan buys; the ledger keeps it instead of the
open-loop failure (``policy: closed-loop``).

Both come from one table and common random numbers: for every stop and every
number of sites dropped, the energy below which the rest fails with more than
the cap (a quantile of sampled rest costs), then rollouts that draw each leg
from the cost model (a mixture's component is one per rollout: a rate common to
the whole mission, as the predictive says) and energies from the budget samples.
The rule knows the energy left exactly at each stop, where the robot knows its
reading: a gauge's noise is left out.

Shapes: L path vertices, J + 1 nested plans (0 to J sites dropped), S rest
samples, N rollouts.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numba
import numpy as np

from nco2_ros.core.problem import Problem

REST_SAMPLES = 512
ROLLOUTS = 2048


@dataclass(frozen=True)
class ClosedLoop:
    """A plan under the drop rule: failure and reward, given how many sites go now."""

    path: tuple[int, ...]
    order: tuple[int, ...]  # positions in ``path`` the rule drops, first to last
    thresholds: np.ndarray  # shape: (L, J + 1): energy below which a rest fails > cap
    following: np.ndarray  # shape: (L, J + 1): position of the next stop kept
    problem: Problem
    legs: np.ndarray  # shape: (L, N): unit-length leg costs of step t, rollout n
    energies: np.ndarray  # shape: (N,): each rollout's energy now

    def taken(self, dropped: int) -> tuple[int, ...]:
        """Return the plan with its first ``dropped`` sites of the order left out."""
        gone = set(self.order[:dropped])
        return tuple(v for p, v in enumerate(self.path) if p not in gone)

    def failure(self, dropped: int = 0, drop_now: bool = False) -> float:
        """Return the mission's failure with ``dropped`` sites left out now."""
        return self.rollout(dropped, drop_now)[0]

    def rollout(self, dropped: int = 0, drop_now: bool = False) -> tuple[float, float]:
        """
        Return ``(failure, expected reward)`` of the rule from ``taken(dropped)``.

        ``drop_now``: the rule acts at the robot's vertex too (the value of a
        plan already followed, measured at the next decision as a rollout
        reached it); otherwise the plan is taken as it is and the rule acts
        from its next stop on.
        """
        problem = self.problem
        failed, reward = _rollouts(np.asarray(self.path, dtype=np.int64), problem.distances,
                                   problem.service, problem.rewards, self.thresholds,
                                   self.following, self.legs, self.energies, dropped, drop_now)
        return float(failed.mean()), float(reward.mean())

    def fewest_drops(self, allowance: float) -> int | None:
        """Return the fewest sites to leave out now for a failure within ``allowance``."""
        low, high = 0, len(self.order)
        if self.failure(low) <= allowance + 1e-12:
            return low
        if self.failure(high) > allowance + 1e-12:
            return None
        while low < high:  # the failure falls with each site dropped, nearly always
            middle = (low + high) // 2
            if self.failure(middle) <= allowance + 1e-12:
                high = middle
            else:
                low = middle + 1
        return low


@numba.njit(cache=True, nogil=True)
def _rollouts(path: np.ndarray, distances: np.ndarray, service: np.ndarray,
              rewards: np.ndarray, thresholds: np.ndarray, following: np.ndarray,
              legs: np.ndarray, energies: np.ndarray, dropped: int,
              drop_now: bool) -> tuple[np.ndarray, np.ndarray]:
    """Return each rollout's failure and reward under the rule (``ClosedLoop.rollout``)."""
    # A loop per rollout: the rule mostly keeps the plan, so the search for the fewest sites
    # to drop ends at once, where numpy compared every rollout with every nested plan.
    count, goal, plans = energies.size, path.size - 1, thresholds.shape[1]
    failed = np.zeros(count, dtype=np.bool_)
    reward = np.zeros(count)
    for n in range(count):
        energy, position, gone = energies[n], 0, dropped
        for step in range(goal):
            if position >= goal:
                break
            if step > 0 or drop_now:
                plan = gone
                while plan < plans and not energy >= thresholds[position, plan]:
                    plan += 1
                gone = plan if plan < plans else plans - 1
            ahead = following[position, gone]
            here, there = path[position], path[ahead]
            energy = energy - (distances[here, there] * legs[step, n] + service[there])
            if energy < 0.0:
                failed[n] = True
                break
            reward[n] += rewards[there]
            position = ahead
    return failed, reward


@numba.njit(cache=True, nogil=True)
def _rest_costs(kept: np.ndarray, following: np.ndarray, index: np.ndarray,
                edge_costs: np.ndarray) -> np.ndarray:
    """Return ``rest[j, p, s]``: sample s of the cost on from position p, j sites dropped."""
    plans, size = kept.shape
    samples = edge_costs.shape[1]
    rest = np.zeros((plans, size, samples))
    from_stop = np.zeros((size, samples))  # the rest's cost from each kept position
    for j in range(plans):
        following_kept = size - 1  # the goal is always kept and costs nothing on
        for position in range(size - 2, -1, -1):
            if kept[j, position]:
                edge = index[position, following_kept]
                for s in range(samples):
                    from_stop[position, s] = (edge_costs[edge, s]
                                              + from_stop[following_kept, s])
                following_kept = position
        for position in range(size - 1):  # from here (kept or not) to the next stop kept
            ahead = following[position, j]
            edge = index[position, ahead]
            for s in range(samples):
                rest[j, position, s] = edge_costs[edge, s] + from_stop[ahead, s]
    return rest


def warm_up() -> None:
    """Compile (a fresh install) or load (numba's cache) the table's and rollouts' kernels."""
    problem = Problem.from_coordinates([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], [0.0, 1.0, 0.0],
                                       start=0, goal=2, budget=10.0, p_f=0.1)
    closed_loop(problem, (0, 1, 2), 0.1, np.random.default_rng(0), 8, 8).failure()


def drop_order(problem: Problem, path: Sequence[int]) -> tuple[int, ...]:
    """Return the positions of ``path``'s sites, least reward per length saved first."""
    kept = list(range(len(path)))
    order = []
    vertices = np.asarray(path)
    distances, rewards = problem.distances, problem.rewards
    while len(kept) > 2:
        before, inner, after = (vertices[kept[:-2]], vertices[kept[1:-1]],
                                vertices[kept[2:]])
        saving = (distances[before, inner] + distances[inner, after]
                  - distances[before, after] + problem.service[inner])
        worst = int(np.argmin(rewards[inner] / np.maximum(saving, 1e-12)))
        order.append(kept[worst + 1])
        del kept[worst + 1]
    return tuple(order)


def closed_loop(problem: Problem, path: Sequence[int], cap: float,
                rng: np.random.Generator, rest_samples: int = REST_SAMPLES,
                rollouts: int = ROLLOUTS) -> ClosedLoop:
    """
    Build the drop rule's table for ``path`` on ``problem`` (the robot at ``path[0]``).

    ``cap``: the rest's open-loop failure above which the rule drops a site.
    """
    path = tuple(int(v) for v in path)
    order = drop_order(problem, path)
    size, plans = len(path), len(order) + 1
    vertices = np.asarray(path)
    # kept[j, p]: position p is in the plan with the first j sites of the order dropped
    kept = np.ones((plans, size), dtype=bool)
    for j, position in enumerate(order):
        kept[j + 1:, position] = False
    following = np.full((size, plans), size - 1, dtype=np.int64)
    for j in range(plans):
        nearest = size - 1
        for position in range(size - 2, -1, -1):
            following[position, j] = nearest
            if kept[j, position]:
                nearest = position
    # Every leg a rest can take is from a position to the next one kept after it.
    starts, ends = np.nonzero(np.triu(np.ones((size, size), dtype=bool), 1))
    index = np.full((size, size), -1, dtype=np.int64)
    index[starts, ends] = np.arange(starts.size)
    lengths = problem.distances[vertices[starts], vertices[ends]]
    unit = np.asarray(problem.cost_model.sample(np.ones(starts.size), rest_samples, rng))
    edge_costs = (lengths[:, None] * unit
                  + problem.service[vertices[ends]][:, None])  # shape: (E, S)
    rest = _rest_costs(kept, following, index, edge_costs)  # shape: (J + 1, L, S)
    # The rest fails with more than the cap below its (1 - cap) quantile.
    rank = min(max(math.ceil((1.0 - cap) * rest_samples) - 1, 0), rest_samples - 1)
    thresholds = np.partition(rest, rank, axis=2)[:, :, rank].T  # shape: (L, J + 1)
    legs = np.asarray(problem.cost_model.sample(np.ones(size), rollouts, rng))
    energies = np.resize(np.asarray(problem.budget, dtype=np.float64), rollouts)
    return ClosedLoop(path, order, thresholds, following, problem, legs, energies)


def certified(problem: Problem, path: Sequence[int], allowance: float, cap: float,
              rng: np.random.Generator) -> tuple[tuple[int, ...], float] | None:
    """
    Return ``path`` with the fewest sites dropped that fails within ``allowance``, and its failure.

    None when even the direct way to the goal fails with more under the rule.
    """
    table = closed_loop(problem, path, cap, rng)
    drops = table.fewest_drops(allowance)
    if drops is None:
        return None
    return table.taken(drops), table.failure(drops)


def rollout_stderr(failure: float, rollouts: int = ROLLOUTS) -> float:
    """Return the standard error of a failure estimated from ``rollouts`` rollouts."""
    return math.sqrt(failure * (1.0 - failure) / rollouts)
