"""
The bundled field scenario, end to end (``make demo``).

``python -m nco2_ros.ros.tools.field_demo --out out/field`` runs it.

An orchard (tree rows as obstacles on an occupancy map, open headlands,
soil-sample sites in the alleys, a depot west of the rows) becomes a rosbag2
(mcap) bag: the map and the sites (latched), the depot as ``depot_pose``, robot
poses at 2 Hz and battery estimates as ``budget_samples`` every 5 s.  The robot
in the bag drives the drivable routes the planner library makes from the same
data (round the headlands, never through a row) and spends energy drawn from
the cost model on the distance it actually drives.

The runner starts the ``planner`` executable, replays the bag into it (sped up
by ``--rate``), records ``planned_path``, ``plan_status`` and ``planned_sites``
to a bag, prints one line per plan and draws the plans to a PNG.  It uses its
own DDS domain, limited to this host, so the replayed robot never meets a real
one.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray
import torch
from visualization_msgs.msg import Marker, MarkerArray
import yaml

from nco2_ros.core.problem import Problem
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.maps.grid import DrivableGrid, GridSettings
from nco2_ros.maps.instance import map_instance
from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.maps.orchard import orchard_map
from nco2_ros.ros.tools.bags import BagMessage, read_bag, Recorder, Replayer, wait_until, write_bag
from nco2_ros.ros.outputs import occupancy_grid_message, status_values
from nco2_ros.ros.params import Settings
from nco2_ros.ros.qos import BUDGET_QOS, DEPOT_QOS, LATCHED, POSE_QOS, STATUS_QOS
from nco2_ros.ros.planning import plan_first, PlanRequest, warm_up

FRAME = 'map'
EPOCH_NS = 1_700_000_000 * 10 ** 9
SPEED = 1.0  # m/s
POSE_PERIOD = 0.5  # s
UPDATE_PERIOD = 5.0  # s between battery estimates
ESTIMATE_SPREAD = 0.02  # relative standard deviation of the battery estimate
# The planner's parameters for this field: energy in Wh, 0.05 Wh per meter.
PARAMETERS = {'energy_per_meter': 0.05, 'p_f': 0.1, 'arrival_radius': 0.5,
              'planning_time_limit': 1.0, 'active_search_iterations': 50, 'seed': 0,
              'distance_source': 'map', 'robot_radius': 0.3}
MAP_RESOLUTION = 0.1  # m per cell
ROW_WIDTH = 1.0  # m: canopy width of a tree row, an obstacle on the map
HEADLAND = 6.0  # m of open ground beyond both ends of the rows
INITIAL_ENERGY = 8.5  # Wh: about 170 m


@dataclass(frozen=True)
class Orchard:
    """Tree positions, the map, sample sites ``(id, x, y, reward)`` and the depot."""

    trees: np.ndarray  # shape: (T, 2)
    sites: list[tuple[int, float, float, float]]
    depot: tuple[float, float]
    map: OccupancyMap


def orchard(seed: int = 0, rows: int = 6, spacing: float = 6.0, length: float = 40.0,
            per_alley: int = 10) -> Orchard:
    """Lay out ``rows`` tree rows and ``per_alley`` sites in each alley between them."""
    rng = np.random.default_rng(seed)
    trees = np.array([(r * spacing, y) for r in range(rows)
                      for y in np.arange(0.0, length + 1e-9, 2.5)])
    sites = []
    for alley in range(rows - 1):
        x = (alley + 0.5) * spacing
        for y in np.sort(rng.uniform(2.0, length - 2.0, per_alley)):
            # Richer soil towards the far end of the field: worth the detour.
            reward = rng.uniform(0.3, 1.0) + 0.8 * (y / length) ** 2
            sites.append((len(sites), round(x, 2), round(float(y), 2), round(reward, 2)))
    # Rows of canopy ROW_WIDTH wide as obstacles, open headlands; the map's west edge one
    # spacing before the first row puts the rows at x = 0, spacing, ...
    occupancy_map, _ = orchard_map(
        rows * spacing + 5.0, length + 2 * HEADLAND, MAP_RESOLUTION, spacing, ROW_WIDTH,
        HEADLAND, FRAME, origin=(-spacing, -HEADLAND))
    return Orchard(trees, sites, (-5.0, length / 2.0), occupancy_map)


def field_problem(field: Orchard) -> Problem:
    """Return the field as a loop from the depot on drivable distances, with the demo energy."""
    grid = DrivableGrid(field.map, GridSettings(robot_radius=PARAMETERS['robot_radius']))
    points = np.array([field.depot, *((x, y) for _, x, y, _ in field.sites)])
    rewards = np.array([0.0, *(r for *_, r in field.sites)])
    return map_instance(grid, points, rewards, 0, 0,
                        INITIAL_ENERGY / PARAMETERS['energy_per_meter'],
                        PARAMETERS['p_f']).problem


def _stamp(ns: int) -> Time:
    return Time(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)


def _pose(x: float, y: float, ns: int, yaw: float = 0.0) -> PoseStamped:
    pose = PoseStamped()
    pose.header.frame_id = FRAME
    pose.header.stamp = _stamp(ns)
    pose.pose.position.x, pose.pose.position.y = float(x), float(y)
    pose.pose.orientation.z, pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return pose


def scenario(field: Orchard, seed: int = 0, method: str = 'nco2',
             max_time: float = 600.0) -> list[BagMessage]:
    """
    Simulate the mission and return its messages.

    Every battery estimate replans as the planner node's first plan would
    (``nco2`` falls back to ``baseline`` without weights), the robot drives the
    plan's drivable route at ``SPEED``, each leg (stop to stop, ``d`` m along the
    route) costs ``kappa d + Exp((1 - kappa) d)`` meters' worth of energy, and
    the mission ends back at the depot (or when the battery is empty).
    """
    settings = Settings.from_mapping({**PARAMETERS, 'method': method})
    # As the node does before its first trigger: a cold first plan (kernels, the model) can
    # overrun the first plan's time share and send the scripted robot straight home.
    warm_up(settings)
    rng = np.random.default_rng(seed)
    generator = torch.Generator().manual_seed(seed)
    cost = settings.cost_model
    markers = []
    for site_id, x, y, reward in field.sites:
        marker = Marker(ns='soil', id=site_id, type=Marker.CYLINDER, action=Marker.ADD,
                        text=f'{reward:.2f}')
        marker.header.frame_id = FRAME
        marker.header.stamp = _stamp(EPOCH_NS)
        marker.pose.position.x, marker.pose.position.y = x, y
        marker.pose.orientation.w = 1.0
        marker.scale.x = marker.scale.y = 0.4
        marker.scale.z = 0.2
        marker.color.r, marker.color.g, marker.color.a = 0.6, 0.4, 1.0
        markers.append(marker)
    messages = [BagMessage('/map', EPOCH_NS - 1,
                           occupancy_grid_message(field.map, _stamp(EPOCH_NS)), LATCHED),
                BagMessage('/sample_sites', EPOCH_NS, MarkerArray(markers=markers), LATCHED),
                BagMessage('/depot_pose', EPOCH_NS + 1, _pose(*field.depot, EPOCH_NS), DEPOT_QOS)]
    cache = GeodesicCache()
    position = np.array(field.depot)
    energy = INITIAL_ENERGY
    visited: set[int] = set()
    target: np.ndarray | None = None
    waypoints: list[tuple[np.ndarray, float]] = []  # route points, energy per meter to them
    per_meter = settings.energy_per_meter
    step = SPEED * POSE_PERIOD
    for tick in range(int(max_time / POSE_PERIOD) + 1):
        t = tick * POSE_PERIOD
        ns = EPOCH_NS + int(round(t * 1e9)) + 10 ** 8
        heading = math.atan2(*(target - position)[::-1]) if target is not None else 0.0
        messages.append(BagMessage('/robot_pose', ns, _pose(*position, ns, heading), POSE_QOS))
        for site_id, x, y, _ in field.sites:
            if math.dist((x, y), position) <= settings.arrival_radius:
                visited.add(site_id)
        finished = t > 0 and target is None and not waypoints
        if tick % round(UPDATE_PERIOD / POSE_PERIOD) == 0 or finished:
            estimate = energy * (1.0 + ESTIMATE_SPREAD * rng.standard_normal(20))
            messages.append(BagMessage('/budget_samples', ns + 10 ** 6, Float64MultiArray(
                data=[round(float(v), 4) for v in estimate]), BUDGET_QOS))
            if finished or energy <= 0.0:
                break
            sites = tuple((('soil', i), (x, y, 0.0), r) for i, x, y, r in field.sites
                          if i not in visited)
            request = PlanRequest(FRAME, (*position, 0.0), (*field.depot, 0.0), sites,
                                  np.clip(estimate, 1e-6, None), settings, field.map)
            layout = request.layout(cache)
            path = plan_first(layout.problem, settings).result.path
            waypoints = _drive(layout, path, cost, generator, per_meter)
            target = None
        # Drive POSE_PERIOD seconds along the waypoints, paying each leg's drawn cost.
        left = step
        while left > 1e-12 and (waypoints or target is not None) and energy > 0.0:
            if target is None:
                target, spend = waypoints.pop(0)
            gap = float(np.linalg.norm(target - position))
            move = min(gap, left)
            if gap > 0.0:
                position = position + (target - position) * (move / gap)
            energy -= move * spend
            left -= move
            if move >= gap - 1e-12:
                position, target = target.copy(), None
    return messages


def _drive(layout, path, cost, generator, per_meter) -> list[tuple[np.ndarray, float]]:
    """
    Return the route points of a plan with the energy per meter of the leg each lies on.

    Each leg's cost is drawn once from the cost model for its drivable length,
    and spread evenly along the leg.
    """
    waypoints = []
    for a, b in zip(path[:-1], path[1:]):
        length = max(float(layout.problem.distances[a, b]), 1e-9)
        drawn = cost.sample(torch.tensor([length], dtype=torch.float64), 1, generator)
        spend = float(drawn[0, 0]) / length * per_meter
        leg = layout.route((a, b)) if layout.instance is not None else [layout.points[b]]
        waypoints += [(np.array(point[:2]), spend) for point in leg[1:]]
    return waypoints


def plot_field(field: Orchard, driven: np.ndarray, first: np.ndarray | None,
               last: np.ndarray | None, visited: set[int], title: str, output: Path) -> Path:
    """Draw the map, sites (size ~ reward, visited filled), the driven track and two routes."""
    import matplotlib
    matplotlib.use('Agg')  # files only; never needs a display
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(8, 7), dpi=120)
    occupancy_map = field.map
    height, width = occupancy_map.shape
    x0, y0 = occupancy_map.origin
    size = occupancy_map.resolution
    axes.imshow(np.where(occupancy_map.occupancy >= 65, 0.55, 1.0), origin='lower',
                extent=(x0, x0 + width * size, y0, y0 + height * size), cmap='Greens_r',
                vmin=0.0, vmax=1.0, interpolation='nearest', zorder=0)
    axes.scatter(field.trees[:, 0], field.trees[:, 1], s=30, c='forestgreen', marker='^',
                 alpha=0.5, label='trees (rows are obstacles on the map)')
    xy = np.array([(x, y) for _, x, y, _ in field.sites])
    sizes = 20 + 60 * np.array([r for *_, r in field.sites])
    done = np.array([i in visited for i, *_ in field.sites])
    axes.scatter(xy[~done, 0], xy[~done, 1], s=sizes[~done], facecolors='none',
                 edgecolors='saddlebrown', label='sample site (size ~ reward)')
    axes.scatter(xy[done, 0], xy[done, 1], s=sizes[done], c='saddlebrown', label='sampled')
    axes.plot(driven[:, 0], driven[:, 1], '-', c='tab:orange', lw=3.0, alpha=0.6,
              label='driven')
    if first is not None:
        axes.plot(first[:, 0], first[:, 1], '--', c='tab:blue', lw=1.2,
                  label='first planned route')
    if last is not None:
        axes.plot(last[:, 0], last[:, 1], '-', c='tab:purple', lw=1.6,
                  label='last planned route')
    axes.scatter(*field.depot, s=120, c='red', marker='s', label='depot', zorder=5)
    axes.set_aspect('equal', adjustable='datalim')
    axes.set_xlabel('x [m]')
    axes.set_ylabel('y [m]')
    axes.set_title(title, fontsize=9)
    axes.legend(loc='upper left', fontsize=7, bbox_to_anchor=(1.01, 1.0))
    figure.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(output)
    plt.close(figure)
    return output


def _points(path: PathMsg) -> np.ndarray:
    return np.array([(p.pose.position.x, p.pose.position.y) for p in path.poses])


class Run:
    """The planner process, a replayer and a recorder on an isolated DDS domain."""

    def __init__(self, out: Path, domain_id: int, messages: list[BagMessage]) -> None:
        self.out = out
        self.env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id),
                    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                    'ROS_LOG_DIR': str(out / 'ros_log'), 'PYTHONUNBUFFERED': '1'}
        os.environ.update({k: self.env[k] for k in
                           ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_LOG_DIR')})
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node('field_demo', context=self.context)
        self.replayer = Replayer(self.node, messages)
        self.recorder = Recorder(self.node, {
            '/planned_path': (PathMsg, LATCHED), '/plan_status': (DiagnosticArray, STATUS_QOS),
            '/planned_sites': (MarkerArray, LATCHED), '/planned_waypoints': (PathMsg, LATCHED)})
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        self.process: subprocess.Popen | None = None
        self.sent: list[float] = []  # monotonic send time of each budget update
        self.started = time.monotonic()
        self._reported = 0

    def start_planner(self, parameters: dict[str, object]) -> None:
        params_file = self.out / 'planner_params.yaml'
        params_file.write_text(yaml.safe_dump(
            {'/**/nco2_planner': {'ros__parameters': parameters}}, sort_keys=False))
        executable = Path(sys.executable).with_name('planner')
        command = [str(executable)] if executable.exists() else [
            sys.executable, '-m', 'nco2_ros.ros.planner']
        with open(self.out / 'planner.log', 'w') as log:
            self.process = subprocess.Popen(
                [*command, '--ros-args', '--params-file', str(params_file)], env=self.env,
                stdout=log, stderr=subprocess.STDOUT)

    def replay(self, messages: list[BagMessage], rate: float, settle: float) -> None:
        """Publish the messages at ``rate`` times their pace, then wait ``settle`` seconds."""
        self.started = time.monotonic()
        origin = messages[0].stamp_ns
        for item in messages:
            delay = (item.stamp_ns - origin) * 1e-9 / rate - (time.monotonic() - self.started)
            if delay > 0:
                time.sleep(delay)
            self.replayer.publish(item)
            if item.topic == '/budget_samples':
                self.sent.append(time.monotonic())
            self.report()
        deadline = time.monotonic() + settle
        while time.monotonic() < deadline:
            self.report()
            time.sleep(0.05)
        self.report()

    def latency(self, received: float, status: dict[str, str]) -> float:
        """Seconds from sending the status's budget update to receiving the status."""
        update = int(status.get('budget_updates', 0))
        return received - self.sent[update - 1] if 0 < update <= len(self.sent) else math.nan

    def report(self) -> None:
        """Print one line per new plan (time, sites, reward, failure, latency) or refusal."""
        received = self.recorder.received('/plan_status')
        for item in received[self._reported:]:
            s = status_values(item.message)
            t = item.monotonic - self.started
            if s['stage'] in ('first', 'refined') and s['published'] == 'true':
                print(f't {t:6.1f} s  {s["stage"]:7s}  sites {s["sites_planned"]:>2s} of '
                      f'{s["sites_unvisited"]:>2s} left  reward '
                      f'{float(s["expected_reward"]):5.2f}  failure '
                      f'{float(s["failure_probability"]):.4f} <= '
                      f'{float(s.get("risk_allowance", s["p_f"])):.3g} '
                      f'({s["failure_method"]})  latency '
                      f'{self.latency(item.monotonic, s) * 1e3:5.0f} ms  [{s["method"]}]',
                      flush=True)
            elif s['stage'] in ('failed', 'refused', 'input'):
                print(f't {t:6.1f} s  {s["stage"]:7s}  {s["reason"]}', flush=True)
        self._reported = len(received)

    def first_latencies(self) -> list[float]:
        return sorted(self.latency(r.monotonic, s) for r in self.recorder.received('/plan_status')
                      if (s := status_values(r.message))['stage'] == 'first')

    def stop(self) -> int:
        """Stop the planner like Ctrl-C and the ROS context; return the planner's exit status."""
        code = 0
        if self.process is not None and self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                code = self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                code = self.process.wait()
        elif self.process is not None:
            code = self.process.returncode
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        return code


