"""The node's translation layer without a running node: messages <-> planner data."""

import dataclasses
import json
import math
import threading

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from ros_helpers import DATA, make_bags, REPO
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64
from visualization_msgs.msg import Marker
import yaml

from nco2_ros import Problem
from nco2_ros.core.costs import exact_failure
from nco2_ros.ros.tools.bags import BagMessage, read_bag, write_bag
from nco2_ros.energy.fusion import energy_spread
from nco2_ros.ros.inputs import (battery_energy, energy_samples, InputError, MAX_BUDGET_SAMPLES,
                                 misstamped, pose_point, reward_from_text, SiteTable, stale)
from nco2_ros.ros.outputs import (ErrorCode, headings, MAX_LISTED, path_message, plan_markers,
                                  site_list, status_message, status_values, WARN)
from nco2_ros.ros.params import descriptor, PARAMETERS, Settings, validate
from nco2_ros.ros.qos import LATCHED, POSE_QOS
from nco2_ros.maps.cache import GeodesicCache
from nco2_ros.maps.occupancy import OccupancyMap
from nco2_ros.maps.orchard import orchard_map, orchard_sites
from nco2_ros.mission.ledger import RiskLedger, with_allowance
from nco2_ros.ros.planning import (keep_rest, MissionRisk, Plan, plan_first, plan_refined,
                                   PlanRequest)


def marker(ns, id_, x, y, text='1.0', frame='map', action=Marker.ADD):
    item = Marker(ns=ns, id=id_, action=action, text=text)
    item.header.frame_id = frame
    item.pose.position.x, item.pose.position.y = x, y
    return item


@pytest.mark.parametrize('text, reward', [('2.5', 2.5), ('0', 0.0), (' 3 ', 3.0), ('', None),
                                          ('abc', None), ('-1', None), ('nan', None),
                                          ('inf', None)])
def test_reward_is_the_marker_text_when_a_finite_number_at_least_zero(text, reward):
    assert reward_from_text(text) == reward


def test_site_table_accumulates_markers_like_rviz():
    table = SiteTable()
    assert table.apply([marker('a', 1, 0.0, 0.0), marker('a', 2, 1.0, 0.0, 'x'),
                        marker('b', 1, 2.0, 0.0)]) == [
        '1 marker(s) without a finite reward >= 0 in text (a/2): default_reward used']
    assert table.frame == 'map'
    table.apply([marker('a', 1, 5.0, 5.0, '3')])  # MODIFY (== ADD) upserts
    assert table.sites[('a', 1)].point == (5.0, 5.0, 0.0)
    table.apply([marker('b', 1, 0.0, 0.0, action=Marker.DELETE)])
    assert sorted(table.sites) == [('a', 1), ('a', 2)]
    assert [(key, reward) for key, _, reward in table.unvisited(7.0)] == [
        (('a', 1), 3.0), (('a', 2), 7.0)]
    # DELETEALL then ADD in one message: a fresh set, which may use a new frame.
    table.apply([marker('', 0, 0.0, 0.0, action=Marker.DELETEALL),
                 marker('c', 1, 1.0, 1.0, frame='odom')])
    assert sorted(table.sites) == [('c', 1)] and table.frame == 'odom'


def test_site_table_refuses_bad_markers_and_reports_why():
    table = SiteTable()
    assert table.apply([]) == ['sample_sites message holds no markers; sites unchanged']
    problems = table.apply([marker('a', 1, 0.0, 0.0), marker('a', 2, 1.0, 0.0, frame='odom'),
                            marker('a', 3, math.nan, 0.0), marker('a', 4, 0.0, 0.0, action=1)])
    assert sorted(table.sites) == [('a', 1)]
    assert [p.split(':')[0].split(' (')[0] for p in problems] == [
        'mixed frames', '1 marker(s) with a non-finite position refused',
        'marker(s) with an unknown action ignored']


def test_sites_near_the_robot_are_visited_until_deleted():
    table = SiteTable()
    table.apply([marker('a', i, float(i), 0.0) for i in range(4)])
    assert table.mark_visited((0.2, 0.0, 0.0), 1.0) == [('a', 0), ('a', 1)]
    assert table.mark_visited((0.2, 0.0, 0.0), 1.0) == []
    assert [key for key, _, _ in table.unvisited(1.0)] == [('a', 2), ('a', 3)]
    table.apply([marker('a', 1, 0.0, 0.0, action=Marker.DELETE), marker('a', 1, 9.0, 0.0)])
    assert ('a', 1) not in table.visited


@pytest.mark.parametrize('values, reason', [
    ([], 'no energy samples'), ([1.0, math.nan], 'non-finite'), ([math.inf], 'non-finite'),
    ([-1.0, 2.0], 'energy < 0'), ([-0.5], 'energy < 0'),
    ([1.0] * (MAX_BUDGET_SAMPLES + 1), 'more than')])
def test_bad_energy_is_refused_with_a_reason(values, reason):
    with pytest.raises(InputError, match=reason):
        energy_samples(values, 'budget_samples')


def test_good_energy_and_poses_pass():
    assert energy_samples((3.0, 4.0), 'x').tolist() == [3.0, 4.0]
    assert energy_samples((0.0,), 'x').tolist() == [0.0]  # an empty battery is a reading
    pose = PoseStamped()
    pose.header.frame_id = 'map'
    pose.pose.position.x = 2.0
    assert pose_point(pose, 'robot_pose') == ('map', (2.0, 0.0, 0.0))
    pose.pose.position.y = math.inf
    with pytest.raises(InputError, match='non-finite'):
        pose_point(pose, 'robot_pose')


