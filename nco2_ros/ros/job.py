"""
One replan's inputs: the latest data the callbacks keep, and the snapshot a plan is made on.

The subscriptions' callbacks write :class:`LatestData` under the node's lock;
the planning thread takes a :class:`Job` of it (:meth:`LatestData.take`) under
the same lock, so data that arrives while a plan runs never changes that plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from builtin_interfaces.msg import Time
import numpy as np

from nco2_ros.energy import EnergyModel
from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.ros.inputs import Point, SiteKey, SiteTable
from nco2_ros.ros.outputs import ErrorCode
from nco2_ros.ros.params import Settings
from nco2_ros.ros.planning import Layout, PlanRequest

MAX_REASONS = 8  # distinct input problems repeated in a plan's status (each with its count)


class StartupError(RuntimeError):
    """The node cannot start as configured (e.g. a bad QoS override); the text says why."""


@dataclass
class Job:
    """One planning job: the data snapshot, or why none could be taken."""

    seq: int
    triggers: list[tuple[str, float]]  # (source, monotonic receipt time), oldest first
    counts: dict[str, object]
    request: PlanRequest | None = None
    layout: Layout | None = None
    allowance: float | None = None  # the plan's failure bound (P_f, or the mission's allowance)
    closed_loop: bool = False  # plans certified under replanning (closed_loop, in time)
    prepared: float = 0.0  # monotonic time the graph (map grid, geodesics) was ready
    preparation: float | None = None  # seconds it took
    energy_model: dict[str, float] | None = None  # what the learned energy model says
    refusal: str = ''
    code: ErrorCode = ErrorCode.NONE
    issues: list[str] = field(default_factory=list)

    @property
    def triggered(self) -> float:
        return self.triggers[-1][1]

    def refuse(self, code: ErrorCode, reason: str) -> None:
        self.code, self.refusal, self.request = code, reason, None


@dataclass
class LatestData:
    """The newest inputs, with the replan triggers and the input problems since the last job."""

    sites: SiteTable = field(default_factory=SiteTable)
    sites_received: bool = False  # a sample_sites message arrived (maybe with no sites)
    robot: tuple[str, Point] | None = None  # frame and position
    robot_stamp: Time | None = None
    goal: tuple[str, Point] | None = None  # the depot_pose; None: the goal_x, goal_y parameters
    energy: np.ndarray | None = None  # the energy samples to plan on
    map: OccupancyMap | None = None
    map_warned: bool = False  # a map arrived while distance_source is euclidean (logged)
    budget_updates: int = 0
    pending: list[tuple[str, float]] = field(default_factory=list)  # triggers, as Job's
    waiting_for: str | None = None  # the input a refused plan lacked
    issues: dict[str, int] = field(default_factory=dict)  # for the next plan: text -> count
    issues_dropped: int = 0

    def note_issue(self, reason: str) -> None:
        """Count an input problem for the next plan's status (``MAX_REASONS`` distinct)."""
        if reason in self.issues or len(self.issues) < MAX_REASONS:
            self.issues[reason] = self.issues.get(reason, 0) + 1
        else:
            self.issues_dropped += 1

    def take(self, seq: int, settings: Settings, taken: frozenset[SiteKey] | None,
             old_pose: str | None, model: EnergyModel | None,
             sites_due: bool = False) -> Job:
        """
        Return job ``seq`` on this data and start collecting the next one's triggers and issues.

        ``taken``: the sites other robots of a fleet plan or visited (None: no
        fleet); ``old_pose``: why the robot's pose is stale, if it is;
        ``model``: the learned energy model, if any; ``sites_due``: a latched
        ``sample_sites`` publisher is matched and its sites have not arrived yet
        (after a restart, a plan then would ignore the sites the topic holds).
        """
        sites = self.sites.unvisited(settings.default_reward)
        if taken is not None:  # what another robot plans or visited is not ours
            sites = tuple(site for site in sites if site[0] not in taken)
        counts = {'sites_known': len(self.sites.sites), 'sites_visited': len(self.sites.visited),
                  'sites_unvisited': len(sites), 'budget_updates': self.budget_updates}
        issues = [text if count == 1 else f'{text} (x{count})'
                  for text, count in self.issues.items()]
        if self.issues_dropped:
            issues.append(f'{self.issues_dropped} more input problems')
        job = Job(seq, self.pending, counts, issues=issues)
        self.pending, self.issues, self.issues_dropped = [], {}, 0
        frame = self.sites.frame
        if self.robot is None:
            job.refuse(ErrorCode.NO_POSE, 'no robot_pose received yet; planning when one '
                       'arrives')
            self.waiting_for = 'robot_pose'
        elif old_pose is not None:
            job.refuse(ErrorCode.STALE_INPUT, f'{old_pose}; planning when a new one arrives')
            self.waiting_for = 'robot_pose'
        elif frame is not None and self.robot[0] != frame:
            job.refuse(ErrorCode.MIXED_FRAMES, f'mixed frames: robot_pose in '
                       f'{self.robot[0]!r}, sample_sites in {frame!r} (no transforms are used)')
        elif self.goal is not None and self.goal[0] != self.robot[0]:
            job.refuse(ErrorCode.MIXED_FRAMES, f'mixed frames: depot_pose in {self.goal[0]!r}, '
                       f'robot_pose in {self.robot[0]!r} (no transforms are used)')
        elif len(sites) > settings.max_sites:
            job.refuse(ErrorCode.TOO_MANY_SITES, f'{len(sites)} unvisited sites, more than '
                       f'max_sites = {settings.max_sites}')
        elif self.energy is None:
            job.refuse(ErrorCode.NO_ENERGY, 'no budget received yet')
        elif sites_due and not self.sites_received:
            job.refuse(ErrorCode.NO_SITES, 'sample_sites has a latched publisher whose sites '
                       'have not arrived yet; planning when they do')
            self.waiting_for = 'sample_sites'
        else:
            goal = self.goal[1] if self.goal is not None else (
                settings.goal_x, settings.goal_y, 0.0)
            visit = settings.site_energy_wh if model is None else model.site_energy_mean
            job.request = PlanRequest(
                self.robot[0], self.robot[1], goal, sites, self.energy, settings, self.map,
                frozenset(self.sites.visited),
                None if model is None else model.cost_model(settings.energy_per_meter),
                visit / settings.energy_per_meter,
                None if model is None else (model.rate_mean, model.rate_sd))
            job.energy_model = None if model is None else model.summary()
        return job