def summarize(run: Run, field: Orchard, messages: list[BagMessage], out: Path) -> bool:
    """Write the recorded bag and the PNG, print the totals; return whether plans came."""
    shutil.rmtree(out / 'plans', ignore_errors=True)
    recorded = run.recorder.write(out / 'plans')
    paths = [r.message for r in run.recorder.received('/planned_path')]
    latencies = run.first_latencies()
    driven = np.array([(m.message.pose.position.x, m.message.pose.position.y)
                       for m in messages if m.topic == '/robot_pose'])
    radius = PARAMETERS['arrival_radius']
    visited = {i for i, x, y, _ in field.sites
               if np.hypot(driven[:, 0] - x, driven[:, 1] - y).min() <= radius}
    reward = sum(r for i, *_, r in field.sites if i in visited)
    with_sites = [_points(p) for p in paths if len(p.poses) > 2]
    median, p95 = (np.percentile(latencies, [50, 95]) * 1e3) if latencies else (math.nan,) * 2
    title = (f'orchard: {len(visited)} of {len(field.sites)} sites sampled, reward {reward:.2f}; '
             f'{len(latencies)} replans, first-plan latency p95 {p95:.0f} ms')
    png = plot_field(field, driven, with_sites[0] if with_sites else None,
                     with_sites[-1] if with_sites else None, visited, title,
                     out / 'field_plan.png')
    print(f'{len(latencies)} replans for {len(run.sent)} budget updates, {len(paths)} paths '
          f'published; first-path latency median {median:.0f} ms, p95 {p95:.0f} ms '
          '(bag publish to status receipt)')
    print(f'{len(visited)} sites sampled, reward {reward:.2f}; recorded {recorded}; plot {png}')
    return bool(latencies) and len(latencies) <= len(run.sent)