def test_path_poses_face_the_next_pose():
    points = [(0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 2.0, 0.0), (1.0, 2.0, 0.0)]
    assert headings(points) == pytest.approx([0.0, 0.0, math.pi / 2, math.pi / 2, math.pi / 2])
    message = path_message('map', Time(sec=3), points)
    assert message.header.frame_id == 'map' and len(message.poses) == 5
    orientation = message.poses[2].pose.orientation
    yaw = 2.0 * math.atan2(orientation.z, orientation.w)
    assert yaw == pytest.approx(math.pi / 2)
    assert all(p.header.frame_id == 'map' for p in message.poses)


def test_plan_markers_number_the_sites_in_visiting_order():
    points = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)]
    markers = plan_markers('map', Time(), points).markers
    assert markers[0].action == Marker.DELETEALL
    assert [m.text for m in markers if m.ns == 'plan_order'] == ['1', '2']
    assert len(next(m for m in markers if m.ns == 'plan_path').points) == 4


def test_site_lists_are_json_whatever_the_namespace_holds():
    keys = [('a b', 1), ('a', 2), ('x/y', 3)]  # joined by spaces, 'a b/1 a/2' was ambiguous
    assert [tuple(key) for key in json.loads(site_list(keys))] == keys
    notes = {key: f'why {key[1]}' for key in keys}
    assert json.loads(site_list(keys, notes))[0] == ['a b', 1, 'why 1']
    many = [('s', i) for i in range(MAX_LISTED + 7)]
    listed = json.loads(site_list(many))
    assert len(listed) == MAX_LISTED + 1 and listed[-1] == '... 7 more'


def test_status_round_trip():
    message = status_message(Time(), 'n: plan', WARN, 'why', {'a': 0.1234567, 'b': True, 'c': 3})
    assert message.status[0].level == WARN and message.status[0].message == 'why'
    assert status_values(message) == {'a': '0.123457', 'b': 'true', 'c': '3'}


def test_parameters_are_validated_with_reasons(tmp_path):
    assert validate('p_f', 0.05) is None
    assert 'in (0, 1)' in validate('p_f', 1.0)
    assert validate('kappa', 0.0) is None and validate('kappa', 1.0)
    assert validate('num_samples', 1.5) and validate('num_samples', 0)
    assert validate('method', 'baseline') is None and validate('method', 'x')
    assert validate('model_path', '') is None and 'not a file' in validate('model_path', '/no')
    assert validate('energy_per_meter', 0.0) and validate('goal_x', math.nan)
    assert validate('seed', True)
    assert descriptor('p_f').floating_point_range[0].to_value == 1.0
    assert descriptor('max_sites').integer_range[0].to_value == 10000
    assert descriptor('method').additional_constraints == 'one of: guided, nco2, baseline'
    with pytest.raises(ValueError, match='p_f'):
        Settings.from_mapping({'p_f': 2.0})
    assert list(Settings.__dataclass_fields__) == list(PARAMETERS)


def test_config_file_holds_the_declared_defaults():
    config = yaml.safe_load((REPO / 'config' / 'planner.yaml').read_text())
    assert config == {'/**/nco2_planner': {'ros__parameters': {
        name: spec.default for name, spec in PARAMETERS.items()}}}


def request(settings=None, sites=3):
    entries = tuple(((('s', i), (float(i + 1), 0.0, 0.0), 1.0)) for i in range(sites))
    return PlanRequest('map', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), entries,
                       np.array([20.0, 22.0]), settings or Settings.defaults())


def test_problem_has_robot_first_sites_then_goal():
    settings = Settings.from_mapping({'energy_per_meter': 2.0})
    problem = request(settings).problem()
    assert problem.num_vertices == 5 and (problem.start, problem.goal) == (0, 4)
    assert problem.rewards.tolist() == [0.0, 1.0, 1.0, 1.0, 0.0]
    assert problem.budget.tolist() == [10.0, 11.0]
    assert request().layout().path_keys((0, 3, 1, 4)) == [('s', 2), ('s', 0)]


def test_nco2_falls_back_to_baseline_when_the_model_cannot_load(tmp_path):
    weights = tmp_path / 'broken.pt'
    weights.write_text('not a model')
    settings = Settings.from_mapping({'method': 'nco2', 'model_path': str(weights)})
    plan = plan_first(request(settings).problem(), settings)
    assert plan.method == 'baseline' and 'broken.pt' in plan.fallback
    assert plan.result.meets_pf


def test_nco2_falls_back_to_baseline_when_the_weights_are_not_finite(tmp_path):
    import torch

    from nco2_ros.heatmap.network import HeatmapModel, ModelConfig, save_model

    model = HeatmapModel(ModelConfig())
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.fill_(float('nan'))
    weights = save_model(model, tmp_path / 'nan.pt')
    settings = Settings.from_mapping({'method': 'nco2', 'model_path': str(weights)})
    plan = plan_first(request(settings).problem(), settings)
    assert plan.method == 'baseline' and 'not finite' in plan.fallback
    assert plan.result.meets_pf and len(plan.result.path) > 2  # sites, not the direct path


