"""The planner node in-process (real rclpy and DDS): bags replayed, outputs checked."""

import json
import time

from geometry_msgs.msg import PoseStamped
import numpy as np
import pytest
from std_msgs.msg import Float64MultiArray
import torch
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from ros_helpers import (answers, DATA, make_bags, published_plans, replay_lockstep,
                         statuses, Tracker, WAIT)
from std_srvs.srv import Trigger

from nco2_ros.core.costs import MixtureCost, ShiftedExponentialCost
from nco2_ros.energy.fusion import EnergyFilter, normal_quantiles
from nco2_ros.heatmap.network import HeatmapModel, ModelConfig, save_model
from nco2_ros.ros.tools.bags import read_bag, Replayer, wait_until
from nco2_ros.ros.params import PARAMETERS as NODE_PARAMETERS

# The interface is checked against the configured cost model (learning: test_energy.py and
# test_node_lifecycle.py).
FIRST_ONLY = {'active_search_iterations': 0, 'learn_energy_model': False}


def bag_items(name):
    """Return the committed bag's messages with the builder's expected answers."""
    built = make_bags().BUILDERS[name]()
    messages = read_bag(DATA / name)
    assert len(messages) == len(built.items)
    return list(zip(messages, [expect for _, expect in built.items]))


def start(graph, name, overrides):
    items = bag_items(name)
    recorder = graph.recorder()
    replayer = Replayer(graph.tester, [item for item, _ in items])
    planner = graph.planner(overrides)
    assert wait_until(lambda: replayer.matched() and recorder.matched(), WAIT)
    time.sleep(0.5)  # matched here does not yet mean matched at the planner's end
    return items, recorder, replayer, planner


def test_replan_bag_gives_one_valid_path_per_budget_update(graph):
    # replan: every plan on its own meets P_f (the mission's allowance is tested below).
    parameters = {**make_bags().PARAMETERS['replan'], **FIRST_ONLY, 'risk_policy': 'replan'}
    items, recorder, replayer, _ = start(graph, 'replan', parameters)
    replay = replay_lockstep(replayer, recorder, items, Tracker(parameters))
    replay.assert_expected()
    updates = [i for i, _ in items if i.topic in ('/budget_samples', '/remaining_energy')]
    # One plan per energy update, and one for the changed site set.
    assert len(replay.plans) == len(updates) + 1 == 9
    assert [s['trigger'] for _, s in replay.plans].count('sample_sites') == 1
    assert all(status['stage'] == 'first' for _, status in replay.plans)
    assert max(replay.failures) <= parameters['p_f']
    # The robot drove over sites 3, 11 and 20; site 7 was deleted: none may be planned after.
    last_sites = {f'{ns}/{id_}' for ns, id_ in json.loads(replay.plans[-1][1]['plan_sites'])}
    assert not {'field/3', 'field/11', 'field/20', 'field/7'} & last_sites
    assert replay.plans[-1][1]['sites_visited'] == '3'
    assert any(int(status['sites_planned']) > 0 for _, status in replay.plans)


@pytest.mark.parametrize('policy', ['risk_budget', 'look_ahead'])
def test_mission_risk_policy_carries_the_allowance_across_replans(graph, policy):
    parameters = {**make_bags().PARAMETERS['replan'], **FIRST_ONLY, 'risk_policy': policy}
    items, recorder, replayer, _ = start(graph, 'replan', parameters)
    tracker = Tracker(parameters)
    replay = replay_lockstep(replayer, recorder, items, tracker)
    replay.assert_expected()
    statuses_ = [status for _, status in replay.plans]
    assert all(status['risk_policy'] == policy for status in statuses_)
    # The first plan of the mission gets (1 - risk_margin) P_f; later ones the rest of the
    # plan followed (given the newer, lower energy) plus what earlier plans left unused.
    first = (1.0 - NODE_PARAMETERS['risk_margin'].default) * parameters['p_f']
    assert float(statuses_[0]['risk_allowance']) == pytest.approx(first)
    assert any(float(s['risk_allowance']) != pytest.approx(first) for s in statuses_[1:])
    for before, after in zip(statuses_, statuses_[1:]):
        assert float(after['risk_allowance']) >= float(before['risk_unused']) - 1e-6
    assert all(f <= a * (1 + 1e-5) for f, a in zip(replay.failures, tracker.allowances))


