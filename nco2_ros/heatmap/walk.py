"""
Solution construction with a heuristic: Algorithm 1 of the paper, batched.

Shape legend for this module:
    B  instances in a batch          N  vertices of each instance
    K  rollouts per instance         S  cost samples per edge (SAA)
    M  = B * K rollouts, flattened   T  = N steps (transitions) at most per path
    R  rollouts selected per instance (e.g. the best one, for the population loss)
    W  edges kept per vertex: N on a dense graph, C + 1 on a candidate graph

A dense graph keeps every edge: column ``j`` of a vertex's row is the edge to
vertex ``j``.  A candidate graph (``candidates=C``) keeps each vertex's C
nearest other vertices (the goal excluded) and, in the last column, its edge
to the goal: cost samples, heatmap logits and the walk's moves cover only
those, O(N C S) memory instead of O(N^2 S), for thousands of vertices.  The
walk goes to the goal when no candidate of its vertex passes the check.

Mask convention: a boolean vertex mask is True where the vertex MAY be chosen.

Algorithm 1 proposes a vertex, rejects it when the SAA check fails and
proposes again.  Rejection and resampling draws from the same distribution
as sampling once from the softmax restricted to the vertices that pass the
check, so each step here computes the passing set and samples once.  The
recorded log-probability is the one of that restricted softmax, i.e. the
true probability of the step under the sampling procedure.

The SAA check of candidate ``j`` from the current vertex ``i`` asks whether
``V = #{s : d[s] > b[s]} <= m`` with ``d = c_ij + c_jg``, the residual budget
samples ``b`` and ``m = floor(P_f * S)``.  Order statistics decide most checks
whatever the pairing of samples: with ``q`` the ``(m + 1)``-th largest ``d`` and
``b_m`` the ``(m + 1)``-th smallest ``b``, the check passes if ``q <= min(b)``
(at most m samples of d exceed any b) or ``max(d) <= b_m`` (at most m samples of
b lie below any d), and fails if ``q > max(b)`` or ``min(d) > b_m``.  Only the
candidates in between are counted sample by sample, which keeps the walk fast.

The step loop is data-dependent and runs per rollout in a compiled numba kernel
on pre-drawn random numbers, on slices of the rollouts in plain threads (no
numba threading layer, so concurrent callers are safe); log-probabilities are
then computed in one vectorized, differentiable torch pass over the recorded
allowed sets.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
import functools
import math
import os
from typing import Sequence

import numba
import numpy as np
import torch

from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import Deadline

_FLOAT = torch.float32
# Below this many (rollout, vertex, vertex) entries a walk is too short to share out.
_PARALLEL_WORK = 200_000
_DEADLINE_SLICES = 20  # a walk with a deadline checks it this many times


@dataclass(frozen=True)
class ProblemBatch:
    """B problems of equal size with their cost samples drawn, as tensors."""

    rewards: torch.Tensor  # shape: (B, N)
    start: torch.Tensor  # shape: (B,), long
    goal: torch.Tensor  # shape: (B,), long
    p_f: torch.Tensor  # shape: (B,)
    costs: torch.Tensor  # shape: (B, N, W, S), sampled cost of each kept edge
    budgets: torch.Tensor  # shape: (B, S), initial budget samples
    via_goal: torch.Tensor  # shape: (B, N, W, S), c_ij + c_jg
    via_goal_bound: torch.Tensor  # shape: (B, N, W), (max_violations + 1)-th largest of via_goal
    via_goal_min: torch.Tensor  # shape: (B, N, W)
    via_goal_max: torch.Tensor  # shape: (B, N, W)
    max_violations: torch.Tensor  # shape: (B,), long: floor(P_f * S)
    neighbours: torch.Tensor | None = None  # shape: (B, N, W), long: the vertex of each column
    # shape: (B, S), long: samples that may be re-paired across edges share a label
    # (CostModel.sample_groups); None: any pairing.
    sample_groups: torch.Tensor | None = None

    @property
    def goal_columns(self) -> torch.Tensor:
        """Return the column of every vertex's edge to the goal, shape (B,)."""
        if self.neighbours is None:
            return self.goal
        return torch.full_like(self.goal, self.neighbours.shape[2] - 1)

    def targets(self) -> torch.Tensor:
        """Return the vertex each column leads to, (B, N, W) (an expanded view when dense)."""
        if self.neighbours is not None:
            return self.neighbours
        b, n = self.rewards.shape
        return torch.arange(n).expand(b, n, n)

    @classmethod
    def from_tensors(
        cls,
        rewards: torch.Tensor,
        start: torch.Tensor,
        goal: torch.Tensor,
        p_f: torch.Tensor,
        costs: torch.Tensor,
        budgets: torch.Tensor,
        neighbours: torch.Tensor | None = None,
        sample_groups: torch.Tensor | None = None,
    ) -> ProblemBatch:
        """Derive the SAA look-up tensors from sampled costs (of kept edges: ``neighbours``)."""
        b, n, w, s = costs.shape
        batch_index = torch.arange(b)
        if neighbours is None:
            to_goal = costs[batch_index, :, goal]  # shape: (B, N, S), c_jg
            via_goal = costs + to_goal.unsqueeze(1)  # shape: (B, N, N, S)
        else:
            to_goal = costs[:, :, w - 1]  # shape: (B, N, S), each vertex's goal edge last
            via_goal = costs + to_goal[batch_index.view(b, 1, 1), neighbours]  # (B, N, W, S)
        # The epsilon keeps e.g. 0.29 * 100 == 28.999... from dropping a sample.
        max_violations = torch.floor(p_f.double() * s + 1e-9).long()  # shape: (B,)
        bound = torch.empty((b, n, w), dtype=costs.dtype)
        for i in range(b):
            rank = s - int(max_violations[i]) - 1  # the (violations + 1)-th largest, ascending
            # NumPy's introselect: about 5 times faster than torch.topk here (52 vertices, S 100).
            selected = np.partition(via_goal[i].numpy(), rank, axis=-1)[..., rank]
            bound[i] = torch.from_numpy(selected)
        return cls(
            rewards=rewards, start=start, goal=goal, p_f=p_f, costs=costs, budgets=budgets,
            via_goal=via_goal, via_goal_bound=bound, via_goal_min=via_goal.amin(-1),
            via_goal_max=via_goal.amax(-1), max_violations=max_violations, neighbours=neighbours,
            sample_groups=sample_groups,
        )

    @classmethod
    def from_problems(
        cls, problems: Sequence[Problem], num_samples: int, generator: torch.Generator,
        candidates: int | None = None,
    ) -> ProblemBatch:
        """
        Draw ``num_samples`` costs per kept edge for each problem (all of equal size).

        Every edge is kept, or with ``candidates`` each vertex's that many
        nearest and its goal edge (:func:`candidate_lists`).  A budget given as
        ``S`` samples is used as is; any other number of budget samples is
        resampled with replacement to ``S``.
        """
        if num_samples < 1:
            raise ValueError(f'num_samples must be >= 1, got {num_samples}')
        sizes = {p.num_vertices for p in problems}
        if len(sizes) != 1:
            raise ValueError(f'a batch needs problems of one size, got sizes {sorted(sizes)}')
        scaled = [_float32_range(p) for p in problems]
        kept = None if candidates is None else [candidate_lists(p, candidates) for p in problems]
        costs = []
        for index, (p, (distances, _, _, service)) in enumerate(zip(problems, scaled)):
            targets = np.arange(p.num_vertices)[None, :] if kept is None else kept[index]
            rows = np.arange(p.num_vertices)[:, None]
            lengths = distances if kept is None else distances[rows, targets]  # (N, W)
            # A vertex's service is paid on arriving there: part of every edge into it.
            costs.append(p.cost_model.sample(torch.tensor(lengths, dtype=_FLOAT), num_samples,
                                             generator)
                         + torch.tensor(service[targets], dtype=_FLOAT)[..., None])
        budgets = torch.stack([_budget_samples(budget, num_samples, generator)
                               for _, budget, _, _ in scaled])
        groups = [p.cost_model.sample_groups(num_samples) for p in problems]
        sample_groups = None if all(g is None for g in groups) else torch.from_numpy(np.stack(
            [np.zeros(num_samples, np.int64) if g is None else np.asarray(g, np.int64)
             for g in groups]))
        return cls.from_tensors(
            rewards=torch.tensor(np.stack([rewards for _, _, rewards, _ in scaled]),
                                 dtype=_FLOAT),
            start=torch.tensor([p.start for p in problems]),
            goal=torch.tensor([p.goal for p in problems]),
            p_f=torch.tensor([p.p_f for p in problems], dtype=torch.float64),
            costs=torch.stack(costs),
            budgets=budgets,
            neighbours=None if kept is None else torch.from_numpy(np.stack(kept)),
            sample_groups=sample_groups,
        )


