"""
The mission's risk policy: one code path for the node and the mission simulator.

A mission may fail with probability at most ``P_f`` over all its replans, not
``P_f`` per plan.  :class:`RiskLedger` keeps the allowance across decisions:

- A mission's first plan gets ``A_0 = (1 - risk_margin) P_f``.  The margin is
  held back against what the model gets wrong (the bound is exact only under
  the cost model, and a battery's reading and its energy model are neither
  exact).
- Every later decision may take a plan as risky as the rest of the plan being
  followed, re-evaluated now (given the newest energy reading and cost model),
  plus what the plans before left unused: ``A = slack + F_rest``, at most
  ``max(max_plan_risk, P_f)``.  Averaged over what the next stretch costs, the
  rest's failure is the followed plan's failure given survival, so ``A`` is a
  supermartingale that is 1 once the mission failed: the mission fails with
  probability at most ``A_0``.  Between two readings the robot may be anywhere
  on a leg, so the failure of the stretch driven is not credited back, which
  only lowers the allowance.  Capping only lowers it too.
- The rest is kept unless a new plan collects more within the allowance
  (:func:`keeps_rest`): a replan never trades reward for nothing.
- Looking ahead (the node's ``risk_policy: look_ahead``, the simulator's
  ``look-ahead``), a decision also computes what the cap will cut from the
  allowance at the plan's next stop after a costly leg, and the ledger pays it
  there after the cheaper outcomes (:func:`transfer`): in expectation over the
  leg the allowance is the uncapped one, so the bound holds, and bad news still
  cuts sites.  A costlier robot than configured makes bad news the rule, and the
  cap's cuts are then what keeps the failure down: no transfer is paid once the
  learned energy rate has risen ``TRUST_SDS`` above what the mission began with
  (:meth:`RiskLedger.trusts`; withholding one only lowers the allowance).
- A new mission starts (the allowance is ``A_0`` again) when nothing has been
  followed yet, ``P_f`` changed, or the energy rose by more than ``RECHARGE``
  of what the mission started with (a charged or swapped battery; a gauge's
  quantum or noise, a share of the reading, must not restart the mission with
  a fresh allowance at its end, when a quantum is a large share of what is left).
  Nothing else does: a changed problem (sites replaced, the depot moved, a new
  map) is no news about the energy, and the mission goes on with what the
  ledger holds, ``slack + F_rest``, the rest of the followed plan measured on the
  graph it was planned on, given the newest reading.  That rest is what the
  supermartingale is made of whether or not the new problem still holds it (its
  expectation over what is spent is the followed plan's failure, which is why
  it may be carried): measured on the new graph, where its sites may be gone,
  the allowance would fall to about the slack, and a fresh ``A_0`` would undo
  what the readings moved it by, both for good and on no news about the energy.
  The caller keeps the graph the followed plan was made on
  (``nco2_ros.ros.planning``); without it, ``slack + F`` (the followed plan's
  failure when chosen) would be the sound carry-over.
- A plan riskier than its allowance (nothing fits: the least-risk way home is
  followed) overdraws it: the slack goes negative and the debt is carried, so
  the next allowance is ``A - F + F_rest``, the same step as for any plan.
  Clamping the slack at 0 would forgive the debt: while the way home's rest
  fails with more than the cap, every later plan of the mission would get the
  cap, ``P_f``.  An allowance below 0 is 0, and what it is below is carried too.
  No look-ahead transfer is paid after an overdraft (withholding only lowers
  the allowance).
- Each decision's parts are kept in :class:`Account` (``RiskLedger.account``),
  so that the allowance can be recomputed from outside (the node's
  ``plan_status``).

The node (``nco2_ros.ros.planning.MissionRisk``) and the simulator
(``nco2_ros.mission.simulate``) both decide through this class; only how each measures
the rest's failure (on its own graph) differs.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import numpy as np
import scipy.optimize
import torch

from nco2_ros.core.costs import CostModel
from nco2_ros.core.problem import Problem
from nco2_ros.solver.solve import Result

SMALLEST_PF = 1e-9  # Problem needs p_f > 0; an allowance of 0 admits only risk-free plans
LEG_OUTCOMES = 256  # costs of the leg to the next stop a transfer is computed over
REST_SAMPLES = 2048  # costs of the rest from there
# Look-ahead pays no transfer once the learned rate is this many of the mission's first
# posterior sds above that posterior's mean: the robot spends more than it was planned for.
TRUST_SDS = 0.25


FIRST_PLAN = 'first plan'  # why a new mission starts: nothing followed yet
PF_CHANGED = 'P_f changed'
RECHARGED = 'recharge'


@dataclasses.dataclass(frozen=True)
class Account:
    """
    How one decision's allowance was made: its parts, to recompute it from outside.

    A new mission (``continued`` False; ``why`` names the rule that started it)
    gets ``initial``; one that goes on gets ``min(slack + rest_failure + transfer,
    cap)``, at least 0 (a debt below that is carried in the slack, not forgiven).
    """

    allowance: float
    continued: bool
    why: str  # '' when the mission goes on
    initial: float  # (1 - risk_margin) P_f
    slack: float  # what the plans before left unused; < 0: overdrawn by a plan that did not fit
    rest_failure: float  # the followed rest's failure now (nan for a new mission: no rest)
    transfer: float  # the look-ahead transfer paid now
    cap: float  # max(max_plan_risk, P_f)

    @property
    def uncapped(self) -> float:
        """Return the allowance before the cap: ``initial``, or slack + rest + transfer."""
        if not self.continued:
            return self.initial
        return self.slack + self.rest_failure + self.transfer


class RiskLedger:
    """The mission's risk allowance across decisions; see the module docstring."""

    # A rise of the mean energy by this share of the mission's first: a recharge.
    RECHARGE = 0.05

    def __init__(self) -> None:
        self.reset()
        self.account: Account | None = None  # the last decision's

    def reset(self, why: str = FIRST_PLAN) -> None:
        """Forget the mission: the next decision starts a new one, for the reason ``why``."""
        self.running = False
        self.why = why
        self.slack = 0.0  # allowance the followed plan left unused (< 0: overdrawn)
        self.debt = 0.0  # what the last allowance was below 0, carried into the slack
        self.transfer = 0.0  # allowance the cap would drop at the next stop, paid there
        self.p_f: float | None = None
        self.energy = 0.0  # mean energy when the followed plan was chosen
        self.start_energy = 0.0  # mean energy at the mission's first plan
        self.belief: tuple[float, float] | None = None  # learned rate (mean, sd) at the first
        self.closed_loop = False  # the followed plan's failure is the one under replanning

    def restart(self, p_f: float, energy: float) -> str:
        """Return why a decision at this ``P_f`` and mean energy starts a new mission, or ''."""
        if not self.running:
            return self.why
        if self.p_f != p_f:
            return PF_CHANGED
        if energy > self.energy + self.RECHARGE * self.start_energy:
            return RECHARGED
        return ''

    def continues(self, p_f: float, energy: float) -> bool:
        """Whether a decision at this ``P_f`` and mean energy belongs to the same mission."""
        return not self.restart(p_f, energy)

    def allowance(self, p_f: float, energy: float, rest_failure: Callable[[], float],
                  risk_margin: float, max_plan_risk: float,
                  arrived: bool = False) -> tuple[float, bool]:
        """
        Return ``(allowance, continuing)`` for a decision now; its parts go to ``account``.

        ``rest_failure`` measures the followed rest from here, called only when
        the mission continues (``continuing`` False: a new mission, no rest).
        ``arrived``: the robot is at the stop the followed plan led to, where the
        transfer that plan was chosen with (:func:`transfer`) is paid.
        """
        initial, cap = (1.0 - risk_margin) * p_f, self.cap(p_f, max_plan_risk)
        why = self.restart(p_f, energy)
        if why:
            self.reset(why)
            self.account = Account(initial, False, why, initial, 0.0, math.nan, 0.0, cap)
            return initial, False
        rest = rest_failure()
        bonus = self.transfer if arrived else 0.0
        value = min(self.slack + rest + bonus, cap)
        self.debt = min(value, 0.0)
        allowance = max(value, 0.0)
        self.account = Account(allowance, True, '', initial, self.slack, rest, bonus, cap)
        return allowance, True

    @staticmethod
    def cap(p_f: float, max_plan_risk: float) -> float:
        """Return the most any plan may fail with: ``max(max_plan_risk, P_f)``."""
        return max(max_plan_risk, p_f)

    def trusts(self, rate: tuple[float, float] | None) -> bool:
        """
        Whether a transfer may be paid: the learned rate ``(mean, sd)`` is as planned for.

        True for a mission's first plan, and without learning (``rate`` None).
        """
        if rate is None or not self.running or self.belief is None:
            return True
        return rate[0] <= self.belief[0] + TRUST_SDS * self.belief[1]

    def follow(self, allowance: float, failure: float, p_f: float, energy: float,
               transfer: float = 0.0, rate: tuple[float, float] | None = None,
               closed_loop: bool = False) -> None:
        """
        Record the plan chosen with ``allowance``: its failure and the energy it saw.

        ``transfer`` is added to the allowance at the plan's next stop (see
        :func:`transfer`; 0 pays nothing), unless the plan overdraws the
        allowance; ``rate`` is the learned rate's ``(mean, sd)`` now (None
        without learning), kept from a mission's first plan.  ``closed_loop``:
        ``failure`` is the plan's under replanning (``nco2_ros.mission.closed_loop``),
        and its rest is measured so at the next decision.
        """
        if not self.running:
            self.start_energy = energy
            self.belief = rate
        self.running = True
        self.slack = allowance + self.debt - failure
        overdrawn = failure > allowance + self.debt + 1e-12  # keeps_rest's tolerance
        self.transfer = 0.0 if overdrawn else transfer
        self.p_f = p_f
        self.energy = energy
        self.closed_loop = closed_loop