def test_closed_loop_keeps_the_certified_failures_in_the_mission_allowance(graph):
    parameters = {**make_bags().PARAMETERS['replan'], **FIRST_ONLY, 'risk_policy': 'closed_loop'}
    items, recorder, replayer, _ = start(graph, 'replan', parameters)
    replay = replay_lockstep(replayer, recorder, items, Tracker(parameters))
    replay.assert_expected()
    statuses_ = [status for _, status in replay.plans]
    assert all(status['risk_policy'] == 'closed_loop' for status in statuses_)
    assert statuses_[0]['failure_method'] == 'closed_loop'
    first = (1.0 - NODE_PARAMETERS['risk_margin'].default) * parameters['p_f']
    assert float(statuses_[0]['risk_allowance']) == pytest.approx(first)
    # The ledger's step (docs/node.md) from what it keeps: the failure under replanning.
    for before, after in zip(statuses_, statuses_[1:]):
        assert after['risk_mission'] == 'continued'
        spent = float(before['risk_allowance']) - float(before['failure_probability'])
        debt = min(float(before['risk_uncapped']), 0.0)
        # Each number is published to 6 significant digits.
        assert float(after['risk_slack']) == pytest.approx(spent + debt, abs=2e-7)
    messages = [r.message.status[0].message for r in recorder.received('/plan_status')]
    assert any('under replanning <= allowance' in message for message in messages)


def test_bad_input_is_answered_with_reasons_and_never_an_unsafe_plan(graph):
    # replan: the bag's energies are test values, not a mission that spends them.
    parameters = {**make_bags().PARAMETERS['bad_input'], **FIRST_ONLY, 'risk_policy': 'replan'}
    items, recorder, replayer, _ = start(graph, 'bad_input', parameters)
    replay = replay_lockstep(replayer, recorder, items, Tracker(parameters))
    replay.assert_expected()
    stages = [s['stage'] for s in answers(recorder)]
    assert stages.count('failed') == 2 and stages.count('refused') == 5
    # Two good updates and two site-set changes were planned, and two updates with too
    # little energy sent the robot home; every published plan is checked by replay_lockstep.
    planned = [(f, s) for f, (_, s) in zip(replay.failures, replay.plans)]
    assert [s['stage'] for _, s in planned].count('first') == 4
    assert max(f for f, s in planned if s['stage'] == 'first') <= parameters['p_f']
    failed = [s for s in answers(recorder) if s['stage'] == 'failed']
    assert all(s['published'] == 'true' and float(s['failure_probability']) > 0.1
               and 'return to depot' in s['reason'] and s['sites_planned'] == '0'
               for s in failed)


def test_burst_of_1khz_updates_coalesces_and_plans_the_newest(graph):
    parameters = {**make_bags().PARAMETERS['burst'], **FIRST_ONLY}
    items, recorder, replayer, planner = start(graph, 'burst', parameters)
    tracker = Tracker(parameters)
    began = time.monotonic()
    first_stamp = items[0][0].stamp_ns
    for item, _ in items:
        tracker.sent(item)
        delay = (item.stamp_ns - first_stamp) * 1e-9 - (time.monotonic() - began)
        if delay > 0:
            time.sleep(delay)
        replayer.publish(item)
    assert len(tracker.energies) == 1000
    newest = f'{tracker.energies[-1].mean():.6g}'
    # The reader keeps the last 10 unread updates; the newest is always planned.
    assert wait_until(lambda: any(s['budget_mean_m'] == newest and s['stage'] == 'first'
                                  for s in statuses(recorder)), WAIT)
    plans = published_plans(recorder)
    assert 1 <= len(plans) < 1000
    assert any(int(status['coalesced']) > 0 for _, status in plans)
    for path, status in plans:
        tracker.check(path, status)
    assert plans[-1][1]['budget_mean_m'] == newest
    # Still serving after the burst.
    response = graph.call(graph.tester.create_client(Trigger, '/nco2_planner/replan'),
                          Trigger.Request())
    assert response.success