def test_guided_plans_first_like_nco2_then_refines_by_local_search(tmp_path):
    # A first plan gets half the time limit: time enough that a cold start (the model's first
    # load) or a loaded machine does not cut either walk short.
    guided = Settings.from_mapping({'method': 'guided', 'planning_time_limit': 20.0})
    problem = request(guided).problem()
    first = plan_first(problem, guided)
    nco2_first = plan_first(problem, Settings.from_mapping({'method': 'nco2',
                                                            'planning_time_limit': 20.0}))
    assert (first.method, first.result.path) == ('nco2', nco2_first.result.path)
    refined = plan_refined(problem, guided, 0.2, threading.Event())
    assert refined.method == 'guided' and refined.fallback == ''
    assert refined.result.meets_pf and refined.result.reward >= first.result.reward
    assert refined.result.stats.iterations >= 1  # local-search descents
    weights = tmp_path / 'broken.pt'
    weights.write_text('not a model')
    broken = Settings.from_mapping({'method': 'guided', 'model_path': str(weights)})
    fallback = plan_refined(problem, broken, 0.2, threading.Event())
    assert fallback.method == 'local' and 'broken.pt' in fallback.fallback
    assert fallback.result.meets_pf


def test_the_first_plan_of_a_large_field_is_the_insertion_and_the_refined_one_walks():
    problem = Problem.from_coordinates(np.random.default_rng(4).random((800, 2)) * 28.0,
                                       np.random.default_rng(5).random(800), 0, 799,
                                       budget=120.0, p_f=0.1)
    settings = Settings.from_mapping({'method': 'guided', 'planning_time_limit': 4.0})
    first = plan_first(problem, settings)
    assert first.result.stats.construction and first.result.stats.t_model == 0.0
    refined = plan_refined(problem, settings, 3.0, threading.Event(), first.result.path)
    assert refined.result.stats.t_model > 0.0  # the candidate graph's walk, its heatmap
    assert refined.result.meets_pf and refined.result.reward >= first.result.reward


@pytest.mark.parametrize('energy, energy_per_meter, reward', [
    (1e300, 1.0, 1.0), (20.0, 1e-300, 1.0), (20.0, 1.0, 1e300)])
def test_huge_budgets_and_rewards_are_planned_not_emptied(energy, energy_per_meter, reward):
    settings = Settings.from_mapping({'energy_per_meter': energy_per_meter})
    entries = tuple(((('s', i), (float(i + 1), 0.0, 0.0), reward)) for i in range(3))
    request = PlanRequest('map', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), entries,
                          np.array([energy]), settings)
    plan = plan_first(request.problem(), settings)
    assert plan.result.meets_pf and len(plan.result.path) == 5  # all three sites


def test_a_replan_starts_from_the_plan_followed():
    rng = np.random.default_rng(4)
    entries = tuple((('s', i), (float(x), float(y), 0.0), float(rng.uniform(0.2, 1.0)))
                    for i, (x, y) in enumerate(rng.uniform(-20.0, 20.0, (300, 2))))
    settings = Settings.from_mapping({'max_sites': 1000})
    risk = MissionRisk()
    assert risk.followed_on(None) is None  # nothing followed yet

    def request(energy):
        return PlanRequest('map', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), entries,
                           np.full(20, energy * settings.energy_per_meter), settings)

    layout = request(160.0).layout()
    plan = plan_first(layout.problem, settings)
    risk.follow(request(160.0), layout, plan.result, settings.p_f)
    update = request(165.0)
    layout = update.layout()
    followed = risk.followed_on(layout)
    assert layout.path_keys(followed) == layout.path_keys(plan.result.path)
    again = plan_first(layout.problem, settings, followed)
    assert again.result.meets_pf and again.result.reward >= plan.result.reward


def test_the_mission_allowance_is_not_moved_by_a_map_glitch():
    occupancy_map, alleys = orchard_map(30.0, 24.0, 0.1, 4.0, 0.6, 3.0)
    entries = tuple((('s', i), (float(x), float(y), 0.0), 1.0)
                    for i, (x, y) in enumerate(orchard_sites(alleys, 8, 24.0, 3.0, seed=1)))
    settings = Settings.from_mapping({'distance_source': 'map', 'method': 'baseline'})
    cache, risk = GeodesicCache(), MissionRisk()
    assert isinstance(risk.ledger, RiskLedger)  # the simulator's ledger (test_policy.py)

    def replan(grid_map):
        request = PlanRequest('map', (1.0, 1.0, 0.0), (1.0, 1.5, 0.0), entries,
                              np.array([60.0, 61.0]), settings, grid_map)
        layout = request.layout(cache)
        allowance, rest = risk.allowance(request, layout)
        problem = with_allowance(layout.problem, allowance)
        plan = keep_rest(plan_first(problem, settings), problem, rest)
        risk.follow(request, layout, plan.result, allowance)
        return allowance, plan.result

    allowance, before = replan(occupancy_map)
    blocked = occupancy_map.occupancy.copy()
    blocked[:30, 50:70] = 100  # the bottom headland closed for a moment: long detours
    glitch, during = replan(OccupancyMap(blocked, occupancy_map.resolution, occupancy_map.origin))
    restored, after = replan(occupancy_map)
    assert glitch == pytest.approx(allowance) and restored == pytest.approx(allowance)
    assert during.failure <= allowance and after.path == before.path
    assert after.failure == pytest.approx(before.failure)