def candidate_width(num_vertices: int, count: int) -> int:
    """Return W, a candidate graph's columns: ``count`` others (or all there are) and the goal."""
    return min(count, num_vertices - 2) + 1


def candidate_lists(problem: Problem, count: int) -> np.ndarray:
    """Return each vertex's ``count`` nearest others but the goal, then the goal: (N, W)."""
    if isinstance(count, bool) or not isinstance(count, int) or count < 1:
        raise ValueError(f'candidates must be an integer >= 1, got {count!r}')
    n = problem.num_vertices
    count = candidate_width(n, count) - 1
    near = problem.nearest(count + 1)  # shape: (N, count + 1); the goal may be one of them
    # A stable sort puts the goal (where present) last; each row keeps the others.
    kept = np.take_along_axis(near, np.argsort(near == problem.goal, axis=1, kind='stable'),
                              axis=1)[:, :count]
    return np.concatenate([kept, np.full((n, 1), problem.goal, dtype=kept.dtype)], axis=1)


@dataclass(frozen=True)
class Rollouts:
    """K constructed paths per instance and what scoring and learning need."""

    paths: torch.Tensor  # shape: (B, K, N + 1), long, -1 after the goal
    columns: torch.Tensor  # shape: (B, K, N + 1), long: each step's heatmap column (-1 after)
    lengths: torch.Tensor  # shape: (B, K), vertices in each path
    residual: torch.Tensor  # shape: (B, K, S), budget samples left at the goal
    rewards: torch.Tensor  # shape: (B, K), R(P)
    saa_failure: torch.Tensor  # shape: (B, K), share of residual samples below zero
    allowed: torch.Tensor | None  # shape: (B, K, T + 1, W), the allowed columns of every step

    def path(self, instance: int, rollout: int) -> list[int]:
        length = int(self.lengths[instance, rollout])
        return self.paths[instance, rollout, :length].tolist()

    def log_probs(self, heatmap: torch.Tensor, rollouts: torch.Tensor | None = None
                  ) -> torch.Tensor:
        """
        Differentiable ``log Pr[P | H]`` (B, R) of the chosen ``rollouts`` (B, R), default all.

        Needs the allowed sets, recorded by ``construct(..., track_log_probs=True)``.
        """
        if self.allowed is None:
            raise ValueError('construct(..., track_log_probs=True) records what this needs')
        b, k, n_plus_1 = self.paths.shape
        if rollouts is None:
            rollouts = torch.arange(k).expand(b, k)
        r = rollouts.shape[1]
        pick = rollouts.unsqueeze(-1).expand(b, r, n_plus_1)
        # Only the steps some selected path took: paths are usually much shorter than N.
        width = int(self.lengths.gather(1, rollouts).max())
        paths = self.paths.gather(1, pick)[..., :width]  # shape: (B, R, T + 1)
        columns = self.columns.gather(1, pick)[..., :width]  # shape: (B, R, T + 1)
        allowed = self.allowed[torch.arange(b).unsqueeze(1), rollouts, :width]  # (B, R, T+1, W)
        # The walk runs on the CPU; a model on a GPU gets the selected steps moved to it.
        device = heatmap.device
        return _path_log_probs(heatmap, paths.to(device), columns.to(device), allowed.to(device))


