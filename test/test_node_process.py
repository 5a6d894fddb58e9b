"""
The installed ``planner`` executable as a subprocess, namespaced, with parameter files.

A bag is replayed into it (the latched sites published before it starts), its
outputs are recorded to an mcap bag, read back and checked.
"""

import time

import pytest
from ros_helpers import (answers, DATA, make_bags, PLANNER, REPO, replay_lockstep,
                         RESEND, start_planner_process, started, stop_process, Tracker, WAIT)
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from std_srvs.srv import Trigger

from nco2_ros.ros.tools.bags import read_bag, Replayer, wait_until
from nco2_ros.ros.params import PARAMETERS

NAMESPACE = '/robot1'

pytestmark = pytest.mark.skipif(not PLANNER.exists(), reason=f'{PLANNER} is not installed')


def test_executable_replays_a_bag_and_records_valid_plans(graph, tmp_path):
    built = make_bags()
    overlay = tmp_path / 'overlay.yaml'
    # Proves the `/**/nco2_planner` key reaches a namespaced node: p_f differs from the default.
    overlay.write_text('/**/nco2_planner:\n  ros__parameters:\n    p_f: 0.08\n')
    parameters = {**built.PARAMETERS['replan'], 'p_f': 0.08}
    items = list(zip(read_bag(DATA / 'replan'),
                     [expect for _, expect in built.build_replan().items]))
    recorder = graph.recorder(NAMESPACE)
    replayer = Replayer(graph.tester, [item for item, _ in items], NAMESPACE)
    tracker = Tracker(parameters)
    sites, _ = items[0]
    assert sites.topic == '/sample_sites'
    tracker.sent(sites)
    replayer.publish(sites)  # latched: the node must get it although it starts later

    process = start_planner_process(
        ['--params-file', str(REPO / 'config' / 'planner.yaml'), '--params-file', str(overlay),
         '-r', f'__ns:={NAMESPACE}', '-p', 'energy_per_meter:=2.0', '-p', 'arrival_radius:=1.0',
         '-p', 'planning_time_limit:=0.3', '-p', 'method:=baseline',
         # The plans are checked against the configured cost model: nothing learned.
         '-p', 'learn_energy_model:=false'],
        graph.env, tmp_path / 'planner.log')
    try:
        failed = started(process, lambda: replayer.matched() and recorder.matched(),
                         tmp_path / 'planner.log')
        assert not failed, failed
        # Matched here does not yet mean matched at the planner's end, where a volatile
        # status published too early is lost: cross-process discovery can take 2-3 s.
        time.sleep(3.0)
        replay = replay_lockstep(replayer, recorder, items[1:], tracker, refines=True)
        replay.assert_expected()
        assert all(status['p_f'] == '0.08' for status in answers(recorder))
        firsts = [s for _, s in replay.plans if s['stage'] == 'first']
        updates = [i for i, _ in items if i.topic in ('/budget_samples', '/remaining_energy')]
        assert len(firsts) == len(updates) + 1  # and the changed site set
        assert int(firsts[0]['sites_known']) == 30  # the latched sites arrived
        # risk_policy closed_loop (the config's): the first plan within (1 - risk_margin) P_f,
        # later ones within the mission's allowance (checked by the tracker).
        first = (1.0 - PARAMETERS['risk_margin'].default) * 0.08
        assert replay.failures[0] <= first and tracker.allowances[0] == pytest.approx(first)

        client = graph.tester.create_client(Trigger, f'{NAMESPACE}/nco2_planner/replan')
        response = graph.call(client, Trigger.Request(), resend=RESEND)  # replanning twice: fine
        assert response.success
        assert wait_until(lambda: answers(recorder)[-1]['trigger'] == 'replan_service', WAIT)
    finally:
        code = stop_process(process)
    log = (tmp_path / 'planner.log').read_text()
    assert code == 0 and 'Traceback' not in log, log

    recorded = recorder.write(tmp_path / 'outputs')
    messages = read_bag(recorded)
    paths = [m.message for m in messages if m.topic == '/planned_path']
    assert paths[:len(replay.plans)] == [path for path, _ in replay.plans]
    assert {m.topic for m in messages} == {'/planned_path', '/plan_status', '/planned_sites',
                                           '/planned_waypoints'}
    assert (recorded / 'metadata.yaml').read_text().count('storage_identifier: mcap') == 1