def test_a_replaced_site_set_neither_cuts_nor_restarts_the_mission_allowance():
    # Finding (a) of issue 38: a DELETEALL, then one new site, while the robot stands still.
    settings = Settings.from_mapping({'method': 'baseline', 'learn_energy_model': False})
    old = tuple((('s', i), (float(x), float(y), 0.0), 1.0)
                for i, (x, y) in enumerate([(5, 0), (10, 0), (10, 5), (5, 5)]))
    new = ((('n', 0), (3.0, 3.0, 0.0), 1.0),)
    risk = MissionRisk()

    def decide(start, entries, energy, visited=frozenset()):
        # The plan is every unvisited site in order (the solver's choice is not the point).
        request = PlanRequest('map', start, (0.0, 0.0, 0.0), entries, np.full(8, energy),
                              settings, visited=visited)
        layout = request.layout()
        allowance, _ = risk.allowance(request, layout)
        problem = layout.problem
        path = tuple(range(problem.num_vertices))
        failure = exact_failure(problem.cost_model, problem.path_distances(path), problem.budget)
        assert failure <= allowance
        result = dataclasses.replace(plan_first(problem, settings).result, path=path,
                                     failure=failure)
        risk.follow(request, layout, result, allowance)
        return allowance, risk.ledger.account

    depot = (0.0, 0.0, 0.0)
    first, account = decide(depot, old, 40.0)
    assert first == pytest.approx(0.09) and account.why == 'first plan'
    # Energy lost standing still: bad news raises the rest's failure, and the allowance.
    worse, _ = decide(depot, old, 39.0)
    assert worse > first
    # The sites replaced at the depot: the plan is emptied, then has the new site. Neither
    # is news about the energy; a new mission (0.09) would cut the allowance here.
    for entries in ((), new):
        allowance, account = decide(depot, entries, 39.0)
        assert account.continued and allowance == pytest.approx(worse)
    # Away from the depot, at a site: the sites replaced leave the allowance where it was too.
    risk = MissionRisk()
    decide(depot, old, 40.0)
    reached = risk.followed[0]
    stop = dict((key, point) for key, point, _ in old)[reached]
    at_stop, _ = decide(stop, old, 34.0, frozenset([reached]))
    replaced, account = decide(stop, new, 34.0)
    assert account.continued and replaced == pytest.approx(at_stop)
    # Back at the depot with nothing left after a sortie: a new mission.
    decide(depot, (), 25.0)
    assert decide(depot, new, 25.0)[1].why == MissionRisk.BACK_AT_DEPOT


def test_refinement_stops_when_newer_data_waits():
    settings = Settings.from_mapping({'method': 'baseline', 'active_search_iterations': 1000})
    interrupt = threading.Event()
    interrupt.set()
    plan = plan_refined(request(settings).problem(), settings, 30.0, interrupt)
    assert plan.stage == 'refined' and plan.result.stats.iterations == 1


def test_bags_round_trip_with_their_qos(tmp_path):
    messages = [BagMessage('/e', 10, Float64(data=1.5), POSE_QOS),
                BagMessage('/s', 20, Float64(data=2.5), LATCHED)]
    back = read_bag(write_bag(tmp_path / 'bag', messages))
    assert [(m.topic, m.stamp_ns, m.message) for m in back] == [
        (m.topic, m.stamp_ns, m.message) for m in messages]
    assert back[0].qos.reliability == ReliabilityPolicy.BEST_EFFORT
    assert back[1].qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert (tmp_path / 'bag' / 'bag.mcap').is_file()


def test_committed_bags_are_what_the_script_writes_and_small():
    bags = make_bags()
    for name, build in bags.BUILDERS.items():
        committed = read_bag(DATA / name)
        built = build().messages
        assert [(m.topic, m.stamp_ns) for m in committed] == [(m.topic, m.stamp_ns) for m in built]
        # NaN != NaN, so compare the messages' text, which spells NaN the same.
        assert [repr(m.message) for m in committed] == [repr(m.message) for m in built]
    size = sum(f.stat().st_size for f in DATA.rglob('*') if f.is_file())
    assert size < 1_000_000


NAN = float('nan')


@pytest.mark.parametrize('fields, capacity, energy', [
    ({'charge': 2.0, 'voltage': 24.0, 'percentage': 0.1}, 0.0, 48.0),  # charge x voltage first
    ({'charge': 2.0, 'voltage': 24.0, 'percentage': NAN}, 500.0, 48.0),
    ({'charge': NAN, 'voltage': 24.0, 'percentage': 0.25}, 400.0, 100.0),
    ({'charge': 3.0, 'voltage': NAN, 'percentage': 0.5}, 100.0, 50.0),
    ({'charge': NAN, 'voltage': NAN, 'percentage': 0.0}, 100.0, 0.0),
])
def test_battery_state_gives_watt_hours(fields, capacity, energy):
    message = BatteryState(present=True, **fields)
    assert battery_energy(message, capacity) == pytest.approx(energy)


