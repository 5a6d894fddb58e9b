"""
Planning on a map: geodesic distance cost (library) and the node's latency with a map.

Library: time to build the drivable grid and the distance fields of M points on
orchard maps of several sizes (0.1 m cells), and of a robot that moved (lookups
into cached fields).  Field library: 2,000 sites on a 100 m x 100 m orchard,
bounded fields and hubs against every field whole (time, memory, distances,
and what ``guided`` plans on each).  Warehouse: on a 65 m x 65 m warehouse at 0.05 m (1.69
million cells), the cache's cost for a new map, for the same map republished as
a new message (a content lookup) and for a map with one cell changed.  Node:
the ``planner`` executable with ``distance_source: map`` on a 60 m x 50 m
orchard at 0.1 m with 50 sites: the first plan after the map arrives and after
site-set changes (target <= 1 s after the trigger), then budget updates with a
moving robot (target: first path p95 <= 50 ms).  Warehouse node: the executable
on the warehouse map with 100 sites: the map-triggered plan is refined within
``planning_time_limit`` after the map's preparation, the same map republished is
not replanned, one changed cell is.  Field node: as the node part on a 100 m x
100 m orchard with 2,000 sites (fields bounded to each site's neighbours and
hubs, ``nco2_ros.maps.cache.GeodesicCache``; targets: first path <= 2 s, budget
updates p95 <= 100 ms).

    .venv/bin/python benchmarks/map_geodesics.py [--updates 30]
        [--parts library,field_library,warehouse,node,warehouse_node,field_node]
"""

import argparse
import os
import sys
import time
from unittest.mock import patch

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
import numpy as np
from std_msgs.msg import Float64MultiArray
from tqdm import tqdm
from visualization_msgs.msg import Marker, MarkerArray

from planner_process import Bench, percentiles, TIMEOUT

from nco2_ros.maps.cache import GeodesicCache, HUBS
from nco2_ros.maps.geodesics import geodesics, warm_up
import nco2_ros.maps.grid as grid_module
from nco2_ros.maps.grid import DrivableGrid, GridSettings
from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.maps.orchard import orchard_map, orchard_sites
from nco2_ros.ros.tools.bags import wait_until
from nco2_ros.ros.outputs import occupancy_grid_message
from nco2_ros.ros.qos import BUDGET_QOS, LATCHED, POSE_QOS, SITES_QOS

SETTINGS = GridSettings(robot_radius=0.3)
HEADLAND = 5.0
ROBOT = (2.0, 2.0)
DEPOT = (1.0, 1.0)


def field(width, height, sites, seed=0):
    occupancy_map, alleys = orchard_map(width, height, 0.1, 4.0, 0.6, HEADLAND)
    return occupancy_map, orchard_sites(alleys, sites, height, HEADLAND, seed)


def best_of(repeats, run):
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        run()
        times.append(time.perf_counter() - tick)
    return min(times)


def library(repeats=3):
    print('distance computation (best of 3): grid = inflation + lattice; fields = one Dijkstra '
          'per point (SciPy); robot row = lookups into cached fields; leg error = largest '
          'relative difference to the full cell grid over 13 points')
    print(f'{"map":>14s} {"cells":>9s} {"step":>5s} {"nodes":>7s} {"points":>6s} '
          f'{"grid s":>7s} {"fields s":>8s} {"per point ms":>12s} {"robot row ms":>12s} '
          f'{"leg error":>9s}')
    cases = [((30.0, 25.0), 50), ((60.0, 50.0), 50), ((120.0, 100.0), 50),
             ((60.0, 50.0), 25), ((60.0, 50.0), 100), ((60.0, 50.0), 200)]
    for (width, height), count in tqdm(cases, desc='library', leave=False):
        occupancy_map, sites = field(width, height, count)
        grid = DrivableGrid(occupancy_map, SETTINGS)
        t_grid = best_of(repeats, lambda: DrivableGrid(occupancy_map, SETTINGS))
        targets = np.vstack([sites, [DEPOT]])
        t_fields = best_of(repeats, lambda: GeodesicCache().geodesics(grid, ROBOT, targets))
        cache = GeodesicCache()
        cache.geodesics(grid, ROBOT, targets)
        moves = iter(np.random.default_rng(0).uniform(-0.5, 0.5, size=(100, 2)))
        t_robot = best_of(repeats, lambda: cache.geodesics(grid, ROBOT + next(moves), targets))
        tqdm.write(f'{width:5.0f} x {height:3.0f} m {occupancy_map.occupancy.size:9d} '
                   f'{grid.block:5d} {grid.num_nodes:7d} {count + 1:6d} {t_grid:7.3f} '
                   f'{t_fields:8.3f} {t_fields / (count + 1) * 1e3:12.1f} '
                   f'{t_robot * 1e3:12.2f} {leg_error(occupancy_map, grid, targets):9.2%}')


