"""
Helpers of the node tests: an isolated ROS graph, bag replay in lockstep, plan checks.

Each test process gets its own DDS domain (from its pid), discovery limited
to localhost, and its own log directory, so concurrent runs do not meet.
Waits are generous and nothing is timed: the machine may be loaded.
"""

from __future__ import annotations

from collections.abc import Callable
import importlib.util
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path as PathMsg
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy
import torch
from visualization_msgs.msg import Marker, MarkerArray

from nco2_ros import failure_probability, Problem, ShiftedExponentialCost
from nco2_ros.ros.tools.bags import BagMessage, Recorder, Replayer, wait_until
from nco2_ros.ros.outputs import status_values
from nco2_ros.ros.planner import PlannerNode
from nco2_ros.ros.qos import LATCHED, STATUS_QOS

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / 'test' / 'data'
PLANNER = Path(sys.executable).with_name('planner')
# LOCALHOST discovery announces to participant ids 0-31 of the domain on this host only
# (rmw_fastrtps's maxInitialPeersRange): a closed Graph must leave no DDS participant
# (one per context) behind, or a later planner process is never discovered.
DOMAIN_ID = 10 + os.getpid() % 90
WAIT = 60.0  # seconds for any single expected answer; generous for a loaded machine
# Importing torch, scipy and numba and a warm-up plan: 7 s here, more where the cores are shared.
START_WAIT = 2 * WAIT
RESEND = 5.0  # seconds before a repeatable first request to another process is sent again
OUTPUTS = {'/planned_path': (PathMsg, LATCHED), '/plan_status': (DiagnosticArray, STATUS_QOS),
           '/planned_sites': (MarkerArray, LATCHED), '/planned_waypoints': (PathMsg, LATCHED)}