@pytest.mark.parametrize('fields, capacity, reason', [
    ({'charge': NAN, 'voltage': NAN, 'percentage': NAN}, 100.0, 'energy unknown (charge, '
     'voltage, percentage NaN)'),
    ({'charge': NAN, 'voltage': 24.0, 'percentage': 0.5}, 0.0, 'set battery_capacity_wh'),
    ({'charge': 2.0, 'voltage': 24.0, 'percentage': 50.0}, 0.0, 'percentage is 0..1'),
    ({'charge': -1.0, 'voltage': 24.0, 'percentage': 0.5}, 0.0, 'charge is -1'),
    ({'charge': float('inf'), 'voltage': 24.0, 'percentage': 0.5}, 0.0, 'charge is inf'),
    ({'charge': 2.0, 'voltage': 24.0, 'percentage': 0.5, 'present': False}, 0.0, 'no battery'),
])
def test_unusable_battery_states_are_refused_with_a_reason(fields, capacity, reason):
    message = BatteryState(**{'present': True, **fields})
    with pytest.raises(InputError, match=reason.replace('(', r'\(').replace(')', r'\)')):
        battery_energy(message, capacity)


def test_energy_spread_is_reproducible_quantiles_around_the_estimate():
    samples = energy_spread(100.0, 0.1, 20)
    assert samples.size == 20 and np.all(np.diff(samples) > 0)
    assert samples.mean() == pytest.approx(100.0)
    assert 8.0 < samples.std() < 10.0  # quantiles of N(100, 10) fall a little short of 10
    np.testing.assert_array_equal(samples, energy_spread(100.0, 0.1, 20))
    assert energy_spread(100.0, 0.0, 20).tolist() == [100.0]
    assert energy_spread(0.0, 0.1, 20).tolist() == [0.0]  # an empty battery
    assert energy_spread(100.0, 0.3, 1000).min() > 0.0


def test_stale_stamps_are_named_and_zero_max_age_is_off():
    now = 1_000 * 10**9
    assert stale(Time(sec=990), now, 0.0, 'robot_pose') is None
    assert stale(Time(sec=999, nanosec=500_000_000), now, 1.0, 'robot_pose') is None
    assert 'robot_pose is 10 s old' in stale(Time(sec=990), now, 1.0, 'robot_pose')
    assert 'no header stamp' in stale(Time(), now, 1.0, 'battery_status')
    assert stale(Time(sec=1_005), now, 1.0, 'robot_pose') is None  # ahead of this clock


def test_future_and_out_of_order_stamps_are_named():
    now = 1_000 * 10**9
    assert misstamped(Time(sec=1_000, nanosec=900_000_000), now, 'robot_pose', None) is None
    assert 'robot_pose is stamped 3.6e+03 s ahead' in misstamped(Time(sec=4_600), now,
                                                                 'robot_pose', None)
    assert misstamped(Time(sec=999), now, 'battery_status', Time(sec=999)) is None  # repeated
    assert 'battery_status is stamped 1 s before the last one' in misstamped(
        Time(sec=998), now, 'battery_status', Time(sec=999))
    assert misstamped(Time(), now, 'battery_status', Time(sec=999)) is None  # unstamped


def test_frameless_poses_and_markers_are_refused():
    message = PoseStamped()
    with pytest.raises(InputError, match='empty header.frame_id'):
        pose_point(message, 'robot_pose')
    table = SiteTable()
    problems = table.apply([marker('a', 0, 1.0, 1.0, frame='')])
    assert not table.sites and 'empty header.frame_id' in problems[0]


def test_every_error_code_is_in_the_readme_table():
    readme = (REPO / 'README.md').read_text()
    for code in ErrorCode:
        assert f'| {int(code)} | `{code.name}` |' in readme, code


def test_look_ahead_pays_the_next_stop_what_the_cap_would_drop_there():
    entries = tuple((('s', i), (float(x), 0.0, 0.0), 1.0)
                    for i, x in enumerate([5.0, 10.0, 15.0, 20.0]))
    allowances = {}
    for policy in ('risk_budget', 'look_ahead'):
        # A long limit: the first walk in a process compiles, and a deadline would cut it.
        settings = Settings.from_mapping({'method': 'baseline', 'risk_policy': policy,
                                          'planning_time_limit': 30.0})
        risk = MissionRisk()

        def decide(start, energy, visited=frozenset(), rate=(1.0, 0.07)):
            request = PlanRequest('map', start, (0.0, 0.0, 0.0), entries,
                                  np.full(20, energy * settings.energy_per_meter), settings,
                                  visited=visited, rate=rate)
            layout = request.layout()
            allowance, rest = risk.allowance(request, layout)
            problem = with_allowance(layout.problem, allowance)
            plan = keep_rest(plan_first(problem, settings), problem, rest)
            risk.follow(request, layout, plan.result, allowance)
            return allowance, layout.path_keys(plan.result.path)

        first, stops = decide((0.0, 0.0, 0.0), 34.0)
        assert first == pytest.approx(0.09) and stops  # (1 - risk_margin) P_f, a site or more
        if policy == 'look_ahead':
            assert risk.paid_at == stops[0] and risk.ledger.transfer > 0.0
        point = dict((key, p) for key, p, _ in entries)[stops[0]]
        # At the first stop after a cheap leg: the rest fails less than planned.
        allowances[policy] = decide(point, 34.0 - 0.6 * point[0], frozenset([stops[0]]))[0]
        if policy == 'look_ahead':
            # The learned rate rose above what the mission began with: no transfer any more.
            decide(point, 34.0 - 0.6 * point[0], frozenset([stops[0]]), rate=(1.05, 0.06))
            assert risk.ledger.transfer == 0.0 and risk.paid_at is None
    assert allowances['risk_budget'] < allowances['look_ahead'] <= 0.1


