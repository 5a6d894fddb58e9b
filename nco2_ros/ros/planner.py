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
"""

from __future__ import annotations

from dataclasses import dataclass, field
import gc
import math
import os
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid, Path
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, qos_profile_sensor_data, QoSPolicyKind, QoSProfile,
                       ReliabilityPolicy)
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger
import torch
from visualization_msgs.msg import MarkerArray

from nco2_ros.energy import EnergyModel
from nco2_ros.energy.legs import LegLog, Stay
from nco2_ros.estimate import energy_spread, EnergyFilter
from nco2_ros.grid import GeodesicCache, OccupancyMap
from nco2_ros.policy import with_allowance
from nco2_ros.ros.fleet import FleetClaims, ROBOTS_PARAMETER, STALE_CHECK_PERIOD
from nco2_ros.ros.inputs import (battery_energy, energy_samples, InputError,
                                 key_text, misstamped, occupancy_map, pose_point, SiteTable,
                                 stale)
from nco2_ros.ros.outputs import (ERROR, ErrorCode, OK, path_message, plan_markers,
                                  site_list, status_message, WARN)
from nco2_ros.ros.params import (descriptor, LEDGER_RISK_POLICIES, PARAMETERS, Settings,
                                 validate)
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
# Battery drivers publish a sensor stream; best effort accepts reliable publishers too.
BATTERY_QOS = qos_profile_sensor_data
DEPOT_QOS = LATCHED  # latched state: a late-starting planner still gets the depot
STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
POSE_QOS = qos_profile_sensor_data
# Requests queue here until the executor takes them: the default depth of 10 dropped most of
# a burst of asynchronous calls (10 answers to 200).
SERVICE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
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
        super().__init__(NODE_NAME, **kwargs)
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
        self._service = None
        self._path_pub = self._waypoints_pub = self._markers_pub = self._status_pub = None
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
        self._guard_lifecycle_services()
        if self._settings.autostart:
            if self.trigger_configure() == TransitionCallbackReturn.SUCCESS:
                self.trigger_activate()
            elif self._configure_error is not None:
                raise StartupError(self._configure_error)
        else:
            self.get_logger().info('unconfigured: waiting for a lifecycle manager')

    def _clear_data(self) -> None:
        """Forget every input (construction and cleanup)."""
        self._sites = SiteTable()
        self._robot: tuple[str, tuple[float, float, float]] | None = None
        self._robot_stamp = None
        self._goal: tuple[str, tuple[float, float, float]] | None = None
        self._energy: np.ndarray | None = None
        self._energy_filter: EnergyFilter | None = None  # with fuse_energy
        self._energy_model: EnergyModel | None = None  # with learn_energy_model
        self._legs = LegLog()  # readings and distances, cut into legs for the model
        self._driven = 0.0  # meters the robot moved since the last energy reading
        self._map: OccupancyMap | None = None
        self._map_warned = False
        self._geodesics = GeodesicCache()  # used by the planning thread only
        self._risk = MissionRisk()  # likewise
        self._budget_updates = 0
        self._last_stamps: dict[str, object] = {}  # source -> stamp of its newest accepted
        self._clock_seen = 0  # node clock at the latest stamp check (ns)
        self._pending: list[tuple[str, float]] = []
        self._waiting_for: str | None = None  # the input a refused plan lacked
        self._issues: dict[str, int] = {}  # input problems for the next plan: text -> count
        self._issues_dropped = 0

    # Lifecycle.

    def _guard_lifecycle_services(self) -> None:
        """
        Make an invalid lifecycle request a refusal instead of the end of the process.

        rclpy raises out of the executor for a transition the state machine does not
        have (``activate`` while active, id 99, ...) and for a response whose client
        has gone; a stack that retries transitions would lose its planner.
        """
        service = self._service_change_state
        change_state = service.callback

        def refuse_invalid(request, response):
            try:
                return change_state(request, response)
            except Exception as error:  # rclpy's RCLError: no such transition from here
                transition = request.transition
                self.get_logger().warning(
                    f'lifecycle transition refused (id {transition.id}, label '
                    f'{transition.label!r}) in state {self._state_machine.current_state[1]!r}:'
                    f' {error}')
                response.success = False
                return response

        service.callback = refuse_invalid
        for lifecycle_service in self._services:
            self._guard_responses(lifecycle_service)

    def _guard_responses(self, service) -> None:
        """Log, instead of raising, when a service's response cannot be sent."""
        send = service.send_response

        def send_or_warn(response, header) -> None:
            try:
                send(response, header)
            except Exception as error:  # the requester is gone: nothing to answer
                self._warn(f'{service.srv_name}: response not sent: {error}')

        service.send_response = send_or_warn

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._configure_error = None
        self._settings = self._read_settings()
        self._learn(self._settings)
        self._path_pub = self.create_lifecycle_publisher(Path, 'planned_path', LATCHED)
        self._waypoints_pub = self.create_lifecycle_publisher(Path, 'planned_waypoints', LATCHED)
        self._markers_pub = self.create_lifecycle_publisher(MarkerArray, 'planned_sites', LATCHED)
        self._status_pub = self.create_lifecycle_publisher(DiagnosticArray, 'plan_status',
                                                           STATUS_QOS)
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
                self._inputs.append(self.create_subscription(
                    kind, topic, callback, qos, qos_overriding_options=overridable))
        except Exception as error:  # a bad qos_overrides.* parameter: refuse to configure
            self._configure_error = f'cannot subscribe to {topic!r}: {error}'
            self.get_logger().error(f'configure failed: {self._configure_error}')
            self._release()
            return TransitionCallbackReturn.FAILURE
        self._service = self.create_service(Trigger, '~/replan', self._on_replan,
                                            qos_profile=SERVICE_QOS)
        if self._fleet is not None:
            self._fleet_timer = self.create_timer(STALE_CHECK_PERIOD, self._check_fleet_pose)
        self._guard_responses(self._service)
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
            if self._energy is not None:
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
        for name in ('_path_pub', '_waypoints_pub', '_markers_pub', '_status_pub'):
            if getattr(self, name) is not None:
                self.destroy_lifecycle_publisher(getattr(self, name))
                setattr(self, name, None)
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

    # The learned energy model.

    def _learn(self, settings: Settings) -> None:
        """Start learning from the calibration file or the prior, or stop (as the settings say)."""
        if not settings.learn_energy_model:
            self._energy_model = None
            return
        if self._energy_model is not None:
            return
        model = EnergyModel(settings.energy_prior)
        path = settings.calibration_file
        if path:
            try:
                model = EnergyModel.load(path)
                self.get_logger().info(f'energy model from {path}: {model.observations} legs, '
                                       f'{model.rate_mean:.4g} +- {model.rate_sd:.2g} Wh/m')
            except FileNotFoundError:
                self.get_logger().info(f'no calibration file {path} yet: learning from the '
                                       'prior')
            except (OSError, ValueError) as error:
                # Kept aside, not overwritten by the prior's model at the next leg.
                aside = f'{path}.corrupt'
                try:
                    os.replace(path, aside)
                except OSError:
                    aside = path
                self.get_logger().warning(f'calibration file unusable ({error}); learning '
                                          f'from the prior (the file is now {aside})')
        self._legs.rise_tolerance = 4.0 * math.sqrt(2.0) * settings.gauge_noise_wh
        self._legs.depart_distance = 2.0 * settings.arrival_radius
        self._energy_model = model

    def _save_energy_model(self) -> None:
        model, path = self._energy_model, self._settings.calibration_file
        if model is None or not path:
            return
        try:
            model.save(path)
        except OSError as error:
            self._warn(f'calibration file {path} not written: {error}')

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
                self._learn(self._settings)
            if self._energy is not None and any(p.name in PARAMETERS for p in parameters):
                self._trigger('parameters')

    # Inputs: store, check, wake the planning thread.

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_sites(self, message: MarkerArray) -> None:
        with self._wake:
            before = self._sites.unvisited(self._settings.default_reward)
            problems = self._sites.apply(message.markers)
            if self._robot is not None and self._robot[0] == self._sites.frame:
                self._sites.mark_visited(self._robot[1], self._settings.arrival_radius)
            if (self._energy is not None
                    and self._sites.unvisited(self._settings.default_reward) != before):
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
        self._accept_stamp(message.header.stamp, 'battery_status')
        self._energy_update(energy_spread(energy, settings.energy_uncertainty,
                                          settings.battery_samples), 'battery_status')

    def _energy_update(self, values, source: str) -> None:
        try:
            energy = energy_samples(values, source)
        except InputError as error:
            self._input_problem(f'{error}; update ignored, the last plan stays')
            return
        with self._wake:
            # The reading itself: a fused one leans on the model it would teach.
            learned = self._learn_leg(float(energy.mean()))
            self._energy = self._fused(energy)
            self._budget_updates += 1
            self._trigger(source)
        if learned:
            self._save_energy_model()

    def _learn_leg(self, energy: float) -> bool:
        """Feed a reading to the leg log; learn from the leg it closes (caller holds the lock)."""
        model = self._energy_model
        leg = None if model is None else self._legs.read(energy)
        if isinstance(leg, Stay):
            model.update_stay(leg.energy, leg.distance)
            return True
        if leg is None:
            return False
        try:
            model.update(leg.distance, leg.energy)
        except ValueError as error:
            self._warn(f'energy model: leg ignored: {error}')
            return False
        if model.outside_prior():
            self._warn(f'the robot spends {model.rate_mean:.4g} Wh/m, far from energy_per_meter '
                       f'{model.prior.energy_per_meter:g} (prior cv {model.prior.rate_cv:g}): '
                       'check the configuration')
        return True

    def _fused(self, energy: np.ndarray) -> np.ndarray:
        """Return the energy samples to plan on: the reading, or fused (``fuse_energy``)."""
        settings = self._settings
        driven, self._driven = self._driven, 0.0
        if not settings.fuse_energy:
            self._energy_filter = None
            return energy
        # What the robot is learned to spend predicts the legs (the configuration otherwise).
        learned = self._energy_model
        model = (settings.cost_model if learned is None
                 else learned.cost_model(settings.energy_per_meter))
        if self._energy_filter is None:
            self._energy_filter = EnergyFilter(model)
        self._energy_filter.cost_model = model
        # The filter works in the cost model's unit, meters of travel.
        per_meter = settings.energy_per_meter
        return self._energy_filter.update(energy / per_meter, [driven]) * per_meter

    def _stamp_usable(self, stamp, source: str, consequence: str) -> bool:
        """Whether a message's stamp is fresh, not ahead of the clock and in order; else report."""
        now = self._now_ns()
        with self._wake:
            if now < self._clock_seen:  # the clock jumped back (a restarted bag, sim time)
                self._last_stamps.clear()
            self._clock_seen = now
            last = self._last_stamps.get(source)
        reason = stale(stamp, now, self._settings.max_input_age, source)
        code = ErrorCode.STALE_INPUT
        if reason is None:
            reason, code = misstamped(stamp, now, source, last), ErrorCode.BAD_STAMP
        if reason is None:
            return True
        self._input_problem(f'{reason}; {consequence}', code=code)
        return False

    def _accept_stamp(self, stamp, source: str) -> None:
        with self._wake:
            self._last_stamps[source] = stamp

    def _pose(self, message: PoseStamped, source: str):
        """Return the frame and point of a fresh, usable pose; else report why and None."""
        if not self._stamp_usable(message.header.stamp, source, 'pose ignored'):
            return None
        try:
            pose = pose_point(message, source)
        except InputError as error:
            self._input_problem(f'{error}; pose ignored')
            return None
        self._accept_stamp(message.header.stamp, source)
        return pose

    def _on_robot_pose(self, message: PoseStamped) -> None:
        pose = self._pose(message, 'robot_pose')
        if pose is None:
            return
        frame, point = pose
        with self._wake:
            settings = self._settings
            if self._robot is not None and self._robot[0] == frame:
                step = math.dist(self._robot[1][:2], point[:2])
                self._driven += step
                self._legs.drove(step)
            self._robot = pose
            self._robot_stamp = message.header.stamp
            reached = []
            if frame == self._sites.frame:
                reached = self._sites.mark_visited(point, settings.arrival_radius)
                if reached and self._fleet is not None:
                    self._fleet.visit(self._robot_name, self._sites.visited)
            depot = (settings.goal_x, settings.goal_y) if self._goal is None else self._goal[1]
            if reached or math.dist(point[:2], depot[:2]) <= settings.arrival_radius:
                self._legs.arrive(site=bool(reached))
            if self._waiting_for == 'robot_pose':
                self._waiting_for = None
                self._trigger('robot_pose')
        if reached:
            names = ', '.join(key_text(key) for key in reached)
            self.get_logger().info(f'visited: {names}')

    def _on_depot_pose(self, message: PoseStamped) -> None:
        depot = self._pose(message, 'depot_pose')
        if depot is None:
            return
        with self._wake:
            changed = depot != self._goal
            self._goal = depot
            if changed and self._energy is not None:
                self._trigger('depot_pose')

    def _on_map(self, message: OccupancyGrid) -> None:
        try:
            received = occupancy_map(message)
        except InputError as error:
            self._input_problem(f'{error}; map ignored, the previous one stays', shapes_plans=True,
                                code=ErrorCode.INVALID_MAP)
            return
        with self._wake:
            if self._map is not None and received.digest == self._map.digest:
                return  # republished unchanged (slam_toolbox, a latched map re-sent)
            self._map = received
            if self._settings.distance_source != 'map' and not self._map_warned:
                self._map_warned = True
                self.get_logger().warning('a map arrived but distance_source is euclidean: '
                                          'plans use straight lines')
            if self._energy is not None and self._settings.distance_source == 'map':
                self._trigger('map')

    def _on_replan(self, request: Trigger.Request, response: Trigger.Response):
        with self._wake:
            if not self._active:
                response.success = False
                response.message = 'inactive: activate the node to plan'
            elif self._energy is None:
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
        self._pending.append((source, time.monotonic()))
        if self._active:
            self._interrupt.set()
            self._wake.notify_all()

    def _shared(self, topic: str) -> str:
        """Return an input's topic: in a fleet, the sites and the map are everyone's."""
        return topic if self._fleet is None else self._fleet.shared_topic(topic)

    def _check_fleet_pose(self) -> None:
        """Drop this robot from the fleet's claims when its pose went stale; wake the others."""
        with self._wake:
            if self._robot_stamp is None or self._dropped:
                return
            old = stale(self._robot_stamp, self._now_ns(), self._settings.max_input_age,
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
                if reason in self._issues or len(self._issues) < MAX_REASONS:
                    self._issues[reason] = self._issues.get(reason, 0) + 1
                else:
                    self._issues_dropped += 1
            values = {'stage': 'input', 'seq': self._seq, 'published': False,
                      'budget_updates': self._budget_updates, 'reason': reason,
                      'error_code': int(code), 'error_name': code.name}
            publisher = self._status_pub  # None once cleaned up
        if publisher is not None:
            publisher.publish(status_message(
                self.get_clock().now().to_msg(), self._status_name(), WARN, reason, values))

    # The planning thread.

    def _work(self) -> None:
        while True:
            with self._wake:
                self._wake.wait_for(lambda: (self._pending and self._active) or self._stopping)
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
        settings = self._settings
        sites = self._sites.unvisited(settings.default_reward)
        if self._fleet is not None:  # what another robot plans or visited is not ours
            taken = self._fleet.taken(self._robot_name)
            sites = tuple(site for site in sites if site[0] not in taken)
            self._dropped = False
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
        old_pose = None if self._robot_stamp is None else stale(
            self._robot_stamp, self._now_ns(), settings.max_input_age, 'robot_pose')
        if self._robot is None:
            job.refuse(ErrorCode.NO_POSE, 'no robot_pose received yet; planning when one '
                       'arrives')
            self._waiting_for = 'robot_pose'
        elif old_pose is not None:
            job.refuse(ErrorCode.STALE_INPUT, f'{old_pose}; planning when a new one arrives')
            self._waiting_for = 'robot_pose'
        elif frame is not None and self._robot[0] != frame:
            job.refuse(ErrorCode.MIXED_FRAMES, f'mixed frames: robot_pose in '
                       f'{self._robot[0]!r}, sample_sites in {frame!r} (no transforms are used)')
        elif self._goal is not None and self._goal[0] != self._robot[0]:
            job.refuse(ErrorCode.MIXED_FRAMES, f'mixed frames: depot_pose in {self._goal[0]!r}, '
                       f'robot_pose in {self._robot[0]!r} (no transforms are used)')
        elif len(sites) > settings.max_sites:
            job.refuse(ErrorCode.TOO_MANY_SITES, f'{len(sites)} unvisited sites, more than '
                       f'max_sites = {settings.max_sites}')
        elif self._energy is None:
            job.refuse(ErrorCode.NO_ENERGY, 'no budget received yet')
        else:
            goal = self._goal[1] if self._goal is not None else (
                settings.goal_x, settings.goal_y, 0.0)
            model = self._energy_model
            visit = settings.site_energy_wh if model is None else model.site_energy_mean
            job.request = PlanRequest(
                self._robot[0], self._robot[1], goal, sites, self._energy, settings, self._map,
                frozenset(self._sites.visited),
                None if model is None else model.cost_model(settings.energy_per_meter),
                visit / settings.energy_per_meter,
                None if model is None else (model.rate_mean, model.rate_sd))
            job.energy_model = None if model is None else model.summary()
        return job

    def _run(self, job: Job) -> None:
        if len(job.triggers) > 1:
            self._warn('triggers arrived while planning; planning once on the newest data')
            job.issues.append(f'{len(job.triggers)} triggers coalesced into this plan')
        if job.request is not None:
            started = time.monotonic()
            try:
                job.layout = job.request.layout(self._geodesics)
                problem = job.layout.problem
                job.prepared = time.monotonic()
                job.preparation = job.prepared - started
            except PlanRefused as error:
                job.refuse(error.code, str(error))
            except ValueError as error:
                job.refuse(ErrorCode.INVALID_PROBLEM, f'the data form no valid problem: {error}')
        if job.request is None:
            self._warn(f'plan refused: {job.refusal}; the last plan stays')
            self._publish_status(job, WARN, 'refused', job.refusal)
            return
        request = job.request
        settings = request.settings
        rest = None
        job.allowance = settings.p_f
        if settings.risk_policy in LEDGER_RISK_POLICIES:
            job.allowance, rest = self._risk.allowance(request, job.layout)
            problem = with_allowance(problem, job.allowance)
        # The plan followed is where the search starts, also when a new mission begins.
        initial = rest if rest is not None else self._risk.followed_on(job.layout)
        first = keep_rest(plan_first(problem, settings, initial), problem, rest)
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
        # From when the graph was ready: a new map's grid and geodesics can take longer
        # than the whole limit, and the plan made on them would never be refined.
        seconds = time_left(settings, job.prepared)
        if seconds <= 0.0:
            self._publish_status(job, OK, 'refined', 'no time left to refine', first,
                                 published=False)
            return
        refined = plan_refined(problem, settings, seconds, self._interrupt, result.path)
        if self._interrupt.is_set():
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
        values: dict[str, object] = {
            'stage': stage, 'seq': job.seq, 'trigger': job.triggers[-1][0],
            'published': published if published is not None else (
                plan is not None and stage in ('first', 'refined')),
            'reason': reason, 'error_code': int(job.code), 'error_name': job.code.name,
            'p_f': settings.p_f, 'method_requested': settings.method,
            **job.counts, 'coalesced': len(job.triggers) - 1,
        }
        if job.request is not None:
            budget = job.request.budget
            values.update({'budget_samples': budget.size, 'budget_mean_m': float(budget.mean()),
                           'energy_mean_wh': float(job.request.energy.mean())})
        values['distance_source'] = settings.distance_source
        values['risk_policy'] = settings.risk_policy
        if job.allowance is not None:
            values['risk_allowance'] = job.allowance
            values['bound'] = job.allowance
            values['bound_name'] = bound_name(settings)
            if plan is not None:
                values['risk_unused'] = max(job.allowance - plan.result.failure, 0.0)
        if job.layout is not None:
            layout = job.layout
            values['sites_unreachable'] = len(layout.unreachable)
            values['unreachable_sites'] = site_list(layout.unreachable, layout.reasons)
            values['sites_moved'] = site_list([key for key, _ in layout.moved],
                                              dict(layout.moved))
            if layout.notes:
                values['map_notes'] = '; '.join(layout.notes)
        if plan is not None:
            result = plan.result
            values.update({
                'method': plan.method, 'fallback': plan.fallback,
                'expected_reward': result.reward, 'failure_probability': result.failure,
                'failure_method': result.failure_method, 'failure_stderr': result.failure_stderr,
                # Against P_f itself: a mission allowance may be above it.
                'meets_p_f': result.failure <= settings.p_f, 'within_bound': result.meets_pf,
                'sites_planned': len(result.path) - 2,
                'plan_sites': site_list(job.layout.path_keys(result.path)),
                'route_length_m': float(job.layout.path_length(result.path)),
                'planning_time_s': result.runtime,
            })
        if job.preparation is not None:
            values['preparation_s'] = job.preparation
        if job.energy_model is not None:
            values.update(job.energy_model)
        values['latency_s'] = time.monotonic() - job.triggered
        summary = reason
        if values['published'] and stage != 'failed':
            summary = '; '.join(filter(None, [
                f'{stage} plan: {values["sites_planned"]} sites, reward '
                f'{values["expected_reward"]:.3f}, failure {values["failure_probability"]:.4f}'
                f' <= {bound_text(settings, job.allowance)}', reason]))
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
            self.get_logger().warning(f'method {self._settings.method} unavailable '
                                      f'({plan.fallback}); planning with {plan.method}')


def bound_name(settings: Settings) -> str:
    """Name the bound a plan is checked against under the settings' risk policy."""
    return 'mission allowance' if settings.risk_policy in LEDGER_RISK_POLICIES else 'P_f'


def bound_text(settings: Settings, bound: float) -> str:
    """Describe a plan's bound, e.g. ``allowance 0.123 (mission; P_f 0.1)`` or ``P_f 0.1``."""
    if settings.risk_policy in LEDGER_RISK_POLICIES:
        return f'allowance {bound:.4g} (mission; P_f {settings.p_f:g})'
    return f'P_f {settings.p_f:g}'


def main(args=None) -> None:
    if 'OMP_NUM_THREADS' not in os.environ:
        # The problems are small: torch's intra-op threads gain nothing, and where other
        # processes keep the cores busy their spin-waits made each exact failure check
        # about 100 times slower (measured on 2 loaded cores).
        torch.set_num_threads(1)
    rclpy.init(args=args)
    nodes: list[PlannerNode] = []
    try:
        robots, namespace = fleet_robots()
        fleet = FleetClaims(robots, namespace) if robots else None
        for name in robots if fleet is not None else [None]:
            nodes.append(PlannerNode(fleet, name) if name is not None else PlannerNode())
        executor = SingleThreadedExecutor()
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
