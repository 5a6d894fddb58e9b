"""
The SAA-MILP for SOPCC (Varakantham & Kumar, ADT 2013), solved with HiGHS.

Binary arc variables ``x_ij``, visit variables ``y_v``, MTZ ordering ``u_v``, and
for each of ``Q`` cost samples a binary violation indicator ``z_q``:

    max   sum_v R(v) y_v
    s.t.  sum_j x_sj = 1,  sum_i x_ig = 1,  in(v) = out(v) = y_v   (v interior)
          u_i - u_j + n x_ij <= n - 1                              (MTZ, i, j interior)
          sum_ij c^q_ij x_ij - M_q z_q <= B_q                       (q = 1 .. Q)
          sum_q z_q <= floor(alpha Q)

``c^q`` are i.i.d. cost samples, ``B_q`` a budget draw paired with sample q, and
``M_q`` the largest cost any path can have in sample q beyond ``B_q``.  The chance
constraint holds on the Q samples only, so the optimizer's path is biased towards
breaking the true ``P_f`` (the more, the fewer samples): callers evaluate its
failure exactly.  A start equal to the goal (a loop) gets a copy of the start as
the goal vertex.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
import time
from typing import Sequence, TYPE_CHECKING

import numpy as np
import scipy.sparse

from nco2_ros.core.generators import numpy_generator, Seed
from nco2_ros.search.insertion import drop_ratios
from nco2_ros.core.problem import Problem
from nco2_ros.core.stop import MaxRuntime, Progress, StoppingCriterion, time_limit

if TYPE_CHECKING:
    import highspy


def _highspy():
    """Import HiGHS on first use: the planner node and the other methods run without it."""
    try:
        import highspy
    except ImportError:
        raise ValueError('method milp needs HiGHS: pip install highspy==1.15.1') from None
    return highspy


_HIGHS_OVERRUN = 0.25  # seconds HiGHS may run past its time limit


@dataclass(frozen=True)
class MilpParams:
    num_samples: int = 100  # Q cost samples of the SAA
    alpha: float | None = None  # share of samples allowed to exceed the budget (None: P_f)
    threads: int = 0  # HiGHS threads (0: every core)

    def __post_init__(self) -> None:
        if isinstance(self.num_samples, bool) or not isinstance(self.num_samples, int) \
                or self.num_samples < 1:
            raise ValueError(f'num_samples must be an integer >= 1, got {self.num_samples!r}')
        if self.alpha is not None and not (math.isfinite(self.alpha) and 0 <= self.alpha < 1):
            raise ValueError(f'alpha must be in [0, 1), got {self.alpha!r}')


@dataclass(frozen=True)
class MilpOutcome:
    path: tuple[int, ...] | None  # None when HiGHS found no feasible solution
    objective: float  # reward of ``path`` (-inf without one)
    bound: float  # HiGHS's upper bound on the SAA optimum
    gap: float  # relative gap (bound - objective) / objective; inf without a path
    status: str  # HiGHS model status, e.g. 'Optimal', 'Time limit reached'
    t_first: float | None  # seconds to the first feasible solution
    t_best: float | None  # seconds to the returned solution
    runtime: float
    warm_start_accepted: bool
    num_arcs: int
    violated_samples: int  # samples of the SAA the path exceeds the budget in
    t_build: float = 0.0  # seconds to sample the SAA and build the model, before HiGHS ran


class _Model:
    """Index bookkeeping of the MILP's columns."""

    def __init__(self, problem: Problem):
        n = problem.distances.shape[0]
        self.start = problem.start
        self.loop = problem.start == problem.goal
        self.goal = n if self.loop else problem.goal  # a loop ends at a copy of the start
        self.size = n + 1 if self.loop else n
        self.original = np.append(np.arange(n), problem.start) if self.loop else np.arange(n)
        self.interior = np.array([v for v in range(self.size) if v not in (self.start, self.goal)])
        tails, heads = np.meshgrid(np.arange(self.size), np.arange(self.size), indexing='ij')
        keep = (tails != heads) & (tails != self.goal) & (heads != self.start)
        self.tails, self.heads = tails[keep], heads[keep]  # shape: (A,)
        self.num_arcs = self.tails.size
        self.num_interior = self.interior.size
        # Columns: x (A) | y (interior) | u (interior) | z (Q)
        self.y0 = self.num_arcs
        self.u0 = self.y0 + self.num_interior
        self.z0 = self.u0 + self.num_interior
        self.position = np.full(self.size, -1)
        self.position[self.interior] = np.arange(self.num_interior)


