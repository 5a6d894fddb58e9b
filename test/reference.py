"""Slow, obviously-correct versions of the planner's algorithms, for tests only."""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from nco2_ros.core.problem import Problem
from nco2_ros.heatmap.walk import ProblemBatch


def simple_paths(problem: Problem):
    """Every start-to-goal path without revisits (the goal may close a loop)."""
    others = [v for v in range(problem.num_vertices) if v not in (problem.start, problem.goal)]
    for size in range(len(others) + 1):
        for middle in itertools.permutations(others, size):
            yield (problem.start, *middle, problem.goal)


def brute_force_optimum(problem: Problem) -> tuple[float, tuple[int, ...]]:
    """Best reward over all simple paths whose exact failure is <= p_f."""
    best = (-1.0, ())
    for path in simple_paths(problem):
        failure = problem.cost_model.exceedance(problem.path_distances(path), problem.budget)
        reward = problem.path_reward(path)
        if failure <= problem.p_f and reward > best[0]:
            best = (reward, path)
    return best


def reference_walk(batch: ProblemBatch, heatmap: torch.Tensor, num_rollouts: int,
                   generator: torch.Generator, greedy: bool):
    """
    Algorithm 1 step by step with brute-force SAA counts (no bounds, no compilation).

    Draws its random numbers exactly as ``construct`` does, so with a cloned
    generator both must give identical paths, residuals and log-probabilities.
    """
    b, n, w, s = batch.costs.shape
    m = b * num_rollouts
    uniforms = torch.rand((m, n + 1), generator=generator, dtype=torch.float64).numpy()
    shifts = torch.randint(0, s, (m, n + 1), generator=generator).numpy()
    costs = batch.costs.numpy()
    targets = batch.targets().numpy()  # columns of a candidate graph lead to these vertices
    heat = heatmap.detach().double().numpy()
    results = []
    for r in range(m):
        i = r // num_rollouts
        goal = int(batch.goal[i])
        home = int(batch.goal_columns[i])
        current = int(batch.start[i])
        budget = batch.budgets[i].numpy().copy()
        limit = int(batch.max_violations[i])
        path, log_prob, last_shift = [current], 0.0, 0
        for step in range(n + 1):
            allowed = []  # columns of the current vertex's row
            for column in range(w):
                j = int(targets[i, current, column])
                if column == home or j in path:
                    continue
                via_goal = costs[i, current, column] + costs[i, j, home]
                violations = int(np.sum(via_goal > budget))
                if violations <= limit and heat[i, current, column] > -math.inf:
                    allowed.append(column)
            if not allowed:
                budget = budget - np.roll(costs[i, current, home], -last_shift)
                path.append(goal)
                break
            logits = heat[i, current, allowed]
            weights = np.exp(logits - logits.max())
            if greedy:
                pick = int(np.argmax(logits))
            else:
                cumulative = np.cumsum(weights)
                pick = int(np.searchsorted(cumulative, uniforms[r, step] * weights.sum(),
                                           side='right'))
                pick = min(pick, len(allowed) - 1)
            log_prob += float(np.log(weights[pick] / weights.sum()))
            column = allowed[pick]
            last_shift = int(shifts[r, step])
            budget = np.roll(budget - costs[i, current, column], -last_shift)
            current = int(targets[i, current, column])
            path.append(current)
        results.append((path, budget, log_prob))
    return results


def reference_rollout(table, dropped: int = 0, drop_now: bool = False) -> tuple[float, float]:
    """``ClosedLoop.rollout`` one rollout and one stop at a time, in plain Python."""
    problem, path = table.problem, table.path
    plans, goal = table.thresholds.shape[1], len(path) - 1
    failures, rewards = [], []
    for n, energy in enumerate(table.energies):
        position, gone, failed, reward = 0, dropped, False, 0.0
        for step in range(goal):
            if position == goal:
                break
            if step > 0 or drop_now:  # the fewest sites dropped whose rest fits the cap
                fitting = [j for j in range(gone, plans)
                           if energy >= table.thresholds[position, j]]
                gone = fitting[0] if fitting else plans - 1
            ahead = int(table.following[position, gone])
            here, there = path[position], path[ahead]
            energy = energy - (problem.distances[here, there] * table.legs[step, n]
                               + problem.service[there])
            if energy < 0.0:
                failed = True
                break
            reward += problem.rewards[there]
            position = ahead
        failures.append(failed)
        rewards.append(reward)
    return float(np.mean(failures)), float(np.mean(rewards))