def test_parameters_change_at_runtime_and_bad_values_are_refused(graph):
    parameters = {**make_bags().PARAMETERS['replan'], **FIRST_ONLY}
    items, recorder, replayer, planner = start(graph, 'replan', parameters)
    tracker = Tracker(parameters)
    first_update = next(i for i, (item, _) in enumerate(items) if item.topic == '/budget_samples')
    replay_lockstep(replayer, recorder, items[:first_update + 1], tracker)
    before = answers(recorder)[-1]
    assert before['p_f'] == '0.1' and before['stage'] == 'first'

    client = AsyncParameterClient(graph.tester, 'nco2_planner')
    assert client.wait_for_services(timeout_sec=WAIT)

    def set_parameters(**values):
        future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        assert wait_until(future.done, WAIT)
        return future.result().results

    count = len(answers(recorder))
    [result] = set_parameters(p_f=0.02)
    assert result.successful
    assert wait_until(lambda: len(answers(recorder)) > count, WAIT)
    after = answers(recorder)[-1]
    assert (after['trigger'], after['p_f'], after['stage']) == ('parameters', '0.02', 'first')
    tracker.p_f = 0.02
    path, status = published_plans(recorder)[-1]
    assert tracker.check(path, status) <= 0.02

    count = len(answers(recorder))
    refused = {'p_f': 1.0, 'kappa': 1.0, 'method': 'dijkstra', 'num_rollouts': 0,
               'model_path': '/nonexistent/weights.pt', 'energy_per_meter': 0.0}
    for name, value in refused.items():
        [result] = set_parameters(**{name: value})
        assert not result.successful and result.reason, name
    assert planner.get_parameter('p_f').value == 0.02
    assert planner.get_parameter('method').value == 'guided'
    time.sleep(0.5)
    assert len(answers(recorder)) == count  # refused changes trigger nothing

    [result] = set_parameters(max_sites=5)
    assert result.successful
    assert wait_until(lambda: len(answers(recorder)) > count, WAIT)
    assert answers(recorder)[-1]['stage'] == 'refused'
    assert 'more than max_sites' in answers(recorder)[-1]['reason']

    count = len(answers(recorder))
    [result] = set_parameters(max_sites=200)
    assert wait_until(lambda: len(answers(recorder)) > count, WAIT)
    assert answers(recorder)[-1]['stage'] == 'first'


def test_replan_service_replans_the_same_data_to_the_same_path(graph):
    parameters = {**make_bags().PARAMETERS['replan'], **FIRST_ONLY}
    items, recorder, replayer, _ = start(graph, 'replan', parameters)
    client = graph.tester.create_client(Trigger, '/nco2_planner/replan')
    response = graph.call(client, Trigger.Request())
    assert not response.success and 'no budget' in response.message

    first_update = next(i for i, (item, _) in enumerate(items) if item.topic == '/budget_samples')
    replay_lockstep(replayer, recorder, items[:first_update + 1], Tracker(parameters))
    [(path, status)] = published_plans(recorder)

    response = graph.call(client, Trigger.Request())
    assert response.success
    assert wait_until(lambda: len(published_plans(recorder)) == 2, WAIT)
    again, again_status = published_plans(recorder)[-1]
    assert again_status['trigger'] == 'replan_service'
    assert again_status['plan_sites'] == status['plan_sites']
    assert [p.pose for p in again.poses] == [p.pose for p in path.poses]


