"""The mission's risk ledger, and that the simulator decides through it as the node does."""

import dataclasses

import numpy as np
import pytest

from nco2_ros import Problem, SolveParams
from nco2_ros.mission.settings import GaugeSettings, MissionSettings, WorldSettings
from nco2_ros.mission.simulate import simulate
from nco2_ros.mission.ledger import RiskLedger, transfer
from nco2_ros.core.stop import MaxIterations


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


def test_a_changed_problem_goes_on_with_what_the_ledger_holds():
    # Sites replaced, the depot moved, a new map: the same P_f, no energy risen. The mission
    # goes on, and what it holds is the slack plus the old rest measured now, whatever the
    # new problem: the robot has not moved, so the allowance is where it was.
    ledger = RiskLedger()
    ledger.allowance(0.1, 100.0, rest_of(0.0), 0.1, 0.0)
    ledger.follow(0.09, 0.0714, 0.1, 100.0)
    old_rest = rest_of(0.0714)  # the rest on the graph it was planned on, from here, now
    allowance, continuing = ledger.allowance(0.1, 100.0, old_rest, 0.1, 0.0)
    assert continuing and old_rest.calls == 1 and allowance == pytest.approx(0.09)
    account = ledger.account
    assert (account.continued, account.why, account.transfer, account.cap) == (True, '', 0.0,
                                                                               0.1)
    assert account.slack == pytest.approx(0.0186) and account.rest_failure == 0.0714
    assert account.uncapped == pytest.approx(0.09) and account.initial == pytest.approx(0.09)
    # The new problem's plan (one site) is followed within it; the next decision carries it.
    ledger.follow(allowance, 0.002, 0.1, 100.0)
    assert ledger.allowance(0.1, 99.0, rest_of(0.002), 0.1, 0.0)[0] == pytest.approx(0.09)
    # Only the ledger's rules start a new mission, and the account names which.
    assert not ledger.allowance(0.1, 200.0, rest_of(0.0), 0.1, 0.0)[1]
    assert (ledger.account.why, ledger.account.allowance) == ('recharge', pytest.approx(0.09))
    assert np.isnan(ledger.account.rest_failure)


def test_a_plan_riskier_than_its_allowance_is_a_debt_carried_not_forgiven():
    ledger = RiskLedger()
    ledger.allowance(0.1, 100.0, rest_of(0.0), 0.1, 0.0)
    # Nothing fits 0.09: the least-risk way home, failing 0.5, is followed.
    ledger.follow(0.09, 0.5, 0.1, 100.0, transfer=0.01)
    assert ledger.slack == pytest.approx(-0.41) and ledger.transfer == 0.0
    # Nothing learned since: the allowance is where it was, not the cap (P_f).
    assert ledger.allowance(0.1, 100.0, rest_of(0.5), 0.1, 0.0) == (pytest.approx(0.09), True)
    # Worse news: below 0 the allowance is 0, and what it was below is still owed.
    assert ledger.allowance(0.1, 95.0, rest_of(0.3), 0.1, 0.0)[0] == 0.0
    assert ledger.account.uncapped == pytest.approx(-0.11)
    ledger.follow(0.0, 0.3, 0.1, 95.0)
    assert ledger.slack == pytest.approx(-0.41)
    assert ledger.allowance(0.1, 95.0, rest_of(0.45), 0.1, 0.0)[0] == pytest.approx(0.04)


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


def test_a_transfer_pays_what_the_cap_drops_to_the_outcomes_below_it():
    # Leg costs uniform on [0, 1), the rest Exp(1), budget 3: the rest's failure after a leg
    # costing c is exp(c - 3), from 0.050 to 0.135; the cap 0.1 cuts the costly outcomes.
    legs = (np.arange(4000) + 0.5) / 4000
    rest = -np.log1p(-(np.arange(200_000) + 0.5) / 200_000)  # Exp(1) quantiles
    slack, cap = 0.01, 0.1
    paid = transfer(legs, rest, np.array([3.0]), slack, cap)
    passed = slack + np.exp(legs - 3.0)
    assert paid > 0.0
    # The expected allowance at the stop is the uncapped ledger's (the bound holds), with
    # every outcome at most the cap (bad news still cuts sites).
    assert np.mean(np.minimum(passed + paid, cap)) == pytest.approx(np.mean(passed), abs=1e-4)
    assert transfer(legs, rest, np.array([3.0]), slack, 1.0) == 0.0  # nothing capped
    assert transfer(legs, rest, np.array([3.0]), 0.0, 0.2) == 0.0