def solve_milp(
    problem: Problem,
    params: MilpParams,
    stop: StoppingCriterion,
    generator: Seed,
    warm_start: Sequence[int] | None = None,
) -> MilpOutcome:
    """
    Solve the SAA-MILP until optimal or ``stop`` says so.

    ``stop`` sees the number of improving solutions and the elapsed time; a
    ``MaxRuntime`` inside it also becomes HiGHS's own time limit.  ``warm_start``
    (a path) is handed to HiGHS when it meets the SAA constraint; otherwise the
    lowest-ratio vertices are dropped from it until it does.
    """
    highspy = _highspy()
    started = time.perf_counter()
    model = _Model(problem)
    alpha = problem.p_f if params.alpha is None else params.alpha
    allowed = math.floor(alpha * params.num_samples + 1e-9)
    generator = numpy_generator(generator)
    samples = problem.cost_model.sample(np.array(problem.distances), params.num_samples,
                                        generator)
    samples += problem.service[None, :, None]  # a vertex's service is paid on arrival
    draw = generator.integers(problem.budget.size, size=params.num_samples)
    budgets = problem.budget[draw]  # shape: (Q,), budget paired with sample q
    arc_costs = samples[model.original[model.tails], model.original[model.heads]]  # (A, Q)
    big_m = _big_m(model, arc_costs, budgets)

    highs = highspy.Highs()
    highs.setOptionValue('output_flag', False)
    highs.setOptionValue('threads', params.threads or os.cpu_count() or 1)
    highs.setOptionValue('random_seed', int(generator.integers(2**31 - 1)))
    highs.passModel(_lp(problem, model, arc_costs, budgets, big_m, allowed, generator))

    warm = _saa_feasible(list(warm_start), problem, model, arc_costs, budgets, allowed) \
        if warm_start is not None else None
    accepted = False
    if warm is not None:
        values = _column_values(warm, model, arc_costs, budgets, params.num_samples)
        accepted = highs.setSolution(values.size, np.arange(values.size, dtype=np.int32),
                                     values) == highspy.HighsStatus.kOk

    improvements: list[float] = []
    solve_started = time.perf_counter()

    def on_improving(event) -> None:
        improvements.append(time.perf_counter() - started)

    def on_interrupt(event) -> None:
        if stop(Progress(len(improvements), time.perf_counter() - started)):
            event.interrupt()

    runtime_limit = time_limit(stop)
    if runtime_limit is not None:
        # Counted from here, after building the model.  HiGHS overruns its own limit by up
        # to ~0.2 s (presolve; its interrupt is checked between nodes): it gets a margin less.
        left = runtime_limit - (time.perf_counter() - started)
        highs.setOptionValue('time_limit', max(left - min(0.2 * left, _HIGHS_OVERRUN), 0.01))
    highs.cbMipImprovingSolution.subscribe(on_improving)
    if not isinstance(stop, MaxRuntime):  # HiGHS's time limit covers that one itself
        highs.cbMipInterrupt.subscribe(on_interrupt)
    highs.run()
    status = highs.modelStatusToString(highs.getModelStatus())
    info = highs.getInfo()
    runtime = time.perf_counter() - started
    path = None
    if info.primal_solution_status == 2:  # kSolutionStatusFeasible
        path = _path(np.asarray(highs.getSolution().col_value), model)
    if path is None:
        return MilpOutcome(None, -math.inf, float(info.mip_dual_bound), math.inf, status,
                           None, None, runtime, accepted, model.num_arcs, 0,
                           solve_started - started)
    objective = problem.path_reward(path)
    bound = max(float(info.mip_dual_bound), objective)
    if not improvements and accepted:
        improvements.append(solve_started - started)  # HiGHS kept the warm start
    violated = int((_path_costs(path, samples) > budgets).sum())
    return MilpOutcome(
        path=path, objective=objective, bound=bound,
        gap=(bound - objective) / max(objective, 1e-12), status=status,
        t_first=improvements[0] if improvements else None,
        t_best=improvements[-1] if improvements else None,
        runtime=runtime, warm_start_accepted=accepted, num_arcs=model.num_arcs,
        violated_samples=violated, t_build=solve_started - started,
    )


