"""
The steps of one replan on the planning thread: the job's problem, its bound, its plans.

:class:`Replanner` keeps what lives from plan to plan on the planning thread
only: the geodesics of the map's graph and the mission's risk ledger.  It lays
out a job's problem, sets its bound (``P_f``, or the mission's allowance, whose
parts it keeps for the job's status), makes the first and the refined plan, and
records the plan the robot follows; what is published, and when, is the node's.

Under ``risk_policy: closed_loop`` a plan is sought at the allowance and
certified under replanning (``nco2_ros.mission.decide``: the simulator's
``closed-loop`` decision, through the same functions).  The
certificate's table grows with the square of the plan's stops (tens of ms at 50,
about 1 s at 200), so it is only made when it fits the plan's time; otherwise the
plan is the open-loop one at the allowance, with a warning.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Callable

import numpy as np

from nco2_ros.core.problem import Problem
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.mission.decide import certify
from nco2_ros.mission.ledger import Account, RiskLedger, with_allowance
from nco2_ros.ros.job import Job
from nco2_ros.ros.outputs import ErrorCode
from nco2_ros.ros.params import LEDGER_RISK_POLICIES, Settings
from nco2_ros.ros.planning import (FIRST_PLAN_SHARE, keep_rest, MissionRisk, Plan, plan_first,
                                   plan_refined, PlanRefused, time_left)
from nco2_ros.solver.solve import Result

# Seconds a certificate takes per squared stop of its plan until one was timed (2 cores,
# beside a benchmark: 53 ms at 52 stops, 0.95 s at 202), and the fewest stops a timing is
# scaled by (below it the fixed costs dominate).
CERTIFY_SECONDS = 4e-5
CERTIFY_STOPS = 10
# A refined plan adds sites to the first: its certificate is timed for this many times the
# first plan's stops.
REFINED_GROWTH = 1.25


class Replanner:
    """The planning thread's graph and mission ledger, and the plans made on them."""

    def __init__(self, warn: Callable[[str], None] | None = None) -> None:
        """Start with no graph and no mission; ``warn`` logs (the node's logger)."""
        self.geodesics = GeodesicCache()  # the map's graph, kept between plans
        self.risk = MissionRisk()  # the mission's allowance across plans
        self.last_account: tuple[int, Account] | None = None  # a job's seq, how its bound was made
        self.warn = warn or (lambda reason: None)
        self.certify_rate = CERTIFY_SECONDS  # of the last certificate, per squared stop

    def prepare(self, job: Job) -> Problem | None:
        """Lay out the job's problem on the graph; None when it has no request or is refused."""
        if job.request is None:
            return None
        started = time.monotonic()
        try:
            job.layout = job.request.layout(self.geodesics)
            problem = job.layout.problem
            job.prepared = time.monotonic()
            job.preparation = job.prepared - started
        except PlanRefused as error:
            job.refuse(error.code, str(error))
            return None
        except ValueError as error:
            job.refuse(ErrorCode.INVALID_PROBLEM, f'the data form no valid problem: {error}')
            return None
        return problem

    def first(self, job: Job, problem: Problem) -> tuple[Problem, Plan]:
        """Set the job's bound; return the problem to refine on (with it) and the first plan."""
        started = time.monotonic()
        request = job.request
        settings = request.settings
        rest = None
        job.allowance = settings.p_f
        # The rest's table and the plan's certificate draw from one stream, as the
        # simulator's decision does: the same seed, the same decision.
        rng = np.random.default_rng(settings.seed)
        if settings.risk_policy in LEDGER_RISK_POLICIES:
            job.allowance, rest = self.risk.allowance(request, job.layout, rng)
            self.last_account = (job.seq, self.risk.ledger.account)
            problem = with_allowance(problem, job.allowance)
        # The plan followed is where the search starts, also when a new mission begins.
        initial = rest if rest is not None else self.risk.followed_on(job.layout)
        if settings.risk_policy == 'closed_loop':
            plan = self.closed_loop_first(job, problem, initial, rng, started)
        else:
            plan = plan_first(problem, settings, initial)
        # A rest measured under replanning (its plan was) fails with its table's value if kept.
        rest_loop = None if rest is None else self.risk.kept_rest_loop(problem, rest)
        return problem, keep_rest(plan, problem, rest, rest_loop)

    def closed_loop_first(self, job: Job, problem: Problem, initial: tuple | None,
                          rng: np.random.Generator, started: float) -> Plan:
        """
        Return the first plan, certified under replanning.

        When even the way home fails the allowance under replanning, the plan
        is the open-loop one, as the simulator's.  When the certificate does not
        fit the first plan's time (warned), the decision is open loop
        (``job.closed_loop`` False): the plan and the ledger's measure of it.
        """
        settings = job.request.settings
        # Half of what is left searches, the certificate (or the plan that replaces it) the rest.
        plan = plan_first(problem, settings, initial, self.first_seconds(settings, started) / 2)
        stops, left = len(plan.result.path), self.first_seconds(settings, started)
        if self.certify_seconds(stops) > left:
            self.warn_job(job, f'closed_loop: a first plan of {stops - 2} sites and its '
                          'certificate do not fit the first plan\'s share of '
                          'planning_time_limit; planned open loop at the allowance')
            return plan
        job.closed_loop = True
        result = self.certify(job, problem, plan.result, rng)
        if result is None:  # not even the way home fits under replanning: the open-loop plan
            return plan
        return Plan(result, plan.stage, plan.method, plan.fallback)

    def certify(self, job: Job, problem: Problem, result: Result,
                rng: np.random.Generator) -> Result | None:
        """Return ``result`` certified within the job's allowance (``decide.certify``), timed."""
        started = time.monotonic()
        settings = job.request.settings
        # As the simulator: measured with costlier costs once the learned rate is doubted.
        measured = self.risk.decision(job.request, job.allowance).doubted(problem)
        certified = certify(measured, result, job.allowance,
                            RiskLedger.cap(settings.p_f, settings.max_plan_risk), rng)
        self.certify_rate = ((time.monotonic() - started)
                             / max(len(result.path), CERTIFY_STOPS) ** 2)
        return certified

    def certify_seconds(self, stops: float) -> float:
        """Return how long the certificate of a plan of ``stops`` stops is expected to take."""
        return self.certify_rate * max(stops, CERTIFY_STOPS) ** 2

    @staticmethod
    def first_seconds(settings: Settings, started: float) -> float:
        """Return what is left of the first plan's time since ``started`` (inf: no limit)."""
        if settings.planning_time_limit <= 0.0:
            return math.inf
        share = FIRST_PLAN_SHARE * settings.planning_time_limit
        return max(share - (time.monotonic() - started), 0.0)

    def warn_job(self, job: Job, reason: str) -> None:
        """Log ``reason`` and say it in the job's status."""
        job.issues.append(reason)
        self.warn(reason)

    def account(self, job: Job) -> Account | None:
        """Return the parts of the job's allowance (None: no mission allowance was set)."""
        if self.last_account is None or self.last_account[0] != job.seq:
            return None
        return self.last_account[1]

    def refine(self, job: Job, problem: Problem, first: Plan,
               interrupt: threading.Event) -> Plan | None:
        """Search from ``first`` until the time limit or ``interrupt``; None: no time left."""
        settings = job.request.settings
        # From when the graph was ready: a new map's grid and geodesics can take longer
        # than the whole limit, and the plan made on them would never be refined.
        seconds = time_left(settings, job.prepared)
        if job.closed_loop:
            seconds -= self.certify_seconds(REFINED_GROWTH * len(first.result.path))
        if seconds <= 0.0:
            return None
        plan = plan_refined(problem, settings, seconds, interrupt, first.result.path)
        if not job.closed_loop or interrupt.is_set():  # superseded: never published
            return plan
        stops = len(plan.result.path)
        if self.certify_seconds(stops) > time_left(settings, job.prepared):
            self.warn(f'closed_loop: no time to certify a refined plan of {stops - 2} sites '
                      'within planning_time_limit; the first plan stays')
            return None
        # A seeded stream of its own: the same data and seed, the same refined plan.
        result = self.certify(job, problem, plan.result, np.random.default_rng(settings.seed))
        if result is None:  # not even the way home fits: not to be published
            result = dataclasses.replace(plan.result, meets_pf=False)
        return Plan(result, plan.stage, plan.method, plan.fallback)

    def follow(self, job: Job, plan: Plan) -> None:
        """Record ``plan``, just published, as the one the robot follows."""
        # A plan certified under replanning, or a rest kept with its closed-loop failure, is
        # measured so on, whatever the next decision; the open-loop plan where none fitted not.
        closed = plan.result.failure_method == 'closed_loop'
        self.risk.follow(job.request, job.layout, plan.result, job.allowance, closed)