def with_allowance(problem: Problem, allowance: float) -> Problem:
    """Return the same problem with ``p_f`` = the allowance (clamped into (0, 1))."""
    return dataclasses.replace(problem, p_f=min(max(allowance, SMALLEST_PF),
                                                1.0 - SMALLEST_PF))


def keeps_rest(problem: Problem, result: Result, rest: Sequence[int],
               rest_failure: float) -> bool:
    """
    Whether to keep following the rest of the plan rather than take ``result``.

    The rest is kept when it fits the allowance (``problem.p_f``) and the new plan
    does not collect more within it, so a replan never trades reward for nothing.
    """
    return rest_failure <= problem.p_f + 1e-12 and not (
        result.meets_pf and result.reward > problem.path_reward(rest) + 1e-9)


def transfer(leg_costs: np.ndarray, rest_costs: np.ndarray, budgets: np.ndarray,
             slack: float, cap: float) -> float:
    """
    Return the allowance the cap would drop at the next stop, paid to the outcomes it spares.

    At the next stop the ledger passes on ``slack + F_rest``, the rest's failure
    given what the leg cost; after a costly leg that exceeds the cap, which cuts
    it, and the mission's allowance loses the difference for good.  Looking ahead
    over the leg's outcomes, the difference is known in expectation before the
    leg is driven, and the outcomes below the cap can take it instead: every
    outcome gets ``min(slack + F_rest + b, cap)``, with ``b`` chosen so that the
    expected allowance at the stop is what the uncapped ledger would pass on.  The
    supermartingale of the module docstring still holds (in expectation over the
    leg, under the model), and bad news still cuts sites.

    ``leg_costs``: shape (K,), outcomes of the leg (and the stop's visit);
    ``rest_costs``: shape (S,), costs of the rest from the stop (travel and visits);
    ``budgets``: shape (M,), equally likely budgets now.  Each outcome's rest
    failure is the rest's at the budgets that survive it, as the next decision
    measures it.
    """
    rest = np.sort(np.asarray(rest_costs, dtype=np.float64))
    spare = (np.asarray(budgets, dtype=np.float64)[None, :]
             - np.asarray(leg_costs, dtype=np.float64)[:, None])  # shape: (K, M)
    alive = spare > 0.0
    survives = alive.mean(axis=1)  # shape: (K,): the leg's survival per outcome
    exceed = 1.0 - np.searchsorted(rest, spare, side='right') / rest.size  # shape: (K, M)
    rest_failure = (np.where(alive, exceed, 0.0).sum(axis=1)
                    / np.maximum(alive.sum(axis=1), 1))  # shape: (K,)
    passed = slack + rest_failure  # shape: (K,): what the uncapped ledger passes on
    dropped = float(np.sum(survives * np.maximum(passed - cap, 0.0)))
    if dropped <= 0.0:
        return 0.0
    kept = np.minimum(passed, cap)

    def paid(bonus: float) -> float:
        return float(np.sum(survives * (np.minimum(passed + bonus, cap) - kept)))

    if paid(cap) <= dropped:  # every outcome that survives ends at the cap
        return cap
    # paid rises continuously from 0: the bonus that pays exactly what is dropped.
    return float(scipy.optimize.brentq(lambda bonus: paid(bonus) - dropped, 0.0, cap,
                                       xtol=1e-12))