def test_bad_parameter_at_start_exits_with_a_message(graph, tmp_path):
    process = start_planner_process(['-p', 'p_f:=1.5'], graph.env, tmp_path / 'planner.log')
    process.wait(timeout=WAIT)
    log = (tmp_path / 'planner.log').read_text()
    assert process.returncode == 2 and 'bad parameter' in log and 'p_f' in log, log
    assert 'Traceback' not in log


def test_no_lifecycle_request_stops_the_process(graph, tmp_path):
    process = start_planner_process(['-p', 'autostart:=false', '-r', '__ns:=/abuse'], graph.env,
                                    tmp_path / 'planner.log')
    tester = graph.tester
    change = tester.create_client(ChangeState, '/abuse/nco2_planner/change_state')
    get_state = tester.create_client(GetState, '/abuse/nco2_planner/get_state')

    def transition(transition_id=0, label=''):
        request = ChangeState.Request(transition=Transition(id=transition_id, label=label))
        return graph.call(change, request).success

    try:
        # Each client's first answer is awaited with requests that change nothing.
        state = graph.call(get_state, GetState.Request(), resend=RESEND).current_state
        assert state.id == State.PRIMARY_STATE_UNCONFIGURED
        request = ChangeState.Request(transition=Transition(id=99))
        assert not graph.call(change, request, resend=RESEND).success
        # Not valid while unconfigured: an unknown id, create, activate, cleanup, by label too.
        for transition_id in (99, Transition.TRANSITION_CREATE, Transition.TRANSITION_ACTIVATE,
                              Transition.TRANSITION_CLEANUP):
            assert not transition(transition_id)
        assert not transition(label='activate')
        assert transition(Transition.TRANSITION_CONFIGURE)
        assert not transition(Transition.TRANSITION_CONFIGURE)
        assert transition(Transition.TRANSITION_ACTIVATE)
        for transition_id in (Transition.TRANSITION_ACTIVATE, Transition.TRANSITION_CONFIGURE,
                              Transition.TRANSITION_CLEANUP, 0, 99,
                              Transition.TRANSITION_UNCONFIGURED_SHUTDOWN):
            assert not transition(transition_id)
        # A burst of requests whose client leaves before the answers.
        burst = tester.create_client(ChangeState, '/abuse/nco2_planner/change_state')
        assert burst.wait_for_service(timeout_sec=WAIT)
        for _ in range(50):
            burst.call_async(ChangeState.Request(transition=Transition(id=99)))
        tester.destroy_client(burst)
        time.sleep(1.0)
        state = graph.call(get_state, GetState.Request()).current_state
        assert state.id == State.PRIMARY_STATE_ACTIVE and process.poll() is None
    finally:
        code = stop_process(process)
    log = (tmp_path / 'planner.log').read_text()
    assert code == 0 and 'Traceback' not in log, log
    assert 'lifecycle transition refused (id 99' in log


@pytest.mark.parametrize('override', [
    'qos_overrides./sample_sites.subscription.reliability:=garbage',
    'qos_overrides./map.subscription.depth:=-5'])
def test_bad_qos_override_at_start_exits_with_a_message(graph, tmp_path, override):
    process = start_planner_process(['-p', override], graph.env, tmp_path / 'planner.log')
    process.wait(timeout=WAIT)
    log = (tmp_path / 'planner.log').read_text()
    assert process.returncode == 2 and 'cannot subscribe to' in log, log
    assert 'Traceback' not in log


def test_one_process_plans_a_fleet_and_refuses_bad_robot_names(graph, tmp_path):
    process = start_planner_process(['-p', 'robots:=[north, south]'], graph.env,
                                    tmp_path / 'fleet.log')
    try:
        expected = {('nco2_planner', '/north'), ('nco2_planner', '/south')}
        failed = started(process, lambda: expected <= set(
            graph.tester.get_node_names_and_namespaces()), tmp_path / 'fleet.log')
        assert not failed, failed
        # Configured (subscribed, publishing) before the interrupt: ready, not starting.
        assert wait_until(lambda: graph.tester.count_subscribers('/sample_sites') == 2
                          and graph.tester.count_subscribers('/north/robot_pose') == 1
                          and graph.tester.count_publishers('/south/planned_path') == 1, WAIT)
    finally:
        code = stop_process(process)
    log = (tmp_path / 'fleet.log').read_text()
    assert code == 0 and 'Traceback' not in log, log
    bad = start_planner_process(['-p', 'robots:=[a, a]'], graph.env, tmp_path / 'bad.log')
    bad.wait(timeout=WAIT)
    log = (tmp_path / 'bad.log').read_text()
    assert bad.returncode == 2 and 'distinct names' in log and 'Traceback' not in log, log