def repeated_missions(field: Orchard, method: str, missions: int, seed: int) -> None:
    """Print mission failure and reward of plan-once and the node's policy on the field's map."""
    from nco2_ros.mission.settings import DEFAULT_POLICY, MissionSettings
    from nco2_ros.mission.simulate import simulate
    from nco2_ros.solver.solve import SolveParams
    from nco2_ros.core.stop import MaxIterations

    problem = field_problem(field)
    settings = MissionSettings(params=SolveParams(method=method), stop=MaxIterations(1))
    print(f'{missions} simulated missions per policy on the field (drivable distances, '
          f'{method}, true energy {INITIAL_ENERGY} Wh):', flush=True)
    for policy in ('plan-once', DEFAULT_POLICY):
        summary = simulate(problem, policy, missions, seed, settings)
        print(f'  {policy:11s}  mission failure {summary.failure_rate:.3f} (95% Wilson '
              f'{summary.failure_wilson_lo:.3f}-{summary.failure_wilson_hi:.3f}, P_f '
              f'{problem.p_f:g})  reward {summary.reward_mean:.2f}  '
              f'{summary.decisions_mean:.1f} decisions', flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='field_demo', description=__doc__.split('\n')[1])
    parser.add_argument('--out', type=Path, default=Path('out/field'), help='output folder')
    parser.add_argument('--scenario', type=Path,
                        help='replay this bag instead of writing OUT/scenario')
    parser.add_argument('--rate', type=float, default=5.0, help='replay speed-up (default 5)')
    parser.add_argument('--seed', type=int, default=0, help='field and mission seed')
    parser.add_argument('--method', choices=('nco2', 'baseline'), default='nco2')
    parser.add_argument('--missions', type=int, default=50,
                        help='then simulate this many missions per policy on the field '
                             '(plan once vs the node\'s default policy); 0: skip')
    parser.add_argument('--domain-id', type=int, default=10 + os.getpid() % 90,
                        help='DDS domain of the run (default: from the process id)')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0):
        parser.error('--rate must be > 0')
    if 'OMP_NUM_THREADS' not in os.environ:
        torch.set_num_threads(1)  # as the planner does: small problems, busy cores
    args.out.mkdir(parents=True, exist_ok=True)
    field = orchard(args.seed)
    scenario_path = args.scenario
    if scenario_path is None:
        scenario_path = args.out / 'scenario'
        shutil.rmtree(scenario_path, ignore_errors=True)
        write_bag(scenario_path, scenario(field, args.seed, args.method))
    messages = read_bag(scenario_path)
    duration = (messages[-1].stamp_ns - messages[0].stamp_ns) * 1e-9
    print(f'scenario {scenario_path}: {len(field.sites)} sites, {len(messages)} messages, '
          f'{duration:.0f} s replayed at {args.rate:g}x', flush=True)
    run = Run(args.out, args.domain_id, messages)
    try:
        run.start_planner({**PARAMETERS, 'method': args.method})
        if not wait_until(lambda: run.replayer.matched() and run.recorder.matched(), 60.0):
            print(f'the planner did not come up; see {args.out / "planner.log"}',
                  file=sys.stderr)
            return 1
        time.sleep(1.0)  # matched here does not yet mean matched at the planner's end
        run.replay(messages, args.rate, settle=PARAMETERS['planning_time_limit'] + 1.0)
    finally:
        code = run.stop()
    planned = summarize(run, field, messages, args.out)
    if args.missions > 0:
        repeated_missions(field, args.method, args.missions, args.seed)
    if code != 0:
        # Seen once in CI after a complete run (the plans were all there): report, don't fail.
        print(f'warning: the planner exited with status {code} after SIGINT; see '
              f'{args.out / "planner.log"}', file=sys.stderr)
    return 0 if planned else 1


if __name__ == '__main__':
    sys.exit(main())