def stop_transfer(cost_model: CostModel, leg: float, leg_service: float,
                  rest_lengths: np.ndarray, rest_service: float, budgets: np.ndarray,
                  slack: float, cap: float, generator: torch.Generator) -> float:
    """
    Return :func:`transfer` for a plan: a leg of length ``leg`` to its next stop, then the rest.

    The outcomes are drawn from ``cost_model`` (the leg's and the rest's apart:
    what is learned on the leg, which would make the costly outcomes costlier
    still, is left out, so the cap drops at least this much).
    """
    legs = cost_model.sample(torch.tensor([leg], dtype=torch.float64), LEG_OUTCOMES,
                             generator)[0].numpy() + leg_service  # shape: (K,)
    lengths = torch.as_tensor(np.asarray(rest_lengths, dtype=np.float64))
    rest = cost_model.sample(lengths, REST_SAMPLES, generator).sum(0).numpy() + rest_service
    return transfer(legs, rest, budgets, slack, cap)


def plan_transfer(problem: Problem, path: Sequence[int], slack: float, cap: float,
                  generator: torch.Generator) -> float:
    """Return :func:`transfer` for ``path`` on ``problem``, from the robot at ``path[0]``."""
    if len(path) < 3:  # the next stop is the goal: no decision after it
        return 0.0
    return stop_transfer(problem.cost_model, float(problem.distances[path[0], path[1]]),
                         float(problem.service[path[1]]), problem.path_distances(path[1:]),
                         float(problem.service[list(path[2:])].sum()), problem.budget, slack,
                         cap, generator)