def construct(
    batch: ProblemBatch,
    heatmap: torch.Tensor,
    num_rollouts: int,
    generator: torch.Generator,
    greedy: bool = False,
    track_log_probs: bool | None = None,
    deadline: Deadline | None = None,
) -> Rollouts:
    """
    Build ``num_rollouts`` paths per instance with heuristic ``heatmap`` (B, N, W).

    Each step picks the next vertex from ``softmax(H[current])`` over unvisited
    vertices of its row that pass the SAA check (``greedy``: the arg-max instead).  An
    entry of ``-inf`` in ``H`` is never chosen.  When no vertex is left, the
    walk goes to the goal and ends: rewards are non-negative, so stopping
    earlier never collects more (this is also how the paper's code runs
    Algorithm 1).  The forced goal step has log-probability 0.

    Residual budget samples are cyclically shifted by a random offset per
    rollout after each step: each edge's samples are i.i.d., so any pairing
    with the residual samples is an equally valid SAA draw, and rollouts that
    share the batch's cost samples (greedy ones in particular) still differ.
    Samples of a model with randomness shared along the path (a mixture's scale,
    ``batch.sample_groups``) are shifted inside their group: a shift across
    groups would draw the shared scale anew on every edge, and the walk would
    take paths whose exact failure the SAA underestimates.
    The goal edge is paired as it was in the check that admitted the last
    vertex, so every path's in-walk SAA failure is <= ``P_f`` (except the
    direct start-goal path when nothing else was ever allowed).

    ``track_log_probs`` (default: whether ``heatmap`` requires grad) records
    the allowed set of every step, from which :meth:`Rollouts.log_probs`
    computes differentiable ``log Pr[P | H]``.

    A ``deadline`` (one instance only) that passes ends the walk early: the
    rollouts built by then are returned (at least one slice of them).
    """
    b, n, w, s = batch.costs.shape
    k = num_rollouts
    m = b * k
    if heatmap.shape != (b, n, w):
        raise ValueError(f'heatmap must have shape {(b, n, w)}, got {tuple(heatmap.shape)}')
    if k < 1:
        raise ValueError(f'num_rollouts must be >= 1, got {k}')
    if track_log_probs is None:
        track_log_probs = heatmap.requires_grad
    # One uniform (vertex draw) and one shift (sample pairing) per rollout and step.
    uniforms = torch.rand((m, n + 1), generator=generator, dtype=torch.float64)
    shifts = torch.randint(0, s, (m, n + 1), generator=generator)
    group_start, group_size = _groups(batch.sample_groups, b, s)  # each (B, S)
    paths = np.full((m, n + 1), -1, dtype=np.int64)
    columns = np.full((m, n + 1), -1, dtype=np.int64)
    lengths = np.zeros(m, dtype=np.int64)
    residual = np.empty((m, s), dtype=np.float32)
    rewards = np.zeros(m, dtype=np.float64)
    # allowed[r, t, c]: column c of the row could be chosen at step t of rollout r.
    allowed = np.zeros((m, n + 1, w) if track_log_probs else (1, 1, 1), dtype=np.bool_)
    arguments = (
        heatmap.detach().to('cpu', torch.float64).contiguous().numpy(),  # a GPU model's too
        batch.costs.contiguous().numpy(),
        batch.via_goal.contiguous().numpy(),
        batch.via_goal_bound.contiguous().numpy(),
        batch.via_goal_min.contiguous().numpy(),
        batch.via_goal_max.contiguous().numpy(),
        batch.rewards.to(torch.float64).contiguous().numpy(),
        batch.targets().numpy(), batch.goal_columns.numpy(),
        batch.start.numpy(), batch.goal.numpy(), batch.max_violations.numpy(),
        batch.budgets.contiguous().numpy(), group_start, group_size,
        k, greedy, uniforms.numpy(), shifts.numpy(),
        track_log_probs, allowed, paths, columns, lengths, residual, rewards,
    )

    # Rollouts are independent and their random numbers are drawn above, so slices of them
    # run on threads (the kernel releases the GIL) with the same result as one pass, and a
    # deadline can end the walk between slices.
    workers = min(torch.get_num_threads(), m) if m * n * w >= _PARALLEL_WORK else 1

    def walk(first: int, last: int) -> None:
        if workers == 1 or last - first < workers:
            _walk_kernel(*arguments, first, last)
            return
        bounds = np.linspace(first, last, workers + 1).astype(np.int64)
        list(_thread_pool().map(lambda i: _walk_kernel(*arguments, bounds[i], bounds[i + 1]),
                                range(workers)))

    done = m
    if deadline is None or not deadline.bounded:
        walk(0, m)
    else:
        if b != 1:
            raise ValueError(f'a walk with a deadline takes one instance, got {b}')
        slice_size = max(workers, math.ceil(m / _DEADLINE_SLICES))
        done = 0
        while done < m:
            walk(done, min(done + slice_size, m))
            done = min(done + slice_size, m)
            if deadline.passed():
                break
        k = done
        paths, columns, lengths, residual, rewards = (
            paths[:done], columns[:done], lengths[:done], residual[:done], rewards[:done])
        if track_log_probs:
            allowed = allowed[:done]

    paths_t = torch.from_numpy(paths)
    residual_t = torch.from_numpy(residual)
    return Rollouts(
        paths=paths_t.view(b, k, n + 1),
        columns=torch.from_numpy(columns).view(b, k, n + 1),
        lengths=torch.from_numpy(lengths).view(b, k),
        residual=residual_t.view(b, k, s),
        rewards=torch.from_numpy(rewards).to(_FLOAT).view(b, k),
        saa_failure=(residual_t < 0).to(_FLOAT).mean(-1).view(b, k),
        allowed=torch.from_numpy(allowed).view(b, k, n + 1, w) if track_log_probs else None,
    )