def test_the_node_and_the_simulator_make_the_same_mission_decisions():
    # The same robot, sites, energy and planner: the node's path (PlanRequest, MissionRisk,
    # keep_rest) and the simulator's (mission.decide) choose the same plans and allowances.
    from nco2_ros import ShiftedExponentialCost, solve, SolveParams
    from nco2_ros.core.stop import MaxIterations
    from nco2_ros.mission.decide import decide
    from nco2_ros.mission.settings import LearningSettings, MissionSettings

    rng = np.random.default_rng(11)
    points = [(float(x), float(y), 0.0) for x, y in rng.random((9, 2)) * 10.0]
    goal, sites = points[-1], points[1:-1]
    rewards = rng.random(len(sites)) + 0.5
    keys = [('s', i) for i in range(len(sites))]
    settings = Settings.from_mapping({'method': 'baseline', 'kappa': 0.5, 'p_f': 0.1,
                                      'learn_energy_model': False, 'seed': 3})
    params = SolveParams(method='baseline', num_rollouts=20)
    simulated = MissionSettings(params=params, stop=MaxIterations(1),
                                learning=LearningSettings(learn_energy_model=False))
    full = Problem.from_coordinates(np.array(points)[:, :2], [0.0, *rewards, 0.0], 0,
                                    len(points) - 1, 30.0, 0.1, ShiftedExponentialCost(0.5))
    risk, ledger = MissionRisk(), RiskLedger()
    here, visited, plan, energy = 0, [0], [], np.linspace(28.0, 32.0, 9)
    for _ in range(2):
        request = PlanRequest('map', points[here], goal,
                              tuple((keys[v - 1], points[v], float(rewards[v - 1]))
                                    for v in range(1, len(sites) + 1) if v not in visited),
                              energy, settings, visited=frozenset(keys[v - 1]
                                                                  for v in visited[1:]))
        layout = request.layout()
        allowance, rest = risk.allowance(request, layout)
        bounded = with_allowance(layout.problem, allowance)
        result = solve(bounded, params, MaxIterations(1), seed=here)
        node_plan = keep_rest(Plan(result, 'first', 'baseline', ''), bounded, rest).result
        risk.follow(request, layout, node_plan, allowance)
        node_stops = [keys.index(key) + 1 for key in layout.path_keys(node_plan.path)]

        plan, failure = decide(full, simulated, here=here, visited=visited, plan=plan,
                               budget=energy, ledger=ledger, seed=here,
                               cost_model=full.cost_model, visit=0.0)
        assert plan[1:-1] == node_stops and plan[-1] == full.goal
        assert failure == pytest.approx(node_plan.failure, rel=1e-9)
        assert ledger.slack == pytest.approx(risk.ledger.slack, rel=1e-9, abs=1e-15)
        # Drive to the first stop at the mean cost: both see the same energy left.
        here, plan = plan[1], plan[1:]
        visited = [*visited, here]
        energy = energy - full.distances[visited[-2], here]
    assert risk.ledger.running and ledger.running


def test_risk_policy_values_name_the_simulators_policies():
    from nco2_ros.mission.settings import LEDGER_POLICIES, parse_policy
    from nco2_ros.ros.params import LEDGER_RISK_POLICIES

    for value, policy in (('risk_budget', 'risk-budget'), ('look_ahead', 'look-ahead'),
                          ('closed_loop', 'closed-loop'), ('replan', 'replan')):
        assert Settings.from_mapping({'risk_policy': value}).risk_policy == value
        assert parse_policy(value) == (policy, 1)  # nco2-mission --policy takes either spelling
        assert (value in LEDGER_RISK_POLICIES) == (policy in LEDGER_POLICIES)
    assert validate('risk_policy', 'closed_loop') is None
    assert 'closed_loop' in descriptor('risk_policy').additional_constraints
    # The earlier names still work, as what they always meant.
    assert Settings.from_mapping({'risk_policy': 'mission'}).risk_policy == 'risk_budget'
    assert Settings.from_mapping({'risk_policy': 'per_plan'}).risk_policy == 'replan'
    assert Settings.defaults().risk_policy == 'closed_loop'
    for nonsense in ('sometimes', 'closed-loop', 'closed', '', 1):  # the simulator's spelling too
        assert validate('risk_policy', nonsense) is not None
        with pytest.raises(ValueError, match='risk_policy'):
            Settings.from_mapping({'risk_policy': nonsense})


def closed_loop_scene(energy_scale=0.7):
    """Return sites, a goal and energy where planning under replanning picks other sites."""
    rng = np.random.default_rng(11)
    points = [(float(x), float(y), 0.0) for x, y in rng.random((9, 2)) * 10.0]
    rewards = rng.random(len(points) - 2) + 0.5
    keys = [('s', i) for i in range(len(points) - 2)]
    return points, rewards, keys, np.linspace(28.0, 32.0, 9) * energy_scale


