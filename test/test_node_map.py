"""The planner node on a map (real rclpy, DDS): drivable routes, waypoints, unreachable sites."""

import json
import math
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import OccupancyGrid
import numpy as np
import pytest
from ros_helpers import answers, statuses, WAIT
from std_msgs.msg import Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from nco2_ros import Problem, ShiftedExponentialCost
from nco2_ros.maps.geodesics import geodesics
from nco2_ros.maps.grid import DrivableGrid, GridSettings
from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.maps.orchard import orchard_map, orchard_sites
from nco2_ros.maps.polylines import polyline_length
from nco2_ros.ros.tools.bags import wait_until
from nco2_ros.ros.outputs import occupancy_grid_message
from nco2_ros.ros.qos import BUDGET_QOS, LATCHED, POSE_QOS, SITES_QOS

PARAMETERS = {'distance_source': 'map', 'robot_radius': 0.3, 'p_f': 0.1,
              'learn_energy_model': False, 'active_search_iterations': 0, 'method': 'baseline',
              'goal_x': 1.0, 'goal_y': 1.5, 'arrival_radius': 0.2}
ROBOT = (1.0, 1.0)


def grid_message(occupancy_map, frame='map'):
    message = occupancy_grid_message(occupancy_map, Time())
    message.header.frame_id = frame
    return message


def site_markers(points):
    markers = []
    for i, (x, y) in enumerate(points):
        marker = Marker(ns='field', id=i, action=Marker.ADD, text='1.0')
        marker.header.frame_id = 'map'
        marker.pose.position.x, marker.pose.position.y = float(x), float(y)
        markers.append(marker)
    return MarkerArray(markers=markers)


def pose(x, y):
    message = PoseStamped()
    message.header.frame_id = 'map'
    message.pose.position.x, message.pose.position.y = x, y
    message.pose.orientation.w = 1.0
    return message


class Field:
    """Publishers of the planner's inputs on the tester node."""

    def __init__(self, graph, parameters=()):
        tester = graph.tester
        self.map = tester.create_publisher(OccupancyGrid, '/map', LATCHED)
        self.sites = tester.create_publisher(MarkerArray, '/sample_sites', SITES_QOS)
        self.pose = tester.create_publisher(PoseStamped, '/robot_pose', POSE_QOS)
        self.energy = tester.create_publisher(Float64MultiArray, '/budget_samples', BUDGET_QOS)
        self.recorder = graph.recorder()
        graph.planner({**PARAMETERS, **dict(parameters)})
        assert wait_until(lambda: self.recorder.matched() and all(
            p.get_subscription_count() > 0 for p in (self.map, self.sites, self.energy)), WAIT)
        time.sleep(0.5)

    def budget(self, meters):
        count = len(answers(self.recorder))
        self.energy.publish(Float64MultiArray(data=[meters, meters * 1.02]))
        assert wait_until(lambda: len(answers(self.recorder)) > count, WAIT)
        return answers(self.recorder)[-1]

    def latest(self, topic):
        return self.recorder.received(topic)[-1].message


@pytest.fixture(scope='module')
def orchard():
    occupancy_map, alleys = orchard_map(30.0, 24.0, 0.1, 4.0, 0.6, 3.0)
    return occupancy_map, orchard_sites(alleys, 8, 24.0, 3.0, seed=1)


