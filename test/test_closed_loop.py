"""The closed-loop certificate: a plan measured under the drop rule, and the policy using it."""

import dataclasses
import json

import numpy as np
import pytest
from reference import reference_rollout

from nco2_ros import Problem, SolveParams
from nco2_ros.cli.mission import main
from nco2_ros.core.risk import failure_probability
from nco2_ros.mission.closed_loop import closed_loop, drop_order
from nco2_ros.mission.settings import LearningSettings, MissionSettings, RiskSettings
from nco2_ros.mission.simulate import simulate
from nco2_ros.solver.solve import solve

CAPPED = MissionSettings(params=SolveParams(method='local'),
                         risk=RiskSettings(max_plan_risk=0.0, risk_margin=0.1),
                         learning=LearningSettings(learn_energy_model=False))


def small_problem(seed=0, n=14, budget=2.0, p_f=0.1):
    rng = np.random.default_rng(seed)
    points = rng.random((n, 2))
    return Problem.from_coordinates(points, rng.random(n), 0, n - 1, budget, p_f)


def a_plan(problem, level):
    return solve(dataclasses.replace(problem, p_f=level), SolveParams(method='local'),
                 seed=0).path


def test_a_rule_that_never_drops_fails_as_the_plan_followed_to_its_end():
    problem = small_problem()
    path = a_plan(problem, 0.3)
    exact = failure_probability(problem, path, 0).probability
    never = closed_loop(problem, path, 1.0, np.random.default_rng(0), rollouts=20000)
    assert never.failure() == pytest.approx(exact, abs=0.015)  # 20,000 rollouts' error
    # Dropping sites after costly legs can only lower it, and costs reward.
    rule = closed_loop(problem, path, problem.p_f, np.random.default_rng(0), rollouts=20000)
    assert rule.failure() < exact - 0.05
    assert rule.rollout()[1] < never.rollout()[1] <= problem.path_reward(path) + 1e-9


def test_drops_go_least_reward_per_length_first_and_end_at_the_direct_path():
    problem = small_problem(seed=1)
    path = a_plan(problem, 0.2)
    order = drop_order(problem, path)
    assert sorted(order) == list(range(1, len(path) - 1))
    table = closed_loop(problem, path, problem.p_f, np.random.default_rng(1))
    assert table.taken(0) == tuple(path)
    assert table.taken(len(order)) == (path[0], path[-1])
    failures = [table.failure(k) for k in range(len(order) + 1)]
    assert failures[-1] <= min(failures) + 0.01
    fewest = table.fewest_drops(0.05)
    assert fewest is not None and table.failure(fewest) <= 0.05
    assert fewest == 0 or table.failure(fewest - 1) > 0.05


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_compiled_rollouts_are_the_rule_one_rollout_at_a_time(seed):
    problem = dataclasses.replace(small_problem(seed=seed),
                                  service=np.full(14, 0.02))  # visits cost energy too
    path = a_plan(problem, 0.3)
    table = closed_loop(problem, path, problem.p_f, np.random.default_rng(seed), rollouts=300)
    for dropped in (0, len(table.order) // 2, len(table.order)):
        for drop_now in (False, True):
            assert table.rollout(dropped, drop_now) == reference_rollout(table, dropped,
                                                                         drop_now)


def test_the_same_seed_gives_the_same_certificate():
    problem = small_problem(seed=2)
    path = a_plan(problem, 0.2)
    one = closed_loop(problem, path, 0.1, np.random.default_rng(5)).rollout(1)
    two = closed_loop(problem, path, 0.1, np.random.default_rng(5)).rollout(1)
    assert one == two


def test_the_closed_loop_policy_spends_the_allowance_within_pf():
    # Under the planner's own model, with the cap: the risk-budget policy leaves most of the
    # allowance unspent (test_mission.py: the cap cuts it); measured under replanning the
    # plans leave more of it to later plans, the mission fails more often and still within
    # the bound.
    problem = small_problem(seed=2)
    budget = simulate(problem, 'risk-budget', 300, seed=3, settings=CAPPED)
    closed = simulate(problem, 'closed-loop', 300, seed=3, settings=CAPPED)
    assert closed.failure_rate > budget.failure_rate
    assert closed.failure_wilson_lo <= 0.09
    assert closed.reward_mean >= 0.97 * budget.reward_mean


def test_the_mission_command_runs_the_closed_loop_policy(capsys, tsplib_dir):
    code = main(['--tsplib', str(tsplib_dir / 'berlin52.tsp'), '--budget', '3771', '--method',
                 'baseline', '--rollouts', '20', '--missions', '3', '--policy',
                 'risk-budget,closed-loop', '--json'])
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    row = result['policies']['closed-loop']
    assert row['missions'] == 3 and row['decisions_mean'] > 1
    assert row['risk_cut_mean'] >= 0.0


def test_a_doubted_rate_measures_plans_with_costlier_costs():
    from nco2_ros.mission.decide import Decision, DOUBT_SDS
    from nco2_ros.mission.ledger import RiskLedger

    problem = small_problem(seed=2)
    ledger = RiskLedger()
    belief = (1.0, 0.07)
    assert Decision(ledger, 0.1, 2.0, 0.1, 0.0, rate=belief).doubted(problem) is problem
    ledger.follow(0.09, 0.05, 0.1, 2.0, rate=belief)  # the mission's first plan
    # As learned when the mission began, or a little above: measured as the model says.
    assert Decision(ledger, 0.1, 1.8, 0.1, 0.0, rate=(1.01, 0.07)).doubted(problem) is problem
    assert Decision(ledger, 0.1, 1.8, 0.1, 0.0).doubted(problem) is problem  # no learning
    # Risen past the trust rule: every cost DOUBT_SDS sds above the learned mean.
    doubted = Decision(ledger, 0.1, 1.8, 0.1, 0.0, rate=(1.05, 0.07)).doubted(problem)
    scale = 1.0 + DOUBT_SDS * 0.07 / 1.05
    np.testing.assert_allclose(doubted.budget, problem.budget / scale)
    np.testing.assert_allclose(doubted.service, problem.service / scale)
    path = a_plan(problem, 0.1)
    # The drop rule cuts sites earlier, at the same draws: less reward, no less failure.
    model = closed_loop(problem, path, 0.1, np.random.default_rng(0)).rollout()
    costlier = closed_loop(doubted, path, 0.1, np.random.default_rng(0)).rollout()
    assert costlier[0] >= model[0] and costlier[1] < model[1] - 0.05


def test_a_closed_loop_decision_under_doubt_keeps_the_costlier_failure():
    from nco2_ros.mission.decide import decide
    from nco2_ros.mission.ledger import RiskLedger

    problem = small_problem(seed=2)

    def first_plan(rate):
        ledger = RiskLedger()
        ledger.follow(0.09, 0.0, 0.1, 2.0, rate=(1.0, 0.07))
        plan = [problem.start, problem.goal]  # what it followed: straight to the goal
        path, failure = decide(problem, CAPPED, here=problem.start, visited=[problem.start],
                               plan=plan, budget=problem.budget, ledger=ledger, seed=0,
                               cost_model=problem.cost_model, visit=0.0, closed_loop=True,
                               rate=rate)
        return path, failure, ledger

    trusted, trusted_failure, _ = first_plan((1.0, 0.07))
    doubted, doubted_failure, ledger = first_plan((1.3, 0.1))
    # The same plan (sought at the same allowance), but the ledger keeps what it fails with
    # at costlier costs: less allowance is left for later plans.
    assert doubted == trusted and ledger.closed_loop
    assert trusted_failure + 0.005 < doubted_failure <= ledger.account.allowance
