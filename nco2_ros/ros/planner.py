"""
The ``nco2_planner`` lifecycle node: topic-driven replanning over the planner library.

Callbacks only store the latest data and wake one planning thread, so the
executor never waits for a plan.  Triggers (energy updates, ``~/replan``,
parameter changes, a changed site set, depot or map, the input a refused plan
waited for) that arrive while a plan runs coalesce into one follow-up plan on
the newest data, and they cut a running refinement short.

Lifecycle: configure creates the subscriptions, the service and the (lifecycle)
publishers and warms the planner up; activate starts planning; deactivate stops
it and keeps the data; cleanup drops both.  ``autostart`` (default true) runs
configure and activate at start, so the node plans on its own.

The node is a facade over one-job helpers: the QoS profiles (``ros.qos``), the
latest data and the job a plan is made on (``ros.job``), the energy readings and
the learned energy model (``ros.energy_input``), the stamp checks
(``ros.stamps``), the planning thread's graph, ledger and plans (``ros.replan``),
the status values (``ros.status``), the publishers (``ros.publishers``), the
lifecycle services (``ros.lifecycle_interface``) and their guards
(``ros.lifecycle_guard``).  What stays here (about
600 lines, not 500) is what shares the node's lock, trigger queue, flags and
fleet: the lifecycle transitions, the parameter and input callbacks, and the
planning thread's control flow; moved out, each would take the node back.
"""

from __future__ import annotations

import copy
import gc
import math
import os
import threading
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSPolicyKind
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
import torch
from visualization_msgs.msg import MarkerArray

from nco2_ros.energy.fusion import energy_spread
from nco2_ros.ros.energy_input import EnergyInput
from nco2_ros.ros.fleet import FleetClaims, ROBOTS_PARAMETER, STALE_CHECK_PERIOD
from nco2_ros.ros.inputs import (battery_energy, energy_samples, InputError, key_text,
                                 occupancy_map, pose_point, stale)
from nco2_ros.ros.job import Job, LatestData, StartupError
from nco2_ros.ros.lifecycle_guard import guard_lifecycle_services, guard_responses
from nco2_ros.ros.lifecycle_interface import create_lifecycle_services
from nco2_ros.ros.outputs import ERROR, ErrorCode, OK, WARN
from nco2_ros.ros.params import descriptor, PARAMETERS, Settings, validate
from nco2_ros.ros.planning import Plan, warm_up
from nco2_ros.ros.publishers import PlanPublishers
from nco2_ros.ros.qos import (BATTERY_QOS, BUDGET_QOS, DEPOT_QOS, LATCHED, POSE_QOS,
                              SERVICE_QOS, SITES_QOS)
from nco2_ros.ros.replan import Replanner
from nco2_ros.ros.stamps import StampCheck
from nco2_ros.ros.status import bound_text, input_status, plan_status

NODE_NAME = 'nco2_planner'
# Seconds a plan waits for the sites of a latched sample_sites publisher, from when the node
# first sees it (a matched publisher delivers what it holds in milliseconds; one that holds
# nothing delivers nothing, and the node then plans without sites).
SITES_GRACE = 1.0


