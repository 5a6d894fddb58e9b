"""
Latency of the planner node from a budget update to its first and its refined path.

Starts the ``planner`` executable, publishes 50 sample sites (latched) and a
robot pose, then a first budget (the site set's first plan, reported apart)
and ``--updates`` budget updates one after another, the robot 0.2 m further
each time; each waits for the refined plan of the one before, so every
figure is one update's own.
Measured in this process: publish of ``budget_samples`` to receipt of the
first ``planned_path`` (target: p95 <= 100 ms) and to the refinement's
``plan_status`` (target: within ``planning_time_limit``, 1 s).

    .venv/bin/python benchmarks/node_latency.py [--updates 30] [--method guided|nco2|baseline]
        [--sites 50] [--risk-policy closed_loop|risk_budget|look_ahead|replan]
"""

import argparse
import os
import sys
import time

from geometry_msgs.msg import PoseStamped
import numpy as np
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from planner_process import Bench, percentiles, TIMEOUT

from nco2_ros.ros.tools.bags import wait_until
from nco2_ros.ros.outputs import status_values
from nco2_ros.ros.params import PARAMETERS, RISK_POLICIES
from nco2_ros.ros.qos import BUDGET_QOS, LATCHED, POSE_QOS


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--updates', type=int, default=30)
    parser.add_argument('--sites', type=int, default=50)
    parser.add_argument('--method', choices=('guided', 'nco2', 'baseline'), default='guided')
    parser.add_argument('--planning-time-limit', type=float, default=1.0)
    parser.add_argument('--risk-policy', choices=RISK_POLICIES,
                        default=PARAMETERS['risk_policy'].default)
    parser.add_argument('--samples', type=int, default=20, help='budget samples per update')
    parser.add_argument('--model-path', default='',
                        help='heatmap weights (default: the shipped model)')
    args = parser.parse_args()
    if args.updates < 20:
        parser.error('--updates must be >= 20 for a p95')

    overrides = [f'method:={args.method}', f'planning_time_limit:={args.planning_time_limit}',
                 f'max_sites:={max(args.sites, 200)}', f'risk_policy:={args.risk_policy}']
    overrides += [f'model_path:={args.model_path}'] if args.model_path else []
    bench = Bench(overrides, 'node_latency')
    log_dir, node = bench.log_dir, bench.node
    sites_pub = bench.publisher(MarkerArray, 'sample_sites', LATCHED)
    pose_pub = bench.publisher(PoseStamped, 'robot_pose', POSE_QOS)
    budget_pub = bench.publisher(Float64MultiArray, 'budget_samples', BUDGET_QOS)
    rng = np.random.default_rng(0)
    try:
        if not wait_until(bench.connected, TIMEOUT):
            print(f'planner did not come up, see {log_dir / "planner.log"}')
            return 1
        markers = []
        for i, (x, y) in enumerate(rng.uniform(-25.0, 25.0, size=(args.sites, 2))):
            marker = Marker(ns='site', id=i, text=f'{rng.uniform(0.2, 1.0):.2f}')
            marker.header.frame_id = 'map'
            marker.pose.position.x, marker.pose.position.y = float(x), float(y)
            markers.append(marker)
        sites_pub.publish(MarkerArray(markers=markers))
        pose = PoseStamped()
        pose.header.frame_id = 'map'
        # A pose stream, as a localization node would publish it (best effort may lose one).
        node.create_timer(0.1, lambda: pose_pub.publish(pose))
        time.sleep(1.0)
        first, refined, planning, preparation, inside, methods = [], [], [], [], [], []
        # Update 1 plans the site set from scratch; the others replan what the robot follows.
        for update in range(1, args.updates + 2):
            # The robot drives on between updates (0.2 m a time, the pose stream says so).
            pose.pose.position.x = 0.2 * update
            time.sleep(0.15)
            budget = rng.normal(150.0 - 0.2 * update, 5.0, size=args.samples)
            paths_before = len(bench.path_arrivals())
            sent = time.monotonic()
            budget_pub.publish(Float64MultiArray(data=budget.tolist()))

            def status(stage):
                return next((r for r, s in bench.statuses() if s['stage'] == stage
                             and s['budget_updates'] == str(update)), None)

            if not wait_until(lambda: status('refined') or status('failed'), TIMEOUT):
                print(f'no plan for update {update}, see {log_dir / "planner.log"}')
                return 1
            first.append(bench.path_arrivals()[paths_before] - sent)
            refined.append(status('refined').monotonic - sent)
            values = status_values(status('first').message)
            planning.append(float(values['planning_time_s']))
            preparation.append(float(values['preparation_s']))
            inside.append(float(values['latency_s']))
            methods.append(values['failure_method'])
        ran = (status_values(status('first').message)['method'],
               status_values((status('refined') or status('first')).message)['method'])
    finally:
        bench.close()
    print(f'{args.updates} budget updates, {args.sites} sites, {args.samples} budget samples, '
          f'method {args.method} (first plan ran {ran[0]}, refined {ran[1]}), risk_policy '
          f'{args.risk_policy}, planning_time_limit {args.planning_time_limit:g} s, '
          f'{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}')
    print(f'first budget -> first path on this site set: {first.pop(0) * 1e3:.1f} ms '
          f'(first solve {planning.pop(0) * 1e3:.1f} ms); {args.updates} updates after it:')
    refined.pop(0), preparation.pop(0), inside.pop(0), methods.pop(0)
    if args.risk_policy == 'closed_loop':
        print(f'first plans certified under replanning: {methods.count("closed_loop")} of '
              f'{len(methods)}')
    print(f'update -> first path:      {percentiles(first)}   (target p95 <= 100 ms)')
    print(f'  in the node (trigger to status): {percentiles(inside)}')
    print(f'  of which the graph:      {percentiles(preparation)}')
    print(f'  of which first solve:    {percentiles(planning)}')
    print(f'update -> refined status:  {percentiles(refined)}   '
          f'(target <= {args.planning_time_limit:g} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