def leg_error(occupancy_map, grid, targets, count=12):
    """Largest relative difference of legs between the lattice and the full cell grid."""
    points = np.vstack([ROBOT, targets[:count]])
    if grid.block == 1:
        return 0.0
    lattice = geodesics(grid, points).distances
    with patch.object(grid_module, 'LATTICE_NODES', 10 ** 12):
        cells = geodesics(DrivableGrid(occupancy_map, SETTINGS), points).distances
    legs = ~np.eye(len(points), dtype=bool)
    return float((np.abs(lattice - cells)[legs] / cells[legs]).max())


def field_library(count=2000, seconds=3.0):
    """Thousands of sites: bounded fields and hubs against every field whole, and the plans."""
    import resource

    from nco2_ros import FirstOf, MaxIterations, MaxRuntime, solve, SolveParams
    from nco2_ros.maps.instance import map_instance

    occupancy_map, sites = field(100.0, 100.0, count)
    targets = np.vstack([sites, [DEPOT]])
    points = np.vstack([ROBOT, targets])
    rewards = np.concatenate([[0.0], np.random.default_rng(3).uniform(0.2, 1.0, count), [0.0]])
    grid = DrivableGrid(occupancy_map, SETTINGS)
    warm_up()
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    tick = time.perf_counter()
    bounded = GeodesicCache().geodesics(grid, ROBOT, targets)
    t_bounded = time.perf_counter() - tick
    tick = time.perf_counter()
    whole = geodesics(grid, points)  # every point's field over the whole lattice
    t_whole = time.perf_counter() - tick
    through = bounded.via >= 0
    ratio = bounded.distances[through] / whole.distances[through]
    print(f'{count} sites on a 100 x 100 m orchard at 0.1 m ({grid.num_nodes} lattice nodes): '
          f'bounded fields + {HUBS} hubs {t_bounded:.2f} s, every field whole '
          f'{t_whole:.2f} s (peak RSS {rss:.2f} GB before, '
          f'{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20:.2f} GB after both)')
    print(f'  pairs read from a field: {1 - through.mean():.1%} (the geodesic); through a hub: '
          f'{through.mean():.1%}, their length / the geodesic: median {np.median(ratio):.3f}, '
          f'p90 {np.percentile(ratio, 90):.3f}')
    stop = FirstOf(MaxIterations(10 ** 6), MaxRuntime(seconds))
    for label, found in (('bounded + hubs', bounded), ('every field whole', whole)):
        instance = map_instance(grid, points, rewards, 0, len(points) - 1, 200.0, 0.1,
                                found=found)
        result = solve(instance.problem, SolveParams(method='guided'), stop, seed=0)
        print(f'  guided {seconds:g} s on {label:17s}: reward {result.reward:7.3f}, '
              f'failure {result.failure:.4f}, {len(result.path) - 2} sites')


def warehouse_map(resolution=0.05, cells=1300):
    """Return a square warehouse: racks 1.2 m deep, 12 m long; 2.4 m aisles, 3 m cross-aisles."""
    occupancy = np.zeros((cells, cells), dtype=np.int8)
    margin, depth, aisle, length, cross = (round(meters / resolution)
                                           for meters in (3.0, 1.2, 2.4, 12.0, 3.0))
    for col in range(margin, cells - margin - depth, depth + aisle):
        for row in range(margin, cells - margin - length, length + cross):
            occupancy[row:row + length, col:col + depth] = 100
    return OccupancyMap(occupancy, resolution, (0.0, 0.0))


