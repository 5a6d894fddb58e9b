"""The bundled field scenario: the simulated mission and the demo run end to end."""

import math
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import REPO, ros_environment, WAIT
import torch

from nco2_ros import ShiftedExponentialCost
from nco2_ros.maps.grid import DrivableGrid, GridSettings
from nco2_ros.mission.ledger import SMALLEST_PF
from nco2_ros.ros.tools.bags import read_bag
from nco2_ros.ros.params import PARAMETERS as NODE_PARAMETERS
from nco2_ros.ros.tools.field_demo import (orchard, PARAMETERS, plot_field, POSE_PERIOD, scenario,
                                           UPDATE_PERIOD)
from nco2_ros.ros.outputs import status_values


@pytest.fixture
def one_thread():
    # As the planner and the demo run; restored for the rest of the session.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_the_scenario_robot_drives_planned_paths_back_to_the_depot(one_thread, tmp_path):
    field = orchard(0)
    assert len(field.sites) == 50
    messages = scenario(field, seed=0)
    assert messages == sorted(messages, key=lambda m: m.stamp_ns)
    grid, sites, goal = messages[:3]
    assert grid.topic == '/map' and grid.qos.durability.name == 'TRANSIENT_LOCAL'
    assert sites.topic == '/sample_sites' and len(sites.message.markers) == 50
    assert sites.qos.durability.name == 'TRANSIENT_LOCAL'
    assert (goal.message.pose.position.x, goal.message.pose.position.y) == field.depot
    poses = [m for m in messages if m.topic == '/robot_pose']
    steps = np.diff([m.stamp_ns for m in poses]) * 1e-9
    assert np.allclose(steps, POSE_PERIOD)
    moves = [math.dist((a.message.pose.position.x, a.message.pose.position.y),
                       (b.message.pose.position.x, b.message.pose.position.y))
             for a, b in zip(poses, poses[1:])]
    assert max(moves) <= 0.5 + 1e-9  # 1 m/s
    last = poses[-1].message.pose.position
    assert (last.x, last.y) == pytest.approx(field.depot)
    budgets = [np.mean(m.message.data) for m in messages if m.topic == '/budget_samples']
    assert len(budgets) >= len(poses) * POSE_PERIOD / UPDATE_PERIOD
    assert budgets[-1] < budgets[0]
    driven = np.array([(m.message.pose.position.x, m.message.pose.position.y) for m in poses])
    # The robot drives the drivable routes: every pose (0.5 m apart, rows are 1.6 m wide
    # inflated) is in drivable space, so it never crosses a tree row.  Chords between poses
    # are not what it drives: at a corner of the route they cut into the inflation.
    free = DrivableGrid(field.map, GridSettings(robot_radius=0.3))
    assert all(free.free[free.cell_of(point)] for point in driven)
    png = plot_field(field, driven, driven, None, {0, 1}, 'test', tmp_path / 'plan.png')
    assert png.stat().st_size > 10_000


