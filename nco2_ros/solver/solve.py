"""
``solve(problem, params, stop, seed) -> Result``: the planner's entry point.

One module for every method's phases (walks, guided, local, MILP): they share the
process's pace model, the time shares of a deadline and the re-checked result,
and split apart they would pass those private pieces between modules.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
import functools
import math
import time
from typing import Sequence, TYPE_CHECKING

from nco2_ros.core.choices import METHODS, OBJECTIVES, TORCH_FREE_METHODS
from nco2_ros.core.generators import numpy_generator, Seed, torch_generator
from nco2_ros.core.problem import Problem
from nco2_ros.core.risk import EVALUATION_SAMPLES, failure_probability, FailureEstimate
from nco2_ros.core.stop import (Deadline, FirstOf, MaxIterations, MaxRuntime, Progress,
                                StoppingCriterion, time_limit)
from nco2_ros.search.checker import LocalSearchParams, screens_with_samples
from nco2_ros.search.insertion import greedy_insertion
from nco2_ros.search.local_search import local_search
from nco2_ros.search.milp import MilpOutcome, MilpParams, solve_milp
from nco2_ros.search.safest import least_risk_path

# torch and the heatmap are imported by the phases that walk: a solve with a method of
# TORCH_FREE_METHODS (local search, the MILP) never loads them (2-3 s of a command's start).
if TYPE_CHECKING:
    from nco2_ros.heatmap.network import HeatmapModel
    from nco2_ros.heatmap.walk import ProblemBatch

MILP_DEFAULT_TIME_LIMIT = 60.0  # seconds, when no stopping rule is given
LEAST_RISK_SECONDS = 0.5  # bound on the least-risk search when nothing meets p_f
# With a time limit, the N^2 S phases (cost samples, the heatmap) may take this share of the
# time left; the rest goes to walks, re-checks and local search.
_PHASE_SHARE = 0.5
# guided: no heatmap when it would take more of the time left than this.  Its walk is a head
# start for local search: at 5 s it paid at 200-500 sites (heatmap 12-19 % of the limit:
# guided 1.13 / 1.02 x ILS) and cost at 1,000 (30 %: 0.97 x).
_HEATMAP_SHARE = 0.25
# On a candidate graph, no walk when its samples and heatmap would take more of the time left
# than this.  At 5 s (benchmarks/candidate_graphs.py) it paid at 1,000 sites (3 % of the limit:
# 1.09 x ILS), was level at 2,000 and 5,000 (6 %, 16 %) and cost at 10,000 (38 %: 0.97 x).
_CANDIDATE_WALK_SHARE = 0.1
_MIN_SAMPLES = 8  # fewer cost samples per edge screen too coarsely to be worth a phase
# Graphs of more vertices than this walk on candidate graphs (each vertex's nearest and the
# goal): the dense graph's N^2 S cost samples and N^2 heatmap outgrow memory and time there.
DENSE_VERTICES = 500
CANDIDATES = 16  # walks on a candidate graph: each vertex keeps its this many nearest
# HiGHS's presolve overruns its time limit by up to ~0.1 s on small models: a MILP needs
# this much time left after building its model, or it is skipped.
_MILP_MIN_SECONDS = 0.25


@dataclass(frozen=True)
class SolveParams:
    """How to search; the stopping rule is passed to :func:`solve` separately."""

    method: str = 'guided'  # the node's and the command lines' default too
    num_rollouts: int = 100  # K paths constructed per iteration
    num_samples: int = 100  # S cost samples per edge for the in-walk SAA check
    greedy: bool = True  # baseline: arg-max of the heuristic (the paper); False samples it
    evaluation_samples: int = EVALUATION_SAMPLES  # Monte Carlo re-check when no exact model
    active_search_iterations: int = 0  # nco2: Algorithm 3 iterations before the final walk
    active_search_lr: float = 0.1
    objective: str = 'reinforce_pop'  # active-search objective
    # nco2, guided: weights file (default: the shipped model of the walks' graph, dense or not)
    model_path: str | None = None
    milp_samples: int = 100  # milp: Q cost samples of the SAA
    milp_alpha: float | None = None  # milp: share of samples allowed over budget (None: p_f)
    milp_warm_start: bool = True  # milp: start HiGHS from the local-search path
    # Walks (nco2, baseline, guided) on graphs of more than dense_vertices vertices keep
    # each vertex's `candidates` nearest and its goal edge (nco2_ros.heatmap.walk).
    dense_vertices: int = DENSE_VERTICES
    candidates: int = CANDIDATES

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f'method must be one of {", ".join(METHODS)}, got {self.method!r}')
        for name in ('num_rollouts', 'num_samples', 'evaluation_samples', 'dense_vertices',
                     'candidates'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f'{name} must be an integer >= 1, got {value!r}')
        iterations = self.active_search_iterations
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
            raise ValueError(
                f'active_search_iterations must be an integer >= 0, got {iterations!r}')
        if not (math.isfinite(self.active_search_lr) and self.active_search_lr > 0):
            raise ValueError(f'active_search_lr must be > 0, got {self.active_search_lr!r}')
        if self.objective not in OBJECTIVES:
            raise ValueError(f'objective must be one of {", ".join(OBJECTIVES)}')
        MilpParams(self.milp_samples, self.milp_alpha)  # validates them


@dataclass(frozen=True)
class SolveStats:
    iterations: int = 0  # baseline: walks; nco2: active-search iterations; local: descents
    rollouts: int = 0  # paths constructed
    unique_paths: int = 0
    evaluated_paths: int = 0  # paths whose failure was re-evaluated independently
    t_model: float = 0.0  # seconds to sample costs and predict the heatmap
    t_as: float = 0.0  # seconds of active search
    t_path: float = 0.0  # seconds constructing paths (Algorithm 1) outside active search
    t_eval: float = 0.0  # seconds re-evaluating failure probabilities (within the above)
    milp: MilpOutcome | None = None  # milp: bound, gap, status, times to first/best solution
    # The method found no path within p_f and the least-risk search ran: the path is
    # the safest found, or a local-search improvement of it when that one meets p_f.
    least_risk: bool = False
    # The path is the greedy insertion's that a solve with a time limit builds first:
    # the method found nothing better in time (or the limit left no time for it).
    construction: bool = False


@dataclass(frozen=True)
class Result:
    """
    The best path found whose independently evaluated failure meets ``p_f``.

    When the method finds no path within ``p_f``, the least-risk search
    (:func:`nco2_ros.search.safest.least_risk_path`) looks for a safer way to the goal
    than the direct edge; a path it finds within ``p_f`` is improved by one
    local-search descent, otherwise ``path`` is the safest path found and
    ``meets_pf`` is False (``stats.least_risk`` says the search ran).  The
    direct edge is returned only when nothing safer was found.  ``milp`` is the
    exception: its path meets the
    chance constraint on the SAA samples only and is returned as the solver
    found it, with its exact failure (``meets_pf`` False when it breaks ``p_f``).
    """

    path: tuple[int, ...]
    reward: float
    failure: float
    failure_method: str  # 'exact' or 'monte_carlo' ('closed_loop': mission.decide.certify)
    failure_stderr: float
    meets_pf: bool
    runtime: float  # seconds
    method: str
    stats: SolveStats = field(default_factory=SolveStats)


def solve(
    problem: Problem,
    params: SolveParams | None = None,
    stop: StoppingCriterion | None = None,
    seed: Seed = 0,
    initial: Sequence[int] | None = None,
) -> Result:
    """
    Plan a start-to-goal path for ``problem``.

    ``baseline``: every iteration draws fresh cost samples and constructs
    ``num_rollouts`` paths greedily with the paper's baseline heuristic; ``stop``
    (default: one iteration) ends the loop.  ``nco2``: the network predicts the
    heatmap once, active search fine-tunes it for ``active_search_iterations``
    (``stop`` may end it earlier), then ``num_rollouts`` paths are sampled; without
    active search, ``stop`` counts such walks (default: one).
    ``local``: insertion, 2-opt and drop/add local search; ``stop`` counts descents
    (default one; more are restarts from perturbed paths).  ``milp``: the SAA-MILP
    with ``milp_samples`` samples, solved by HiGHS from a ``local`` warm start until
    ``stop`` (default: 60 s; it counts improving solutions).

    Candidate paths are re-evaluated in order of decreasing reward with the exact
    failure probability (or 10,000 fresh Monte Carlo samples) and the best one
    within ``p_f`` over all iterations is kept, so a path that passed the in-walk
    SAA check only by luck is never returned.  When nothing meets ``p_f``, the
    least-risk search runs for at most ``LEAST_RISK_SECONDS`` (see :class:`Result`).

    A ``stop`` with a time limit (:func:`nco2_ros.core.stop.time_limit`) holds inside
    iterations too: unless the method's first iteration surely fits (a small
    graph, a long limit), the solve first builds a plan by greedy insertion
    (:mod:`nco2_ros.search.insertion`, milliseconds), then runs the method's phases
    that fit in the time left (cost samples and the heatmap, predicted from
    what this process measured; fewer samples when all would not fit), and
    walks, re-checks and descents end when the limit passes.  The result is the
    better of the method's path and the insertion's (``stats.construction``).

    ``initial`` (a start-to-goal path, e.g. the rest of the plan being followed)
    is where that insertion starts: its vertices of least reward per length
    saved are dropped until it meets ``p_f``, then more are inserted.  A replan
    after a small change then costs milliseconds on a large graph (on a small
    one, where the method's first iteration fits, no insertion runs).
    """
    params = params or SolveParams()
    if initial is not None:
        problem.check_path(initial)  # also where no insertion runs: a wrong path is an error
    # The walks draw with torch, the searches with numpy (an int seed fixes either).
    generator = (numpy_generator(seed) if params.method in TORCH_FREE_METHODS
                 else torch_generator(seed))
    started = time.perf_counter()
    deadline = Deadline.of(stop, started)
    fallback = (greedy_insertion(problem, generator, params.evaluation_samples, deadline, initial)
                if _may_not_fit(problem, params, deadline) else None)
    if params.method in ('local', 'milp'):
        result = _search(problem, params, stop, generator, started, deadline, fallback)
    elif params.method == 'guided':
        result = _guided(problem, params, stop, generator, started, deadline, fallback)
    else:
        result = _walks(problem, params, stop, generator, started, deadline, fallback)
    return _no_worse_than(problem, result, fallback, started)


def _walks(problem, params, stop, generator, started, deadline, fallback) -> Result:
    """``baseline`` and ``nco2``: walks, their paths re-checked, the best kept."""
    from nco2_ros.heatmap.active_search import BestFeasible

    incumbent = BestFeasible(problem, generator, params.evaluation_samples)
    search = _baseline if params.method == 'baseline' else _nco2
    iterations, walks, t_model, t_as, t_path = search(problem, params, stop, generator,
                                                      incumbent, deadline)
    chosen, estimate, meets_pf, least_risk = (incumbent.best, incumbent.estimate(incumbent.best),
                                              incumbent.meets_pf, False)
    if not meets_pf and not _meets(problem, fallback):
        least_risk = True
        chosen, estimate = _least_risk(problem, params, generator, incumbent.evaluated,
                                       deadline)
        meets_pf = estimate.probability <= problem.p_f
    stats = SolveStats(
        iterations=iterations,
        rollouts=walks * params.num_rollouts,
        unique_paths=len(incumbent.seen),
        evaluated_paths=len(incumbent.evaluated),
        t_model=t_model,
        t_as=t_as,
        t_path=t_path,
        t_eval=incumbent.eval_time,
        least_risk=least_risk,
    )
    return _result(problem, params, chosen, estimate, meets_pf, started, stats)


def warm_up(params: SolveParams | None = None) -> Result:
    """
    Pay a process's one-time costs of ``params.method`` outside any timed solve.

    The first solve of a process loads numba's CPU target and the cached
    compiled kernels (walk, exact failure) and runs the model's first forward
    and backward passes, about 0.35 s together; this solves a six-vertex
    problem (at most two active-search iterations) so that a solve with a time
    budget spends it on search.
    """
    params = params or SolveParams(method='nco2')  # its kernels include active search's
    params = dataclasses.replace(
        params, active_search_iterations=min(params.active_search_iterations, 2))
    return solve(warm_up_problem(), params, MaxIterations(1), seed=0)


def warm_up_problem(p_f: float = 0.1) -> Problem:
    """Return the problem a warm-up solves: six vertices, enough for every local-search move."""
    # 2-opt needs four vertices on the path; all four sites fit the budget.
    return Problem.from_coordinates(
        [[0.0, 0.0], [1.0, 1.0], [2.0, -1.0], [3.0, 1.0], [4.0, -1.0], [5.0, 0.0]],
        [0.0, 1.0, 1.0, 1.0, 1.0, 0.0], start=0, goal=5, budget=30.0, p_f=p_f)


def _least_risk(problem, params, generator, known, deadline):
    seconds = min(LEAST_RISK_SECONDS, max(deadline.left(), 0.0))
    safest = least_risk_path(problem, generator, MaxRuntime(seconds),
                             candidates=list(known), known=known,
                             evaluation_samples=params.evaluation_samples)
    if safest.failure.probability > problem.p_f:
        return safest.path, safest.failure
    improved = local_search(problem, _local_params(problem, params, deadline), None, generator,
                            initial=safest.path, deadline=deadline)
    return improved.path, improved.failure


def _meets(problem: Problem, planned: tuple[tuple[int, ...], FailureEstimate] | None) -> bool:
    return planned is not None and planned[1].probability <= problem.p_f


def _no_worse_than(problem, result, fallback, started) -> Result:
    """Return ``result``, or the insertion's plan ``fallback`` when it is better."""
    if not _meets(problem, fallback):
        return result
    path, estimate = fallback
    if result.meets_pf and problem.path_reward(path) <= result.reward + 1e-12:
        return result
    return dataclasses.replace(
        result, path=path, reward=problem.path_reward(path), failure=estimate.probability,
        failure_method=estimate.method, failure_stderr=estimate.standard_error, meets_pf=True,
        runtime=time.perf_counter() - started,
        stats=dataclasses.replace(result.stats, construction=True))


class _Pace:
    """
    Seconds per unit of work of the ``N^2 S`` phases, as this process measures them.

    A solve with a time limit predicts from these whether a phase fits (cost
    samples: per edge and sample; the heatmap: per edge, about twice as much on
    a candidate graph, whose attention gathers its rows' targets; the MILP's
    model: per edge and SAA sample).  The first values were measured on the project's
    2-core machine; every phase large enough to time well moves them halfway to
    what it took.
    """

    MEASURED = 100_000  # units below which a phase's time is mostly overhead

    def __init__(self) -> None:
        self.seconds = {'samples': 4e-8, 'heatmap': 1.5e-6, 'candidate heatmap': 3e-6,
                        'milp': 5e-7}

    def predict(self, kind: str, units: float) -> float:
        return self.seconds[kind] * units

    def record(self, kind: str, units: float, seconds: float) -> None:
        if units >= self.MEASURED:
            self.seconds[kind] = 0.5 * self.seconds[kind] + 0.5 * seconds / units


_PACE = _Pace()


def _may_not_fit(problem: Problem, params: SolveParams, deadline: Deadline) -> bool:
    """Whether the method's first iteration may not fit before ``deadline`` (predicted)."""
    if not deadline.bounded:
        return False
    if params.method == 'milp':
        return True  # HiGHS's run is the limit's own
    # Local search's work grows with N^2 (its moves' scans), the insertion's far less: a
    # graph whose dense phases would not fit starts from the insertion, whatever walks on it.
    edges = problem.num_vertices ** 2
    first = _PACE.predict('samples', edges * params.num_samples)
    if params.method in ('nco2', 'guided'):
        first += _PACE.predict('heatmap', edges)
    # A quarter of the share: walks, their checks and the first descent need time too.
    return first > 0.25 * _PHASE_SHARE * deadline.left()


def _walk_candidates(problem: Problem, params: SolveParams) -> int | None:
    """Return the candidates per vertex of the walks' graph, or None for the dense graph."""
    return params.candidates if problem.num_vertices > params.dense_vertices else None


def _heatmap_kind(problem: Problem, params: SolveParams) -> str:
    """Return the :class:`_Pace` entry of the network's heatmap on the walks' graph."""
    return 'heatmap' if _walk_candidates(problem, params) is None else 'candidate heatmap'


def _walk_edges(problem: Problem, params: SolveParams) -> int:
    """Return the edges that the walks' graph keeps (cost samples and heatmap logits each)."""
    from nco2_ros.heatmap.walk import candidate_width

    n = problem.num_vertices
    candidates = _walk_candidates(problem, params)
    return n * n if candidates is None else n * candidate_width(n, candidates)


def affordable_samples(edges: int, wanted: int, deadline: Deadline, heatmap: str | None = None,
                       copies: int = 1) -> int | None:
    """
    Return the cost samples per edge a phase on ``edges`` may draw before ``deadline``, or None.

    ``wanted`` without a deadline; with one, as many as fit in ``_PHASE_SHARE`` of
    the time left (after the ``heatmap`` of that pace, if any), or None to skip
    the phase when fewer than ``_MIN_SAMPLES`` fit.  ``copies``: sample sets drawn
    (a walk's and a local search's).
    """
    if not deadline.bounded:
        return wanted
    left = _PHASE_SHARE * deadline.left() - (_PACE.predict(heatmap, edges) if heatmap else 0.0)
    fit = math.floor(left / (copies * _PACE.predict('samples', edges)))
    return min(wanted, fit) if fit >= min(wanted, _MIN_SAMPLES) else None


def _result(problem, params, path, estimate, meets_pf, started, stats) -> Result:
    return Result(
        path=path,
        reward=problem.path_reward(path),
        failure=estimate.probability,
        failure_method=estimate.method,
        failure_stderr=estimate.standard_error,
        meets_pf=meets_pf,
        runtime=time.perf_counter() - started,
        method=params.method,
        stats=stats,
    )


def _search(problem, params, stop, generator, started, deadline, fallback) -> Result:
    local_stop = stop if params.method == 'local' else None
    initial = fallback[0] if _meets(problem, fallback) else None
    found = local_search(problem, _local_params(problem, params, deadline), local_stop,
                         generator, initial=initial, deadline=deadline)
    t_local = time.perf_counter() - started
    path, estimate = found.path, found.failure
    outcome, t_eval = None, 0.0
    arcs_samples = problem.num_vertices ** 2 * params.milp_samples
    if params.method == 'milp' and (not deadline.bounded or deadline.left() - _PACE.predict(
            'milp', arcs_samples) >= _MILP_MIN_SECONDS):
        outcome = solve_milp(problem, MilpParams(params.milp_samples, params.milp_alpha),
                             _time_left(stop, started) or MaxRuntime(MILP_DEFAULT_TIME_LIMIT),
                             generator, warm_start=path if params.milp_warm_start else None)
        _PACE.record('milp', arcs_samples, outcome.t_build)
        path = outcome.path or path
        tick = time.perf_counter()
        estimate = failure_probability(problem, path, generator, params.evaluation_samples)
        t_eval = time.perf_counter() - tick
    stats = SolveStats(iterations=found.descents, unique_paths=found.exact_checks,
                       evaluated_paths=found.exact_checks, t_path=t_local, t_eval=t_eval,
                       milp=outcome, least_risk=found.origin == 'least_risk')
    return _result(problem, params, path, estimate, estimate.probability <= problem.p_f,
                   started, stats)


def _time_left(stop, started):
    """``stop`` with the time a solve spent before it taken off its time limit."""
    return _After(stop, time.perf_counter() - started) if stop is not None else None


def _baseline(problem, params, stop, generator, incumbent, deadline):
    from nco2_ros.heatmap.heuristics import baseline_heatmap
    from nco2_ros.heatmap.walk import construct

    stop = stop or MaxIterations(1)
    started = time.perf_counter()
    iterations = 0
    while True:
        samples = affordable_samples(_walk_edges(problem, params), params.num_samples, deadline)
        if samples is None:
            break
        batch = _sampled_batch(problem, samples, generator, _walk_candidates(problem, params))
        heatmap = baseline_heatmap(batch.rewards, batch.costs, batch.neighbours)
        incumbent.offer(construct(batch, heatmap, params.num_rollouts, generator,
                                  greedy=params.greedy, deadline=deadline), deadline)
        iterations += 1
        if stop(Progress(iterations, time.perf_counter() - started)) or deadline.passed():
            break
    return iterations, iterations, 0.0, 0.0, time.perf_counter() - started


def _nco2(problem, params, stop, generator, incumbent, deadline):
    from nco2_ros.heatmap.active_search import active_search
    from nco2_ros.heatmap.walk import construct

    samples = affordable_samples(_walk_edges(problem, params), params.num_samples, deadline,
                                 heatmap=_heatmap_kind(problem, params))
    if samples is None:
        return 0, 0, 0.0, 0.0, 0.0
    batch, heatmap, t_model = _predicted_heatmap(problem, params, generator, samples)
    tick = time.perf_counter()
    iterations = 0
    if params.active_search_iterations > 0 and not deadline.passed():
        rule = MaxIterations(params.active_search_iterations)
        heatmap, iterations = active_search(
            batch, heatmap, FirstOf(rule, stop) if stop is not None else rule, generator,
            num_rollouts=params.num_rollouts, objective=params.objective,
            lr=params.active_search_lr, incumbent=incumbent, deadline=deadline,
        )
    t_as = time.perf_counter() - tick
    tick = time.perf_counter()
    walks = 0
    while not deadline.passed():
        # Without active search the stopping rule counts walks from the predicted heatmap.
        incumbent.offer(construct(batch, heatmap, params.num_rollouts, generator,
                                  deadline=deadline), deadline)
        walks += 1
        if (stop is None or params.active_search_iterations > 0
                or stop(Progress(walks, time.perf_counter() - tick))):
            break
    # iterations: active-search steps, or the walks when there was none; every step walks once.
    return iterations or walks, iterations + walks, t_model, t_as, time.perf_counter() - tick


def _sampled_batch(problem, samples, generator, candidates) -> ProblemBatch:
    """Draw the cost samples of a walk, timing them for :class:`_Pace`."""
    from nco2_ros.heatmap.walk import ProblemBatch

    tick = time.perf_counter()
    batch = ProblemBatch.from_problems([problem], samples, generator, candidates)
    edges = batch.costs.shape[1] * batch.costs.shape[2]
    _PACE.record('samples', edges * samples, time.perf_counter() - tick)
    return batch


def _predicted_heatmap(problem, params, generator, samples=None):
    """Sample the costs and predict the network's heatmap: (batch, heatmap, seconds)."""
    import torch

    from nco2_ros.heatmap.network import CANDIDATE_WEIGHTS

    tick = time.perf_counter()
    candidates = _walk_candidates(problem, params)
    default = None if candidates is None else str(CANDIDATE_WEIGHTS)
    model = _cached_model(params.model_path or default)
    batch = _sampled_batch(problem, samples or params.num_samples, generator, candidates)
    sampled = time.perf_counter()
    with torch.no_grad():
        heatmap = model.heatmap(batch)
    _PACE.record(_heatmap_kind(problem, params), heatmap.numel(), time.perf_counter() - sampled)
    return batch, heatmap, time.perf_counter() - tick


@functools.lru_cache(maxsize=4)
def _cached_model(path: str | None) -> HeatmapModel:
    from nco2_ros.heatmap.network import load_model

    return load_model(path)


@dataclass(frozen=True)
class _After:
    """``stop`` with ``offset`` seconds already spent (the walk before a local search)."""

    stop: StoppingCriterion
    offset: float

    def __call__(self, progress: Progress) -> bool:
        return self.stop(Progress(progress.iterations, progress.elapsed + self.offset))

    def time_limit(self) -> float | None:
        limit = time_limit(self.stop)
        return None if limit is None else max(limit - self.offset, 0.0)


def _guided(problem, params, stop, generator, started, deadline, fallback) -> Result:
    """
    Neural-guided local search: the heatmap's walk, then iterated local search from it.

    One walk of ``num_rollouts`` paths from the network's heatmap and one of
    the paper's greedy heuristic on the same samples give the first feasible
    path; iterated local search improves the better one until ``stop``
    (default: one descent), its restarts inserting vertices in proportion to
    how often the heatmap's walk visited them.  A second chain from local
    search's own start (the direct path) hedges it, a quarter of the descents
    going to whichever chain has the poorer best path: the walk's head start
    pays when descents are few (large graphs), the direct start's basin is
    often better when there is time for many.  With a time limit too short for
    the walks (they and local search each draw cost samples), local search
    starts from the insertion's plan without the hedge, as ``local`` does,
    screening with the moment proxy when its samples do not fit either.
    """
    import torch

    from nco2_ros.heatmap.active_search import BestFeasible
    from nco2_ros.heatmap.heuristics import baseline_heatmap
    from nco2_ros.heatmap.walk import construct

    incumbent = BestFeasible(problem, generator, params.evaluation_samples)
    # The walks' samples, and local search's own when it screens with samples (small graphs).
    copies = 2 if screens_with_samples(problem, LocalSearchParams()) else 1
    edges, kind = _walk_edges(problem, params), _heatmap_kind(problem, params)
    samples = affordable_samples(edges, params.num_samples, deadline, heatmap=kind,
                                 copies=copies)
    cost, share = _PACE.predict(kind, edges), _HEATMAP_SHARE
    if _walk_candidates(problem, params) is not None:
        cost += _PACE.predict('samples', edges * (samples or 0))
        share = _CANDIDATE_WALK_SHARE
    if cost > share * deadline.left():
        samples = None  # the head start would cost more of the time than it gives back
    weights, t_model = None, 0.0
    if samples is not None:
        batch, heatmap, t_model = _predicted_heatmap(problem, params, generator, samples)
        rollouts = construct(batch, heatmap, params.num_rollouts, generator, deadline=deadline)
        incumbent.offer(rollouts, deadline)
        # The paper's heuristic on the same samples costs one more walk: the search starts
        # from the better of the two, so it never ends below that heuristic's best path.
        if not deadline.passed():
            incumbent.offer(construct(batch, baseline_heatmap(batch.rewards, batch.costs,
                                                              batch.neighbours),
                                      params.num_rollouts, generator, greedy=True,
                                      deadline=deadline), deadline)
        paths = rollouts.paths[0]  # shape: (K, N + 1), -1 after the goal
        visits = torch.bincount(paths[paths >= 0], minlength=problem.num_vertices).double()
        weights = (visits / len(paths) + 1.0 / problem.num_vertices).numpy()
    tick = time.perf_counter()
    initial = incumbent.best if incumbent.meets_pf else None
    if _meets(problem, fallback) and (
            initial is None or problem.path_reward(fallback[0]) > problem.path_reward(initial)):
        initial = fallback[0]
    # The direct path's chain hedges the walk's head start; without the walk (its heatmap did
    # not fit) the search is iterated local search's own, from the insertion's plan.
    found = local_search(problem, _local_params(problem, params, deadline),
                         _time_left(stop, started), generator, initial=initial,
                         insertion_weights=weights, hedge_direct=samples is not None,
                         deadline=deadline)
    stats = SolveStats(iterations=found.descents, rollouts=params.num_rollouts if samples else 0,
                       unique_paths=len(incumbent.seen),
                       evaluated_paths=len(incumbent.evaluated) + found.exact_checks,
                       t_model=t_model, t_path=time.perf_counter() - tick,
                       t_eval=incumbent.eval_time, least_risk=found.origin == 'least_risk')
    return _result(problem, params, found.path, found.failure,
                   found.failure.probability <= problem.p_f, started, stats)


def _local_params(problem, params, deadline) -> LocalSearchParams:
    """Local search's screening: its cost samples when they fit the time left, else the proxy."""
    local = LocalSearchParams(evaluation_samples=params.evaluation_samples)
    samples = affordable_samples(problem.num_vertices ** 2, local.num_samples, deadline)
    if samples is None:
        return dataclasses.replace(local, screen='proxy')
    return dataclasses.replace(local, num_samples=samples)