def warehouse(count=100):
    occupancy_map = warehouse_map()
    rng = np.random.default_rng(0)
    cells = np.argwhere(DrivableGrid(occupancy_map, SETTINGS).free)
    targets = np.vstack([occupancy_map.origin + (cells[rng.choice(len(cells), count)][:, ::-1]
                                                 + 0.5) * occupancy_map.resolution, [DEPOT]])
    cache = GeodesicCache()

    def plan(occupancy_map):
        """Seconds for the cache's grid, then its geodesics, and the fields it computed."""
        computed = cache.computed
        tick = time.perf_counter()
        grid = cache.grid(occupancy_map, SETTINGS)
        tock = time.perf_counter()
        cache.geodesics(grid, ROBOT, targets)
        return tock - tick, time.perf_counter() - tock, cache.computed - computed

    def line(label, t_grid, t_geodesics, fields):
        print(f'{label:34s} {t_grid:8.4f} {t_geodesics:11.4f} {t_grid + t_geodesics:7.4f} '
              f'{fields:6d}')

    fresh = plan(occupancy_map)
    grid = cache.grid(occupancy_map, SETTINGS)
    # What a node gets from a latched map sent again: a new object with the same cells, whose
    # digest the cache computes on the first lookup.
    republished = [plan(OccupancyMap(occupancy_map.occupancy.copy(), occupancy_map.resolution,
                                     occupancy_map.origin)) for _ in range(5)]
    digest = best_of(5, lambda: OccupancyMap(occupancy_map.occupancy, occupancy_map.resolution,
                                             occupancy_map.origin).digest)
    build = best_of(5, lambda: OccupancyMap(occupancy_map.occupancy, occupancy_map.resolution,
                                            occupancy_map.origin))
    changed = occupancy_map.occupancy.copy()
    changed[tuple(cells[0])] = 100
    rebuilt = plan(OccupancyMap(changed, occupancy_map.resolution, occupancy_map.origin))
    height, width = occupancy_map.shape
    print(f'warehouse: {width * occupancy_map.resolution:.0f} x '
          f'{height * occupancy_map.resolution:.0f} m at {occupancy_map.resolution} m '
          f'({occupancy_map.occupancy.size} cells), lattice step {grid.block}, {grid.num_nodes} '
          f'nodes, {len(targets)} points (sites and depot); seconds in GeodesicCache.grid '
          '(digest, inflation, lattice) and .geodesics (a Dijkstra per missing field)')
    print(f'{"":34s} {"grid s":>8s} {"geodesics s":>11s} {"total s":>7s} {"fields":>6s}')
    line('new map, fresh cache', *fresh)
    line('same map republished (best of 5)', *min(republished, key=lambda t: t[0] + t[1]))
    line('one cell changed', *rebuilt)
    print(f'digest of the map: {max(digest - build, 0.0) * 1e3:.1f} ms; fields computed for the '
          f'republished maps: {sum(fields for *_, fields in republished)}')


def markers(sites, ns):
    items = [Marker(ns=ns, action=Marker.DELETEALL)]
    items[0].header.frame_id = 'map'
    for i, (x, y) in enumerate(sites):
        marker = Marker(ns=ns, id=i, text='1.0')
        marker.header.frame_id = 'map'
        marker.pose.position.x, marker.pose.position.y = float(x), float(y)
        items.append(marker)
    return MarkerArray(markers=items)