def test_a_transfer_counts_only_the_budgets_that_survive_the_leg():
    # Two budgets: one the leg always exhausts, one it never does; the rest always fits it.
    legs, rest = np.full(8, 2.0), np.full(8, 1.0)
    # Counted as failing, the exhausted budget would make every outcome's rest fail 0.5.
    assert transfer(legs, rest, np.array([1.0, 5.0]), 0.0, 0.1) == 0.0


def test_the_transfer_is_paid_on_arrival_at_the_next_stop_only():
    ledger = RiskLedger()
    ledger.allowance(0.1, 100.0, rest_of(0.0), 0.1, 0.0)
    ledger.follow(0.09, 0.08, 0.1, 100.0, transfer=0.005)
    assert ledger.allowance(0.1, 90.0, rest_of(0.05), 0.1, 0.0)[0] == pytest.approx(0.06)
    assert ledger.allowance(0.1, 90.0, rest_of(0.05), 0.1, 0.0,
                            arrived=True)[0] == pytest.approx(0.065)
    assert ledger.allowance(0.1, 90.0, rest_of(0.098), 0.1, 0.0, arrived=True)[0] == 0.1


def test_no_transfer_once_the_learned_rate_rose_above_the_missions_first():
    ledger = RiskLedger()
    assert ledger.trusts((1.5, 0.1))  # a new mission: its first belief is the rate now
    ledger.follow(0.09, 0.08, 0.1, 100.0, rate=(1.0, 0.08))
    assert ledger.trusts((1.0 + 0.25 * 0.08, 0.07)) and ledger.trusts(None)
    assert not ledger.trusts((1.03, 0.07))
    ledger.follow(0.09, 0.08, 0.1, 90.0, rate=(1.2, 0.05))  # later plans keep the first belief
    assert not ledger.trusts((1.03, 0.07))
    ledger.reset()
    assert ledger.trusts((1.03, 0.07))


def small_tight_problem(budget=1.0):
    rng = np.random.default_rng(3)
    return Problem.from_coordinates(rng.random((12, 2)), rng.random(12), 0, 11, budget, 0.1)


def test_look_ahead_follows_plans_within_their_allowance_and_the_cap(monkeypatch):
    followed = []
    original = RiskLedger.follow

    def spy(self, allowance, failure, p_f, energy, transfer=0.0, rate=None, closed_loop=False):
        followed.append((allowance, failure, transfer, self.trusts(rate)))
        return original(self, allowance, failure, p_f, energy, transfer, rate, closed_loop)

    monkeypatch.setattr(RiskLedger, 'follow', spy)
    settings = MissionSettings(params=SolveParams(method='baseline', num_rollouts=20),
                               stop=MaxIterations(1))
    first = simulate(small_tight_problem(), 'look-ahead', 30, seed=1, settings=settings)
    assert all(failure <= allowance + 1e-12 and allowance <= 0.1 + 1e-12
               for allowance, failure, _, _ in followed)
    assert any(paid > 0.0 for _, _, paid, _ in followed)  # the cap binds on this tight case
    again = simulate(small_tight_problem(), 'look-ahead', 30, seed=1, settings=settings)
    assert first.outcomes == again.outcomes  # same seed, same missions
    # A robot far costlier than configured: once its learned rate has risen, no transfers.
    followed.clear()
    costly = dataclasses.replace(settings, world=WorldSettings(energy_scale=1.5))
    simulate(small_tight_problem(budget=2.0), 'look-ahead', 20, seed=1, settings=costly)
    assert any(not trusted for *_, trusted in followed)
    assert all(paid == 0.0 for _, _, paid, trusted in followed if not trusted)


def test_look_ahead_decides_on_the_way_with_a_gauge():
    settings = MissionSettings(params=SolveParams(method='baseline', num_rollouts=20),
                               stop=MaxIterations(1), gauge=GaugeSettings(every=0.1))
    summary = simulate(small_tight_problem(), 'look-ahead', 5, seed=2, settings=settings)
    assert summary.decisions_mean > 3  # on the way, not only at the stops
