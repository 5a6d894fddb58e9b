"""
The mission's risk ledger checked from outside: a recorded bag replayed, the allowance recomputed.

The node plans on a bag (sites, energy updates as the robot drives and stands,
the site set replaced by a ``DELETEALL`` and one new site, then so little
energy that the way home overdraws the allowance); the test records
``plan_status`` and recomputes every allowance from the recorded plans and the
bag's readings alone, by the ledger's rule as docs/node.md states it (issue 38,
item 5).
"""

import json
import math

import numpy as np
import pytest
from ros_helpers import make_bags, replay_lockstep, Tracker, WAIT
import torch
from visualization_msgs.msg import Marker

from nco2_ros import failure_probability, Problem, ShiftedExponentialCost
from nco2_ros.ros.tools.bags import read_bag, Replayer, wait_until, write_bag

PARAMETERS = {'method': 'baseline', 'active_search_iterations': 0, 'learn_energy_model': False,
              'p_f': 0.1, 'risk_margin': 0.1, 'max_plan_risk': 0.0, 'energy_per_meter': 1.0,
              'kappa': 0.5, 'arrival_radius': 1.0, 'risk_policy': 'risk_budget'}
PLAN = [('first', '')]  # the answer to a message that changes what is planned


def build(bags):
    """Return the bag: the messages and, per message, the statuses it is answered with."""
    bag = bags.Bag()
    sites = [(4.0, 0.0), (8.0, 1.0), (8.0, 6.0), (3.0, 5.0), (-2.0, 4.0), (-4.0, -3.0)]
    bag.sites([bags.marker(('field', i), x, y, '1.0', bag.t) for i, (x, y) in enumerate(sites)])
    bag.robot(0.0, 0.0)
    bag.samples(np.linspace(33.0, 35.0, 8), expect=PLAN)
    bag.robot(2.0, 0.0)
    bag.energy(31.5, expect=PLAN)
    bag.robot(*sites[0])  # on a site: visited, and left out of the rest if it was in it
    bag.samples(np.linspace(28.5, 30.5, 8), expect=PLAN)
    bag.samples(np.linspace(28.0, 30.0, 8), expect=PLAN)  # standing: spent, not driven
    # The site set replaced while the robot stands: no news about the energy.
    bag.sites([bags.marker(('field', 0), 0.0, 0.0, '', bag.t, action=Marker.DELETEALL)],
              expect=PLAN)
    bag.sites([bags.marker(('new', 0), 6.0, 3.0, '2.0', bag.t)], expect=PLAN)
    bag.robot(5.0, 1.5)
    bag.energy(26.0, expect=PLAN)
    # Most of the energy gone: nothing fits, the least-risk way home overdraws the allowance.
    home = [('failed', 'return to depot')]
    bag.energy(6.0, expect=home)
    bag.robot(3.0, 1.0)
    bag.energy(4.3, expect=home)
    return bag


class Readings(Tracker):
    """The tracker of ros_helpers, keeping for each plan what it was made on."""

    def __init__(self, parameters):
        super().__init__(parameters)
        self.made_on = []  # per plan: (visited sites, energy samples)

    def check(self, path, status):
        energy = self.energies[-1]
        assert math.isclose(energy.mean(), float(status['budget_mean_m']), rel_tol=1e-5)
        self.made_on.append((frozenset(self.visited), energy))
        return super().check(path, status)


def rest_failure(points, budget, kappa):
    """Return the exact failure of driving ``points`` in order with the ``budget`` samples."""
    problem = Problem.from_coordinates(points, np.zeros(len(points)), start=0,
                                       goal=len(points) - 1, budget=budget, p_f=0.5,
                                       cost_model=ShiftedExponentialCost(kappa))
    return failure_probability(problem, tuple(range(len(points))),
                               torch.Generator()).probability