def node(updates, width=60.0, height=50.0, count=50, first_target=1000, update_target=50):
    overrides = ['distance_source:=map', 'robot_radius:=0.3', f'goal_x:={DEPOT[0]}',
                 f'goal_y:={DEPOT[1]}', 'energy_per_meter:=1.0', f'max_sites:={max(count, 200)}']
    bench = Bench(overrides, 'map_geodesics')
    log_dir, tester, recorder = bench.log_dir, bench.node, bench.recorder
    map_pub = bench.publisher(OccupancyGrid, 'map', LATCHED)
    sites_pub = bench.publisher(MarkerArray, 'sample_sites', SITES_QOS)
    pose_pub = bench.publisher(PoseStamped, 'robot_pose', POSE_QOS)
    budget_pub = bench.publisher(Float64MultiArray, 'budget_samples', BUDGET_QOS)
    rng = np.random.default_rng(1)
    occupancy_map, sites = field(width, height, count)
    pose = PoseStamped()
    pose.header.frame_id = 'map'
    pose.pose.position.x, pose.pose.position.y = ROBOT

    def settled(predicate, start=0):
        # Polled every 20 ms while the tester's executor waits for the GIL: parse each once.
        return next((s for _, s in bench.statuses()[start:] if predicate(s)), None)

    def planned_after(sent, paths_before, update, trigger='budget_samples'):
        """Seconds to the first path (serialized, then as a message) once the plan settled."""
        start = len(bench.statuses())
        done = wait_until(lambda: settled(lambda s: s['budget_updates'] == str(update) and s[
            'trigger'] == trigger and s['stage'] in ('refined', 'failed'), start), TIMEOUT)
        assert done, f'no plan for update {update}; see {log_dir / "planner.log"}'
        arrived = bench.path_arrivals()[paths_before]
        converted = recorder.received('/planned_path')[paths_before].monotonic
        return arrived - sent, converted - sent

    try:
        if not wait_until(bench.connected, TIMEOUT):
            print(f'planner did not come up, see {log_dir / "planner.log"}')
            return 1
        sites_pub.publish(markers(sites, 'site'))
        tester.create_timer(0.1, lambda: pose_pub.publish(pose))
        time.sleep(1.0)
        budget_pub.publish(Float64MultiArray(data=rng.normal(150.0, 5.0, 20).tolist()))
        assert wait_until(lambda: settled(lambda s: s['stage'] == 'refused'), TIMEOUT)
        message = occupancy_grid_message(occupancy_map, Time())
        paths_before = len(bench.path_arrivals())
        sent = time.monotonic()
        map_pub.publish(message)
        after_map = [planned_after(sent, paths_before, 1, 'map')]
        update = 1

        def budget_update():
            nonlocal update
            update += 1
            paths_before = len(bench.path_arrivals())
            sent = time.monotonic()
            budget_pub.publish(Float64MultiArray(data=rng.normal(150.0, 5.0, 20).tolist()))
            return planned_after(sent, paths_before, update)

        after_sites = []
        for change in tqdm(range(3), desc='site-set changes', leave=False):
            # A changed site set is planned at once (trigger sample_sites).
            paths_before = len(bench.path_arrivals())
            sent = time.monotonic()
            sites_pub.publish(markers(orchard_sites(
                np.arange(2.0, width, 4.0), count, height, HEADLAND, seed=10 + change), 'site'))
            after_sites.append(planned_after(sent, paths_before, update, 'sample_sites'))
        first, solving = [], []
        for _ in tqdm(range(updates), desc='budget updates', leave=False):
            pose.pose.position.x += float(rng.uniform(0.0, 0.5))
            time.sleep(0.25)
            first.append(budget_update())
            solving.append(float(settled(lambda s: s['stage'] == 'first' and s[
                'budget_updates'] == str(update))['planning_time_s']))
        status = settled(lambda s: s['stage'] == 'first' and s['budget_updates'] == str(update))
    finally:
        bench.close()
    print(f'node: {width:g} x {height:g} m orchard at 0.1 m ({occupancy_map.occupancy.size} '
          f'cells), {count} sites, method {status["method"]}, {os.cpu_count()} CPUs, load '
          f'{os.getloadavg()[0]:.1f}')
    print('first path = arrival of the serialized path at a subscriber (in brackets: after '
          'this Python tester turned it into a message)')
    print(f'map arrives -> first path:           {after_map[0][0] * 1e3:7.1f} ms   '
          f'[{after_map[0][1] * 1e3:.1f}]   (target <= {first_target} ms)')
    print(f'site-set change -> first path (x3):  '
          f'{", ".join(f"{t * 1e3:.1f}" for t, _ in after_sites)} ms   [' +
          ", ".join(f"{t * 1e3:.1f}" for _, t in after_sites)
          + f"]   (target <= {first_target} ms)")
    print(f'budget update, robot moved -> first path ({updates}): '
          f'{percentiles([t for t, _ in first])}   (target p95 <= {update_target} ms)')
    print(f'  as a message in this tester:        {percentiles([t for _, t in first])}')
    print(f'  of which first solve:               {percentiles(solving)}')
    print(f'last plan: {status["sites_planned"]} sites, route {status["route_length_m"]} m, '
          f'failure {status["failure_probability"]} <= {status["risk_allowance"]} '
          f'(risk_policy {status["risk_policy"]}, P_f {status["p_f"]})')
    return 0


