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


def reference_or_opt(nodes: np.ndarray, d: np.ndarray, symmetric: bool,
                     nearest: np.ndarray | None = None) -> np.ndarray:
    """Best-improvement Or-opt in numpy, candidates in the compiled descent's order."""
    nodes = np.asarray(nodes, dtype=np.int64).copy()
    while True:
        edges = nodes.size - 1
        tails, heads = nodes[:-1], nodes[1:]
        best, chosen = 1e-9 * max(float(d[tails, heads].max(initial=0.0)), 1.0), None
        if nearest is not None:
            position = np.full(d.shape[0], -1)
            position[nodes] = np.arange(nodes.size)
            near_at = position[nearest[nodes]]  # shape: (m + 1, K)
        for count in range(1, 4):
            first = np.arange(1, edges - count + 1)
            if first.size == 0:
                break
            start, end = nodes[first], nodes[first + count - 1]
            before, after = nodes[first - 1], nodes[first + count]
            removed = d[before, start] + d[end, after] - d[before, after]
            if nearest is None:
                segment, edge = np.divmod(np.arange(first.size * edges), edges)
            else:
                at = np.concatenate([near_at[first], near_at[first + count - 1]], 1)
                on = at >= 0
                segment = np.broadcast_to(np.arange(first.size)[:, None], at.shape)[on]
                edge = at[on]
                segment = np.concatenate([segment, segment])
                edge = np.concatenate([edge, edge - 1])
            place = first[segment]
            keep = ((edge < place - 1) | (edge > place + count - 1)) & (edge >= 0) & (edge < edges)
            segment, edge = segment[keep], edge[keep]
            if edge.size == 0:
                continue
            a, b = tails[edge], heads[edge]
            s, e = start[segment], end[segment]
            added = d[a, s] + d[e, b] - d[a, b]
            reverse = np.zeros(added.size, dtype=bool)
            if symmetric and count > 1:
                flipped = d[a, e] + d[s, b] - d[a, b]
                reverse = flipped < added
                added = np.where(reverse, flipped, added)
            gain = removed[segment] - added
            k = int(gain.argmax())
            if gain[k] > best:
                best = float(gain[k])
                chosen = (int(first[segment[k]]), count, int(edge[k]), bool(reverse[k]))
        if chosen is None:
            return nodes
        first, count, edge, reverse = chosen
        segment = nodes[first:first + count][::-1] if reverse else nodes[first:first + count]
        if edge < first:
            nodes = np.concatenate([nodes[:edge + 1], segment, nodes[edge + 1:first],
                                    nodes[first + count:]])
        else:
            nodes = np.concatenate([nodes[:first], nodes[first + count:edge + 1], segment,
                                    nodes[edge + 1:]])


def reference_two_opt(nodes: np.ndarray, d: np.ndarray,
                      nearest: np.ndarray | None = None) -> np.ndarray:
    """Best-improvement 2-opt in numpy (the first of equal gains in row-major order)."""
    nodes = np.asarray(nodes, dtype=np.int64).copy()
    position = np.full(d.shape[0], -1)
    position[nodes] = np.arange(nodes.size)
    while True:
        before, after = nodes[:-1], nodes[1:]
        if nearest is None:
            gain = (d[before, after][:, None] + d[before, after][None, :]
                    - d[before[:, None], before[None, :]] - d[after[:, None], after[None, :]])
            gain = np.triu(gain, 1)
            a, b = np.unravel_index(gain.argmax(), gain.shape)
            best = gain[a, b]
        else:
            a = np.repeat(np.arange(before.size), nearest.shape[1])
            b = position[nearest[before].ravel()]
            keep = (b > a) & (b < before.size)
            a, b = a[keep], b[keep]
            if a.size == 0:
                return nodes
            gains = (d[before[a], after[a]] + d[before[b], after[b]]
                     - d[before[a], before[b]] - d[after[a], after[b]])
            k = int(gains.argmax())
            a, b, best = a[k], b[k], gains[k]
        if best <= 1e-9 * max(float(d[before, after].max()), 1.0):
            return nodes
        nodes[a + 1:b + 1] = nodes[a + 1:b + 1][::-1].copy()
        position[nodes[a + 1:b + 1]] = np.arange(a + 1, b + 1)