def test_map_plans_follow_drivable_routes_within_pf(graph, orchard):
    occupancy_map, sites = orchard
    field = Field(graph)
    field.sites.publish(site_markers(np.vstack([sites, [[4.0, 12.0]]])))  # last one in a row
    field.pose.publish(pose(*ROBOT))
    time.sleep(0.3)
    refused = field.budget(60.0)
    assert refused['stage'] == 'refused' and 'no map' in refused['reason']

    field.map.publish(grid_message(occupancy_map))
    assert wait_until(lambda: any(s.get('trigger') == 'map' for s in answers(field.recorder)),
                      WAIT)
    status = field.budget(60.0)
    assert status['stage'] == 'first' and status['meets_p_f'] == 'true', status
    assert status['sites_unreachable'] == '1'
    [(ns, id_, reason)] = json.loads(status['unreachable_sites'])
    assert (ns, id_) == ('field', 8) and reason.startswith('inside an obstacle, 0.'), reason
    assert 'snap_tolerance 0.5 m' in reason and json.loads(status['sites_moved']) == []
    # The node sees the resolution as the message's float32 carries it.
    received = OccupancyMap(occupancy_map.occupancy, float(np.float32(occupancy_map.resolution)),
                            occupancy_map.origin)
    grid = DrivableGrid(received, GridSettings(robot_radius=0.3))
    route = np.array([[p.pose.position.x, p.pose.position.y]
                      for p in field.latest('/planned_path').poses])
    assert np.allclose(route[0], ROBOT)
    for a, b in zip(route[:-1], route[1:]):
        assert np.hypot(*(b - a)) <= 0.5 + 1e-9  # route_resolution
        for t in np.linspace(0.0, 1.0, 40):
            assert grid.free[grid.cell_of(a + t * (b - a))]
    yaw = [2 * math.atan2(p.pose.orientation.z, p.pose.orientation.w)
           for p in field.latest('/planned_path').poses]
    steps = np.diff(route, axis=0)
    assert np.allclose(np.cos(yaw[:-1]), steps[:, 0] / np.hypot(*steps.T), atol=1e-6)

    stops = np.array([[p.pose.position.x, p.pose.position.y]
                      for p in field.latest('/planned_waypoints').poses])
    planned = json.loads(status['plan_sites'])
    assert len(stops) == len(planned) + 1 and np.allclose(stops[-1], (1.0, 1.5))
    order = [id_ for _, id_ in planned]
    assert np.allclose(stops[:-1], sites[order])
    # The exact failure on the drivable distances it planned with is within P_f (a mission's
    # first plan is sought at its allowance; risk_policy closed_loop then publishes its
    # failure under replanning, within it too).
    points = np.vstack([ROBOT, sites[order], [(1.0, 1.5)]])
    legs = geodesics(grid, points).distances
    length = sum(legs[i, i + 1] for i in range(len(points) - 1))
    assert float(status['route_length_m']) == pytest.approx(length, rel=1e-6)
    assert polyline_length(route) == pytest.approx(length, rel=1e-6)
    problem = Problem(legs, np.ones(len(points)), 0, len(points) - 1, [60.0, 61.2], 0.1,
                      ShiftedExponentialCost(0.5))
    failure = problem.cost_model.exceedance(
        problem.path_distances(range(len(points))), problem.budget)
    assert failure <= float(status['risk_allowance']) * (1 + 1e-6) <= 0.1
    published = float(status['failure_probability'])
    if status['failure_method'] == 'closed_loop':
        assert published <= float(status['risk_allowance']) * (1 + 1e-6)
    else:
        assert published == pytest.approx(failure)


def test_bad_maps_are_refused_and_the_last_plan_stays(graph, orchard):
    occupancy_map, sites = orchard
    field = Field(graph)
    field.sites.publish(site_markers(sites))
    field.pose.publish(pose(*ROBOT))
    field.map.publish(grid_message(occupancy_map))
    time.sleep(0.3)
    assert field.budget(60.0)['stage'] == 'first'
    plans = len(field.recorder.received('/planned_path'))
    broken = grid_message(occupancy_map)
    broken.info.resolution = 0.0
    count = len(answers(field.recorder))
    field.map.publish(broken)
    assert wait_until(lambda: len(answers(field.recorder)) > count, WAIT)
    assert 'resolution' in answers(field.recorder)[-1]['reason']
    short = grid_message(occupancy_map)
    short.data = short.data[:-3]
    count = len(answers(field.recorder))
    field.map.publish(short)
    assert wait_until(lambda: len(answers(field.recorder)) > count, WAIT)
    assert 'width x height' in answers(field.recorder)[-1]['reason']
    unturned = grid_message(occupancy_map)
    unturned.info.origin.orientation.z = float('nan')  # not "no rotation"
    count = len(answers(field.recorder))
    field.map.publish(unturned)
    assert wait_until(lambda: len(answers(field.recorder)) > count, WAIT)
    assert 'non-finite origin orientation' in answers(field.recorder)[-1]['reason']
    # The previous map stays: planning goes on with it.
    assert field.budget(55.0)['stage'] == 'first'
    other = grid_message(occupancy_map, frame='odom')
    field.map.publish(other)
    time.sleep(0.3)
    status = field.budget(55.0)
    assert status['stage'] == 'refused' and 'mixed frames' in status['reason']
    full = grid_message(occupancy_map)
    full.data = [100] * len(full.data)
    field.map.publish(full)
    time.sleep(0.3)
    status = field.budget(55.0)
    assert status['stage'] == 'refused' and 'every cell' in status['reason']
    assert len(field.recorder.received('/planned_path')) == plans + 1  # only the good map planned