def make_bags():
    """Import test/data/make_bags.py (the bags' builder and expectations)."""
    spec = importlib.util.spec_from_file_location('make_bags', DATA / 'make_bags.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def ros_environment(log_dir: Path) -> dict[str, str]:
    """Isolate this process's ROS graph; return the environment for child processes."""
    settings = {'ROS_DOMAIN_ID': str(DOMAIN_ID), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                'ROS_LOG_DIR': str(log_dir), 'AMENT_PREFIX_PATH': str(PLANNER.parents[1]),
                # A planner that hangs dumps its threads' stacks on SIGABRT (``started``).
                'PYTHONUNBUFFERED': '1', 'PYTHONFAULTHANDLER': '1'}
    os.environ.update(settings)
    return dict(os.environ)


class Graph:
    """An rclpy context with a tester node and, optionally, an in-process planner, spinning."""

    def __init__(self, log_dir: Path) -> None:
        self.env = ros_environment(log_dir)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.tester = Node('tester', context=self.context)
        self.executor.add_node(self.tester)
        self.planners: list[PlannerNode] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def planner(self, overrides: dict[str, object], namespace: str = '',
                **kwargs) -> PlannerNode:
        if namespace:
            kwargs['namespace'] = namespace
        node = PlannerNode(context=self.context, parameter_overrides=[
            Parameter(name, value=value) for name, value in overrides.items()], **kwargs)
        self.planners.append(node)
        self.executor.add_node(node)
        return node

    def recorder(self, namespace: str = '') -> Recorder:
        return Recorder(self.tester, OUTPUTS, namespace)

    def call(self, client, request, timeout: float = WAIT, resend: float | None = None):
        """
        Call a service from the tester; return the response (the executor spins it).

        ``resend`` (seconds) sends the request again while unanswered, for a
        client's first request to another process where repeating it changes
        nothing: Fast DDS drops a response when the client's response reader
        has not matched at the server within 100 ms of answering, which
        ``wait_for_service`` does not wait for (ros2/rmw_fastrtps#390, #467).
        """
        assert client.wait_for_service(timeout_sec=timeout)
        futures = [client.call_async(request)]
        deadline = time.monotonic() + timeout
        while not any(future.done() for future in futures):
            answered = wait_until(lambda: any(future.done() for future in futures),
                                  min(resend or timeout, max(deadline - time.monotonic(), 0.0)))
            assert answered or (resend is not None and time.monotonic() < deadline)
            if not answered:
                futures.append(client.call_async(request))
        return next(future for future in futures if future.done()).result()

    def close(self) -> None:
        # The thread stops before the executor shuts down: rclpy 7's Executor.shutdown does not
        # wait for a callback in progress, which then triggers a guard condition it destroyed.
        self._stop.set()
        self._thread.join(timeout=10.0)
        self.executor.shutdown()
        for node in self.planners:
            node.destroy_node()
        self.tester.destroy_node()
        rclpy.try_shutdown(context=self.context)


def start_planner_process(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Start the installed ``planner`` executable with ``--ros-args args``."""
    handle = open(log, 'w')
    return subprocess.Popen([str(PLANNER), '--ros-args', *args], env=env, stdout=handle,
                            stderr=subprocess.STDOUT)


def started(process: subprocess.Popen, ready: Callable[[], bool], log: Path) -> str:
    """
    Wait until ``ready()`` holds while ``process`` runs; return '' or why not.

    A process still running at the timeout is aborted, so that the log holds
    its Python stacks: where a start hangs is the report's first question.
    """
    if wait_until(lambda: process.poll() is not None or ready(), START_WAIT) and (
            process.poll() is None):
        return ''
    if process.poll() is None:
        process.send_signal(signal.SIGABRT)
        process.wait(timeout=WAIT)
    status = process.returncode
    # A status of -6 (and 'Fatal Python error: Aborted' in the log) is this SIGABRT.
    return (f'not ready after {START_WAIT:.0f} s, exit status {status} (aborted here '
            f'for its stacks):\n{log.read_text()}')


def stop_process(process: subprocess.Popen) -> int:
    """Interrupt the process like Ctrl-C; return its exit status."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=WAIT)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            subprocess.run([str(PLANNER.with_name('fastdds')), 'shm', 'clean'],
                           capture_output=True)
    return process.returncode


class Tracker:
    """
    What the planner should know after the messages replayed so far.

    An independent model of the interface: sites by ``ns/id`` (frame ``map``),
    robot poses, which sites were visited by the time of each pose, the valid
    energy updates in order, and the goal.
    """

    def __init__(self, parameters: dict[str, object]) -> None:
        self.radius = float(parameters.get('arrival_radius', 1.0))
        self.energy_per_meter = float(parameters.get('energy_per_meter', 1.0))
        self.p_f = float(parameters.get('p_f', 0.1))
        self.kappa = float(parameters.get('kappa', 0.5))
        self.sites: dict[str, tuple[float, float]] = {}
        self.visited: set[str] = set()
        self.poses: list[tuple[tuple[float, float], frozenset[str]]] = []
        self.energies: list[np.ndarray] = []
        self.allowances: list[float] = []  # the failure bound of every checked plan
        self.goal = (float(parameters.get('goal_x', 0.0)), float(parameters.get('goal_y', 0.0)))
        self.frame = 'map'

    def sent(self, item: BagMessage) -> None:
        message = item.message
        if item.topic == '/sample_sites':
            for marker in message.markers:
                key = f'{marker.ns}/{marker.id}'
                point = (marker.pose.position.x, marker.pose.position.y)
                if marker.action == Marker.DELETEALL:
                    self.sites.clear()
                    self.visited.clear()
                elif marker.action == Marker.DELETE:
                    self.sites.pop(key, None)
                    self.visited.discard(key)
                elif marker.header.frame_id == self.frame and all(map(math.isfinite, point)):
                    self.sites[key] = point
            self._arrive()
        elif item.topic == '/robot_pose':
            point = (message.pose.position.x, message.pose.position.y)
            if message.header.frame_id == self.frame:
                self.poses.append((point, frozenset()))
                self._arrive()
        elif item.topic == '/depot_pose':
            point = (message.pose.position.x, message.pose.position.y)
            if all(map(math.isfinite, point)):
                self.goal = point
        else:
            values = np.atleast_1d(np.asarray(message.data, dtype=np.float64))
            if values.size and np.all(np.isfinite(values)) and np.all(values >= 0):
                self.energies.append(values)

    def _arrive(self) -> None:
        if not self.poses:
            return
        here = self.poses[-1][0]
        self.visited |= {key for key, point in self.sites.items()
                         if math.dist(point, here) <= self.radius}
        self.poses[-1] = (here, frozenset(self.visited))

    def check(self, path: PathMsg, status: dict[str, str]) -> float:
        """
        Assert ``path`` is a valid plan for what was sent; return its failure.

        Valid: from a robot pose to the goal, through known sites not visited by
        then, none twice, each pose facing the next, failure within the status's
        bound: recomputed under the energy the status names, or (certified under
        replanning) the closed loop's as published.
        """
        points = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        assert path.header.frame_id == self.frame
        assert len(points) >= 2
        starts = [visited for pose, visited in self.poses if math.dist(pose, points[0]) < 1e-9]
        assert starts, f'path starts at {points[0]}, no robot pose sent there'
        assert math.dist(points[-1], self.goal) < 1e-9
        keys = [f'{ns}/{id_}' for ns, id_ in json.loads(status['plan_sites'])]
        assert len(keys) == len(points) - 2 and len(set(keys)) == len(keys)
        for key, point in zip(keys, points[1:-1]):
            assert key in self.sites and math.dist(self.sites[key], point) < 1e-9
        assert not set(keys) & starts[-1], 'the path visits a visited site'
        for pose, after in zip(path.poses, points[1:]):
            here = (pose.pose.position.x, pose.pose.position.y)
            if math.dist(here, after) > 1e-9:
                yaw = 2.0 * math.atan2(pose.pose.orientation.z, pose.pose.orientation.w)
                heading = math.atan2(after[1] - here[1], after[0] - here[0])
                assert abs(math.remainder(yaw - heading, 2.0 * math.pi)) < 1e-6
        # risk_policy closed_loop: a certified plan's failure is the one under replanning,
        # below the route's followed to its end by design.
        bound = float(status.get('risk_allowance', self.p_f))
        if status.get('failure_method') == 'closed_loop':
            assert status['stage'] != 'failed'
            failure = float(status['failure_probability'])
            assert failure <= bound * (1 + 1e-5) + 1e-12
            self.allowances.append(bound)
            return failure
        # Under a burst some updates are dropped unread, so find the energy by its summary.
        energy = next(e for e in reversed(self.energies) if e.size == int(status['budget_samples'])
                      and math.isclose(e.mean() / self.energy_per_meter,
                                       float(status['budget_mean_m']), rel_tol=1e-5))
        problem = Problem.from_coordinates(
            points, np.zeros(len(points)), start=0, goal=len(points) - 1,
            budget=energy / self.energy_per_meter, p_f=self.p_f,
            cost_model=ShiftedExponentialCost(self.kappa))
        failure = failure_probability(problem, tuple(range(len(points))),
                                      torch.Generator()).probability
        if status['stage'] == 'failed':
            # Return to depot: nothing meets the bound; the route home is the least risky
            # found, never riskier than the direct way.
            assert 'return to depot' in status['reason']
            direct = failure_probability(problem, (0, len(points) - 1), torch.Generator())
            assert failure > bound and failure <= direct.probability + 1e-12
        else:
            assert failure <= bound * (1 + 1e-5) + 1e-12
            self.allowances.append(bound)
        assert math.isclose(failure, float(status['failure_probability']), rel_tol=1e-4,
                            abs_tol=1e-9)
        return failure


def statuses(recorder: Recorder) -> list[dict[str, str]]:
    return [status_values(r.message) for r in recorder.received('/plan_status')]


def answers(recorder: Recorder) -> list[dict[str, str]]:
    """Return the statuses that answer a message (all but refinements)."""
    return [s for s in statuses(recorder) if s['stage'] != 'refined']


class Replay:
    """What a lockstep replay saw: per message the expected and received answers; plans."""

    def __init__(self) -> None:
        self.answers: list[tuple[list[tuple[str, str]], list[dict[str, str]]]] = []
        self.failures: list[float] = []  # recomputed failure of every published path
        self.plans: list[tuple[PathMsg, dict[str, str]]] = []

    def assert_expected(self) -> None:
        for expect, got in self.answers:
            assert [stage for stage, _ in expect] == [s['stage'] for s in got], (expect, got)
            for (_, part), status in zip(expect, got):
                assert part in status['reason'], (part, status)


def replay_lockstep(replayer: Replayer, recorder: Recorder, items, tracker: Tracker,
                    refines: bool = False) -> Replay:
    """
    Publish each message, wait for the statuses it should cause, check each new plan.

    Messages without an answer get a short pause, so that a pose lands before
    the update that follows it.  With ``refines``, a first plan's refinement is
    awaited too, so that the next message does not cut it short.
    """
    replay = Replay()
    for item, expect in items:
        before = len(answers(recorder))
        tracker.sent(item)
        # A best-effort message (a pose) is repeated like a stream would: it can be lost.
        lossy = item.qos.reliability == ReliabilityPolicy.BEST_EFFORT
        for _ in range(3 if lossy else 1):
            replayer.publish(item)
            if not expect:
                time.sleep(0.05)
        assert wait_until(lambda: len(answers(recorder)) >= before + len(expect), WAIT), (
            f'no answer to {item.topic} at {item.stamp_ns}: {answers(recorder)[before:]}')
        got = answers(recorder)[before:before + len(expect)]
        for status in got:
            if refines and status['stage'] == 'first':
                assert wait_until(lambda: any(
                    s['stage'] == 'refined' and s['seq'] == status['seq']
                    for s in statuses(recorder)), WAIT)
        replay.answers.append((expect, got))
        # Checked now, while the tracker holds the data these plans were made from.
        for path, status in published_plans(recorder)[len(replay.plans):]:
            replay.failures.append(tracker.check(path, status))
            replay.plans.append((path, status))
    return replay


def published_plans(recorder: Recorder) -> list[tuple[PathMsg, dict[str, str]]]:
    """Pair each received path with the status that announced it (they come in order)."""
    announced = [s for s in statuses(recorder) if s['published'] == 'true']
    assert wait_until(lambda: len(recorder.received('/planned_path')) >= len(announced), WAIT)
    # A path precedes its status, so the next plan's path may already be here.
    paths = [r.message for r in recorder.received('/planned_path')][:len(announced)]
    return list(zip(paths, announced))