def closed_loop_job(points, rewards, keys, here, visited, energy, settings, seq=0):
    """Return a node's job from ``here`` with the sites of ``visited`` (vertex numbers) reached."""
    from nco2_ros.ros.job import Job

    request = PlanRequest('map', points[here], points[-1],
                          tuple((keys[v - 1], points[v], float(rewards[v - 1]))
                                for v in range(1, len(points) - 1) if v not in visited),
                          energy, settings,
                          visited=frozenset(keys[v - 1] for v in visited if v != 0))
    return Job(seq, [('test', 0.0)], {}, request=request)


# A long limit: the first walk in a process compiles, and a deadline would cut it.
CLOSED_LOOP = {'method': 'baseline', 'num_rollouts': 20, 'risk_policy': 'closed_loop',
               'learn_energy_model': False, 'seed': 3, 'planning_time_limit': 30.0}


@pytest.mark.parametrize('energy_scale', [0.7, 1.0])  # 1.0: the new plans keep the rest
def test_the_node_and_the_simulator_make_the_same_closed_loop_decisions(energy_scale):
    # The node's decision (Replanner.first on its own graph, MissionRisk) and the simulator's
    # (mission.decide, closed-loop) on the same sites, energy, ledger and seed.
    from nco2_ros import ShiftedExponentialCost, SolveParams
    from nco2_ros.core.stop import MaxIterations
    from nco2_ros.mission.decide import decide
    from nco2_ros.mission.settings import LearningSettings, MissionSettings
    from nco2_ros.ros.replan import Replanner

    points, rewards, keys, energy = closed_loop_scene(energy_scale)
    settings = Settings.from_mapping(CLOSED_LOOP)
    simulated = MissionSettings(params=SolveParams(method='baseline', num_rollouts=20),
                                stop=MaxIterations(1),
                                learning=LearningSettings(learn_energy_model=False))
    full = Problem.from_coordinates(np.array(points)[:, :2], [0.0, *rewards, 0.0], 0,
                                    len(points) - 1, 30.0, 0.1, ShiftedExponentialCost(0.5))
    replanner, ledger = Replanner(), RiskLedger()
    here, visited, plan = 0, [0], []
    for seq in range(3):
        job = closed_loop_job(points, rewards, keys, here, visited, energy, settings, seq)
        _, first = replanner.first(job, replanner.prepare(job))
        replanner.follow(job, first)
        node_stops = [keys.index(key) + 1 for key in job.layout.path_keys(first.result.path)]

        plan, failure = decide(full, simulated, here=here, visited=visited, plan=plan,
                               budget=energy, ledger=ledger, seed=settings.seed,
                               cost_model=full.cost_model, visit=0.0, closed_loop=True)
        assert plan[1:-1] == node_stops and plan[-1] == full.goal
        assert first.result.failure_method == 'closed_loop' and job.closed_loop
        assert failure == pytest.approx(first.result.failure, rel=1e-9)
        assert job.allowance == pytest.approx(ledger.account.allowance, rel=1e-9)
        assert ledger.slack == pytest.approx(replanner.risk.ledger.slack, rel=1e-9, abs=1e-15)
        # Drive to the first stop at the mean cost: both see the same energy left.
        here, plan = plan[1], plan[1:]
        visited = [*visited, here]
        energy = energy - full.distances[visited[-2], here]
    assert replanner.risk.ledger.running and ledger.running


def test_closed_loop_allowances_follow_the_ledger_from_closed_loop_failures():
    from nco2_ros.mission.closed_loop import closed_loop
    from nco2_ros.ros.replan import Replanner

    points, rewards, keys, energy = closed_loop_scene()
    settings = Settings.from_mapping(CLOSED_LOOP)
    replanner = Replanner()
    job = closed_loop_job(points, rewards, keys, 0, [0], energy, settings)
    searched, first = replanner.first(job, replanner.prepare(job))
    replanner.follow(job, first)
    result, problem = first.result, job.layout.problem
    assert job.allowance == pytest.approx(0.09)  # a new mission: (1 - risk_margin) P_f
    assert searched.p_f == pytest.approx(job.allowance)
    # What the ledger keeps is the failure under replanning, below the open loop's.
    open_loop = exact_failure(problem.cost_model, problem.path_distances(result.path),
                              problem.budget)
    assert result.failure_method == 'closed_loop' and result.failure < open_loop - 0.01
    assert result.failure <= job.allowance

    # At the first stop, after a leg at the mean cost: slack + the rest's failure under
    # replanning, measured from the robot on the followed plan's graph with the seed's draws.
    stop = keys.index(job.layout.path_keys(result.path)[0]) + 1
    energy = energy - math.dist(points[0][:2], points[stop][:2])
    later = closed_loop_job(points, rewards, keys, stop, [0, stop], energy, settings, 1)
    replanner.first(later, replanner.prepare(later))
    account = replanner.risk.ledger.account
    assert account.continued and account.slack == pytest.approx(job.allowance - result.failure)
    rest = [stop, *(keys.index(key) + 1 for key in job.layout.path_keys(result.path)[1:]),
            len(points) - 1]
    rest_problem = Problem.from_coordinates(np.array([points[v] for v in rest])[:, :2],
                                            [0.0, *rewards[np.array(rest[1:-1]) - 1], 0.0],
                                            0, len(rest) - 1, energy, 0.1,
                                            settings.cost_model)
    rest_failure = closed_loop(rest_problem, range(len(rest)), 0.1,
                               np.random.default_rng(settings.seed)).failure(drop_now=True)
    assert account.rest_failure == pytest.approx(rest_failure, abs=1e-12)
    assert later.allowance == pytest.approx(min(max(account.slack + rest_failure, 0.0), 0.1))