def warehouse_node(count=100, limit=1.0):
    """
    Time the planner process on the warehouse map: a map-triggered plan, republished maps.

    The map's preparation (grid, 101 fields) takes about as long as
    ``planning_time_limit``; the plan it triggers must still be refined within the
    limit after it.  The same map sent again (new stamps) must not replan; one
    changed cell must.
    """
    occupancy_map = warehouse_map()
    rng = np.random.default_rng(0)
    cells = np.argwhere(DrivableGrid(occupancy_map, SETTINGS).free)
    sites = occupancy_map.origin + (cells[rng.choice(len(cells), count)][:, ::-1] + 0.5) \
        * occupancy_map.resolution
    overrides = ['distance_source:=map', 'robot_radius:=0.3', f'goal_x:={DEPOT[0]}',
                 f'goal_y:={DEPOT[1]}', f'planning_time_limit:={limit}']
    bench = Bench(overrides, 'map_geodesics_warehouse')
    map_pub = bench.publisher(OccupancyGrid, 'map', LATCHED)
    sites_pub = bench.publisher(MarkerArray, 'sample_sites', SITES_QOS)
    pose_pub = bench.publisher(PoseStamped, 'robot_pose', POSE_QOS)
    budget_pub = bench.publisher(Float64MultiArray, 'budget_samples', BUDGET_QOS)
    pose = PoseStamped()
    pose.header.frame_id = 'map'
    pose.pose.position.x, pose.pose.position.y = ROBOT

    def settled(trigger, start):
        return next((s for _, s in bench.statuses()[start:] if s['trigger'] == trigger
                     and s['stage'] in ('refined', 'failed')), None)

    try:
        if not wait_until(bench.connected, TIMEOUT):
            print(f'planner did not come up, see {bench.log_dir / "planner.log"}')
            return 1
        sites_pub.publish(markers(sites, 'site'))
        tester_timer = bench.node.create_timer(0.1, lambda: pose_pub.publish(pose))
        time.sleep(1.0)
        budget_pub.publish(Float64MultiArray(data=rng.normal(150.0, 5.0, 20).tolist()))
        assert wait_until(lambda: any(s['stage'] == 'refused' for _, s in bench.statuses()),
                          TIMEOUT)
        message = occupancy_grid_message(occupancy_map, Time())
        start = len(bench.statuses())
        map_pub.publish(message)
        assert wait_until(lambda: settled('map', start), TIMEOUT), bench.log_dir
        first = next(s for _, s in bench.statuses()[start:] if s['stage'] == 'first')
        refined = settled('map', start)
        count = len(bench.statuses())
        for second in range(5):
            message.header.stamp = Time(sec=second + 1)
            map_pub.publish(message)
            time.sleep(0.5)
        time.sleep(1.0)
        replans = len(bench.statuses()) - count
        changed = occupancy_map.occupancy.copy()
        changed[tuple(cells[0])] = 100
        start = len(bench.statuses())
        map_pub.publish(occupancy_grid_message(
            OccupancyMap(changed, occupancy_map.resolution, occupancy_map.origin), Time()))
        assert wait_until(lambda: settled('map', start), TIMEOUT), bench.log_dir
        again = settled('map', start)
        tester_timer.cancel()
    finally:
        bench.close()
    preparation = float(first['preparation_s'])
    print(f'node on the warehouse ({occupancy_map.occupancy.size} cells, {len(sites)} sites, '
          f'method {first["method_requested"]}, planning_time_limit {limit:g} s, load '
          f'{os.getloadavg()[0]:.1f})')
    refined_at = float(refined['latency_s'])
    print(f'map -> first plan {float(first["latency_s"]):.2f} s (preparation {preparation:.2f} '
          f's), refined plan {refined_at:.2f} s: {refined["reason"] or "published"} '
          f'({refined_at - preparation:.2f} s after the preparation); reward '
          f'{first["expected_reward"]} -> {refined["expected_reward"]}')
    print(f'same map republished 5 times: {replans} statuses (no replan); one cell changed: '
          f'replanned, refined {float(again["latency_s"]):.2f} s after the map')
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--updates', type=int, default=30)
    parser.add_argument('--parts',
                        default='library,field_library,warehouse,node,warehouse_node,field_node')
    args = parser.parse_args()
    if args.updates < 20:
        parser.error('--updates must be >= 20 for a p95')
    parts = set(args.parts.split(','))
    if 'library' in parts:
        library()
    if 'field_library' in parts:
        field_library()
    if 'warehouse' in parts:
        warehouse()
    if 'node' in parts and node(args.updates):
        return 1
    if 'field_node' in parts and node(args.updates, 100.0, 100.0, 2000, 2000, 100):
        return 1
    if 'warehouse_node' in parts:
        return warehouse_node()
    return 0


if __name__ == '__main__':
    sys.exit(main())
