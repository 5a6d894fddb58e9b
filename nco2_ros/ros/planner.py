"""
The ``nco2_planner`` node: topic-driven replanning over the planner library.

Callbacks only store the latest data and wake one planning thread, so the
executor never waits for a plan.  Triggers (budget updates, ``~/replan``,
parameter changes) that arrive while a plan runs coalesce into one follow-up
plan on the newest data, and they cut a running refinement short.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import gc
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
import torch
from visualization_msgs.msg import MarkerArray

from nco2_ros.grid import GeodesicCache, OccupancyMap
from nco2_ros.mission import with_allowance
from nco2_ros.ros.inputs import (energy_samples, InputError, key_text, occupancy_map, pose_point,
                                 SiteTable)
from nco2_ros.ros.outputs import (ERROR, OK, path_message, plan_markers, status_message,
                                  WARN)
from nco2_ros.ros.params import descriptor, PARAMETERS, Settings, validate
from nco2_ros.ros.planning import (keep_rest, Layout, MissionRisk, Plan, plan_first,
                                   plan_refined, PlanRefused, PlanRequest, time_left, warm_up)

NODE_NAME = 'nco2_planner'

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Transient-local so a latched publisher's last MarkerArray arrives; depth for incremental ones.
SITES_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Reliable: every energy update triggers a replan and must not be lost.
BUDGET_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
GOAL_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
POSE_QOS = qos_profile_sensor_data
# Requests queue here until the executor takes them: the default depth of 10 dropped most of
# a burst of asynchronous calls (10 answers to 200).
SERVICE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
MAX_REASONS = 8  # distinct input problems repeated in a plan's status (each with its count)


@dataclass
class Job:
    """One planning job: the data snapshot, or why none could be taken."""

    seq: int
    triggers: list[tuple[str, float]]  # (source, monotonic receipt time), oldest first
    counts: dict[str, object]
    request: PlanRequest | None = None
    layout: Layout | None = None
    allowance: float | None = None  # the plan's failure bound (P_f, or the mission's allowance)
    refusal: str = ''
    issues: list[str] = field(default_factory=list)

    @property
    def triggered(self) -> float:
        return self.triggers[-1][1]


class PlannerNode(Node):
    """Plan reward-maximizing start-to-goal paths within P_f whenever the budget changes."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._wake = threading.Condition()
        self._interrupt = threading.Event()
        self._sites = SiteTable()
        self._robot: tuple[str, tuple[float, float, float]] | None = None
        self._goal: tuple[str, tuple[float, float, float]] | None = None
        self._energy: np.ndarray | None = None
        self._map: OccupancyMap | None = None
        self._map_warned = False
        self._geodesics = GeodesicCache()  # used by the planning thread only
        self._risk = MissionRisk()  # likewise
        self._budget_updates = 0
        self._pending: list[tuple[str, float]] = []
        self._issues: dict[str, int] = {}  # input problems for the next plan: text -> count
        self._issues_dropped = 0
        self._seq = 0
        self._stopping = False
        self._fallbacks_logged: set[str] = set()
        self._warned: dict[str, float] = {}

        # Registered first so that bad --ros-args overrides are refused at declaration too.
        self.add_on_set_parameters_callback(self._check_parameters)
        for name, spec in PARAMETERS.items():
            self.declare_parameter(name, spec.default, descriptor(name))
        self._settings = self._read_settings()
        self.add_post_set_parameters_callback(self._parameters_changed)

        self._path_pub = self.create_publisher(Path, 'planned_path', LATCHED)
        self._waypoints_pub = self.create_publisher(Path, 'planned_waypoints', LATCHED)
        self._markers_pub = self.create_publisher(MarkerArray, 'planned_sites', LATCHED)
        self._status_pub = self.create_publisher(DiagnosticArray, 'plan_status', STATUS_QOS)
        self.create_subscription(MarkerArray, 'sample_sites', self._on_sites, SITES_QOS)
        self.create_subscription(Float64MultiArray, 'budget_samples',
                                 self._on_budget_samples, BUDGET_QOS)
        self.create_subscription(Float64, 'remaining_energy', self._on_remaining_energy,
                                 BUDGET_QOS)
        self.create_subscription(PoseStamped, 'robot_pose', self._on_robot_pose, POSE_QOS)
        self.create_subscription(PoseStamped, 'goal_pose', self._on_goal_pose, GOAL_QOS)
        self.create_subscription(OccupancyGrid, 'map', self._on_map, LATCHED)
        self.create_service(Trigger, '~/replan', self._on_replan, qos_profile=SERVICE_QOS)
        self._worker = threading.Thread(target=self._work, name='nco2_planning', daemon=True)
        self._worker.start()
        method = self._settings.method
        self.get_logger().info(f'ready: method {method}, P_f {self._settings.p_f}')

    def destroy_node(self) -> None:
        with self._wake:
            self._stopping = True
            self._interrupt.set()
            self._wake.notify_all()
        self._worker.join()
        super().destroy_node()

    # Parameters.

    def _read_settings(self) -> Settings:
        return Settings.from_mapping(
            {name: self.get_parameter(name).value for name in PARAMETERS})

    def _check_parameters(self, parameters) -> SetParametersResult:
        reasons = [reason for p in parameters if p.name in PARAMETERS
                   if (reason := validate(p.name, p.value)) is not None]
        if reasons:
            reason = '; '.join(reasons)
            self.get_logger().warning(f'parameter change refused: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _parameters_changed(self, parameters) -> None:
        with self._wake:
            self._settings = self._read_settings()
            if self._energy is not None and any(p.name in PARAMETERS for p in parameters):
                self._trigger('parameters')

    # Inputs: store, check, wake the planning thread.

    def _on_sites(self, message: MarkerArray) -> None:
        with self._wake:
            problems = self._sites.apply(message.markers)
            if self._robot is not None and self._robot[0] == self._sites.frame:
                self._sites.mark_visited(self._robot[1], self._settings.arrival_radius)
        for problem in problems:
            self._input_problem(f'sample_sites: {problem}', shapes_plans=True)

    def _on_budget_samples(self, message: Float64MultiArray) -> None:
        self._energy_update(message.data, 'budget_samples')

    def _on_remaining_energy(self, message: Float64) -> None:
        self._energy_update([message.data], 'remaining_energy')

    def _energy_update(self, values, source: str) -> None:
        try:
            energy = energy_samples(values, source)
        except InputError as error:
            self._input_problem(f'{error}; update ignored, the last plan stays')
            return
        with self._wake:
            self._energy = energy
            self._budget_updates += 1
            self._trigger(source)

    def _on_robot_pose(self, message: PoseStamped) -> None:
        try:
            frame, point = pose_point(message, 'robot_pose')
        except InputError as error:
            self._input_problem(f'{error}; pose ignored')
            return
        with self._wake:
            self._robot = (frame, point)
            reached = []
            if frame == self._sites.frame:
                reached = self._sites.mark_visited(point, self._settings.arrival_radius)
        if reached:
            names = ', '.join(key_text(key) for key in reached)
            self.get_logger().info(f'visited: {names}')

    def _on_goal_pose(self, message: PoseStamped) -> None:
        try:
            goal = pose_point(message, 'goal_pose')
        except InputError as error:
            self._input_problem(f'{error}; goal ignored')
            return
        with self._wake:
            self._goal = goal

    def _on_map(self, message: OccupancyGrid) -> None:
        try:
            received = occupancy_map(message)
        except InputError as error:
            self._input_problem(f'{error}; map ignored, the previous one stays', shapes_plans=True)
            return
        with self._wake:
            self._map = received
            if self._settings.distance_source != 'map' and not self._map_warned:
                self._map_warned = True
                self.get_logger().warning('a map arrived but distance_source is euclidean: '
                                          'plans use straight lines')
            if self._energy is not None and self._settings.distance_source == 'map':
                self._trigger('map')

    def _on_replan(self, request: Trigger.Request, response: Trigger.Response):
        with self._wake:
            if self._energy is None:
                response.success = False
                response.message = 'no budget yet: publish budget_samples or remaining_energy'
            else:
                self._trigger('replan_service')
                response.success = True
                response.message = f'replan queued after plan {self._seq}'
        return response

    def _trigger(self, source: str) -> None:
        """Queue a replan (caller holds the lock); a running refinement stops early."""
        self._pending.append((source, time.monotonic()))
        self._interrupt.set()
        self._wake.notify_all()

    def _input_problem(self, reason: str, shapes_plans: bool = False) -> None:
        """Warn and publish an ``input`` status; repeat it in the next plan's if it shapes it."""
        self._warn(reason)
        with self._wake:
            if shapes_plans:
                if reason in self._issues or len(self._issues) < MAX_REASONS:
                    self._issues[reason] = self._issues.get(reason, 0) + 1
                else:
                    self._issues_dropped += 1
            values = {'stage': 'input', 'seq': self._seq, 'published': False,
                      'budget_updates': self._budget_updates, 'reason': reason}
        self._status_pub.publish(status_message(
            self.get_clock().now().to_msg(), self._status_name(), WARN, reason, values))

    # The planning thread.

    def _work(self) -> None:
        try:
            self._log_fallback(warm_up(self._settings))
        except Exception as error:  # not fatal: a real plan reports its own failure
            self.get_logger().warning(f'warm-up plan failed: {error!r}')
        # Torch, the messages and the model are loaded now and live as long as the node:
        # keeping them out of the collector cuts full collections, which a route of a
        # few hundred poses triggers, from ~90 ms to ~10 ms (measured with 50 sites).
        gc.freeze()
        while True:
            with self._wake:
                self._wake.wait_for(lambda: self._pending or self._stopping)
                if self._stopping:
                    return
                job = self._take_job()
            try:
                self._run(job)
            except Exception as error:  # the thread must outlive any planning failure
                if self._stopping:
                    return
                self.get_logger().error(f'plan {job.seq} failed: {error!r}')
                self._publish_status(job, ERROR, 'failed', f'internal error: {error!r}')

    def _take_job(self) -> Job:
        """Snapshot the data for one plan (caller holds the lock)."""
        self._seq += 1
        settings = self._settings
        sites = self._sites.unvisited(settings.default_reward)
        counts = {'sites_known': len(self._sites.sites), 'sites_visited': len(self._sites.visited),
                  'sites_unvisited': len(sites), 'budget_updates': self._budget_updates}
        issues = [text if count == 1 else f'{text} (x{count})'
                  for text, count in self._issues.items()]
        if self._issues_dropped:
            issues.append(f'{self._issues_dropped} more input problems')
        job = Job(self._seq, self._pending, counts, issues=issues)
        self._pending, self._issues, self._issues_dropped = [], {}, 0
        self._interrupt.clear()
        frame = self._sites.frame
        if self._robot is None:
            job.refusal = 'no robot_pose received yet'
        elif frame is not None and self._robot[0] != frame:
            job.refusal = (f'mixed frames: robot_pose in {self._robot[0]!r}, sample_sites in '
                           f'{frame!r} (no transforms are used)')
        elif self._goal is not None and self._goal[0] != self._robot[0]:
            job.refusal = (f'mixed frames: goal_pose in {self._goal[0]!r}, robot_pose in '
                           f'{self._robot[0]!r} (no transforms are used)')
        elif len(sites) > settings.max_sites:
            job.refusal = (f'{len(sites)} unvisited sites, more than max_sites = '
                           f'{settings.max_sites}')
        elif self._energy is None:
            job.refusal = 'no budget received yet'
        else:
            goal = self._goal[1] if self._goal is not None else (
                settings.goal_x, settings.goal_y, 0.0)
            job.request = PlanRequest(self._robot[0], self._robot[1], goal, sites,
                                      self._energy, settings, self._map)
        return job

    def _run(self, job: Job) -> None:
        if len(job.triggers) > 1:
            self._warn('triggers arrived while planning; planning once on the newest data')
            job.issues.append(f'{len(job.triggers)} triggers coalesced into this plan')
        if job.request is not None:
            try:
                job.layout = job.request.layout(self._geodesics)
                problem = job.layout.problem
            except PlanRefused as error:
                job.refusal, job.request = str(error), None
            except ValueError as error:
                job.refusal, job.request = f'the data form no valid problem: {error}', None
        if job.request is None:
            self._warn(f'plan refused: {job.refusal}; the last plan stays')
            self._publish_status(job, WARN, 'refused', job.refusal)
            return
        request = job.request
        settings = request.settings
        rest = None
        job.allowance = settings.p_f
        if settings.risk_policy == 'mission':
            job.allowance, rest = self._risk.allowance(request, job.layout)
            problem = with_allowance(problem, job.allowance)
        first = keep_rest(plan_first(problem, settings), problem, rest)
        self._log_fallback(first)
        result = first.result
        if not result.meets_pf:
            bound = ('P_f' if settings.risk_policy == 'per_plan'
                     else 'the mission\'s risk allowance')
            # A stale plan would keep the robot sampling: head home along the safest way.
            reason = (f'return to depot: no plan within {bound} = {problem.p_f:.3g}; the '
                      f'least-risk route home fails with probability {result.failure:.3g}')
            self._warn(reason)
            self._publish_plan(job, first, level=ERROR, stage='failed', reason=reason)
            return
        self._publish_plan(job, first)
        if not settings.refines or self._interrupt.is_set():
            return
        seconds = time_left(settings, job.triggered, result.runtime)
        if seconds <= 0.0:
            self._publish_status(job, OK, 'refined', 'no time left to refine', first,
                                 published=False)
            return
        refined = plan_refined(problem, settings, seconds, self._interrupt)
        if self._interrupt.is_set():
            self._publish_status(job, OK, 'refined', 'superseded by newer data', refined,
                                 published=False)
        elif refined.result.meets_pf and refined.result.reward > result.reward + 1e-9:
            self._publish_plan(job, refined)
        else:
            self._publish_status(job, OK, 'refined', 'no better path found', refined,
                                 published=False)

    def _publish_plan(self, job: Job, plan: Plan, level: bytes | None = None,
                      stage: str | None = None, reason: str = '') -> None:
        request, layout, path = job.request, job.layout, plan.result.path
        self._risk.follow(request, layout, plan.result, job.allowance)
        route = layout.route(path, request.settings.route_resolution)
        stamp = self.get_clock().now().to_msg()
        self._path_pub.publish(path_message(request.frame, stamp, route))
        self._waypoints_pub.publish(path_message(request.frame, stamp, layout.stops(path)))
        self._markers_pub.publish(plan_markers(request.frame, stamp,
                                               [layout.points[v] for v in path], route))
        points = [layout.points[v] for v in path]
        issues = '; '.join(job.issues)
        if level is None:
            level = WARN if issues else OK
        self._publish_status(job, level, stage or plan.stage,
                             '; '.join(filter(None, [reason, issues])), plan, published=True)
        result = plan.result
        if stage == 'failed':
            return
        self.get_logger().info(
            f'plan {job.seq} ({plan.stage}, {plan.method}): {len(points) - 2} sites, reward '
            f'{result.reward:.3f}, failure {result.failure:.4f} ({result.failure_method}) '
            f'<= {job.allowance:.3g} ({request.settings.risk_policy}), '
            f'{result.runtime * 1e3:.0f} ms')

    def _publish_status(self, job: Job, level: bytes, stage: str, reason: str,
                        plan: Plan | None = None, published: bool | None = None) -> None:
        settings = job.request.settings if job.request else self._settings
        values: dict[str, object] = {
            'stage': stage, 'seq': job.seq, 'trigger': job.triggers[-1][0],
            'published': published if published is not None else (
                plan is not None and stage in ('first', 'refined')),
            'reason': reason, 'p_f': settings.p_f, 'method_requested': settings.method,
            **job.counts, 'coalesced': len(job.triggers) - 1,
        }
        if job.request is not None:
            budget = job.request.budget
            values.update({'budget_samples': budget.size, 'budget_mean_m': float(budget.mean())})
        values['distance_source'] = settings.distance_source
        values['risk_policy'] = settings.risk_policy
        if job.allowance is not None:
            values['risk_allowance'] = job.allowance
            if plan is not None:
                values['risk_unused'] = max(job.allowance - plan.result.failure, 0.0)
        if job.layout is not None:
            values['sites_unreachable'] = len(job.layout.unreachable)
            values['unreachable_sites'] = ' '.join(key_text(k) for k in job.layout.unreachable)
            if job.layout.notes:
                values['map_notes'] = '; '.join(job.layout.notes)
        if plan is not None:
            result = plan.result
            values.update({
                'method': plan.method, 'fallback': plan.fallback,
                'expected_reward': result.reward, 'failure_probability': result.failure,
                'failure_method': result.failure_method, 'failure_stderr': result.failure_stderr,
                'meets_p_f': result.meets_pf, 'sites_planned': len(result.path) - 2,
                'plan_sites': ' '.join(key_text(k) for k in job.layout.path_keys(result.path)),
                'route_length_m': float(job.layout.path_length(result.path)),
                'planning_time_s': result.runtime,
            })
        values['latency_s'] = time.monotonic() - job.triggered
        summary = reason
        if values['published'] and stage != 'failed':
            summary = '; '.join(filter(None, [
                f'{stage} plan: {values["sites_planned"]} sites, reward '
                f'{values["expected_reward"]:.3f}, failure {values["failure_probability"]:.4f}'
                f' <= P_f {settings.p_f:g}', reason]))
        self._status_pub.publish(status_message(
            self.get_clock().now().to_msg(), self._status_name(), level, summary, values))

    def _warn(self, reason: str) -> None:
        """Log a warning, the same text at most once a second (input may come at 1 kHz)."""
        now = time.monotonic()
        with self._wake:
            if now - self._warned.get(reason, -1.0) < 1.0:
                return
            self._warned[reason] = now
            if len(self._warned) > 256:
                self._warned = {text: t for text, t in self._warned.items() if now - t < 1.0}
        self.get_logger().warning(reason)

    def _status_name(self) -> str:
        return f'{self.get_fully_qualified_name()}: plan'

    def _log_fallback(self, plan: Plan) -> None:
        if plan.fallback and plan.fallback not in self._fallbacks_logged:
            self._fallbacks_logged.add(plan.fallback)
            self.get_logger().warning(f'method nco2 unavailable ({plan.fallback}); '
                                      'planning with baseline')


def main(args=None) -> None:
    if 'OMP_NUM_THREADS' not in os.environ:
        # The problems are small: torch's intra-op threads gain nothing, and where other
        # processes keep the cores busy their spin-waits made each exact failure check
        # about 100 times slower (measured on 2 loaded cores).
        torch.set_num_threads(1)
    rclpy.init(args=args)
    try:
        node = PlannerNode()
    except ParameterException as error:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'bad parameter: {error}')
        rclpy.try_shutdown()
        raise SystemExit(2) from None
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
