"""One planner process for a fleet: a planner per robot, sharing the sites (real rclpy, DDS)."""

import json
import time

import numpy as np
import pytest
from ros_helpers import statuses, WAIT
from std_msgs.msg import Float64
from visualization_msgs.msg import MarkerArray

from nco2_ros.ros.tools.bags import wait_until
from nco2_ros.ros.fleet import FleetClaims
from nco2_ros.ros.qos import BUDGET_QOS, LATCHED, POSE_QOS

ROBOTS = ('r0', 'r1', 'r2')
PARAMETERS = {'learn_energy_model': False, 'active_search_iterations': 0, 'p_f': 0.1,
              'max_input_age': 1.5, 'energy_per_meter': 1.0}


def planned(recorder):
    """Return the site keys of the newest published plan (empty before one)."""
    plans = [s for s in statuses(recorder) if s.get('published') == 'true'
             and s['stage'] in ('first', 'refined')]
    return {tuple(key) for key in json.loads(plans[-1]['plan_sites'])} if plans else set()


def test_robots_plan_disjoint_sites_and_a_silent_robot_hands_its_sites_back(graph):
    from ros_helpers import make_bags

    bags = make_bags()
    claims = FleetClaims(ROBOTS)
    planners = {name: graph.planner(PARAMETERS, fleet=claims, robot_name=name)
                for name in ROBOTS}
    recorders = {name: graph.recorder(f'/{name}') for name in ROBOTS}
    tester = graph.tester
    sites_pub = tester.create_publisher(MarkerArray, '/sample_sites', LATCHED)
    poses = {name: tester.create_publisher(type(bags.pose(0, 0, 0)), f'/{name}/robot_pose',
                                           POSE_QOS) for name in ROBOTS}
    energy = {name: tester.create_publisher(Float64, f'/{name}/remaining_energy', BUDGET_QOS)
              for name in ROBOTS}
    publishers = [sites_pub, *poses.values(), *energy.values()]
    assert wait_until(lambda: all(p.get_subscription_count() > 0 for p in publishers)
                      and all(r.matched() for r in recorders.values()), WAIT)
    time.sleep(0.5)  # matched here does not yet mean matched at the planners' end
    rng = np.random.default_rng(4)
    points = rng.uniform(2.0, 20.0, (24, 2))
    markers = [bags.marker(('field', i), x, y, '1.0', 0.0) for i, (x, y) in enumerate(points)]
    for item in markers:
        item.header.stamp = tester.get_clock().now().to_msg()
    sites_pub.publish(MarkerArray(markers=markers))
    starts = {'r0': (0.0, 0.0), 'r1': (1.0, 0.0), 'r2': (0.0, 1.0)}

    def report(name):
        message = bags.pose(*starts[name], 0.0)
        message.header.stamp = tester.get_clock().now().to_msg()
        poses[name].publish(message)

    def reporting(robots, condition):
        """Report the poses of ``robots`` until ``condition`` holds; whether it did."""
        deadline = time.monotonic() + WAIT
        while time.monotonic() < deadline:
            for name in robots:
                report(name)
            if condition():
                return True
            time.sleep(0.1)
        return False

    reporting(ROBOTS, lambda: True)
    time.sleep(0.3)
    # r2 plans first, so r0 and r1 keep room for its sites when it is dropped (planning
    # concurrently, whoever came first could fill its budget and leave r2 a site nobody can add).
    energy['r2'].publish(Float64(data=80.0))
    assert reporting(ROBOTS, lambda: planned(recorders['r2']))
    for name in ('r0', 'r1'):
        energy[name].publish(Float64(data=80.0))
    assert reporting(ROBOTS, lambda: all(planned(recorders[n]) for n in ROBOTS))
    plans = {name: planned(recorders[name]) for name in ROBOTS}
    assert not (plans['r0'] & plans['r1'] or plans['r0'] & plans['r2']
                or plans['r1'] & plans['r2']), plans
    # r2 stops reporting: dropped after max_input_age, its sites go to the others.
    assert reporting(('r0', 'r1'), lambda: plans['r2'] & (planned(recorders['r0'])
                                                          | planned(recorders['r1']))), plans
    triggers = [s['trigger'] for n in ('r0', 'r1') for s in statuses(recorders[n])]
    assert 'fleet: r2 dropped' in triggers
    now = {name: planned(recorders[name]) for name in ('r0', 'r1')}
    assert not now['r0'] & now['r1']
    # A planner cleaned up holds nothing: its sites are the others' again.
    leaving, staying = ('r1', 'r0') if now['r1'] else ('r0', 'r1')
    assert now[leaving] and now[leaving] <= claims.taken(staying)
    planners[leaving].trigger_deactivate()
    planners[leaving].trigger_cleanup()
    assert not now[leaving] & claims.taken(staying)


def test_fleet_names_are_checked():
    with pytest.raises(ValueError, match='distinct names'):
        FleetClaims(['a', 'a'])
    with pytest.raises(ValueError, match='is not a ROS name'):
        FleetClaims(['a', '2b'])
    claims = FleetClaims(['a', 'b'])
    assert claims.hold('a', [('field', 1)]) and not claims.hold('b', [('field', 1)])
    claims.visit('b', [('field', 2)])
    assert claims.taken('a') == {('field', 2)} and claims.taken('b') == {('field', 1)}
    assert claims.release('a') == [] and claims.taken('b') == frozenset()