def test_an_identical_map_republished_is_not_replanned_and_a_changed_one_is(graph, orchard):
    occupancy_map, sites = orchard
    field = Field(graph)
    field.sites.publish(site_markers(sites))
    field.pose.publish(pose(*ROBOT))
    field.map.publish(grid_message(occupancy_map))
    time.sleep(0.3)
    assert field.budget(60.0)['stage'] == 'first'
    count = len(statuses(field.recorder))
    for second in range(3):  # as slam_toolbox or a re-sent latched map: new stamps
        again = grid_message(occupancy_map)
        again.header.stamp = Time(sec=second + 1)
        field.map.publish(again)
        time.sleep(0.3)
    time.sleep(0.5)
    assert len(statuses(field.recorder)) == count, statuses(field.recorder)[count:]
    changed = occupancy_map.occupancy.copy()
    changed[120:130, 10:20] = 100  # a new obstacle in the headland
    field.map.publish(grid_message(OccupancyMap(changed, occupancy_map.resolution,
                                                occupancy_map.origin)))
    assert wait_until(lambda: any(s.get('trigger') == 'map'
                                  for s in statuses(field.recorder)[count:]), WAIT)


def test_robot_inside_an_obstacle_snaps_or_is_refused(graph, orchard):
    occupancy_map, sites = orchard
    field = Field(graph)
    field.sites.publish(site_markers([*sites, (4.45, 8.0)]))  # the last one 0.15 m inside
    field.map.publish(grid_message(occupancy_map))
    field.pose.publish(pose(4.0, 12.0))  # in the middle of a 0.6 m tree row (+ 0.3 m radius)
    time.sleep(0.3)
    status = field.budget(60.0)
    assert status['stage'] == 'refused' and 'robot cannot be placed' in status['reason']
    field.pose.publish(pose(4.45, 12.0))  # inside the inflated row, 0.1 m from free space
    time.sleep(0.3)
    status = field.budget(60.0)
    assert status['stage'] == 'first' and 'robot snapped' in status['map_notes']
    [(ns, id_, distance)] = json.loads(status['sites_moved'])
    assert (ns, id_) == ('field', len(sites)) and 0.1 <= float(distance.split()[0]) <= 0.2
    start = field.latest('/planned_path').poses[0].pose.position
    assert math.hypot(start.x - 4.45, start.y - 12.0) <= 0.5


def test_a_map_triggered_plan_is_refined_after_a_slow_preparation(graph, orchard):
    occupancy_map, sites = orchard
    field = Field(graph, {'active_search_iterations': 20, 'planning_time_limit': 0.5})
    planner = graph.planners[-1]
    build = planner._replanner.geodesics.grid

    def slow_grid(*args):  # a large map's grid and geodesics take longer than the limit
        time.sleep(1.0)
        return build(*args)

    field.sites.publish(site_markers(sites))
    field.pose.publish(pose(*ROBOT))
    time.sleep(0.3)
    assert field.budget(60.0)['stage'] == 'refused'  # no map yet
    planner._replanner.geodesics.grid = slow_grid
    field.map.publish(grid_message(occupancy_map))
    assert wait_until(lambda: any(s['stage'] == 'refined' and s['trigger'] == 'map'
                                  for s in statuses(field.recorder)), WAIT)
    [refined] = [s for s in statuses(field.recorder) if s['stage'] == 'refined']
    assert refined['reason'] != 'no time left to refine', refined
    assert float(refined['latency_s']) >= 1.0  # refined after the build, not cut by it
