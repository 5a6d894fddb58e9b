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
- A new mission starts (the allowance is ``A_0`` again) when nothing has been
  followed yet, ``P_f`` changed, or the energy rose by more than ``RECHARGE``
  of what the mission started with (a charged or swapped battery; a gauge's
  quantum or noise, a share of the reading, must not restart the mission with
  a fresh allowance at its end, when a quantum is a large share of what is left).

The node (``nco2_ros.ros.planning.MissionRisk``) and the simulator
(``nco2_ros.mission``) both decide through this class; only how each measures
the rest's failure (on its own graph) differs.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Sequence

from nco2_ros.problem import Problem
from nco2_ros.solve import Result

SMALLEST_PF = 1e-9  # Problem needs p_f > 0; an allowance of 0 admits only risk-free plans


class RiskLedger:
    """The mission's risk allowance across decisions; see the module docstring."""

    # A rise of the mean energy by this share of the mission's first: a recharge.
    RECHARGE = 0.05

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        """Forget the mission: the next decision starts a new one."""
        self.running = False
        self.slack = 0.0  # allowance the followed plan left unused
        self.p_f: float | None = None
        self.energy = 0.0  # mean energy when the followed plan was chosen
        self.start_energy = 0.0  # mean energy at the mission's first plan

    def continues(self, p_f: float, energy: float) -> bool:
        """Whether a decision at this ``P_f`` and mean energy belongs to the same mission."""
        return (self.running and self.p_f == p_f
                and energy <= self.energy + self.RECHARGE * self.start_energy)

    def allowance(self, p_f: float, energy: float, rest_failure: Callable[[], float],
                  risk_margin: float, max_plan_risk: float) -> tuple[float, bool]:
        """
        Return ``(allowance, continuing)`` for a decision now.

        ``rest_failure`` measures the followed rest from here, called only when
        the mission continues (``continuing`` False: a new mission, no rest).
        """
        if not self.continues(p_f, energy):
            self.reset()
            return (1.0 - risk_margin) * p_f, False
        return min(self.slack + rest_failure(), max(max_plan_risk, p_f)), True

    def follow(self, allowance: float, failure: float, p_f: float, energy: float) -> None:
        """Record the plan chosen with ``allowance``: its failure and the energy it saw."""
        if not self.running:
            self.start_energy = energy
        self.running = True
        self.slack = max(allowance - failure, 0.0)
        self.p_f = p_f
        self.energy = energy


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
