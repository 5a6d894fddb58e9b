"""
The node as a Nav2 stack meets it.

Lifecycle services, battery_status, depot_pose, stale and frameless inputs, QoS
overrides, retried triggers, error codes.
"""

import json
import time

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from lifecycle_msgs.msg import State, Transition, TransitionEvent
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_helpers import answers, published_plans, statuses, WAIT
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from nco2_ros.core.costs import ShiftedExponentialCost
from nco2_ros.ros.tools.bags import wait_until
from nco2_ros.ros.qos import BUDGET_QOS, DEPOT_QOS, POSE_QOS, SERVICE_QOS, SITES_QOS

# The interface is checked against the configured cost model (learning: its own tests).
FIRST_ONLY = {'active_search_iterations': 0, 'method': 'baseline', 'learn_energy_model': False}
SITES = [(3.0, 0.0), (3.0, 3.0), (0.0, 3.0)]
QUIET = 1.0  # seconds in which nothing may be answered


class Inputs:
    """Publishers of the planner's inputs (in ``namespace``), matched before use."""

    def __init__(self, graph, namespace='', sites_qos=SITES_QOS):
        node = graph.tester
        self.sites = node.create_publisher(MarkerArray, f'{namespace}/sample_sites', sites_qos)
        self.pose = node.create_publisher(PoseStamped, f'{namespace}/robot_pose', POSE_QOS)
        self.depot = node.create_publisher(PoseStamped, f'{namespace}/depot_pose', DEPOT_QOS)
        self.budget = node.create_publisher(Float64MultiArray, f'{namespace}/budget_samples',
                                            BUDGET_QOS)
        self.battery = node.create_publisher(BatteryState, f'{namespace}/battery_status',
                                             BUDGET_QOS)
        self.clock = node.get_clock()

    def matched(self, *publishers):
        return all(p.get_subscription_count() > 0 for p in publishers)

    def wait(self, *publishers):
        assert wait_until(lambda: self.matched(*publishers), WAIT)
        time.sleep(0.3)  # matched here does not yet mean matched at the planner's end

    def send_sites(self, points=SITES, frame='map'):
        markers = []
        for i, (x, y) in enumerate(points):
            marker = Marker(ns='site', id=i, text='1.0')
            marker.header.frame_id = frame
            marker.pose.position.x, marker.pose.position.y = x, y
            markers.append(marker)
        self.sites.publish(MarkerArray(markers=markers))

    def stamped(self, x, y, frame='map', age=0.0):
        message = PoseStamped()
        message.header.frame_id = frame
        now = self.clock.now().nanoseconds - int(age * 1e9)
        message.header.stamp = Time(sec=now // 10**9, nanosec=now % 10**9)
        message.pose.position.x, message.pose.position.y = x, y
        message.pose.orientation.w = 1.0
        return message

    def send_pose(self, x=0.0, y=0.0, **kwargs):
        for _ in range(3):  # best effort, as a pose stream is
            self.pose.publish(self.stamped(x, y, **kwargs))
            time.sleep(0.05)

    def send_budget(self, *values):
        self.budget.publish(Float64MultiArray(data=[float(v) for v in values]))


def start(graph, namespace, parameters, *topics):
    """Start a planner in ``namespace``; return its recorder and inputs matched on ``topics``."""
    graph.planner(parameters, namespace=namespace)
    recorder = graph.recorder(namespace)
    inputs = Inputs(graph, namespace)
    inputs.wait(*(getattr(inputs, topic) for topic in topics))
    return recorder, inputs


def next_answer(recorder, count, stage=None):
    """Wait for the answer after the first ``count``; return it."""
    assert wait_until(lambda: len(answers(recorder)) > count, WAIT), answers(recorder)[count:]
    answer = answers(recorder)[count]
    if stage is not None:
        assert answer['stage'] == stage, answer
    return answer


def silent(recorder, count):
    time.sleep(QUIET)
    return len(statuses(recorder)) == count


def test_lifecycle_transitions_through_the_services(graph):
    # A namespace of its own: a planner process of an earlier test may still be leaving.
    ns = '/lifecycle'
    planner = graph.planner({**FIRST_ONLY, 'autostart': False}, namespace=ns)
    tester = graph.tester
    get_state = tester.create_client(GetState, f'{ns}/nco2_planner/get_state')
    change_state = tester.create_client(ChangeState, f'{ns}/nco2_planner/change_state')

    def state():
        return graph.call(get_state, GetState.Request()).current_state.id

    def transition(transition_id):
        request = ChangeState.Request(transition=Transition(id=transition_id))
        assert graph.call(change_state, request).success

    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    services = [name for name, _ in planner.get_service_names_and_types_by_node(
        'nco2_planner', ns)]
    assert f'{ns}/nco2_planner/get_state' in services
    assert f'{ns}/nco2_planner/replan' not in services

    transition(Transition.TRANSITION_CONFIGURE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    recorder = graph.recorder(ns)
    inputs = Inputs(graph, ns)
    inputs.wait(inputs.sites, inputs.pose, inputs.budget)
    replan = tester.create_client(Trigger, f'{ns}/nco2_planner/replan')
    response = graph.call(replan, Trigger.Request())
    assert not response.success and 'inactive' in response.message
    inputs.send_sites()
    inputs.send_pose()
    inputs.send_budget(20.0, 21.0)
    assert silent(recorder, 0), 'an inactive planner published'

    # Activation plans on the data received while inactive.
    transition(Transition.TRANSITION_ACTIVATE)
    assert state() == State.PRIMARY_STATE_ACTIVE
    answer = next_answer(recorder, 0, 'first')
    assert answer['trigger'] == 'activate' and answer['coalesced'] == '1'
    assert answer['sites_known'] == '3' and answer['error_name'] == 'NONE'
    assert len(published_plans(recorder)) == 1

    transition(Transition.TRANSITION_DEACTIVATE)
    assert state() == State.PRIMARY_STATE_INACTIVE
    count = len(statuses(recorder))
    inputs.send_budget(15.0)
    assert silent(recorder, count), 'a deactivated planner published'
    count = len(answers(recorder))
    transition(Transition.TRANSITION_ACTIVATE)
    answer = next_answer(recorder, count, 'first')
    assert answer['budget_mean_m'] == '15'  # the update received while inactive

    transition(Transition.TRANSITION_DEACTIVATE)
    transition(Transition.TRANSITION_CLEANUP)
    assert state() == State.PRIMARY_STATE_UNCONFIGURED
    transition(Transition.TRANSITION_CONFIGURE)
    transition(Transition.TRANSITION_ACTIVATE)
    response = graph.call(replan, Trigger.Request())
    assert not response.success and 'no budget' in response.message  # cleanup forgot it
    transition(Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert state() == State.PRIMARY_STATE_FINALIZED


def test_a_burst_of_lifecycle_requests_is_answered_in_full(graph):
    # rcl_lifecycle queues 10 requests per lifecycle service: 10 of these 50 were answered.
    ns = '/burst'
    graph.planner({**FIRST_ONLY, 'autostart': False}, namespace=ns)
    tester = graph.tester
    events = []
    event_topic = f'{ns}/nco2_planner/transition_event'
    tester.create_subscription(TransitionEvent, event_topic, events.append,
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    assert wait_until(lambda: tester.count_publishers(event_topic) > 0, WAIT)
    time.sleep(0.3)  # matched here does not yet mean matched at the planner's end
    assert tester.count_publishers(event_topic) == 1  # rcl_lifecycle's, not a second one
    services = dict(tester.get_service_names_and_types_by_node('nco2_planner', ns))
    for name, srv_type in (('change_state', 'ChangeState'), ('get_state', 'GetState'),
                           ('get_available_states', 'GetAvailableStates'),
                           ('get_available_transitions', 'GetAvailableTransitions'),
                           ('get_transition_graph', 'GetAvailableTransitions')):
        assert services[f'{ns}/nco2_planner/{name}'] == [f'lifecycle_msgs/srv/{srv_type}']
    # A client as deep as the service, so that only the planner's queue is measured.
    change_state = tester.create_client(ChangeState, f'{ns}/nco2_planner/change_state',
                                        qos_profile=SERVICE_QOS)
    for transition_id in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        request = ChangeState.Request(transition=Transition(id=transition_id))
        assert graph.call(change_state, request).success

    # Sent without waiting; an invalid id (99) in each group is refused, not fatal.
    group = [Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE, 99,
             Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE]
    futures = [change_state.call_async(ChangeState.Request(transition=Transition(id=i)))
               for i in group * 10]
    wait_until(lambda: all(future.done() for future in futures), WAIT)
    answered = [future.result().success for future in futures if future.done()]
    assert len(answered) == 50, f'{len(answered)} of 50 requests answered'
    assert answered == [True, True, False, True, True] * 10
    get_state = tester.create_client(GetState, f'{ns}/nco2_planner/get_state')
    assert graph.call(get_state, GetState.Request()).current_state.id == (
        State.PRIMARY_STATE_ACTIVE)
    # Each transition is still announced, in two steps (via the transition state).
    steps = [('active', 'deactivating'), ('deactivating', 'inactive'),
             ('inactive', 'activating'), ('activating', 'active')]
    expected = [('unconfigured', 'configuring'), ('configuring', 'inactive')] + steps[2:] + (
        steps * 20)
    assert wait_until(lambda: len(events) >= len(expected), WAIT), len(events)
    assert [(e.start_state.label, e.goal_state.label) for e in events] == expected


def test_a_destroyed_planner_leaves_the_graph(graph):
    # rclpy's state machine held the rcl node, and after configure's gc.freeze() nothing
    # collected it: each test's planner and its DDS participant stayed for the session, and
    # past 32 participants LOCALHOST discovery no longer reached a new planner process.
    ns = '/destroyed'
    planner = graph.planner(FIRST_ONLY, namespace=ns)
    tester = graph.tester

    def present():
        return ('nco2_planner', ns) in tester.get_node_names_and_namespaces()

    assert wait_until(present, WAIT)
    graph.executor.remove_node(planner)
    graph.planners.remove(planner)
    planner.destroy_node()
    assert wait_until(lambda: not present(), WAIT)


def test_battery_status_is_turned_into_budget_samples(graph):
    parameters = {**FIRST_ONLY, 'battery_capacity_wh': 100.0, 'energy_uncertainty': 0.1,
                  'battery_samples': 10, 'energy_per_meter': 0.5}
    recorder, inputs = start(graph, '/battery', parameters, 'sites', 'pose', 'battery')
    inputs.send_sites()
    inputs.send_pose()
    nan = float('nan')
    # Percentage x capacity: 50 Wh at 0.5 Wh/m, 10 quantiles around 100 m.
    inputs.battery.publish(BatteryState(present=True, percentage=0.5, charge=nan, voltage=nan))
    answer = next_answer(recorder, 0, 'first')
    assert answer['trigger'] == 'battery_status'
    assert answer['budget_samples'] == '10' and float(answer['budget_mean_m']) == 100.0
    assert float(answer['energy_mean_wh']) == 50.0
    # Charge x voltage wins over percentage: 2 Ah x 24 V = 48 Wh -> 96 m.
    inputs.battery.publish(BatteryState(present=True, percentage=0.9, charge=2.0, voltage=24.0))
    answer = next_answer(recorder, 1, 'first')
    assert float(answer['budget_mean_m']) == pytest.approx(96.0)
    inputs.battery.publish(BatteryState(present=True, percentage=nan, charge=nan, voltage=nan))
    answer = next_answer(recorder, 2, 'input')
    assert 'energy unknown' in answer['reason'] and answer['error_name'] == 'INVALID_INPUT'
    assert answer['error_code'] == '10'


def test_stale_and_frameless_inputs_are_refused_and_a_refused_plan_is_retried(graph):
    recorder, inputs = start(graph, '/stale', {**FIRST_ONLY, 'max_input_age': 1.5},
                             'sites', 'pose', 'budget', 'depot')
    inputs.send_sites()
    inputs.send_budget(20.0)
    refused = next_answer(recorder, 0, 'refused')
    assert refused['error_name'] == 'NO_POSE' and refused['error_code'] == '4'

    inputs.pose.publish(inputs.stamped(0.0, 0.0, age=10.0))
    answer = next_answer(recorder, 1, 'input')
    assert answer['error_name'] == 'STALE_INPUT' and 'robot_pose is 10 s old' in answer['reason']
    inputs.pose.publish(inputs.stamped(0.0, 0.0, frame=''))
    answer = next_answer(recorder, 2, 'input')
    assert 'empty header.frame_id' in answer['reason']
    inputs.depot.publish(inputs.stamped(0.0, 0.0, frame=''))
    assert 'depot_pose has an empty' in next_answer(recorder, 3, 'input')['reason']

    # The plan refused for want of a pose runs when a usable one arrives.
    inputs.pose.publish(inputs.stamped(0.0, 0.0))
    answer = next_answer(recorder, 4, 'first')
    assert answer['trigger'] == 'robot_pose' and answer['error_name'] == 'NONE'

    # The pose ages while no new one comes: a replan is refused, then retried.
    time.sleep(2.0)
    inputs.send_budget(19.0)
    answer = next_answer(recorder, 5, 'refused')
    assert answer['error_name'] == 'STALE_INPUT' and 'robot_pose is' in answer['reason']
    inputs.pose.publish(inputs.stamped(0.5, 0.0))
    answer = next_answer(recorder, 6, 'first')
    assert answer['trigger'] == 'robot_pose' and answer['budget_mean_m'] == '19'


def test_a_changed_depot_or_site_set_is_planned_at_once(graph):
    recorder, inputs = start(graph, '/changes', FIRST_ONLY, 'sites', 'pose', 'budget', 'depot')
    inputs.send_sites()
    inputs.send_pose()
    inputs.send_budget(20.0)
    next_answer(recorder, 0, 'first')
    inputs.depot.publish(inputs.stamped(1.0, 1.0))
    answer = next_answer(recorder, 1, 'first')
    assert answer['trigger'] == 'depot_pose'
    path, _ = published_plans(recorder)[-1]
    assert (path.poses[-1].pose.position.x, path.poses[-1].pose.position.y) == (1.0, 1.0)
    count = len(statuses(recorder))
    inputs.depot.publish(inputs.stamped(1.0, 1.0))
    inputs.send_sites()  # the same depot and the same sites: nothing to replan
    assert silent(recorder, count)
    inputs.send_sites([(4.0, 0.0), *SITES[1:]])  # a site moved
    answer = next_answer(recorder, 2, 'first')
    assert answer['trigger'] == 'sample_sites'
    path, _ = published_plans(recorder)[-1]
    assert (4.0, 0.0) in [(p.pose.position.x, p.pose.position.y) for p in path.poses]


def test_qos_overrides_let_a_volatile_sites_publisher_through(graph):
    volatile = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    graph.planner(FIRST_ONLY, namespace='/plain')
    graph.planner({**FIRST_ONLY,
                   'qos_overrides./fixed/sample_sites.subscription.durability': 'volatile'},
                  namespace='/fixed')
    plain = Inputs(graph, '/plain', sites_qos=volatile)
    fixed = Inputs(graph, '/fixed', sites_qos=volatile)
    fixed.wait(fixed.sites, fixed.pose, fixed.budget)
    # The default transient-local subscription and a volatile publisher never match.
    plain.wait(plain.pose, plain.budget)
    assert plain.sites.get_subscription_count() == 0
    recorder = graph.recorder('/fixed')
    fixed.send_sites()
    fixed.send_pose()
    fixed.send_budget(20.0)
    answer = next_answer(recorder, 0, 'first')
    assert answer['sites_known'] == '3'


def test_status_names_the_mission_allowance_it_checked_against(graph):
    # A cap above P_f, so that bad energy news may raise the allowance past it; risk_budget,
    # whose rest fails as followed to its end (closed_loop's, under replanning, stays below).
    recorder, inputs = start(graph, '/honest', {**FIRST_ONLY, 'max_plan_risk': 0.25,
                                                'risk_policy': 'risk_budget'},
                             'sites', 'pose', 'budget')
    inputs.send_sites()
    inputs.send_pose()
    inputs.send_budget(20.0)
    first = next_answer(recorder, 0, 'first')
    assert first['bound_name'] == 'mission allowance' and float(first['bound']) == 0.09
    assert first['meets_p_f'] == first['within_bound'] == 'true'
    # Energy revised down: the rest of the plan fails with 0.15 and fits the allowance
    # (0.073 left unused + 0.15), above P_f.
    inputs.send_budget(15.0)
    answer = next_answer(recorder, 1, 'first')
    failure, bound = float(answer['failure_probability']), float(answer['bound'])
    assert 0.1 < failure <= bound and bound == float(answer['risk_allowance'])
    assert answer['meets_p_f'] == 'false' and answer['within_bound'] == 'true'
    [message] = [r.message.status[0].message for r in recorder.received('/plan_status')
                 if r.message.status[0].values[1].value == answer['seq']]
    assert f'failure {failure:.4f} <= allowance {bound:.4g} (mission; P_f 0.1)' in message
    assert 'P_f 0.1,' not in message and '<= P_f' not in message


@pytest.mark.parametrize('policy', ['risk_budget', 'closed_loop'])
def test_the_allowance_moves_with_energy_not_with_the_problem(graph, policy):
    recorder, inputs = start(graph, f'/glitch_{policy}', {**FIRST_ONLY, 'risk_policy': policy},
                             'sites', 'pose', 'budget', 'depot')
    inputs.send_sites()
    inputs.send_pose()
    inputs.depot.publish(inputs.stamped(0.0, 0.0))
    inputs.send_budget(20.0)
    before = next_answer(recorder, 0, 'first')
    allowance = float(before['risk_allowance'])
    seen = [before]

    def unchanged(answer):
        # closed_loop: every failure is a rollout estimate, so the allowance a change of the
        # problem leaves is the same up to their noise (exact under risk_budget).
        seen.append(answer)
        noise = 4.0 * max(float(a['failure_stderr']) for a in seen)
        return float(answer['risk_allowance']) == pytest.approx(allowance, rel=1e-4, abs=noise)

    # The depot pose glitches 12 m away and back: not news about the energy.
    inputs.depot.publish(inputs.stamped(12.0, 0.0))
    glitch = next_answer(recorder, 1)
    assert glitch['trigger'] == 'depot_pose'
    assert unchanged(glitch)
    inputs.depot.publish(inputs.stamped(0.0, 0.0))
    after = next_answer(recorder, 2, 'first')
    assert unchanged(after)
    assert after['plan_sites'] == before['plan_sites']
    if policy == 'risk_budget':
        assert after['failure_probability'] == before['failure_probability']
    # A deleted site does not shrink it either.
    inputs.sites.publish(MarkerArray(markers=[Marker(ns='site', id=1, action=Marker.DELETE)]))
    deleted = next_answer(recorder, 3, 'first')
    assert unchanged(deleted)
    assert ['site', 1] not in json.loads(deleted['plan_sites'])
    # Energy does move it: less energy, a riskier rest, a larger allowance.
    inputs.send_budget(15.0)
    assert float(next_answer(recorder, 4, 'first')['risk_allowance']) > allowance


def test_an_empty_battery_sends_the_robot_home(graph):
    recorder, inputs = start(graph, '/empty', {**FIRST_ONLY, 'battery_capacity_wh': 100.0},
                             'sites', 'pose', 'battery')
    inputs.send_sites()
    inputs.send_pose(1.0, 0.0)
    nan = float('nan')
    inputs.battery.publish(BatteryState(present=True, percentage=0.5, charge=nan, voltage=nan))
    assert int(next_answer(recorder, 0, 'first')['sites_planned']) > 0
    inputs.battery.publish(BatteryState(present=True, percentage=0.0, charge=nan, voltage=nan))
    answer = next_answer(recorder, 1, 'failed')
    assert answer['error_name'] == 'NO_VALID_PATH' and 'return to depot' in answer['reason']
    assert float(answer['energy_mean_wh']) == 0.0 and answer['sites_planned'] == '0'
    path, _ = published_plans(recorder)[-1]
    assert [(p.pose.position.x, p.pose.position.y) for p in path.poses] == [(1.0, 0.0),
                                                                            (0.0, 0.0)]


def test_future_and_out_of_order_stamps_are_refused(graph):
    recorder, inputs = start(graph, '/stamps', {**FIRST_ONLY, 'max_input_age': 5.0,
                                                'battery_capacity_wh': 100.0},
                             'sites', 'pose', 'battery')
    inputs.send_sites()
    # Stamped an hour ahead: it would never go stale, so max_input_age would miss a dead stream.
    inputs.pose.publish(inputs.stamped(0.0, 0.0, age=-3600.0))
    answer = next_answer(recorder, 0, 'input')
    assert answer['error_name'] == 'BAD_STAMP' and 'ahead of the node clock' in answer['reason']
    inputs.send_pose()

    def battery(percentage, age):
        message = BatteryState(present=True, percentage=percentage, charge=float('nan'),
                               voltage=float('nan'))
        message.header = inputs.stamped(0.0, 0.0, age=age).header
        inputs.battery.publish(message)

    battery(0.5, age=-60.0)
    answer = next_answer(recorder, 1, 'input')
    assert answer['error_name'] == 'BAD_STAMP' and 'battery_status is stamped 60' in (
        answer['reason'])
    battery(0.5, age=0.0)
    assert next_answer(recorder, 2, 'first')['energy_mean_wh'] == '50'
    battery(0.9, age=2.0)  # delivered late: older than the reading already used
    answer = next_answer(recorder, 3, 'input')
    assert 'out of order' in answer['reason'] and answer['error_code'] == '12'
    battery(0.45, age=0.0)
    assert next_answer(recorder, 4, 'first')['energy_mean_wh'] == '45'


def test_the_node_learns_what_the_robot_spends_and_keeps_it_in_a_calibration_file(
        graph, tmp_path):
    calibration = tmp_path / 'robot1.json'
    learning = {**FIRST_ONLY, 'learn_energy_model': True, 'energy_rate_cv': 0.3,
                'energy_kappa_sd': 0.0, 'arrival_radius': 0.5,
                'calibration_file': str(calibration)}
    recorder, inputs = start(graph, '/learn', learning, 'sites', 'pose', 'budget')
    inputs.send_sites()
    inputs.send_pose(0.0, 0.0)
    inputs.send_budget(20.0)
    answer = next_answer(recorder, 0, 'first')
    assert answer['energy_observations'] == '0'
    assert float(answer['energy_per_meter_learned']) == pytest.approx(1.0)
    # Two legs of 3 m, each costing 1.25 Wh/m: the robot spends more than configured.
    energy, count = 20.0, 1
    for leg in ([(1.0, 0.0), (2.0, 0.0), (3.0, 0.0)], [(3.0, 1.0), (3.0, 2.0), (3.0, 3.0)]):
        for x, y in leg:
            inputs.send_pose(x, y)
        energy -= 1.25 * 3.0
        inputs.send_budget(energy)
        answer = next_answer(recorder, count, 'first')
        count += 1
    assert answer['energy_observations'] == '2'
    learned = float(answer['energy_per_meter_learned'])
    assert 1.25 * 0.85 <= learned <= 1.25 * 1.15, answer
    assert float(answer['energy_per_meter_sd']) > 0.0
    saved = json.loads(calibration.read_text())
    assert saved['observations'] == 2
    # The plan made on what was learned is within its bound under the robot's true cost.
    path, status = published_plans(recorder)[-1]
    points = np.array([(p.pose.position.x, p.pose.position.y) for p in path.poses])
    legs = np.hypot(*np.diff(points, axis=0).T)
    true_failure = ShiftedExponentialCost(0.5).exceedance(legs, np.array([energy / 1.25]))
    assert true_failure <= float(status['bound']), (true_failure, status)

    def first_plan_of_a_new_node(namespace):
        recorder, inputs = start(graph, namespace, learning, 'sites', 'pose', 'budget')
        inputs.send_sites()
        inputs.send_pose(0.0, 0.0)
        inputs.send_budget(20.0)
        return next_answer(recorder, 0, 'first')

    # A node started later begins where this one stopped; a corrupt file gives the prior.
    assert first_plan_of_a_new_node('/learn2')['energy_observations'] == '2'
    calibration.write_text('{"format": "nco2_ros energy model", "versio')
    assert first_plan_of_a_new_node('/learn3')['energy_observations'] == '0'
    assert (tmp_path / 'robot1.json.corrupt').read_text().endswith('"versio')  # kept aside


def test_the_node_learns_what_a_visit_spends_and_plans_with_it(graph):
    learning = {**FIRST_ONLY, 'learn_energy_model': True, 'arrival_radius': 0.5}
    recorder, inputs = start(graph, '/visits', learning, 'sites', 'pose', 'budget')
    inputs.send_sites()
    inputs.send_pose(0.0, 0.0)
    inputs.send_budget(20.0)
    answer = next_answer(recorder, 0, 'first')
    assert (answer['site_observations'], answer['site_energy_learned']) == ('0', '0')
    # Drive 3 m to site 0 at (3, 0), stand there spending 4 Wh, then drive 2 m on.
    for x in (1.0, 2.0, 3.0):
        inputs.send_pose(x, 0.0)
    inputs.send_budget(17.0)  # closes the leg: 3 Wh for 3 m, and opens the stay
    next_answer(recorder, 1, 'first')  # one at a time: triggers during a plan coalesce
    inputs.send_budget(13.0)  # still standing
    next_answer(recorder, 2, 'first')
    for y in (1.0, 2.0):
        inputs.send_pose(3.0, y)
    inputs.send_budget(11.0)  # 2 m on: the stay ends, 6 Wh less 2 m of travel
    answer = next_answer(recorder, 3, 'first')
    assert answer['site_observations'] == '1' and answer['energy_observations'] == '1'
    # The prior (0) counts as one stay: (0 + 6 - 2 x the learned rate) / 2.
    rate = float(answer['energy_per_meter_learned'])
    assert float(answer['site_energy_learned']) == pytest.approx((6.0 - 2.0 * rate) / 2,
                                                                 rel=1e-3)


def test_a_visit_that_costs_energy_leaves_sites_out_of_the_plan(graph):
    planned = {}
    for name, visit in (('/free', 0.0), ('/costly', 3.0)):
        parameters = {**FIRST_ONLY, 'site_energy_wh': visit}
        recorder, inputs = start(graph, name, parameters, 'sites', 'pose', 'budget')
        inputs.send_sites()
        inputs.send_pose(0.0, 0.0)
        inputs.send_budget(20.0)
        planned[name] = int(next_answer(recorder, 0, 'first')['sites_planned'])
    assert planned['/costly'] < planned['/free']


def test_whole_numbers_are_accepted_for_floating_point_parameters(graph):
    # `-p max_plan_risk:=1` and `risk_margin: 0` in a YAML file are INTEGER parameters.
    planner = graph.planner({'max_plan_risk': 1, 'risk_margin': 0, 'planning_time_limit': 2,
                             'autostart': False})
    settings = planner._read_settings()
    assert (settings.max_plan_risk, settings.risk_margin, settings.planning_time_limit) == (
        1.0, 0.0, 2.0)
    assert isinstance(settings.max_plan_risk, float)
    results = planner.set_parameters([Parameter('p_f', value=1), Parameter('kappa', value=0),
                                      Parameter('max_plan_risk', value='high')])
    assert [r.successful for r in results] == [False, True, False]  # P_f 1 is out of range
    assert 'must be a number' in results[2].reason
    assert planner._read_settings().kappa == 0.0


def planner_sees(graph, topic):
    """Wait until the newest planner's graph holds the tester's publisher of ``topic``."""
    assert wait_until(lambda: graph.planners[-1].count_publishers(topic) > 0, WAIT)


def test_a_restarted_planner_waits_for_the_latched_sites_before_it_plans(graph):
    # After kill -9 and a restart, the energy may arrive before the latched sites do: the
    # plan waits for them (error NO_SITES) instead of ignoring what the topic holds.
    recorder, inputs = start(graph, '/latched', FIRST_ONLY, 'sites', 'pose', 'budget')
    planner_sees(graph, '/latched/sample_sites')
    inputs.send_pose()
    inputs.send_budget(20.0)
    waiting = next_answer(recorder, 0, 'refused')
    assert waiting['error_name'] == 'NO_SITES'
    inputs.send_sites()
    answer = next_answer(recorder, 1, 'first')
    assert answer['trigger'] == 'sample_sites' and int(answer['sites_unvisited']) == 3


def test_a_latched_sites_publisher_that_holds_nothing_delays_the_plan_only_briefly(graph):
    recorder, inputs = start(graph, '/empty', FIRST_ONLY, 'sites', 'pose', 'budget')
    planner_sees(graph, '/empty/sample_sites')
    inputs.send_pose()
    inputs.send_budget(20.0)
    assert next_answer(recorder, 0, 'refused')['error_name'] == 'NO_SITES'
    answer = next_answer(recorder, 1, 'first')  # the wait is over: a plan on what there is
    assert answer['trigger'] == 'sample_sites wait over'


def test_a_qos_override_changes_its_own_planner_only():
    from nco2_ros.ros.qos import SITES_QOS

    # The qos_overrides test above once made every later sample_sites subscription volatile.
    assert SITES_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
