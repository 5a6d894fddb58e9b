"""
Per-instance search: the incumbent of re-checked paths and active search (Algorithm 3).

Shapes: a single instance (B = 1), K rollouts, N vertices, S samples.
"""

from __future__ import annotations

import time

import torch
from torch.optim.adamw import adamw

from nco2_ros.heatmap.losses import objective_loss
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import failure_probability, FailureEstimate
from nco2_ros.core.stop import Deadline, Progress, StoppingCriterion
from nco2_ros.heatmap.walk import construct, ProblemBatch, Rollouts


class BestFeasible:
    """
    The best path seen whose independently re-evaluated failure is within ``p_f``.

    Offered paths are re-evaluated (exactly, or by fresh Monte Carlo) in order of
    decreasing reward until one passes, so a path that passed the in-walk SAA check only
    by luck is never kept.  Without any, :attr:`best` is the direct start-goal path
    (``solve`` then searches for the least-risk path).
    """

    def __init__(self, problem: Problem, generator: torch.Generator, evaluation_samples: int):
        self.problem = problem
        self.generator = generator
        self.evaluation_samples = evaluation_samples
        self.evaluated: dict[tuple[int, ...], FailureEstimate] = {}
        self.seen: set[tuple[int, ...]] = set()
        self.eval_time = 0.0
        self.direct = (problem.start, problem.goal)
        self.seen.add(self.direct)
        self.path: tuple[int, ...] | None = None
        self.reward = -1.0
        if self.estimate(self.direct).probability <= problem.p_f:
            self.path, self.reward = self.direct, problem.path_reward(self.direct)

    def estimate(self, path: tuple[int, ...]) -> FailureEstimate:
        if path not in self.evaluated:
            tick = time.perf_counter()
            self.evaluated[path] = failure_probability(
                self.problem, path, self.generator, self.evaluation_samples)
            self.eval_time += time.perf_counter() - tick
        return self.evaluated[path]

    def offer(self, rollouts: Rollouts, deadline: Deadline | None = None) -> None:
        """Consider the paths of instance 0 of ``rollouts`` (re-checks end at ``deadline``)."""
        fresh = []
        # One conversion to Python lists: per-rollout tensor slicing dominates otherwise.
        rows = rollouts.paths[0].tolist()
        for k, (row, length) in enumerate(zip(rows, rollouts.lengths[0].tolist())):
            path = tuple(row[:length])
            if path not in self.seen:
                self.seen.add(path)
                fresh.append((self.problem.path_reward(path), k, path))
        for reward, _, path in sorted(fresh, key=lambda item: (-item[0], item[1])):
            if reward <= self.reward or (deadline is not None and deadline.passed()):
                break
            if self.estimate(path).probability <= self.problem.p_f:
                self.path, self.reward = path, reward
                break

    @property
    def meets_pf(self) -> bool:
        return self.path is not None

    @property
    def best(self) -> tuple[int, ...]:
        return self.path if self.path is not None else self.direct


def active_search(
    batch: ProblemBatch,
    heatmap: torch.Tensor,
    stop: StoppingCriterion,
    generator: torch.Generator,
    num_rollouts: int = 100,
    objective: str = 'reinforce_pop',
    lr: float = 0.1,
    incumbent: BestFeasible | None = None,
    deadline: Deadline | None = None,
) -> tuple[torch.Tensor, int]:
    """
    Fine-tune the heatmap itself on one instance (the network stays frozen).

    Each iteration samples ``num_rollouts`` paths with the current heatmap, offers them to
    ``incumbent`` and takes one AdamW step on the objective.  Returns the tuned heatmap
    (1, N, N) and the number of iterations run.  A ``deadline`` that passes ends
    the walk and the iterations early.
    """
    tuned = heatmap.detach().clone().requires_grad_(True)
    optimizer = AdamW(tuned, lr=lr)
    started = time.perf_counter()
    iterations = 0
    while True:
        rollouts = construct(batch, tuned, num_rollouts, generator, track_log_probs=True,
                             deadline=deadline)
        if incumbent is not None:
            incumbent.offer(rollouts, deadline)
        loss, _ = objective_loss(objective, rollouts, tuned, batch.p_f)
        tuned.grad = None
        loss.backward()
        optimizer.step()
        iterations += 1
        if (stop(Progress(iterations, time.perf_counter() - started))
                or (deadline is not None and deadline.passed())):
            return tuned.detach(), iterations


class AdamW:
    """
    ``torch.optim.AdamW`` on one tensor, through torch's own functional update.

    Constructing a ``torch.optim.Optimizer`` imports ``torch._dynamo`` (1.4-1.7 s in
    a fresh process here), which every one-shot solve with active search paid.
    The functional form runs the same arithmetic with AdamW's defaults (tested
    against the class) without that import.
    """

    def __init__(self, param: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8, weight_decay: float = 0.01) -> None:
        self.param, self.lr, self.betas, self.eps = param, lr, betas, eps
        self.weight_decay = weight_decay
        self.exp_avg = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.exp_avg_sq = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.steps = torch.tensor(0.0)

    @torch.no_grad()
    def step(self) -> None:
        adamw([self.param], [self.param.grad], [self.exp_avg], [self.exp_avg_sq], [],
              [self.steps], foreach=False, amsgrad=False, beta1=self.betas[0],
              beta2=self.betas[1], lr=self.lr, weight_decay=self.weight_decay, eps=self.eps,
              maximize=False)