def _path_log_probs(heatmap: torch.Tensor, paths: torch.Tensor, columns: torch.Tensor,
                    allowed: torch.Tensor) -> torch.Tensor:
    """Sum over steps of ``log softmax(H[from] restricted to allowed)[to]``, shape (B, R)."""
    b, n, w = heatmap.shape
    steps = paths.shape[2] - 1
    origin = paths[..., :-1].clamp_min(0)  # shape: (B, R, T)
    target = columns[..., 1:]  # shape: (B, R, T), -1 after the goal
    # Flat (instance, from) row of every step, shape (B, R, T); on the heatmap's device.
    rows = torch.arange(b, device=heatmap.device).view(b, 1, 1) * n + origin
    logits = heatmap.reshape(b * n, w)[rows]  # shape: (B, R, T, W)
    masked = logits.masked_fill(~allowed[:, :, :steps], -math.inf)
    # A step whose allowed set has no finite logit was forced (to the goal): log-prob 0.
    # Zeroing such rows keeps logsumexp and its gradient finite.
    real = torch.isfinite(masked).any(-1) & (target >= 0)  # shape: (B, R, T)
    masked = torch.where(real.unsqueeze(-1), masked, torch.zeros_like(masked))
    chosen = masked.gather(3, target.clamp_min(0).unsqueeze(-1)).squeeze(-1)  # shape: (B, R, T)
    step_log_probs = chosen - torch.logsumexp(masked, -1)
    return torch.where(real, step_log_probs, torch.zeros_like(step_log_probs)).sum(-1)