class PlannerNode(LifecycleNode):
    """Plan reward-maximizing start-to-goal paths within P_f whenever the budget changes."""

    def __init__(self, fleet: FleetClaims | None = None, robot_name: str = '',
                 **kwargs) -> None:
        """
        Start the planner; ``fleet``: one robot's (``robot_name``) of a fleet (``ros.fleet``).

        Other keyword arguments go to the node (``namespace``, ``context``, ...).
        """
        if fleet is not None:
            kwargs.setdefault('namespace', fleet.robot_namespace(robot_name))
        # The lifecycle services come from ros.lifecycle_interface, with deep request queues:
        # rcl_lifecycle's (depth 10) dropped most of a burst (transition_event stays rcl's).
        super().__init__(NODE_NAME, enable_communication_interface=False, **kwargs)
        self._fleet, self._robot_name = fleet, robot_name
        self._fleet_timer = None
        self._dropped = False  # fleet: this robot's plan was released (its pose went stale)
        if fleet is not None:
            fleet.join(robot_name, self)
        self._wake = threading.Condition()
        self._interrupt = threading.Event()
        self._active = False
        self._stopping = False
        self._worker: threading.Thread | None = None
        self._inputs: list = []  # subscriptions (rclpy keeps its own _subscriptions); by configure
        self._sites_seen: float | None = None  # when a latched sites publisher was first seen
        self._service = None
        self._outputs: PlanPublishers | None = None  # by configure
        self._clear_data()
        self._seq = 0
        self._fallbacks_logged: set[str] = set()
        self._warned: dict[str, float] = {}

        # Registered first so that bad --ros-args overrides are refused at declaration too.
        self.add_on_set_parameters_callback(self._check_parameters)
        for name, spec in PARAMETERS.items():
            self.declare_parameter(name, spec.default, descriptor(name))
        self._settings = self._read_settings()
        self.add_post_set_parameters_callback(self._parameters_changed)
        self._configure_error: str | None = None
        create_lifecycle_services(self, SERVICE_QOS)
        guard_lifecycle_services(self, self._warn)
        if self._settings.autostart:
            if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
                self.trigger_activate()
            elif self._configure_error is not None:
                raise StartupError(self._configure_error)
        else:
            self.get_logger().info('unconfigured: waiting for a lifecycle manager')

    def _clear_data(self) -> None:
        """Forget every input (construction and cleanup)."""
        self._data = LatestData()
        self._sites_seen = None
        self._energy_input = EnergyInput(self.get_logger(), self._warn)
        self._replanner = Replanner(self._warn)  # used by the planning thread only
        self._stamps = StampCheck(self._wake)

    # Lifecycle.

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._configure_error = None
        self._settings = self._read_settings()
        self._energy_input.learn(self._settings)
        self._outputs = PlanPublishers(self)
        # QoS overridable from parameters, e.g.
        # qos_overrides./sample_sites.subscription.durability:=volatile
        overridable = QoSOverridingOptions([QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH,
                                            QoSPolicyKind.RELIABILITY, QoSPolicyKind.DURABILITY])
        inputs = [(MarkerArray, self._shared('sample_sites'), self._on_sites, SITES_QOS),
                  (Float64MultiArray, 'budget_samples', self._on_budget_samples, BUDGET_QOS),
                  (Float64, 'remaining_energy', self._on_remaining_energy, BUDGET_QOS),
                  (BatteryState, 'battery_status', self._on_battery, BATTERY_QOS),
                  (PoseStamped, 'robot_pose', self._on_robot_pose, POSE_QOS),
                  (PoseStamped, 'depot_pose', self._on_depot_pose, DEPOT_QOS),
                  (OccupancyGrid, self._shared('map'), self._on_map, LATCHED)]
        try:
            for kind, topic, callback, qos in inputs:
                # A copy: rclpy writes a qos_overrides.* parameter into the profile it is
                # given, which would change the module's profile for every node after.
                self._inputs.append(self.create_subscription(
                    kind, topic, callback, copy.copy(qos), qos_overriding_options=overridable))
        except Exception as error:  # a bad qos_overrides.* parameter: refuse to configure
            self._configure_error = f'cannot subscribe to {topic!r}: {error}'
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._release()
            return TransitionCallbackReturn.FAILURE
        self._service = self.create_service(Trigger, '~/replan', self._on_replan,
                                            qos_profile=SERVICE_QOS)
        if self._fleet is not None:
            self._fleet_timer = self.create_timer(STALE_CHECK_PERIOD, self._check_fleet_pose)
        guard_responses(self._service, self._warn)
        try:
            self._log_fallback(warm_up(self._settings))
        except Exception as error:  # not fatal: a real plan reports its own failure
            self.get_logger().warning(f'warm-up plan failed: {error!r}')
        # Torch, the messages and the model are loaded now and live as long as the node:
        # keeping them out of the collector cuts full collections, which a route of a
        # few hundred poses triggers, from ~90 ms to ~10 ms (measured with 50 sites).
        gc.freeze()
        self._stopping = False
        self._worker = threading.Thread(target=self._work, name='nco2_planning', daemon=True)
        self._worker.start()
        self.get_logger().info(f'configured: method {self._settings.method}, '
                               f'P_f {self._settings.p_f}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_activate(state)  # enables the publishers
        with self._wake:
            self._active = True
            if self._data.energy is not None:
                self._trigger('activate')
        self.get_logger().info('active: planning')
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._wake:
            self._active = False
            self._interrupt.set()
        self.get_logger().info('inactive: planning stopped, data kept')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return TransitionCallbackReturn.SUCCESS

    def _release(self) -> None:
        """Stop the planning thread; drop subscriptions, service, publishers and data."""
        self._stop_worker()
        self._save_energy_model()
        for subscription in self._inputs:
            self.destroy_subscription(subscription)
        self._inputs = []
        if self._service is not None:
            self.destroy_service(self._service)
            self._service = None
        if self._fleet_timer is not None:
            self.destroy_timer(self._fleet_timer)
            self._fleet_timer = None
        if self._fleet is not None:  # cleaned up or shut down: its sites go to the others
            self._release_sites('left')
        if self._outputs is not None:
            self._outputs.destroy()
            self._outputs = None
        with self._wake:
            self._active = False
            self._clear_data()

    def _stop_worker(self) -> None:
        if self._worker is None:
            return
        with self._wake:
            self._stopping = True
            self._interrupt.set()
            self._wake.notify_all()
        self._worker.join()
        self._worker = None

    def destroy_node(self) -> None:
        self._stop_worker()
        self._save_energy_model()
        super().destroy_node()
        # rclpy leaves the state machine, which holds the rcl node, to the collector: after
        # gc.freeze() (configure) never, so the node stayed in the graph and kept its DDS
        # participant, which LOCALHOST discovery (peers 0-31 per domain) can run out of.
        self._state_machine.destroy_when_not_in_use()

    def _save_energy_model(self) -> None:
        self._energy_input.save(self._settings.calibration_file)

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
            if self._inputs:  # configured: the model lives from configure to cleanup
                self._energy_input.learn(self._settings)
            if self._data.energy is not None and any(p.name in PARAMETERS for p in parameters):
                self._trigger('parameters')

    # Inputs: store, check, wake the planning thread.

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_sites(self, message: MarkerArray) -> None:
        with self._wake:
            before = self._data.sites.unvisited(self._settings.default_reward)
            problems = self._data.sites.apply(message.markers)
            self._data.sites_received = True
            if self._data.robot is not None and self._data.robot[0] == self._data.sites.frame:
                self._data.sites.mark_visited(self._data.robot[1], self._settings.arrival_radius)
            waited = self._data.waiting_for == 'sample_sites'
            if waited:
                self._data.waiting_for = None
            if self._data.energy is not None and (
                    waited or self._data.sites.unvisited(self._settings.default_reward) != before):
                self._trigger('sample_sites')
        for problem in problems:
            self._input_problem(f'sample_sites: {problem}', shapes_plans=True)

    def _on_budget_samples(self, message: Float64MultiArray) -> None:
        self._energy_update(message.data, 'budget_samples')

    def _on_remaining_energy(self, message: Float64) -> None:
        self._energy_update([message.data], 'remaining_energy')

    def _on_battery(self, message: BatteryState) -> None:
        settings = self._settings
        if not self._stamp_usable(message.header.stamp, 'battery_status',
                                  'update ignored, the last plan stays'):
            return
        try:
            energy = battery_energy(message, settings.battery_capacity_wh)
        except InputError as error:
            self._input_problem(f'{error}; update ignored, the last plan stays')
            return
        self._stamps.accept(message.header.stamp, 'battery_status')
        self._energy_update(energy_spread(energy, settings.energy_uncertainty,
                                          settings.battery_samples), 'battery_status')

    def _energy_update(self, values, source: str) -> None:
        try:
            energy = energy_samples(values, source)
        except InputError as error:
            self._input_problem(f'{error}; update ignored, the last plan stays')
            return
        with self._wake:
            self._data.energy, learned = self._energy_input.reading(energy, self._settings)
            self._data.budget_updates += 1
            self._trigger(source)
        if learned:
            self._save_energy_model()

    def _stamp_usable(self, stamp, source: str, consequence: str) -> bool:
        """Whether a message's stamp is fresh, not ahead of the clock and in order; else report."""
        problem = self._stamps.problem(stamp, self._now_ns(), self._settings.max_input_age,
                                       source)
        if problem is None:
            return True
        reason, code = problem
        self._input_problem(f'{reason}; {consequence}', code=code)
        return False

    def _pose(self, message: PoseStamped, source: str):
        """Return the frame and point of a fresh, usable pose; else report why and None."""
        if not self._stamp_usable(message.header.stamp, source, 'pose ignored'):
            return None
        try:
            pose = pose_point(message, source)
        except InputError as error:
            self._input_problem(f'{error}; pose ignored')
            return None
        self._stamps.accept(message.header.stamp, source)
        return pose

    def _on_robot_pose(self, message: PoseStamped) -> None:
        pose = self._pose(message, 'robot_pose')
        if pose is None:
            return
        frame, point = pose
        with self._wake:
            settings, data = self._settings, self._data
            if data.robot is not None and data.robot[0] == frame:
                step = math.dist(data.robot[1][:2], point[:2])
                self._energy_input.drove(step)
            data.robot = pose
            data.robot_stamp = message.header.stamp
            reached = []
            if frame == data.sites.frame:
                reached = data.sites.mark_visited(point, settings.arrival_radius)
                if reached and self._fleet is not None:
                    self._fleet.visit(self._robot_name, data.sites.visited)
            depot = (settings.goal_x, settings.goal_y) if data.goal is None else data.goal[1]
            if reached or math.dist(point[:2], depot[:2]) <= settings.arrival_radius:
                self._energy_input.arrive(site=bool(reached))
            if data.waiting_for == 'robot_pose':
                data.waiting_for = None
                self._trigger('robot_pose')
        if reached:
            names = ', '.join(key_text(key) for key in reached)
            self.get_logger().info(f'visited: {names}')

    def _on_depot_pose(self, message: PoseStamped) -> None:
        depot = self._pose(message, 'depot_pose')
        if depot is None:
            return
        with self._wake:
            changed = depot != self._data.goal
            self._data.goal = depot
            if changed and self._data.energy is not None:
                self._trigger('depot_pose')

    def _on_map(self, message: OccupancyGrid) -> None:
        try:
            received = occupancy_map(message)
        except InputError as error:
            self._input_problem(f'{error}; map ignored, the previous one stays', shapes_plans=True,
                                code=ErrorCode.INVALID_MAP)
            return
        with self._wake:
            if self._data.map is not None and received.digest == self._data.map.digest:
                return  # republished unchanged (slam_toolbox, a latched map re-sent)
            self._data.map = received
            if self._settings.distance_source != 'map' and not self._data.map_warned:
                self._data.map_warned = True
                self.get_logger().warning('a map arrived but distance_source is euclidean: '
                                          'plans use straight lines')
            if self._data.energy is not None and self._settings.distance_source == 'map':
                self._trigger('map')

    def _on_replan(self, request: Trigger.Request, response: Trigger.Response):
        with self._wake:
            if not self._active:
                response.success = False
                response.message = 'inactive: activate the node to plan'
            elif self._data.energy is None:
                response.success = False
                response.message = ('no budget yet: publish budget_samples, remaining_energy '
                                    'or battery_status')
            else:
                self._trigger('replan_service')
                response.success = True
                response.message = f'replan queued after plan {self._seq}'
        return response

    def _trigger(self, source: str) -> None:
        """Queue a replan (caller holds the lock); a running refinement stops early."""
        self._data.pending.append((source, time.monotonic()))
        if self._active:
            self._interrupt.set()
            self._wake.notify_all()

    def _shared(self, topic: str) -> str:
        """Return an input's topic: in a fleet, the sites and the map are everyone's."""
        return topic if self._fleet is None else self._fleet.shared_topic(topic)

    def _check_fleet_pose(self) -> None:
        """Drop this robot from the fleet's claims when its pose went stale; wake the others."""
        with self._wake:
            if self._data.robot_stamp is None or self._dropped:
                return
            old = stale(self._data.robot_stamp, self._now_ns(), self._settings.max_input_age,
                        'robot_pose')
            if old is None:
                return
            self._dropped = True
        if self._release_sites('dropped'):
            self.get_logger().warning(f'{old}: this robot\'s planned sites go back to the fleet')

    def _release_sites(self, why: str) -> bool:
        """Give this robot's planned sites back to the fleet; replan the others if it held any."""
        peers = self._fleet.release(self._robot_name)
        for peer in peers:
            with peer._wake:
                peer._trigger(f'fleet: {self._robot_name} {why}')
        return bool(peers)

    def _input_problem(self, reason: str, shapes_plans: bool = False,
                       code: ErrorCode = ErrorCode.INVALID_INPUT) -> None:
        """Warn and publish an ``input`` status; repeat it in the next plan's if it shapes it."""
        self._warn(reason)
        with self._wake:
            if shapes_plans:
                self._data.note_issue(reason)
            values = input_status(self._seq, self._data.budget_updates, reason, code)
            outputs = self._outputs  # None once cleaned up
        if outputs is not None:
            outputs.publish_status(self._status_name(), WARN, reason, values)

    # The planning thread.

    def _work(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(
                    lambda: (self._data.pending and self._active) or self._stopping)
                if self._stopping:
                    return
                job = self._take_job()
            try:
                self._run(job)
            except Exception as error:  # the thread must outlive any planning failure
                if self._stopping:
                    return
                self.get_logger().error(f'plan {job.seq} failed: {error!r}')
                job.code = ErrorCode.UNKNOWN
                self._publish_status(job, ERROR, 'failed', f'internal error: {error!r}')

    def _take_job(self) -> Job:
        """Snapshot the data for one plan (caller holds the lock)."""
        self._seq += 1
        taken = None
        if self._fleet is not None:  # what another robot plans or visited is not ours
            taken = self._fleet.taken(self._robot_name)
            self._dropped = False
        self._interrupt.clear()
        stamp = self._data.robot_stamp
        old_pose = None if stamp is None else stale(
            stamp, self._now_ns(), self._settings.max_input_age, 'robot_pose')
        return self._data.take(self._seq, self._settings, taken, old_pose,
                               self._energy_input.model, self._sites_due())

    def _sites_due(self) -> bool:
        """
        Whether a latched sample_sites publisher is known and its sites may still come.

        After a restart (``kill -9``, a crash) the energy may arrive before the
        latched sites do: a plan then would ignore the sites the topic holds.
        The plan waits ``SITES_GRACE`` from when the publisher is first seen,
        and a timer plans on what there is once the wait is over.
        """
        if self._data.sites_received or not self._inputs:
            return False
        if self._sites_seen is None:
            topic = self._inputs[0].topic_name  # the sites' subscription comes first
            if not any(info.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                       for info in self.get_publishers_info_by_topic(topic)):
                return False
            self._sites_seen = time.monotonic()
            timer = threading.Timer(SITES_GRACE, self._sites_wait_over)
            timer.daemon = True
            timer.start()
        return time.monotonic() - self._sites_seen < SITES_GRACE

    def _sites_wait_over(self) -> None:
        with self._wake:
            if self._data.waiting_for == 'sample_sites' and not self._stopping:
                self._data.waiting_for = None
                self._trigger('sample_sites wait over')

    def _run(self, job: Job) -> None:
        if len(job.triggers) > 1:
            self._warn('triggers arrived while planning; planning once on the newest data')
            job.issues.append(f'{len(job.triggers)} triggers coalesced into this plan')
        problem = self._replanner.prepare(job)
        if problem is None:
            self._warn(f'plan refused: {job.refusal}; the last plan stays')
            self._publish_status(job, WARN, 'refused', job.refusal)
            return
        settings = job.request.settings
        problem, first = self._replanner.first(job, problem)
        self._log_fallback(first)
        result = first.result
        if not result.meets_pf:
            # A stale plan would keep the robot sampling: head home along the safest way.
            reason = (f'return to depot: no plan within {bound_text(settings, job.allowance)}; '
                      f'the least-risk route home fails with probability {result.failure:.3g}')
            self._warn(reason)
            job.code = ErrorCode.NO_VALID_PATH
            self._publish_plan(job, first, level=ERROR, stage='failed', reason=reason)
            return
        if not self._publish_plan(job, first) or not settings.refines \
                or self._interrupt.is_set():
            return
        refined = self._replanner.refine(job, problem, first, self._interrupt)
        if refined is None:
            self._publish_status(job, OK, 'refined', 'no time left to refine', first,
                                 published=False)
        elif self._interrupt.is_set():
            self._publish_status(job, OK, 'refined', 'superseded by newer data', refined,
                                 published=False)
        elif refined.result.meets_pf and refined.result.reward > result.reward + 1e-9:
            if not self._publish_plan(job, refined):
                self._publish_status(job, OK, 'refined', 'superseded: a fleet robot took one '
                                     'of its sites', refined, published=False)
        else:
            self._publish_status(job, OK, 'refined', 'no better path found', refined,
                                 published=False)

    def _publish_plan(self, job: Job, plan: Plan, level: bytes | None = None,
                      stage: str | None = None, reason: str = '') -> bool:
        """Publish ``plan`` and follow it; False when not (inactive, or a fleet's site taken)."""
        if not self._active:
            return False  # deactivated while planning: nothing is published, nothing followed
        request, layout, path = job.request, job.layout, plan.result.path
        if self._fleet is not None and not self._fleet.hold(self._robot_name,
                                                            layout.path_keys(path)):
            with self._wake:  # another robot planned one of these sites meanwhile
                self._trigger('fleet: a planned site was taken meanwhile')
            return False
        self._replanner.follow(job, plan)
        route = layout.route(path, request.settings.route_resolution)
        points = [layout.points[v] for v in path]
        self._outputs.publish_plan(request.frame, route, layout.stops(path), points)
        issues = '; '.join(job.issues)
        if level is None:
            level = WARN if issues else OK
        self._publish_status(job, level, stage or plan.stage,
                             '; '.join(filter(None, [reason, issues])), plan, published=True)
        result = plan.result
        if stage == 'failed':
            return True
        self.get_logger().info(
            f'plan {job.seq} ({plan.stage}, {plan.method}): {len(points) - 2} sites, reward '
            f'{result.reward:.3f}, failure {result.failure:.4f} ({result.failure_method}) '
            f'<= {bound_text(request.settings, job.allowance)}, '
            f'{result.runtime * 1e3:.0f} ms')
        return True

    def _publish_status(self, job: Job, level: bytes, stage: str, reason: str,
                        plan: Plan | None = None, published: bool | None = None) -> None:
        settings = job.request.settings if job.request else self._settings
        summary, values = plan_status(job, settings, stage, reason, plan, published,
                                      self._replanner.account(job))
        self._outputs.publish_status(self._status_name(), level, summary, values)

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
            self.get_logger().warning(f'method {self._settings.method} unavailable '
                                      f'({plan.fallback}); planning with {plan.method}')


def main(args=None) -> None:
    if 'OMP_NUM_THREADS' not in os.environ:
        # The problems are small: torch's intra-op threads gain nothing, and where other
        # processes keep the cores busy their spin-waits made each exact failure check
        # about 100 times slower (measured on 2 loaded cores).
        torch.set_num_threads(1)
    rclpy.init(args=args)
    nodes: list[PlannerNode] = []
    try:
        # Built before the nodes: an interrupt that comes once they are up (subscribed) must
        # not stop an executor half-built, whose finalizer then fails with a traceback.
        executor = SingleThreadedExecutor()
        robots, namespace = fleet_robots()
        fleet = FleetClaims(robots, namespace) if robots else None
        for name in robots if fleet is not None else [None]:
            nodes.append(PlannerNode(fleet, name) if name is not None else PlannerNode())
        for node in nodes:
            executor.add_node(node)
        executor.spin()
    except (ParameterException, StartupError, ValueError) as error:
        rclpy.logging.get_logger(NODE_NAME).fatal(f'bad parameter: {error}')
        raise SystemExit(2) from None
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # also while a fleet's planners are still starting
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def fleet_robots() -> tuple[list[str], str]:
    """Return the ``robots`` parameter (empty: one robot) and the namespace the process runs in."""
    probe = rclpy.create_node(f'{NODE_NAME}_fleet')
    try:
        probe.declare_parameter(ROBOTS_PARAMETER, Parameter.Type.STRING_ARRAY,
                                ParameterDescriptor(
                                    description='robot names of a fleet: one planner each, in '
                                                'namespace /<name>, sharing /sample_sites '
                                                'and /map (empty: one robot)', read_only=True))
        try:
            robots = list(probe.get_parameter(ROBOTS_PARAMETER).value or [])
        except ParameterUninitializedException:
            robots = []
        return robots, probe.get_namespace()
    finally:
        probe.destroy_node()
