"""
The steps of one replan on the planning thread: the job's problem, its bound, its plans.

:class:`Replanner` keeps what lives from plan to plan on the planning thread
only: the geodesics of the map's graph and the mission's risk ledger.  It lays
out a job's problem, sets its bound (``P_f``, or the mission's allowance, whose
parts it keeps for the job's status), makes the first and the refined plan, and
records the plan the robot follows; what is published, and when, is the node's.
"""

from __future__ import annotations

import threading
import time

from nco2_ros.core.problem import Problem
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.mission.ledger import Account, with_allowance
from nco2_ros.ros.job import Job
from nco2_ros.ros.outputs import ErrorCode
from nco2_ros.ros.params import LEDGER_RISK_POLICIES
from nco2_ros.ros.planning import (keep_rest, MissionRisk, Plan, plan_first, plan_refined,
                                   PlanRefused, time_left)


class Replanner:
    """The planning thread's graph and mission ledger, and the plans made on them."""

    def __init__(self) -> None:
        """Start with no graph and no mission."""
        self.geodesics = GeodesicCache()  # the map's graph, kept between plans
        self.risk = MissionRisk()  # the mission's allowance across plans
        self.last_account: tuple[int, Account] | None = None  # a job's seq, how its bound was made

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
        """Set the job's bound; return the problem with that bound and the first plan on it."""
        request = job.request
        settings = request.settings
        rest = None
        job.allowance = settings.p_f
        if settings.risk_policy in LEDGER_RISK_POLICIES:
            job.allowance, rest = self.risk.allowance(request, job.layout)
            self.last_account = (job.seq, self.risk.ledger.account)
            problem = with_allowance(problem, job.allowance)
        # The plan followed is where the search starts, also when a new mission begins.
        initial = rest if rest is not None else self.risk.followed_on(job.layout)
        return problem, keep_rest(plan_first(problem, settings, initial), problem, rest)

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
        if seconds <= 0.0:
            return None
        return plan_refined(problem, settings, seconds, interrupt, first.result.path)

    def follow(self, job: Job, plan: Plan) -> None:
        """Record ``plan``, just published, as the one the robot follows."""
        self.risk.follow(job.request, job.layout, plan.result, job.allowance)