def _groups(sample_groups: torch.Tensor | None, b: int, s: int) -> tuple[np.ndarray, ...]:
    """Return each sample's group's first index and size, (B, S) each (one group: 0, S)."""
    if sample_groups is None:
        return np.zeros((b, s), np.int64), np.full((b, s), s, np.int64)
    labels = sample_groups.numpy()
    start = np.empty((b, s), np.int64)
    size = np.empty((b, s), np.int64)
    for i in range(b):
        order = np.argsort(labels[i], kind='stable')
        if not np.array_equal(order, np.arange(s)):
            raise ValueError('sample groups must be nondecreasing labels: runs of sample indices')
        _, first, count = np.unique(labels[i], return_index=True, return_counts=True)
        start[i] = np.repeat(first, count)
        size[i] = np.repeat(count, count)
    return start, size


@numba.njit(cache=True, nogil=True)
def _walk_kernel(
    heat, costs, via_goal, bound, via_min, via_max, vertex_rewards, targets, goal_columns,
    start, goal, max_violations, budgets, group_start, group_size,
    num_rollouts, greedy, uniforms, shifts, record, allowed, paths, columns, lengths, residual,
    rewards, first, stop,
):  # pragma: no cover - compiled; exercised through construct()
    s = residual.shape[1]
    n = heat.shape[1]
    w = heat.shape[2]
    candidates = np.empty(w, dtype=np.int64)  # allowed columns of the current step
    weights = np.empty(w)  # their unnormalized softmax weights
    scratch = np.empty(s, dtype=residual.dtype)
    for r in range(first, stop):
        b = r // num_rollouts
        g = goal[b]
        goal_column = goal_columns[b]
        current = start[b]
        budget = residual[r]
        budget[:] = budgets[b]
        visited = np.zeros(n, dtype=np.bool_)
        visited[current] = True
        paths[r, 0] = current
        columns[r, 0] = current
        length = 1
        reward = 0.0
        last_shift = 0
        limit = max_violations[b]
        for step in range(n + 1):
            low = budget.min()
            high = budget.max()
            pivot = np.partition(budget, limit)[limit]  # the (m + 1)-th smallest residual
            count = 0
            top = -np.inf
            for c in range(w):
                if c == goal_column or visited[targets[b, current, c]]:
                    continue
                q = bound[b, current, c]
                ok = q <= low or via_max[b, current, c] <= pivot
                if not ok and q <= high and via_min[b, current, c] <= pivot:
                    ok = _count_above(via_goal[b, current, c], budget) <= limit
                if ok and heat[b, current, c] > -np.inf:
                    candidates[count] = c
                    weights[count] = heat[b, current, c]
                    count += 1
                    if heat[b, current, c] > top:
                        top = heat[b, current, c]
            choice = goal_column
            if record:
                if count == 0:
                    allowed[r, step, goal_column] = True
                for c in range(count):
                    allowed[r, step, candidates[c]] = True
            if count > 0:
                if greedy:
                    for c in range(count):
                        if weights[c] == top:
                            choice = candidates[c]
                            break
                else:
                    total = 0.0
                    for c in range(count):
                        weights[c] = np.exp(weights[c] - top)
                        total += weights[c]
                    threshold = uniforms[r, step] * total
                    cumulative = 0.0
                    for c in range(count):
                        choice = candidates[c]  # the last candidate absorbs rounding
                        cumulative += weights[c]
                        if cumulative > threshold:
                            break
            vertex = g if choice == goal_column else targets[b, current, choice]
            paths[r, length] = vertex
            columns[r, length] = choice
            length += 1
            reward += vertex_rewards[b, vertex]
            if vertex == g:
                # Undo the last shift for the goal edge: the residual then is a permutation of
                # the vector the SAA check admitted `current` with, so it passes the check too.
                for t in range(s):
                    first = group_start[b, t]
                    partner = first + (t - first + last_shift) % group_size[b, t]
                    budget[t] -= costs[b, current, goal_column, partner]
                break
            last_shift = shifts[r, step]
            for t in range(s):
                scratch[t] = budget[t] - costs[b, current, choice, t]
            for t in range(s):
                first = group_start[b, t]
                budget[t] = scratch[first + (t - first + last_shift) % group_size[b, t]]
            visited[vertex] = True
            current = vertex
        lengths[r] = length
        rewards[r] = reward