def _big_m(model: _Model, arc_costs: np.ndarray, budgets: np.ndarray) -> np.ndarray:
    """
    Per sample q, how far over ``B_q`` a path the SAA admits can cost: shape (Q,).

    The LP relaxation lets every ``z_q`` be ``alpha``, so it is only as tight as these.
    Two bounds: no path leaves a vertex twice (the dearest arc out of each vertex);
    and an admitted path meets the budget in some sample q', where each arc costs at
    least its cheapest sample, so its cost in sample q is at most
    ``max_a(c^q_a / min_q' c^q'_a) * max B``.
    """
    worst = np.zeros((model.size, arc_costs.shape[1]))
    np.maximum.at(worst, model.tails, arc_costs)
    floor = arc_costs.min(1)  # shape: (A,)
    positive = floor > 0.0
    ratio = (arc_costs[positive] / floor[positive, None]).max(0) if positive.any() \
        else np.zeros(arc_costs.shape[1])  # shape: (Q,)
    return np.maximum(np.minimum(worst.sum(0), ratio * budgets.max()) - budgets, 0.0)


def _lp(problem, model, arc_costs, budgets, big_m, allowed, generator) -> highspy.HighsLp:
    highspy = _highspy()
    a, q = arc_costs.shape
    m = model.num_interior
    arcs = np.arange(a)
    rows, cols, vals, lower, upper = [], [], [], [], []

    def add(row_cols, row_vals, lo, hi):
        rows.append(np.full(len(row_cols), len(lower)))
        cols.append(np.asarray(row_cols))
        vals.append(np.asarray(row_vals, dtype=np.float64))
        lower.append(lo)
        upper.append(hi)

    add(arcs[model.tails == model.start], np.ones((model.tails == model.start).sum()), 1, 1)
    add(arcs[model.heads == model.goal], np.ones((model.heads == model.goal).sum()), 1, 1)
    for k, v in enumerate(model.interior):
        into, out = arcs[model.heads == v], arcs[model.tails == v]
        add(np.append(into, model.y0 + k), np.append(np.ones(into.size), -1.0), 0, 0)
        add(np.append(out, model.y0 + k), np.append(np.ones(out.size), -1.0), 0, 0)
    both = arcs[(model.position[model.tails] >= 0) & (model.position[model.heads] >= 0)]
    # MTZ rows, all at once: u_i - u_j + m x_ij <= m - 1.
    first = len(lower)
    mtz_rows = np.repeat(np.arange(first, first + both.size), 3)
    mtz_cols = np.stack([model.u0 + model.position[model.tails[both]],
                         model.u0 + model.position[model.heads[both]], both], 1).ravel()
    mtz_vals = np.tile([1.0, -1.0, float(m)], both.size)
    lower.extend([-highspy.kHighsInf] * both.size)
    upper.extend([m - 1.0] * both.size)
    rows.append(mtz_rows)
    cols.append(mtz_cols)
    vals.append(mtz_vals)
    for sample in range(q):
        add(np.append(arcs, model.z0 + sample), np.append(arc_costs[:, sample], -big_m[sample]),
            -highspy.kHighsInf, budgets[sample])
    add(model.z0 + np.arange(q), np.ones(q), -highspy.kHighsInf, allowed)
    # Valid cuts that tighten the relaxation: among any allowed + 1 samples one is met, so
    # the path's cost under the cheapest of their costs per arc fits the largest budget.
    if allowed + 1 <= q:
        order = generator.permutation(q)
        for group in order[:q - q % (allowed + 1)].reshape(-1, allowed + 1):
            add(arcs, arc_costs[:, group].min(1), -highspy.kHighsInf, budgets[group].max())

    matrix = scipy.sparse.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(len(lower), model.z0 + q))
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = matrix.shape[1], matrix.shape[0]
    cost = np.zeros(lp.num_col_)
    cost[model.y0:model.u0] = problem.rewards[model.original[model.interior]]
    lp.offset_ = float(problem.rewards[model.original[model.goal]])  # R(P) omits the start
    lp.col_cost_ = cost
    lp.sense_ = highspy.ObjSense.kMaximize
    col_lower = np.zeros(lp.num_col_)
    col_upper = np.ones(lp.num_col_)
    col_lower[model.u0:model.z0] = 1.0
    col_upper[model.u0:model.z0] = max(m, 1)
    lp.col_lower_, lp.col_upper_ = col_lower, col_upper
    lp.row_lower_, lp.row_upper_ = np.array(lower, float), np.array(upper, float)
    lp.a_matrix_.format_ = highspy.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = matrix.indptr.astype(np.int32)
    lp.a_matrix_.index_ = matrix.indices.astype(np.int32)
    lp.a_matrix_.value_ = matrix.data
    integrality = np.full(lp.num_col_, highspy.HighsVarType.kInteger)
    integrality[model.u0:model.z0] = highspy.HighsVarType.kContinuous
    lp.integrality_ = integrality.tolist()
    return lp