def test_closed_loop_certifies_the_refined_plan_and_warns_when_out_of_time():
    from nco2_ros.ros.replan import Replanner

    points, rewards, keys, energy = closed_loop_scene()
    settings = Settings.from_mapping({**CLOSED_LOOP, 'active_search_iterations': 3})
    replanner = Replanner()
    job = closed_loop_job(points, rewards, keys, 0, [0], energy, settings)
    searched, first = replanner.first(job, replanner.prepare(job))
    refined = replanner.refine(job, searched, first, threading.Event())
    assert refined.result.failure_method == 'closed_loop'
    assert refined.result.failure <= job.allowance and refined.result.meets_pf
    # A certificate that cannot fit the first plan's time: a warning, and the plan the
    # allowance itself gives open loop, refined open loop too.
    warnings = []
    replanner = Replanner(warnings.append)
    replanner.certify_rate = 1e3  # seconds per squared stop
    job = closed_loop_job(points, rewards, keys, 0, [0], energy, settings)
    searched, first = replanner.first(job, replanner.prepare(job))
    assert warnings and 'closed_loop' in warnings[0] and job.issues == warnings
    assert not job.closed_loop and searched.p_f == pytest.approx(job.allowance)
    assert first.result.failure_method == 'exact' and first.result.failure <= job.allowance
    assert first.result.path == plan_first(searched, settings).result.path
    refined = replanner.refine(job, searched, first, threading.Event())
    assert refined.result.failure_method == 'exact' and refined.result.meets_pf
    # The ledger measures that plan's rest open loop, as the plan was measured.
    replanner.follow(job, first)
    later = closed_loop_job(points, rewards, keys, 0, [0], energy - 0.5, settings, 1)
    replanner.first(later, replanner.prepare(later))
    problem, path = later.layout.problem, first.result.path
    assert replanner.risk.rest_loop is None
    assert replanner.risk.ledger.account.rest_failure == pytest.approx(exact_failure(
        problem.cost_model, problem.path_distances(path), problem.budget), rel=1e-9)


def test_closed_loop_measures_the_rest_with_costlier_costs_once_the_rate_is_doubted():
    # As the simulator (mission.decide, Decision.doubted): the node's rest of a certified plan
    # is measured under replanning with every cost DOUBT_SDS learned sds above the mean once
    # the learned rate has risen past the trust rule, and so is the new plan's certificate.
    import copy

    from nco2_ros.ros.replan import Replanner

    points, rewards, keys, energy = closed_loop_scene()
    settings = Settings.from_mapping(CLOSED_LOOP)
    replanner = Replanner()
    job = closed_loop_job(points, rewards, keys, 0, [0], energy, settings)
    job.request = dataclasses.replace(job.request, rate=(1.0, 0.07))
    _, first = replanner.first(job, replanner.prepare(job))
    replanner.follow(job, first)
    stop = keys.index(job.layout.path_keys(first.result.path)[0]) + 1
    left = energy - math.dist(points[0][:2], points[stop][:2])
    measured = {}
    for name, rate in (('trusted', (1.0, 0.07)), ('doubted', (1.3, 0.1))):
        later = closed_loop_job(points, rewards, keys, stop, [0, stop], left, settings, 1)
        later.request = dataclasses.replace(later.request, rate=rate)
        copied = copy.deepcopy(replanner)
        _, plan = copied.first(later, copied.prepare(later))
        measured[name] = (copied.risk.ledger.account.rest_failure, plan.result)
    # The rule acting on costlier costs drops sites sooner: another measure of the same rest.
    assert measured['doubted'][0] != pytest.approx(measured['trusted'][0], abs=1e-6)
    doubted, trusted = measured['doubted'][1], measured['trusted'][1]
    assert doubted.failure_method == 'closed_loop' and doubted.meets_pf
    assert doubted.reward <= trusted.reward + 1e-9
    if doubted.path == trusted.path:  # the same plan fails more at costlier costs
        assert doubted.failure > trusted.failure + 0.01


def test_a_kept_rest_fails_with_its_table_only_on_the_graph_its_plan_was_made_on():
    # The rest's table is made on the followed plan's graph (a changed problem is no news
    # about the energy); a depot moved makes the kept rest drive elsewhere, so its failure
    # if kept is the one on the graph as it is now.
    import copy

    from nco2_ros.ros.replan import Replanner

    points, rewards, keys, energy = closed_loop_scene(1.0)
    settings = Settings.from_mapping(CLOSED_LOOP)
    replanner = Replanner()
    job = closed_loop_job(points, rewards, keys, 0, [0], energy, settings)
    _, first = replanner.first(job, replanner.prepare(job))
    replanner.follow(job, first)
    x, y, z = points[-1]
    for goal, same in ((points[-1], True), ((x + 3.0, y, z), False)):
        later = closed_loop_job([*points[:-1], goal], rewards, keys, 0, [0], energy, settings, 1)
        copied = copy.deepcopy(replanner)
        problem = copied.prepare(later)
        _, rest = copied.risk.allowance(later.request, later.layout)
        assert copied.risk.rest_loop is not None
        assert (copied.risk.kept_rest_loop(problem, rest) is copied.risk.rest_loop) == same