def test_nco2_plans_first_and_refined_with_a_model_file(graph, tmp_path):
    torch.manual_seed(0)
    weights = save_model(HeatmapModel(ModelConfig()), tmp_path / 'untrained.pt')
    parameters = {**make_bags().PARAMETERS['replan'], 'method': 'nco2',
                  'model_path': str(weights), 'active_search_iterations': 3,
                  'planning_time_limit': 5.0}
    items, recorder, replayer, _ = start(graph, 'replan', parameters)
    first_update = next(i for i, (item, _) in enumerate(items) if item.topic == '/budget_samples')
    replay = replay_lockstep(replayer, recorder, items[:first_update + 1], Tracker(parameters),
                             refines=True)
    replay.assert_expected()
    first, refined = [s for s in statuses(recorder) if s['stage'] in ('first', 'refined')]
    assert (first['method'], refined['method']) == ('nco2', 'nco2')
    assert first['fallback'] == refined['fallback'] == ''


def test_a_burst_of_replan_calls_is_answered_call_by_call(graph):
    from rclpy.qos import QoSProfile

    graph.planner({'active_search_iterations': 0})
    # A client's responses queue on its side: it needs a history as deep as its burst.
    client = graph.tester.create_client(Trigger, '/nco2_planner/replan',
                                        qos_profile=QoSProfile(depth=1000))
    assert client.wait_for_service(timeout_sec=WAIT)
    futures = [client.call_async(Trigger.Request()) for _ in range(200)]
    assert wait_until(lambda: all(f.done() for f in futures), WAIT)
    assert all(not f.result().success and 'no budget' in f.result().message for f in futures)


def test_input_problems_are_counted_and_capped_in_the_next_status(graph):
    planner = graph.planner({'active_search_iterations': 0})
    for _ in range(3000):
        planner._input_problem('sample_sites: a marker has a non-finite position',
                               shapes_plans=True)
    for k in range(20):
        planner._input_problem(f'sample_sites: problem {k}', shapes_plans=True)
    with planner._wake:
        job = planner._take_job()
    reason = '; '.join(job.issues)
    assert 'non-finite position (x3000)' in reason and '13 more input problems' in reason
    assert len(reason) < 1000


def test_fuse_energy_weighs_readings_with_the_distance_driven(graph):
    # The subscriptions' callbacks, called with real messages; planning on them is not
    # what is tested here (no sites), only the energy the planner keeps.
    # The configured model predicts the legs (learning: the learned predictive, below).
    planner = graph.planner({'fuse_energy': True, 'energy_per_meter': 2.0, 'kappa': 0.5,
                             'learn_energy_model': False})

    def pose(x, y):
        message = PoseStamped()
        message.header.frame_id = 'map'
        message.pose.position.x, message.pose.position.y = x, y
        message.pose.orientation.w = 1.0
        planner._on_robot_pose(message)

    def reading(energy):
        return Float64MultiArray(data=(energy * (1.0 + 0.05 * normal_quantiles(20))).tolist())

    expected = EnergyFilter(ShiftedExponentialCost(0.5))  # in meters: energy / 2 Wh/m
    pose(0.0, 0.0)
    planner._on_budget_samples(reading(100.0))
    np.testing.assert_allclose(planner._data.energy, reading(100.0).data)
    pose(3.0, 4.0)
    pose(6.0, 8.0)  # 10 m driven: 10 m of expected cost, 20 Wh
    planner._on_budget_samples(reading(84.0))
    expected.update(np.array(reading(100.0).data) / 2.0)
    fused = expected.update(np.array(reading(84.0).data) / 2.0, [10.0]) * 2.0
    np.testing.assert_allclose(planner._data.energy, fused)
    assert planner._data.energy.std() < np.std(reading(84.0).data)  # two readings, narrower

    assert planner.set_parameters([Parameter('learn_energy_model', value=True)])[0].successful
    planner._on_budget_samples(reading(80.0))
    assert isinstance(planner._energy_input.filter.cost_model, MixtureCost)  # the predictive's
    assert planner.set_parameters([Parameter('fuse_energy', value=False)])[0].successful
    planner._on_budget_samples(reading(70.0))
    np.testing.assert_allclose(planner._data.energy, reading(70.0).data)  # the reading alone
