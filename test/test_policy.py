"""The mission's risk ledger, and that the simulator decides through it as the node does."""

import numpy as np
import pytest

from nco2_ros import Problem, SolveParams
from nco2_ros.mission import MissionSettings, simulate
from nco2_ros.policy import RiskLedger
from nco2_ros.stop import MaxIterations


def rest_of(value):
    def measure():
        measure.calls += 1
        return value
    measure.calls = 0
    return measure


def test_a_mission_starts_with_the_margin_and_goes_on_with_slack_plus_rest():
    ledger = RiskLedger()
    first = rest_of(0.5)
    assert ledger.allowance(0.1, 100.0, first, 0.1, 0.25) == (pytest.approx(0.09), False)
    assert first.calls == 0  # a new mission has no rest to measure
    ledger.follow(0.09, 0.06, 0.1, 100.0)
    assert ledger.allowance(0.1, 90.0, rest_of(0.07), 0.1, 0.25) == (pytest.approx(0.10), True)
    # Capped at max(max_plan_risk, P_f): an estimate revised sharply down.
    assert ledger.allowance(0.1, 90.0, rest_of(0.9), 0.1, 0.25) == (0.25, True)
    assert ledger.allowance(0.1, 90.0, rest_of(0.9), 0.1, 0.05) == (0.1, True)


def test_a_recharge_restarts_the_mission_and_a_gauge_quantum_does_not():
    ledger = RiskLedger()
    ledger.allowance(0.1, 100.0, rest_of(0.0), 0.1, 1.0)
    ledger.follow(0.09, 0.09, 0.1, 100.0)
    ledger.follow(0.08, 0.07, 0.1, 10.0)  # near the end: 10 of 100 left
    # One 1 % quantum up is 10 % of what is left, not a recharge: the mission goes on.
    assert ledger.allowance(0.1, 11.0, rest_of(0.05), 0.1, 1.0)[1]
    assert not ledger.allowance(0.1, 60.0, rest_of(0.05), 0.1, 1.0)[1]  # a swapped battery
    ledger.follow(0.09, 0.05, 0.1, 60.0)
    assert not ledger.allowance(0.05, 60.0, rest_of(0.05), 0.1, 1.0)[1]  # P_f changed


def test_the_simulator_and_the_node_decide_through_the_same_ledger(monkeypatch):
    calls = []
    original = RiskLedger.allowance

    def spy(self, *args, **kwargs):
        calls.append(self)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(RiskLedger, 'allowance', spy)
    rng = np.random.default_rng(0)
    problem = Problem.from_coordinates(rng.random((10, 2)), rng.random(10), 0, 9, 2.0, 0.1)
    settings = MissionSettings(params=SolveParams(method='baseline', num_rollouts=10),
                               stop=MaxIterations(1))
    outcome = simulate(problem, 'risk-budget', 1, seed=0, settings=settings).outcomes[0]
    assert len(calls) == outcome.decisions  # the node's side: test_node_units.py