def _internal(path: Sequence[int], model: _Model) -> list[int]:
    """Vertices of ``path`` in the MILP's numbering (a loop ends at the goal copy)."""
    return list(path[:-1]) + [model.goal]


def _arc_index(path: list[int], model: _Model) -> np.ndarray:
    lookup = {(int(t), int(h)): k for k, (t, h) in enumerate(zip(model.tails, model.heads))}
    return np.array([lookup[edge] for edge in zip(path[:-1], path[1:])])


def _saa_feasible(path, problem, model, arc_costs, budgets, allowed) -> list[int] | None:
    internal = _internal(path, model)
    rewards = problem.rewards[model.original]
    d = problem.distances[np.ix_(model.original, model.original)]

    def violations(path):
        return int((arc_costs[_arc_index(path, model)].sum(0) > budgets).sum())

    violated = violations(internal)
    while violated > allowed:
        if len(internal) <= 2:
            return None
        # Cheapest reward per saved length first, but dropping a vertex can make a path
        # riskier (one long edge instead of two short ones): take the first drop that
        # does not add violations, else the one that adds fewest.
        drops = []
        for k in np.argsort(drop_ratios(internal, d, rewards), kind='stable') + 1:
            shorter = internal[:k] + internal[k + 1:]
            drops.append((violations(shorter), shorter))
            if drops[-1][0] <= violated:
                break
        violated, internal = min(drops, key=lambda item: item[0])
    return internal


def _column_values(internal, model, arc_costs, budgets, q) -> np.ndarray:
    values = np.zeros(model.z0 + q)
    arcs = _arc_index(internal, model)
    values[arcs] = 1.0
    for order, v in enumerate(internal[1:-1], start=1):
        values[model.y0 + model.position[v]] = 1.0
        values[model.u0 + model.position[v]] = order
    # Unvisited vertices: any order value in range works; 1 keeps MTZ slack.
    unvisited = values[model.u0:model.z0] == 0.0
    values[model.u0:model.z0][unvisited] = 1.0
    values[model.z0:] = arc_costs[arcs].sum(0) > budgets
    return values


def _path(col_value: np.ndarray, model: _Model) -> tuple[int, ...] | None:
    chosen = np.flatnonzero(col_value[:model.num_arcs] > 0.5)
    successor = dict(zip(model.tails[chosen].tolist(), model.heads[chosen].tolist()))
    path = [model.start]
    while path[-1] != model.goal:
        following = successor.get(path[-1])
        if following is None or following in path:
            return None
        path.append(following)
    return tuple(int(model.original[v]) for v in path)


def _path_costs(path: Sequence[int], samples: np.ndarray) -> np.ndarray:
    return samples[list(path[:-1]), list(path[1:])].sum(0)