def test_demo_replays_the_field_into_the_planner_and_records_plans(tmp_path):
    env = ros_environment(tmp_path / 'log')
    out = tmp_path / 'field'
    completed = subprocess.run(
        [sys.executable, '-m', 'nco2_ros.ros.tools.field_demo', '--out', str(out), '--rate', '40',
         '--method', 'baseline', '--missions', '3'], cwd=REPO, env=env, capture_output=True,
        text=True, timeout=10 * WAIT)
    assert completed.returncode == 0, completed.stdout + completed.stderr
    lines = completed.stdout.splitlines()
    assert any(' first ' in line and 'latency' in line for line in lines), completed.stdout
    assert any(line.split()[:3] == ['closed-loop', 'mission', 'failure'] for line in lines)
    assert (out / 'field_plan.png').stat().st_size > 10_000
    recorded = read_bag(out / 'plans')
    statuses = [status_values(m.message) for m in recorded if m.topic == '/plan_status']
    published = [s for s in statuses if s['published'] == 'true']
    paths = [m.message for m in recorded if m.topic == '/planned_path']
    assert published and len(paths) == len(published)
    # risk_policy closed_loop: the first plan within (1 - risk_margin) P_f, each later one within
    # the allowance.
    assert float(published[0]['risk_allowance']) == pytest.approx(
        (1.0 - NODE_PARAMETERS['risk_margin'].default) * float(published[0]['p_f']))
    # No plan above P_f (max_plan_risk 0): bad luck may leave none within the allowance,
    # and the robot heads home the least risky way.  An allowance of 0 admits the plans a
    # problem can hold, those within SMALLEST_PF (a plan failing 1.2e-10 was one).
    within = [s for s in published if s['stage'] != 'failed']
    assert all(s['reason'].startswith('return to depot') for s in published
               if s['stage'] == 'failed')
    over = [{key: s[key] for key in ('seq', 'stage', 'failure_probability', 'failure_method',
                                     'failure_stderr', 'risk_allowance', 'reason') if key in s}
            for s in within
            if float(s['failure_probability'])
            > float(s['risk_allowance']) * (1 + 1e-5) + SMALLEST_PF]
    assert not over, over  # the statuses, so that a rare breach shows where it came from
    assert all(float(s['risk_allowance']) <= float(s['p_f']) + 1e-9 for s in published)
    # Independently: each published route's legs, stop to stop, meet P_f exactly with the
    # budget samples of the update that triggered it.
    scenario_bag = read_bag(out / 'scenario')
    assert scenario_bag[0].topic == '/map'
    energies = [np.array(m.message.data) for m in scenario_bag if m.topic == '/budget_samples']
    # A plan's route and stops share a stamp; the demo may stop between the two of its last.
    stops_of = {(m.message.header.stamp.sec, m.message.header.stamp.nanosec): m.message
                for m in recorded if m.topic == '/planned_waypoints'}
    assert len(stops_of) >= len(paths) - 1
    for route, status in zip(paths, published):
        stops = stops_of.get((route.header.stamp.sec, route.header.stamp.nanosec))
        if stops is None or status['stage'] == 'failed':
            continue
        legs = leg_lengths(route, stops)
        # The node plans with its learned predictive (learn_energy_model): a mixture over the
        # energy rate, whose failure is at least that at the rate's posterior mean (the tail
        # is convex in the rate there), so the mean's model bounds it from below.
        rate = float(status.get('energy_per_meter_learned', PARAMETERS['energy_per_meter']))
        cost = ShiftedExponentialCost(float(status.get('kappa_learned', 0.5)))
        budget = energies[int(status['budget_updates']) - 1] / rate
        assert sum(legs) == pytest.approx(float(status['route_length_m']), rel=1e-4)
        if status['failure_method'] == 'closed_loop' and route is not paths[0]:
            # risk_policy closed_loop: a rest kept may fail above its allowance followed to
            # its end (the drop rule cuts it at a later stop); its failure under replanning
            # is within the allowance (above). Every plan is sought within it followed to its
            # end, the mission's first one (no rest to keep) among them.
            continue
        assert cost.exceedance(np.array(legs), budget) <= float(
            status['risk_allowance']) * (1 + 1e-5) + SMALLEST_PF


def leg_lengths(route, stops):
    """Cut a dense route at its stops; return the driven length of each leg."""
    points = np.array([(p.pose.position.x, p.pose.position.y) for p in route.poses])
    targets = [np.array((p.pose.position.x, p.pose.position.y)) for p in stops.poses]
    legs, length, k = [], 0.0, 0
    for a, b in zip(points[:-1], points[1:]):
        length += float(np.hypot(*(b - a)))
        if k < len(targets) and np.allclose(b, targets[k], atol=1e-6):
            legs.append(length)
            length, k = 0.0, k + 1
    assert k == len(targets)
    return legs
