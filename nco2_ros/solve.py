"""``solve(problem, params, stop, seed) -> Result``: the planner's entry point."""

from __future__ import annotations

from dataclasses import dataclass, field
import time

import torch

from nco2_ros.heuristics import baseline_heatmap
from nco2_ros.problem import Problem
from nco2_ros.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.stop import MaxIterations, Progress, StoppingCriterion
from nco2_ros.walk import construct, ProblemBatch

METHODS = ('baseline',)


@dataclass(frozen=True)
class SolveParams:
    """How to search; the stopping rule is passed to :func:`solve` separately."""

    method: str = 'baseline'
    num_rollouts: int = 100  # K paths constructed per iteration
    num_samples: int = 100  # S cost samples per edge for the in-walk SAA check
    greedy: bool = True  # baseline: arg-max of the heuristic (the paper); False samples it
    evaluation_samples: int = EVALUATION_SAMPLES  # Monte Carlo re-check when no exact model

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f'method must be one of {", ".join(METHODS)}, got {self.method!r}')
        for name in ('num_rollouts', 'num_samples', 'evaluation_samples'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')


@dataclass(frozen=True)
class SolveStats:
    iterations: int = 0
    rollouts: int = 0  # paths constructed
    unique_paths: int = 0
    evaluated_paths: int = 0  # paths whose failure was re-evaluated independently
    t_path: float = 0.0  # seconds spent constructing paths (Algorithm 1)
    t_eval: float = 0.0  # seconds spent re-evaluating failure probabilities


@dataclass(frozen=True)
class Result:
    """
    The best path found whose independently evaluated failure meets ``p_f``.

    When no constructed path meets it, ``path`` is the direct start-goal edge
    and ``meets_pf`` is False.
    """

    path: tuple[int, ...]
    reward: float
    failure: float
    failure_method: str  # 'exact' or 'monte_carlo'
    failure_stderr: float
    meets_pf: bool
    runtime: float  # seconds
    method: str
    stats: SolveStats = field(default_factory=SolveStats)


def solve(
    problem: Problem,
    params: SolveParams | None = None,
    stop: StoppingCriterion | None = None,
    seed: int | torch.Generator = 0,
) -> Result:
    """
    Plan a start-to-goal path for ``problem``.

    Every iteration draws fresh cost samples, builds the heuristic and
    constructs ``num_rollouts`` paths with Algorithm 1; ``stop`` (default: one
    iteration) ends the loop.  Candidate paths are re-evaluated in order of
    decreasing reward with the exact failure probability (or 10,000 fresh
    Monte Carlo samples) and the first one within ``p_f`` is kept, so a path
    that passed the in-walk SAA check only by luck is never returned.
    """
    params = params or SolveParams()
    stop = stop or MaxIterations(1)
    generator = seed if isinstance(seed, torch.Generator) else torch.Generator().manual_seed(seed)
    started = time.perf_counter()
    evaluated: dict[tuple[int, ...], FailureEstimate] = {}
    seen: set[tuple[int, ...]] = set()
    t_path = t_eval = 0.0

    def evaluate(path: tuple[int, ...]) -> FailureEstimate:
        nonlocal t_eval
        if path not in evaluated:
            tick = time.perf_counter()
            evaluated[path] = failure_probability(
                problem, path, generator, params.evaluation_samples
            )
            t_eval += time.perf_counter() - tick
        return evaluated[path]

    direct = (problem.start, problem.goal)
    seen.add(direct)
    best: tuple[int, ...] | None = direct if evaluate(direct).probability <= problem.p_f else None
    best_reward = problem.path_reward(direct) if best else -1.0
    iterations = rollouts = 0
    while True:
        tick = time.perf_counter()
        batch = ProblemBatch.from_problems([problem], params.num_samples, generator)
        heatmap = baseline_heatmap(batch.rewards, batch.costs)
        walks = construct(batch, heatmap, params.num_rollouts, generator, greedy=params.greedy)
        t_path += time.perf_counter() - tick
        fresh = []
        for rollout in range(params.num_rollouts):
            path = tuple(walks.path(0, rollout))
            if path not in seen:
                seen.add(path)
                fresh.append((problem.path_reward(path), rollout, path))
        for reward, _, path in sorted(fresh, key=lambda item: (-item[0], item[1])):
            if reward <= best_reward:
                break
            if evaluate(path).probability <= problem.p_f:
                best, best_reward = path, reward
                break
        iterations += 1
        rollouts += params.num_rollouts
        if stop(Progress(iterations, time.perf_counter() - started)):
            break

    chosen = best if best is not None else direct
    estimate = evaluate(chosen)
    return Result(
        path=chosen,
        reward=problem.path_reward(chosen),
        failure=estimate.probability,
        failure_method=estimate.method,
        failure_stderr=estimate.standard_error,
        meets_pf=best is not None,
        runtime=time.perf_counter() - started,
        method=params.method,
        stats=SolveStats(
            iterations=iterations,
            rollouts=rollouts,
            unique_paths=len(seen),
            evaluated_paths=len(evaluated),
            t_path=t_path,
            t_eval=t_eval,
        ),
    )