@numba.njit(cache=True, nogil=True, inline='always')
def _count_above(values, thresholds):  # pragma: no cover - compiled
    # No early exit: a branch-free loop vectorizes, which beats stopping at the limit.
    count = 0
    for t in range(values.size):
        count += values[t] > thresholds[t]
    return count


@functools.lru_cache(maxsize=1)
def _thread_pool() -> ThreadPoolExecutor:
    return ThreadPoolExecutor(max_workers=os.cpu_count() or 1, thread_name_prefix='nco2-walk')


# A budget this many times the sum of all edge lengths is never exceeded in practice
# (shifted exponential: Pr < exp(-1e6)); larger ones are cut to it before float32.
_BUDGET_CAP = 1e6
_FLOAT32_SAFE = 1e30  # larger magnitudes are rescaled before the walk's float32 tensors


def _float32_range(problem: Problem) -> tuple[np.ndarray, ...]:
    """
    Return distances, budget, rewards, service the walk can hold in float32, same meaning.

    Paths, SAA checks and reward rankings are invariant to scaling lengths and budget
    together and rewards alone; only values beyond the float32 range are touched (the
    exact failure checks use the problem itself).
    """
    distances, rewards, service = problem.distances, problem.rewards, problem.service
    budget = np.minimum(problem.budget, _BUDGET_CAP * (float(distances.sum()) + 1.0))
    length_scale = max(float(distances.max()), float(budget.max()), float(service.max()))
    if length_scale > _FLOAT32_SAFE:
        distances, budget = distances / length_scale, budget / length_scale
        service = service / length_scale
    if float(rewards.max()) > _FLOAT32_SAFE:
        rewards = rewards / float(rewards.max())
    return distances, budget, rewards, service


def _budget_samples(
    budget: np.ndarray, num_samples: int, generator: torch.Generator
) -> torch.Tensor:
    budget = torch.tensor(budget, dtype=_FLOAT)
    if budget.numel() == 1:
        return budget.expand(num_samples).clone()
    if budget.numel() == num_samples:
        return budget.clone()
    index = torch.randint(0, budget.numel(), (num_samples,), generator=generator)
    return budget[index]