def recompute(plans, failures, made_on, parameters):
    """
    Return the ledger's values for each plan, from the plans and readings only.

    The rest is the plan followed before, on its own stops and goal, less the
    stops visited since, from where the new plan starts, with the new reading.
    """
    p_f, cap = parameters['p_f'], max(parameters['max_plan_risk'], parameters['p_f'])
    initial = (1.0 - parameters['risk_margin']) * p_f
    expected, before = [], None
    for (path, status), failure, (visited, energy) in zip(plans, failures, made_on):
        points = [(p.pose.position.x, p.pose.position.y) for p in path.poses]
        keys = [f'{ns}/{id_}' for ns, id_ in json.loads(status['plan_sites'])]
        if before is None:
            values = {'mission': 'new', 'allowance': initial}
        else:
            followed, stops, goal, allowance, uncapped, failed = before
            left = [point for key, point in zip(followed, stops) if key not in visited]
            rest = rest_failure([points[0], *left, goal], energy, parameters['kappa'])
            slack = allowance + min(uncapped, 0.0) - failed
            values = {'mission': 'continued', 'slack': slack, 'rest': rest,
                      'allowance': max(min(slack + rest, cap), 0.0)}
        values['uncapped'] = values['allowance'] if before is None else (
            values['slack'] + values['rest'])
        expected.append(values)
        before = (keys, points[1:-1], points[-1], values['allowance'], values['uncapped'],
                  failure)
    return expected


def test_the_ledger_recomputed_from_a_bag_agrees_with_plan_status(graph, tmp_path):
    bags = make_bags()
    built = build(bags)
    path = write_bag(tmp_path / 'ledger', built.messages)
    messages = read_bag(path)
    assert len(messages) == len(built.items)
    items = list(zip(messages, [expect for _, expect in built.items]))
    recorder = graph.recorder()
    replayer = Replayer(graph.tester, messages)
    graph.planner(PARAMETERS)
    assert wait_until(lambda: replayer.matched() and recorder.matched(), WAIT)
    readings = Readings(PARAMETERS)
    replay = replay_lockstep(replayer, recorder, items, readings)
    replay.assert_expected()
    assert [s['stage'] for _, s in replay.plans] == ['first'] * 7 + ['failed'] * 2

    expected = recompute(replay.plans, replay.failures, readings.made_on, PARAMETERS)
    for (_, status), values in zip(replay.plans, expected):
        assert status['risk_mission'] == values['mission'], status
        assert float(status['risk_allowance']) == pytest.approx(values['allowance'], abs=2e-6)
        assert float(status['risk_uncapped']) == pytest.approx(values['uncapped'], abs=2e-6)
        assert float(status['risk_cap']) == pytest.approx(0.1)
        assert float(status['risk_initial']) == pytest.approx(0.09)
        assert float(status['risk_transfer']) == 0.0  # risk_budget pays no transfer
        if values['mission'] == 'continued':
            assert status['risk_new_mission_reason'] == ''
            assert float(status['risk_slack']) == pytest.approx(values['slack'], abs=2e-6)
            assert float(status['risk_rest_failure']) == pytest.approx(values['rest'],
                                                                       abs=2e-6)
        else:
            assert status['risk_new_mission_reason'] == 'first plan'
            assert status['risk_rest_failure'] == 'nan'
    # The replacement (plans 4 and 5: DELETEALL, then the new site) did not cut the allowance:
    # the robot stood still, no energy was read, so it is where it was.
    allowances = [float(status['risk_allowance']) for _, status in replay.plans]
    assert allowances[4] == pytest.approx(allowances[3], abs=1e-9)
    assert allowances[5] == pytest.approx(allowances[3], abs=1e-9)
    assert replay.plans[4][1]['sites_known'] == '0' and replay.plans[5][1]['sites_known'] == '1'
    # The way home overdrew the allowance: the debt is carried (a negative slack), and the
    # next allowance is below the cap, where a forgiven debt left it at P_f.
    assert float(replay.plans[8][1]['risk_slack']) < 0.0
    assert float(replay.plans[8][1]['risk_allowance']) < 0.1 - 1e-3
